"""The sample walker: a 21-bone humanoid skeleton and its body, as plain data (no ``bpy``).

Blender conventions: metres, armature space, Z up, the character faces -Y, so its left side (the
``.L`` bones) is at +X. Every bone's rest frame is Blender's ``bone.matrix_local`` (+Y from head to
tail); all rolls are zero, which for this layout puts each limb bone's X axis along the body's
left-right axis: bending a hip, knee, ankle, shoulder or elbow forward or back is a rotation about
the bone's local X, on both sides alike.

Bones (parent in brackets)::

    Hips                         pelvis, the root; head between the hip joints, pointing up
    Spine [Hips], Chest [Spine]  lower and upper torso
    Neck [Chest], Head [Neck]
    Shoulder.L/R [Chest]         collar bones, from the base of the neck out to the shoulder joint
    UpperArm.L/R [Shoulder]      shoulder joint to elbow, hanging down at rest
    LowerArm.L/R [UpperArm]      elbow to wrist
    Hand.L/R [LowerArm]          wrist to finger tips
    Thigh.L/R [Hips]             hip joint to knee
    Shin.L/R [Thigh]             knee to ankle
    Foot.L/R [Shin]              ankle to the ball of the foot
    Toe.L/R [Foot]               ball of the foot to the tip of the toes

The body is one capsule per bone (``BODY``), rigidly bound to it, like an artist's mannequin:
joints stay round under any rotation, and the silhouette is exactly what the skeleton says.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..solver.skeleton import Skeleton, rest_matrices_from_bones

__all__ = ["BoneSpec", "BodyPart", "BONES", "BODY", "NAMES", "ROOT", "rest_arrays", "rest_matrices", "skeleton"]


@dataclass(frozen=True)
class BoneSpec:
    """One edit bone: head and tail in armature space (metres), roll in radians."""

    name: str
    parent: str | None
    head: tuple[float, float, float]
    tail: tuple[float, float, float]
    roll: float = 0.0
    connected: bool = False


@dataclass(frozen=True)
class BodyPart:
    """The capsule of one bone, in the rest pose.

    ``start`` and ``end`` (armature space, metres) bound the capsule's straight section; rounded
    caps extend it by the smaller radius at both ends. ``radius_x`` and ``radius_z`` are the
    half-widths of the elliptical cross-section along the bone's rest X and Z axes. ``colour`` is
    the limb's base colour (linear RGB); the mesh modulates it with a checker so optical flow has
    texture to follow.
    """

    bone: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius_x: float
    radius_z: float
    colour: tuple[float, float, float]


def _mirror_name(name: str) -> str:
    return name[:-2] + ".R" if name.endswith(".L") else name


def _mirror_point(p):
    return (-p[0], p[1], p[2])


def _mirrored_bone(bone: BoneSpec) -> BoneSpec:
    parent = bone.parent and _mirror_name(bone.parent)
    return BoneSpec(_mirror_name(bone.name), parent, _mirror_point(bone.head), _mirror_point(bone.tail), -bone.roll, bone.connected)


_CENTRE = (
    BoneSpec("Hips", None, (0.0, 0.0, 0.97), (0.0, 0.0, 1.07)),
    BoneSpec("Spine", "Hips", (0.0, 0.0, 1.07), (0.0, 0.0, 1.25), connected=True),
    BoneSpec("Chest", "Spine", (0.0, 0.0, 1.25), (0.0, 0.0, 1.45), connected=True),
    BoneSpec("Neck", "Chest", (0.0, 0.0, 1.45), (0.0, 0.0, 1.55), connected=True),
    BoneSpec("Head", "Neck", (0.0, 0.0, 1.55), (0.0, 0.0, 1.76), connected=True),
)
_LEFT = (
    BoneSpec("Shoulder.L", "Chest", (0.03, 0.0, 1.42), (0.19, 0.0, 1.42)),
    BoneSpec("UpperArm.L", "Shoulder.L", (0.19, 0.0, 1.42), (0.20, 0.0, 1.13), connected=True),
    BoneSpec("LowerArm.L", "UpperArm.L", (0.20, 0.0, 1.13), (0.21, -0.02, 0.88), connected=True),
    BoneSpec("Hand.L", "LowerArm.L", (0.21, -0.02, 0.88), (0.215, -0.025, 0.70), connected=True),
    BoneSpec("Thigh.L", "Hips", (0.09, 0.0, 0.95), (0.09, 0.0, 0.51)),
    BoneSpec("Shin.L", "Thigh.L", (0.09, 0.0, 0.51), (0.09, 0.0, 0.08), connected=True),
    BoneSpec("Foot.L", "Shin.L", (0.09, 0.0, 0.08), (0.09, -0.13, 0.03), connected=True),
    BoneSpec("Toe.L", "Foot.L", (0.09, -0.13, 0.03), (0.09, -0.20, 0.015), connected=True),
)

# Parents come before their children, which is the order Blender's edit bones are created in.
BONES: tuple[BoneSpec, ...] = _CENTRE + _LEFT + tuple(_mirrored_bone(b) for b in _LEFT)
# Joint limits in degrees, (lower xyz, upper xyz) on each bone's local rotation (x: bend forward
# or back, y: twist about the bone, z: sideways), the same for both sides (every range is
# symmetric where the sides mirror, in y and z). A rigger's anatomical ranges, not the walk's:
# knees, elbows and toes are hinges that bend one way (y and z locked: the solver's limits bound
# the rotation vector's components, in which a twist of a bent joint would also show as z).
# Set on the Blender rig as IK limits and locks, which is where the solver reads them from
# (``addon.rig``); the hips (root) and upper arms are free. An axis with 0 .. 0 is locked.
JOINT_LIMITS_DEG = {
    "Spine": ((-30.0, -30.0, -30.0), (30.0, 30.0, 30.0)),
    "Chest": ((-30.0, -30.0, -30.0), (30.0, 30.0, 30.0)),
    "Neck": ((-45.0, -45.0, -45.0), (45.0, 45.0, 45.0)),
    "Head": ((-45.0, -60.0, -45.0), (45.0, 60.0, 45.0)),
    "Shoulder": ((-20.0, -20.0, -20.0), (20.0, 20.0, 20.0)),
    "LowerArm": ((-150.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "Hand": ((-70.0, -20.0, -30.0), (70.0, 20.0, 30.0)),
    "Thigh": ((-120.0, -45.0, -45.0), (30.0, 45.0, 45.0)),
    "Shin": ((0.0, 0.0, 0.0), (150.0, 0.0, 0.0)),
    "Foot": ((-50.0, -20.0, -30.0), (40.0, 20.0, 30.0)),
    "Toe": ((-70.0, 0.0, 0.0), (40.0, 0.0, 0.0)),
}
NAMES: tuple[str, ...] = tuple(b.name for b in BONES)
ROOT = "Hips"

# Torso greys, warm left limbs, cool right limbs: a viewer (and a solver's debug overlay) tells
# left from right at a glance, which is where monocular fits go wrong.
_TORSO, _SKIN = (0.42, 0.42, 0.46), (0.80, 0.55, 0.40)
_LEFT_ARM, _LEFT_LEG, _LEFT_FOOT = (0.90, 0.45, 0.08), (0.75, 0.12, 0.10), (0.45, 0.08, 0.06)
_RIGHT_ARM, _RIGHT_LEG, _RIGHT_FOOT = (0.10, 0.65, 0.55), (0.12, 0.25, 0.75), (0.06, 0.12, 0.45)

_CENTRE_BODY = (
    BodyPart("Hips", (0.0, 0.0, 0.93), (0.0, 0.0, 1.02), 0.15, 0.10, _TORSO),
    BodyPart("Spine", (0.0, 0.0, 1.10), (0.0, 0.0, 1.22), 0.13, 0.09, _TORSO),
    BodyPart("Chest", (0.0, 0.0, 1.30), (0.0, 0.0, 1.38), 0.16, 0.10, _TORSO),
    BodyPart("Neck", (0.0, 0.0, 1.47), (0.0, 0.0, 1.53), 0.05, 0.05, _SKIN),
    BodyPart("Head", (0.0, -0.01, 1.64), (0.0, -0.01, 1.67), 0.085, 0.095, _SKIN),
)
_LEFT_BODY = (
    BodyPart("Shoulder.L", (0.06, 0.0, 1.41), (0.15, 0.0, 1.41), 0.05, 0.045, _TORSO),
    BodyPart("UpperArm.L", (0.195, 0.0, 1.38), (0.20, 0.0, 1.16), 0.045, 0.045, _LEFT_ARM),
    BodyPart("LowerArm.L", (0.20, -0.002, 1.10), (0.21, -0.018, 0.91), 0.037, 0.037, _LEFT_ARM),
    BodyPart("Hand.L", (0.211, -0.021, 0.85), (0.214, -0.024, 0.74), 0.02, 0.04, _SKIN),
    BodyPart("Thigh.L", (0.09, 0.0, 0.88), (0.09, 0.0, 0.57), 0.07, 0.075, _LEFT_LEG),
    BodyPart("Shin.L", (0.09, 0.0, 0.46), (0.09, 0.0, 0.12), 0.05, 0.055, _LEFT_LEG),
    BodyPart("Foot.L", (0.09, 0.02, 0.04), (0.09, -0.10, 0.035), 0.045, 0.035, _LEFT_FOOT),
    BodyPart("Toe.L", (0.09, -0.145, 0.022), (0.09, -0.175, 0.018), 0.042, 0.018, _LEFT_FOOT),
)


def _mirrored_part(part: BodyPart, colour) -> BodyPart:
    return BodyPart(_mirror_name(part.bone), _mirror_point(part.start), _mirror_point(part.end), part.radius_x, part.radius_z, colour)


_RIGHT_COLOURS = {_LEFT_ARM: _RIGHT_ARM, _LEFT_LEG: _RIGHT_LEG, _LEFT_FOOT: _RIGHT_FOOT, _TORSO: _TORSO, _SKIN: _SKIN}
BODY: tuple[BodyPart, ...] = _CENTRE_BODY + _LEFT_BODY + tuple(_mirrored_part(p, _RIGHT_COLOURS[p.colour]) for p in _LEFT_BODY)


def rest_arrays():
    """The skeleton as arrays: names (N,), parents (N,) int (-1 for the root), heads (N, 3),
    tails (N, 3) in metres, rolls (N,) in radians, in ``BONES`` order."""
    index = {name: i for i, name in enumerate(NAMES)}
    parents = np.array([index[b.parent] if b.parent else -1 for b in BONES], dtype=np.intp)
    heads = np.array([b.head for b in BONES], dtype=float)
    tails = np.array([b.tail for b in BONES], dtype=float)
    rolls = np.array([b.roll for b in BONES], dtype=float)
    return NAMES, parents, heads, tails, rolls


def joint_limits(name):
    """(lower, upper) degrees (3,) each of bone ``name``'s local rotation, or None when free."""
    return JOINT_LIMITS_DEG.get(name.split(".")[0])


def limits():
    """(lower, upper) (N, 3) radians in ``BONES`` order, -inf / inf on free axes (``Skeleton``'s
    ``limits``)."""
    lower, upper = np.full((len(BONES), 3), -np.inf), np.full((len(BONES), 3), np.inf)
    for i, name in enumerate(NAMES):
        if joint_limits(name) is not None:
            lower[i], upper[i] = np.radians(joint_limits(name))
    return lower, upper


def rest_matrices() -> np.ndarray:
    """(N, 4, 4) ``bone.matrix_local`` of every bone, as Blender computes it from head, tail and roll."""
    _, _, heads, tails, rolls = rest_arrays()
    return rest_matrices_from_bones(heads, tails, rolls)


def skeleton() -> Skeleton:
    """The walker's rest skeleton for the solver."""
    names, parents, heads, tails, _ = rest_arrays()
    return Skeleton(names, parents, heads, tails, rest_matrices=rest_matrices(), limits=limits())
