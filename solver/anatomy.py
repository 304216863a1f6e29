"""The body model: the anatomy a humanoid rig's rest pose implies, built for any rig.

Given each bone's role and side (``ROLES``; ``sample_rigs.body_roles`` recognises them from the
rig's names and rest geometry), ``body_model`` returns the skeleton to solve with:

- **Anatomical bone frames.** Each body bone is turned about its own axis (a roll, so heads, tails
  and every joint position stay the rig's) until its local X is the joint's flexion axis, with a
  positive turn moving the bone's tail backwards (feet and toes: downwards), Z the side-to-side
  axis and Y the twist. The axes come from the rest geometry alone: up from the pelvis to the
  head, left from the right hip (or shoulder) to the left one, forward from left x up; whatever
  the rig's rolls, and for a T-pose or an A-pose alike. ``BodyModel.to_rig`` / ``from_rig``
  convert poses between these frames and the rig's own (a local rotation R in the solver's frame
  is ``Q R Q^T`` in the rig's, Q the roll).
- **Joint limits** from the clinical ranges of motion (``_RANGES``: the American Academy of
  Orthopaedic Surgeons' "Joint Motion: Method of Measuring and Recording", 1965, as tabulated in
  Norkin & White, "Measurement of Joint Motion: A Guide to Goniometry"), about the anatomical
  neutral stance (arms hanging, so a T-pose rest starts 90 degrees abducted), as soft limits on
  each bone's local axes: one-way hinges at the knees and elbows, ranges for the rest; the
  spine's and the neck's ranges are shared out over their bones; offsets are locked.
- **Rest sigmas** by role (``_REACH``): how far each joint usually turns from rest, the weak pull
  that keeps what the image cannot see (a bone's twist) near rest; the upper arms' pull is about
  the neutral stance (``Skeleton.rest_centres``), so a T-pose or A-pose rig's arms are held about
  hanging, as their ranges are.
- **Solid limbs** (``_RADIUS``, ``Skeleton.body_clearance``): each leg's thigh and shin are held
  off the other leg's, and each forearm and hand off the spine and chest, by the sum of their
  radii (``objective.BodyRows``): one view leaves a limb's depth two ways, and the other way often
  runs through the body.

Bones the user gave limits to (IK limits, locks) keep their own frame and those limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import rotation_from_vector, vector_from_rotation
from .skeleton import Skeleton, SkeletonPose

__all__ = ["ROLES", "BodyModel", "body_model"]

ROLES = ("pelvis", "spine", "chest", "neck", "head", "clavicle", "upper_arm", "forearm", "hand",
         "thigh", "shin", "foot", "toe", "offset")
_ARM = ("upper_arm", "forearm", "hand")
# Roles whose flexion axis is the body's left-right axis whatever the bone's direction (they point forward).
_SIDEWAYS_AXIS = ("foot", "toe")
# Ranges of motion (degrees) from the neutral stance: (flexion axis X, twist Y, side axis Z), each
# (low, high) in this module's signs: X positive moves the tail backwards (feet, toes: down); on
# the left side Z positive is adduction and Y positive internal rotation, mirrored on the right.
# Hip: flexion 120, extension 30, abduction 45, adduction 30, rotation 45/45. Knee: flexion 135
# (a little hyperextension). Ankle: plantar flexion 50, dorsiflexion 20 from a foot square to the
# shin (a rig's foot bone, ankle to ball or toe tip, slopes down at rest by a rig-dependent angle,
# so both ways get 50 from rest), inversion/eversion.
# Toe (MTP): flexion 40, extension 70. Shoulder: flexion 180, extension 60, abduction 180,
# adduction 30, internal 70, external 90. Elbow: flexion 150, pronation/supination 80 (the
# forearm's twist). Wrist: flexion 80, extension 70, ulnar 30, radial 20. Thoracolumbar spine:
# flexion 80, extension 25, lateral bending 35, rotation 45; cervical: 45, 45, 45, 60.
_RANGES = {
    "thigh": ((-120.0, 30.0), (-45.0, 45.0), (-45.0, 30.0)),
    "shin": ((-5.0, 135.0), (-15.0, 15.0), (-3.0, 3.0)),
    "foot": ((-50.0, 50.0), (-35.0, 35.0), (-60.0, 60.0)),
    "toe": ((-70.0, 40.0), (-10.0, 10.0), (-20.0, 20.0)),
    "upper_arm": ((-180.0, 60.0), (-90.0, 90.0), (-180.0, 30.0)),
    "forearm": ((-150.0, 5.0), (-80.0, 80.0), (-60.0, 60.0)),
    "hand": ((-80.0, 70.0), (-45.0, 45.0), (-75.0, 75.0)),
    "clavicle": ((-25.0, 25.0), (-20.0, 20.0), (-30.0, 30.0)),
    "spine": ((-80.0, 25.0), (-45.0, 45.0), (-35.0, 35.0)),
    "neck": ((-45.0, 45.0), (-60.0, 60.0), (-45.0, 45.0)),
    "offset": ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)),
}
# An upper arm whose rest is within this of hanging (degrees) is pulled towards its rest itself.
_CENTRE_MIN_DEG = 5.0
# Roles that share one range over all their bones (each gets its share).
_SHARED = {"spine": ("spine", "chest"), "neck": ("neck", "head")}
# How far each joint usually turns from rest (degrees, X, Y, Z): walking swings the limbs
# forwards and back and turns them little sideways or about themselves; the arms swing forwards and
# back against the legs (Meyns, Bruijn and Duysens, "The how and why of arm swing during human
# walking", Gait & Posture 38, 2013), so the upper arm's side axis is held as the thigh's nearly is.
_REACH = {
    "thigh": (60.0, 25.0, 15.0),
    "shin": (90.0, 5.0, 25.0),
    "foot": (30.0, 10.0, 30.0),
    "toe": (30.0, 5.0, 10.0),
    "spine": (15.0, 10.0, 10.0),
    "chest": (15.0, 10.0, 10.0),
    "neck": (20.0, 20.0, 10.0),
    "head": (20.0, 20.0, 10.0),
    "clavicle": (15.0, 10.0, 15.0),
    "upper_arm": (45.0, 45.0, 20.0),
    "forearm": (60.0, 10.0, 40.0),
    "hand": (40.0, 30.0, 40.0),
    "offset": (5.0, 5.0, 5.0),
}


@dataclass(frozen=True)
class BodyModel:
    """skeleton: the rig's bones with anatomical rest frames, limits and rest sigmas (what to solve
    with); rolls: (N, 3, 3) Q per bone, the solver's rest frame = the rig's @ Q (identity where
    the rig's own frame is kept); role, side: per bone, as given."""

    skeleton: Skeleton
    rolls: np.ndarray
    role: tuple
    side: tuple

    def from_rig(self, pose: SkeletonPose) -> SkeletonPose:
        """A pose in the rig's own bone frames (keys, the armature's pose) -> the solver's."""
        Q = self.rolls
        QT = np.swapaxes(Q, -1, -2)
        return SkeletonPose(QT @ pose.rotations @ Q, np.einsum("nji,...nj->...ni", Q, pose.locations))

    def to_rig(self, pose: SkeletonPose) -> SkeletonPose:
        """A solved pose -> the rig's own bone frames, ready to key."""
        Q = self.rolls
        QT = np.swapaxes(Q, -1, -2)
        return SkeletonPose(Q @ pose.rotations @ QT, np.einsum("nij,...nj->...ni", Q, pose.locations))


def _unit(v):
    return v / np.linalg.norm(v)


def _body_axes(skeleton, role, side):
    """(up, left, forward) unit vectors in armature space from the rest pose, or None."""
    heads, tails = skeleton.heads, skeleton.tails

    def where(name, which=None):
        return [i for i, (r, s) in enumerate(zip(role, side)) if r == name and (which is None or s == which)]

    pelvis, head = where("pelvis"), where("head")
    if not pelvis or not head:
        return None
    up = _unit(tails[head[0]] - heads[pelvis[0]])
    for pair in ("thigh", "upper_arm"):
        left, right = where(pair, "L"), where(pair, "R")
        if left and right:
            across = heads[left[0]] - heads[right[0]]
            across = across - (across @ up) * up
            if np.linalg.norm(across) > 1e-6 * np.linalg.norm(tails[head[0]] - heads[pelvis[0]]):
                left_axis = _unit(across)
                return up, left_axis, np.cross(left_axis, up)
    return None


def _anatomical_frames(skeleton, role, up, left, forward):
    """(N, 3, 3) rest rotations: Y the bone, X its flexion axis (forward x Y: a positive turn
    moves the tail backwards; for feet and toes the left axis, so it moves them down)."""
    R = skeleton.rest_matrices[:, :3, :3].copy()
    for i, r in enumerate(role):
        if r is None:
            continue
        y = R[i, :, 1]
        x = np.cross(forward, y)
        if r in _SIDEWAYS_AXIS or np.linalg.norm(x) < 0.3:
            x = left - (left @ y) * y
        if np.linalg.norm(x) < 1e-6:
            continue
        x = _unit(x)
        R[i] = np.stack([x, y, np.cross(x, y)], axis=1)
    return R


def _neutral(skeleton, frames, role, up):
    """(N, 3) the local rotation vectors of the neutral stance (arms hanging, the rest of the body
    as it stands at rest) in the anatomical frames: where each range of motion is measured from."""
    n = len(skeleton)
    down = -up
    world = np.zeros((n, 3, 3))
    neutral = np.zeros((n, 3))
    for level in skeleton.levels:
        for i in level:
            p = skeleton.parents[i]
            turn = world[p] if p >= 0 else np.eye(3)
            if role[i] in _ARM:
                # The smallest turn taking the bone from its rest direction to hanging down.
                y = frames[i, :, 1]
                axis = np.cross(y, down)
                angle = np.arctan2(np.linalg.norm(axis), y @ down)
                turn = rotation_from_vector(_unit(axis) * angle) if np.linalg.norm(axis) > 1e-9 else turn
            world[i] = turn
            neutral[i] = vector_from_rotation(frames[i].T @ (world[p] if p >= 0 else np.eye(3)).T @ turn @ frames[i])
    return neutral


def _shares(role):
    """Per bone, the share of its role group's range (1 for roles that do not share)."""
    counts = {group: sum(r in members for r in role) for group, members in _SHARED.items()}
    share = np.ones(len(role))
    for i, r in enumerate(role):
        for group, members in _SHARED.items():
            if r in members and counts[group] > 0:
                share[i] = 1.0 / counts[group]
    return share


def _range_key(r):
    for group, members in _SHARED.items():
        if r in members:
            return group
    return r


# Solid limbs (``objective.BodyRows``): each segment's radius at its thinner end as a share of the
# body's height (its rest joints' extent), from adult means rounded down (ANSUR II, Gordon et al.
# 2014: about 22 cm round the ankle, 37 at the knee, 16 at the wrist for a 1.75 m adult; a hand
# about 2.5 cm thick), the torso's a third of a 21 cm waist depth (a rig's spine may run near the
# back). Two segments' axes are held that sum of radii apart: only a pose no body takes costs.
_RADIUS = {"thigh": 0.034, "shin": 0.020, "forearm": 0.0146, "hand": 0.0075, "spine": 0.040, "chest": 0.040}


def _clearance(skeleton, role, side, up):
    """``Skeleton.body_clearance`` of a body: each leg's thigh and shin against the other's, each
    forearm and hand against the spine and chest; None when the rig has no such pair."""
    ends = np.concatenate([skeleton.heads, skeleton.tails]) @ up
    height = float(ends.max() - ends.min())

    def bones(roles, which=None):
        return [i for i, (r, s) in enumerate(zip(role, side)) if r in roles and (which is None or s == which)]

    torso = bones(("spine", "chest"))
    pairs = [(a, b) for a in bones(("thigh", "shin"), "L") for b in bones(("thigh", "shin"), "R")]
    pairs += [(a, b) for which in ("L", "R") for a in bones(("forearm", "hand"), which) for b in torso]
    # Bones of one tree only (a rig whose legs hang from another root moves them apart freely).
    pairs = [(a, b) for a, b in pairs if skeleton.root_of[a] == skeleton.root_of[b]]
    if not pairs or height <= 0.0:
        return None
    radius = np.array([_RADIUS.get(r, 0.0) if r is not None else 0.0 for r in role]) * height
    pairs = np.array(pairs, dtype=np.intp)
    return pairs, radius[pairs[:, 0]] + radius[pairs[:, 1]]


def _segment_roles(skeleton, role):
    """``role`` with each limb role moved off a bone that carries no segment of its own (all its
    children start at its head, as a BVH joint with zero length whose tail an importer made up)
    onto its child that does: that bone's direction is the body part's, not the made-up tail's."""
    role = list(role)
    for i in np.argsort(skeleton.depth):
        if role[i] in (None, "offset", "pelvis"):
            continue
        children = np.flatnonzero(skeleton.parents == i)
        if not len(children):
            continue
        near = np.linalg.norm(skeleton.heads[children] - skeleton.heads[i], axis=-1) < 1e-3 * skeleton.lengths[i]
        heirs = [c for c in children if role[c] in (None, "offset")]
        if near.all() and heirs:
            role[heirs[0]], role[i] = role[i], None
    return tuple(role)


def body_model(skeleton: Skeleton, role, side, user_limits=None) -> BodyModel:
    """The body model of ``skeleton`` whose bones play ``role`` (per bone, one of ROLES or None) on
    ``side`` ("L", "R" or None). user_limits: the rig's own (lower, upper) (N, 3) radians, -inf/inf
    where unset (``Skeleton.limits``): a bone with any keeps its frame and those limits. Raises
    ValueError when the roles name no pelvis and head or no pair of hips or shoulders (the body
    axes are then unknown): the rig is not a humanoid to this model."""
    n = len(skeleton)
    role, side = tuple(role), tuple(side)
    if len(role) != n or len(side) != n:
        raise ValueError(f"body_model needs a role and a side for each of the {n} bones")
    unknown = sorted({r for r in role if r is not None and r not in ROLES})
    if unknown:
        raise ValueError(f"unknown body roles {unknown}; the roles are {ROLES}")
    role = _segment_roles(skeleton, role)
    axes = _body_axes(skeleton, role, side)
    if axes is None:
        raise ValueError("the body model needs a pelvis, a head and a left and right hip or shoulder to find the body's axes")
    up, left, forward = axes
    rig_frames = skeleton.rest_matrices[:, :3, :3]
    user_lower, user_upper = (np.full((n, 3), -np.inf), np.full((n, 3), np.inf)) if user_limits is None else user_limits
    own = np.any(np.isfinite(user_lower) | np.isfinite(user_upper), axis=1)
    frames = np.where(own[:, None, None], rig_frames, _anatomical_frames(skeleton, role, up, left, forward))
    neutral = _neutral(skeleton, frames, role, up)
    share = _shares(role)
    lower, upper = user_lower.copy(), user_upper.copy()
    sigmas = np.full((n, 3), 1.0)
    for i, r in enumerate(role):
        if r is not None and r in _REACH:
            sigmas[i] = np.radians(_REACH[r])
        key = _range_key(r)
        if own[i] or key not in _RANGES:
            continue
        ranges = np.radians(np.array(_RANGES[key])) * share[i]  # (axis, (low, high)), axes X, Y, Z
        if side[i] == "R":
            ranges[1:] = -ranges[1:, ::-1]  # twist and side-to-side mirror on the right
        lower[i], upper[i] = neutral[i] + ranges[:, 0], neutral[i] + ranges[:, 1]
    rest = skeleton.rest_matrices.copy()
    rest[:, :3, :3] = frames
    limits = None if np.all(np.isinf(lower)) and np.all(np.isinf(upper)) else (lower, upper)
    # The rest pull holds the upper arms about the neutral stance, as the ranges are: a T-pose rig's
    # arms are not pulled up towards their rest (the elbows and wrists keep the rest's bend). A rest
    # within a few degrees of hanging is its own centre (the pull's centre then costs time for nothing).
    turned = (np.array(role, dtype=object) == "upper_arm") & (np.linalg.norm(neutral, axis=1) > np.radians(_CENTRE_MIN_DEG))
    centres = np.where(turned[:, None], neutral, 0.0) if turned.any() else None
    solved = Skeleton(skeleton.names, skeleton.parents, skeleton.heads, skeleton.tails, rest_matrices=rest, limits=limits,
                      rest_sigmas=sigmas, rest_centres=centres, body_clearance=_clearance(skeleton, role, side, up))
    return BodyModel(solved, np.swapaxes(rig_frames, -1, -2) @ frames, role, side)
