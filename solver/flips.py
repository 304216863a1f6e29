"""Depth flips: the mirror pose of a bone that projects onto the same image (Taylor, CVIU 2000).

A bone's tail seen in the image lies on a ray from the camera centre; with the head and the bone
length fixed, the ray meets the sphere around the head twice: the bone points towards the camera
or away from it, and the image cannot tell which. ``mirror_poses`` builds, for each candidate set of
bones, the pose with those bones on their other branch and every other bone below them kept on its
own branch with its tail on the same viewing ray, so the image of every joint is unchanged. The articulated fit then
chooses between the branches by temporal continuity and joint limits (the residual alone cannot)
and reports bones whose choice is close as ambiguous, with the alternative pose for the add-on's
per-bone flip toggle.

A hinge (a knee or an elbow: its limits leave it one axis to bend about, ``hinge_axes``) bends in a
plane that its parent's twist about itself turns, and that twist is invisible in the image: a bent
elbow's mirror with the upper arm's twist kept bends sideways, out of its limits. ``mirror_poses``
with ``hinges`` also turns the parent so that the mirrored hinge bends in its plane.
"""
from __future__ import annotations

import numpy as np

from .geometry import Pose, einsum, vector_from_rotation
from .skeleton import Skeleton, SkeletonPose, rotation_from_y

# A hinge's side axis (the one of X, Z it does not bend about) turns at most this far (radians).
_HINGE_SIDE_SPAN_RAD = np.radians(10.0)

__all__ = ["mirror_poses", "mirror_frames", "mirror_angles", "branch_signs", "plausibility", "hinge_axes"]


def branch_signs(heads_cam, tails_cam) -> np.ndarray:
    """(..., N) +1 where a bone points away from the camera along its tail's viewing ray, else -1."""
    ray = tails_cam / np.linalg.norm(tails_cam, axis=-1, keepdims=True)
    return np.where(np.sum((tails_cam - heads_cam) * ray, axis=-1) >= 0.0, 1.0, -1.0)


def plausibility(skeleton: Skeleton, rotation_vectors, bones, limit_sigma_rad: float):
    """(..., K) rest pull plus joint-limit cost of local rotation vectors (..., K, 3) of ``bones``,
    in the articulated fit's objective units (no rest sigmas: 1 rad), the rest pull about the rest
    centres where the skeleton has them."""
    sigma = np.ones((len(bones), 3)) if skeleton.rest_sigmas is None else skeleton.rest_sigmas[bones]
    limits = None if skeleton.limits is None else (skeleton.limits[0][bones], skeleton.limits[1][bones])
    centre = None if skeleton.rest_centres is None else skeleton.rest_centres[bones]
    return _plausibility(rotation_vectors, sigma, limits, limit_sigma_rad, centre)


def hinge_axes(skeleton: Skeleton) -> np.ndarray:
    """(N,) the axis (0: X, 2: Z) each hinge bends about, -1 for every other bone. A hinge is a
    non-root bone whose limits hold one of X and Z within ``_HINGE_SIDE_SPAN_RAD`` (locked, as
    Blender's IK locks do, or a body model's few degrees) and let it bend further about the other;
    its twist (Y) does not matter: a shin or a forearm turning about itself still bends in one
    plane."""
    return _hinges(skeleton)[0].copy()


def _hinges(skeleton: Skeleton):
    """(``hinge_axes``, ``_hinge_children``) of a skeleton, worked out on the first call and kept
    on it (a Skeleton does not change after it is built; every mirror asks for them), read-only."""
    hinges = skeleton.__dict__.get("_hinges")
    if hinges is None:
        axes = _hinge_axes(skeleton)
        children = _hinge_children(skeleton, axes)
        axes.setflags(write=False)
        children.setflags(write=False)
        hinges = skeleton._hinges = (axes, children)
    return hinges


def _hinge_axes(skeleton: Skeleton) -> np.ndarray:
    n = len(skeleton)
    if skeleton.limits is None:
        return np.full(n, -1)
    lower, upper = skeleton.limits
    span = (upper - lower)[:, [0, 2]]
    bend = np.argmax(span, axis=-1)
    side = span[np.arange(n), 1 - bend]
    hinge = (side <= _HINGE_SIDE_SPAN_RAD) & (span[np.arange(n), bend] > side) & (skeleton.parents >= 0)
    return np.where(hinge, 2 * bend, -1)


def mirror_angles(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, frames=None) -> np.ndarray:
    """(N,) radians between each bone's direction and its own mirror (its tail on the other point
    where its viewing ray meets the sphere around its head), children left where they are: a cheap
    screen for which bones have a depth flip worth considering. frames: the pose's bone frames in
    camera axes, ``skeleton.forward(pose, (R, t))``, when the caller has them."""
    Wc, Hc = skeleton.forward(pose, (camera_from_armature.R, camera_from_armature.t)) if frames is None else frames
    d = Wc[:, :, 1]
    Tc = Hc + d * skeleton.lengths[:, None]
    ray = Tc / np.linalg.norm(Tc, axis=-1, keepdims=True)
    # The tail moves along its ray by twice its offset from the ray's closest point to the head.
    along = np.sum(d * ray, axis=-1) * skeleton.lengths
    mirrored = d * skeleton.lengths[:, None] - 2.0 * along[:, None] * ray
    cos = np.sum(d * mirrored, axis=-1) / skeleton.lengths
    return np.arccos(np.clip(cos, -1.0, 1.0))


def mirror_poses(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, flips, limit_sigma_rad: float = 0.02,
                 hinges: bool = False):
    """Put bones on their other depth branch, keeping the image of every joint.

    pose: one pose (N bones); flips: (C, N) bool, the bones each candidate flips.
    Returns (poses, angles_rad): poses is a SkeletonPose with leading shape (C,), candidate c
    having its flipped bones on their other branch and every bone below them re-seated with its
    tail on the same viewing ray, on whichever of its two branches makes its local rotation the
    more plausible (``plausibility``: a thigh flipped forward carries the shin to a knee that still
    bends the right way); a re-seated bone keeps its twist about itself. angles_rad (C, N) is the
    angle each bone turned (0 where its ray grazes the sphere around its head: the branches meet).

    hinges: a hinge (``hinge_axes``) bends in one plane, which turns with its parent's twist: kept,
    that twist leaves a hinge's mirror out of its plane (a bent elbow, flipped, would bend
    sideways). With ``hinges`` the parent of every flipped or re-seated hinge also turns about its
    own axis (which moves nothing in the image) to a twist that puts the hinge's seat in its plane,
    the hinge taking a pure bend: of the two twists that do, the one whose parent and hinge
    rotations are the more plausible together (for a re-seated hinge, of the four on its two
    branches; where no twist reaches the plane, the nearest). Bones that only hang from such a
    turned parent keep their branch.
    """
    poses, angles, _ = mirror_frames(skeleton, pose, camera_from_armature, flips, limit_sigma_rad, hinges=hinges)
    return poses, angles


def mirror_frames(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, flips, limit_sigma_rad: float = 0.02, frames=None,
                  hinges: bool = False, seats=None):
    """``mirror_poses``, and the bone frames of the mirrored poses it builds on the way, in camera
    axes: (poses, angles_rad, (W (C, N, 3, 3), H (C, N, 3))), the ``forward`` of each pose turned
    by ``camera_from_armature`` (equal to it up to roundoff), so a caller that evaluates the
    mirrors in the camera need not run the forward kinematics of the whole batch again. frames:
    those of ``pose`` itself, ``skeleton.forward(pose, (R, t))``, when the caller has them; seats:
    ``seat_constants`` of the pose, when the caller builds both kinds of mirror from one pose.

    The bones to re-seat are (candidate, bone) pairs, every bone at or below a flipped one. They
    are taken a skeleton level at a time (a bone's seat needs its parent's new frame), but all
    per-pair constants are gathered once, in level order, so that each level reads contiguous
    slices; the new frames are written to the candidates' poses once at the end. With ``hinges``
    (see ``mirror_poses``) a hinge's parent turns after its level, which changes the pairs below
    it, so that case goes a level at a time (``_hinged_mirror_frames``).
    """
    flips = np.asarray(flips, dtype=bool)
    Wc, Hc, constants = seat_constants(skeleton, pose, camera_from_armature, frames) if seats is None else seats
    if hinges:
        return _hinged_mirror_frames(skeleton, pose, Wc, Hc, constants, flips, limit_sigma_rad)
    rays, signs, twists, offsets, rest_frames = constants
    C, n = flips.shape

    # moved[c, b]: bone b is flipped or below a flipped bone, so its frame is rebuilt. The pairs
    # come in level order (nonzero runs over the bones by depth, then over the candidates).
    moved = (flips.astype(np.int8) @ skeleton.ancestors.T.astype(np.int8)) > 0
    by_depth = np.concatenate(skeleton.levels)
    k, cc = np.nonzero(moved[:, by_depth].T)
    bb = by_depth[k]
    bounds = np.searchsorted(skeleton.depth[bb], np.arange(len(skeleton.levels) + 1))
    # Frames are looked up by slot: 0..n-1 the pose's own bones, n + i the i-th pair's new frame.
    slot = np.broadcast_to(np.arange(n), (C, n)).copy()
    slot[cc, bb] = n + np.arange(len(bb))
    parent_slot = slot[cc, np.maximum(skeleton.parents[bb], 0)]
    W_all = np.concatenate([Wc, np.empty((len(bb), 3, 3))])
    H_all = np.concatenate([Hc, np.empty((len(bb), 3))])
    R_pairs = np.empty((len(bb), 3, 3))

    # Per pair: the constants of its bone (``seat_constants``) and whether it is flipped.
    offsets, rest_frames, ray, signs, twists = offsets[bb], rest_frames[bb], rays[bb], signs[:, bb], twists[bb]
    length = skeleton.lengths[bb]
    flipped = flips[cc, bb]
    sigma = np.ones((len(bb), 3)) if skeleton.rest_sigmas is None else skeleton.rest_sigmas[bb]
    limits = None if skeleton.limits is None else (skeleton.limits[0][bb], skeleton.limits[1][bb])
    centres = None if skeleton.rest_centres is None else skeleton.rest_centres[bb]

    for start, stop in zip(bounds[:-1], bounds[1:]):
        if start == stop:
            continue
        at = slice(start, stop)
        if skeleton.parents[bb[start]] >= 0:
            Wp = W_all[parent_slot[at]]
            head = H_all[parent_slot[at]] + einsum("kij,kj->ki", Wp, offsets[at])
            parent_frame = Wp @ rest_frames[at]
        else:  # the roots' level: a root's head does not move
            head = Hc[bb[at]]
            parent_frame = rest_frames[at]
        # Both seats at once: axis 0 is (this branch, the other).
        direction = _seat_directions(head, ray[at], length[at], signs[:, at])
        seats = rotation_from_y(einsum("kji,skj->ski", parent_frame, direction)) @ twists[at]
        costs = _plausibility(vector_from_rotation(seats), sigma[at], None if limits is None else (limits[0][at], limits[1][at]),
                              limit_sigma_rad, None if centres is None else centres[at])
        # A flipped bone takes the other seat; a bone below it the more plausible of the two.
        local = np.where((flipped[at] | (costs[1] < costs[0]))[:, None, None], seats[1], seats[0])
        H_all[n + start : n + stop] = head
        W_all[n + start : n + stop] = parent_frame @ local
        R_pairs[at] = local

    W_new = _repeated(Wc, C)
    H_new = _repeated(Hc, C)
    R_new = _repeated(pose.rotations, C)
    W_new[cc, bb] = W_all[n:]
    H_new[cc, bb] = H_all[n:]
    R_new[cc, bb] = R_pairs
    angles = np.arccos(np.clip(np.sum(Wc[None, :, :, 1] * W_new[..., 1], axis=-1), -1.0, 1.0))
    locations = _repeated(pose.locations, C)
    return SkeletonPose(R_new, locations), angles, (W_new, H_new)


def _repeated(x, C):
    """(C,) + x.shape: C copies of x (``broadcast_to(...).copy()`` without its Python cost)."""
    out = np.empty((C,) + x.shape)
    out[...] = x
    return out


def _plausibility(rotation_vectors, sigma, limits, limit_sigma_rad, centre=None):
    """``plausibility`` with each pair's rest sigmas (..., K, 3), limits ((K, 3), (K, 3)) or None
    and rest centres (K, 3) or None already gathered."""
    q = (rotation_vectors if centre is None else rotation_vectors - centre) / sigma
    cost = einsum("...i,...i->...", q, q)
    if limits is not None:
        excess = (rotation_vectors - np.minimum(np.maximum(rotation_vectors, limits[0]), limits[1])) / limit_sigma_rad
        cost = cost + einsum("...i,...i->...", excess, excess)
    return 0.5 * cost


def _hinged_mirror_frames(skeleton, pose, Wc, Hc, constants, flips, limit_sigma_rad):
    """``mirror_frames`` with ``hinges``, from the pose's frames (Wc, Hc) in camera axes and its
    seat constants: a level at a time, each level's hinge parents turned before the next level is
    seated."""
    L = skeleton.lengths
    rays, signs, twists, offsets, rest_frames = constants

    C, n = flips.shape
    W_new = _repeated(Wc, C)
    H_new = _repeated(Hc, C)
    R_new = _repeated(pose.rotations, C)
    # below[c, b]: bone b is flipped or below a flipped bone; moved: also below a hinge's turned
    # parent. Every moved bone's frame is rebuilt.
    below = (flips.astype(np.int8) @ skeleton.ancestors.T.astype(np.int8)) > 0
    axes, children = _hinges(skeleton)
    cc, hh = np.nonzero(flips & (axes >= 0))
    turned = np.zeros_like(flips)
    turned[cc, skeleton.parents[hh]] = True
    moved = ((flips | turned).astype(np.int8) @ skeleton.ancestors.T.astype(np.int8)) > 0
    # seated[c, b]: the seat of hinge b its parent's turn chose (0 its own branch, 1 the other).
    seated = np.full((C, n), -1, dtype=np.int8)
    for level in skeleton.levels:
        cc, k = np.nonzero(moved[:, level])
        if not len(cc):
            continue
        bb = level[k]
        p = skeleton.parents[bb]
        if p[0] >= 0:
            Wp = W_new[cc, p]
            head = H_new[cc, p] + einsum("kij,kj->ki", Wp, offsets[bb])
            parent_frame = Wp @ rest_frames[bb]
        else:
            head = H_new[cc, bb]
            parent_frame = rest_frames[bb]
        # Both seats at once: axis 0 is (this branch, the other).
        direction = _seat_directions(head, rays[bb], L[bb], signs[:, bb])
        seats = rotation_from_y(einsum("kji,skj->ski", parent_frame, direction))
        chosen = seated[cc, bb] if np.any(axes[bb] >= 0) else None
        # A hinge seated by its parent's turn bends purely: it has no twist of its own to keep.
        seats = seats @ (twists[bb] if chosen is None else np.where((chosen >= 0)[:, None, None], np.eye(3), twists[bb]))
        same, other = seats
        costs = plausibility(skeleton, vector_from_rotation(seats), bb, limit_sigma_rad)
        pick_other = flips[cc, bb] | (below[cc, bb] & ~flips[cc, bb] & (costs[1] < costs[0]))
        if chosen is not None:
            pick_other = np.where(chosen >= 0, chosen == 1, pick_other)
        local = np.where(pick_other[:, None, None], other, same)
        H_new[cc, bb] = head
        W_new[cc, bb] = parent_frame @ local
        R_new[cc, bb] = local
        if np.any(children[bb] >= 0):
            at = children[bb] >= 0
            cc, bb = cc[at], bb[at]
            h = children[bb]
            turn, seated[cc, h] = _hinge_turns(skeleton, axes[h], h, R_new[cc, bb], W_new[cc, bb],
                                               H_new[cc, bb] + einsum("kij,kj->ki", W_new[cc, bb], offsets[h]),
                                               rays[h], signs[:, h], flips[cc, h], limit_sigma_rad)
            R_new[cc, bb] = R_new[cc, bb] @ turn
            W_new[cc, bb] = W_new[cc, bb] @ turn

    angles = np.arccos(np.clip(np.sum(Wc[None, :, :, 1] * W_new[..., 1], axis=-1), -1.0, 1.0))
    locations = _repeated(pose.locations, C)
    return SkeletonPose(R_new, locations), angles, (W_new, H_new)


def seat_constants(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, frames=None):
    """(Wc, Hc, constants) of ``pose``: its bone frames in camera axes (``frames`` when the caller
    has them) and, per bone, what re-seating it takes: its tail's viewing ray (N, 3), the signs of
    (its own branch, the other) (2, N), its twist about itself (N, 3, 3: a flip changes where a
    bone points, its swing, not its twist), where its head sits on its parent (N, 3) and its rest
    frame there (N, 3, 3; the camera's for a root). ``mirror_frames`` takes them as ``seats``."""
    Rc = camera_from_armature.R
    Wc, Hc = skeleton.forward(pose, (Rc, camera_from_armature.t)) if frames is None else frames
    Tc = Hc + Wc[:, :, 1] * skeleton.lengths[:, None]
    rays = Tc / np.linalg.norm(Tc, axis=-1, keepdims=True)
    branch = branch_signs(Hc, Tc)
    twists = np.swapaxes(rotation_from_y(pose.rotations[:, :, 1]), -1, -2) @ pose.rotations
    offsets = skeleton.offset_translations + einsum("nij,nj->ni", skeleton.offset_rotations, pose.locations)
    rest_frames = np.where((skeleton.parents >= 0)[:, None, None], skeleton.offset_rotations, Rc @ skeleton.offset_rotations)
    return Wc, Hc, (rays, np.stack([branch, -branch]), twists, offsets, rest_frames)


def _seat_directions(head, ray, length, sign):
    """(..., K, 3) unit directions from each head (K, 3) to where its tail's viewing ray (K, 3)
    meets the sphere of radius length (K,) around it, on the branch of each sign (..., K)."""
    along = einsum("...i,...i->...", head, ray)
    root = np.sqrt(np.maximum(along * along - einsum("...i,...i->...", head, head) + length * length, 0.0))
    direction = (along + sign * root)[..., None] * ray - head
    return direction / np.sqrt(einsum("...i,...i->...", direction, direction))[..., None]


def _hinge_children(skeleton: Skeleton, axes) -> np.ndarray:
    """(N,) each bone's first hinge child (``hinge_axes`` >= 0), -1 where it has none."""
    children = np.full(len(skeleton), -1)
    for hinge in np.flatnonzero(axes >= 0)[::-1]:
        children[skeleton.parents[hinge]] = hinge
    return children


def _twist(angle) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotations about +Y."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    R[..., 0, 0] = R[..., 2, 2] = c
    R[..., 0, 2] = s
    R[..., 2, 0] = -s
    R[..., 1, 1] = 1.0
    return R


def _vector_from_y(v) -> np.ndarray:
    """(..., 3) unit vectors -> (..., 3) rotation vectors of ``rotation_from_y`` (its axis is
    +Y x v, its angle the one between them)."""
    axis = np.stack([v[..., 2], np.zeros(v.shape[:-1]), -v[..., 0]], axis=-1)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arccos(np.clip(v[..., 1:2], -1.0, 1.0))
    return np.where(sin > 1e-12, axis * (angle / np.maximum(sin, 1e-12)), 0.0)


def _hinge_turns(skeleton, axis, hinge, parent_local, parent_frame, head, ray, sign, flipped, limit_sigma_rad):
    """How K seated parents turn about their own Y so that their hinge child reaches its seat
    with a pure bend.

    axis, hinge: (K,) each hinge's bend axis and bone; parent_local, parent_frame: (K, 3, 3) each
    parent's local rotation and its frame (camera axes); head, ray: (K, 3) the hinge's head and its
    tail's viewing ray; sign: (2, K) the signs of the hinge's own branch and the other; flipped: (K,)
    the hinge is flipped (only its other branch will do). Returns (turn (K, 3, 3), which the
    parent's local rotation is multiplied by on the right; branch (K,) 0: the hinge's own branch,
    1: the other).
    """
    K = len(hinge)
    directions = _seat_directions(head, ray, skeleton.lengths[hinge], sign)
    # Each seat t in the parent's axes and the hinge's bend axis a there: the parent's twist phi
    # turns a about Y, and t lies in the bend plane where t . R_y(phi) a = 0, that is
    # A cos(phi) + B sin(phi) = -t_y a_y: two twists per seat (one where no twist reaches the plane).
    t = einsum("kji,skj->ski", parent_frame, directions)
    rest = skeleton.offset_rotations[hinge]
    a = rest[np.arange(K), :, axis]
    A = t[..., 0] * a[:, 0] + t[..., 2] * a[:, 2]
    B = t[..., 0] * a[:, 2] - t[..., 2] * a[:, 0]
    centre = np.arctan2(B, A)
    spread = np.arccos(np.clip(-t[..., 1] * a[:, 1] / np.maximum(np.hypot(A, B), 1e-12), -1.0, 1.0))
    # Options (seat, twist), flattened: the seat as the turned parent holds it, R_y(phi)^T t, and in
    # the hinge's rest frame, where the hinge's rotation is the one from +Y onto it.
    phi = np.stack([centre + spread, centre - spread], axis=1).reshape(4, K)
    c, s = np.cos(phi), np.sin(phi)
    t = np.repeat(t, 2, axis=0)
    turned = np.stack([c * t[..., 0] - s * t[..., 2], t[..., 1], s * t[..., 0] + c * t[..., 2]], axis=-1)
    v = einsum("kji,okj->oki", rest, turned)
    turns = _twist(phi)
    rotation_vectors = np.concatenate([vector_from_rotation(parent_local @ turns), _vector_from_y(v)], axis=-2)
    cost = plausibility(skeleton, rotation_vectors, np.concatenate([skeleton.parents[hinge], hinge]), limit_sigma_rad)
    cost = cost[:, :K] + cost[:, K:]
    cost[:2] = np.where(flipped, np.inf, cost[:2])
    best = np.argmin(cost, axis=0)
    return turns[best, np.arange(K)], (best // 2).astype(np.int8)
