"""Armature -> solver arrays: the skeleton and the current pose (the features: ``feature_store``).

The solver works in armature space through the camera's extrinsic (``coords.camera_from_armature``).
An armature object's uniform scale (0.01 on rigs imported in centimetres) is folded into the
skeleton here, so lengths are in scene metres; solved root locations are divided by it again
before keying (``unscaled_locations``).
"""
import numpy as np

from ..solver.skeleton import Skeleton, SkeletonPose
from .errors import UserError


def _matrix(m):
    return np.array([list(row) for row in m], dtype=float)


def skeleton(armature_obj, scale=1.0):
    """The armature's rest skeleton with joint limits from the pose bones' IK limits."""
    bones = armature_obj.data.bones
    if len(bones) == 0:
        raise UserError(f"Armature '{armature_obj.name}' has no bones: add bones in Edit Mode before solving")
    names = [b.name for b in bones]
    index = {name: i for i, name in enumerate(names)}
    for bone in bones:
        if not bone.use_inherit_rotation:
            raise UserError(
                f"Bone '{bone.name}' does not inherit its parent's rotation, which the solver's skeleton assumes: "
                "enable Relations > Inherit Rotation on it"
            )
    parents = np.array([index[b.parent.name] if b.parent else -1 for b in bones], dtype=np.intp)
    heads = np.array([tuple(b.head_local) for b in bones]) * scale
    tails = np.array([tuple(b.tail_local) for b in bones]) * scale
    rest = np.stack([_matrix(b.matrix_local) for b in bones])
    # Blender computes matrix_local in single precision (rotations orthonormal to ~3e-5 only):
    # take the nearest rotation, which is what the bone's axes mean.
    u, _, vt = np.linalg.svd(rest[:, :3, :3])
    rest[:, :3, :3] = u @ vt
    rest[:, :3, 3] *= scale
    return Skeleton(names, parents, heads, tails, rest_matrices=rest, limits=_limits(armature_obj, names))


def _limits(armature_obj, names):
    """(lower, upper) (N, 3) radians from IK limits and IK locks, or None when no bone has any."""
    lower = np.full((len(names), 3), -np.inf)
    upper = np.full((len(names), 3), np.inf)
    for i, name in enumerate(names):
        pose_bone = armature_obj.pose.bones[name]
        for axis, a in enumerate("xyz"):
            if getattr(pose_bone, f"lock_ik_{a}"):
                lower[i, axis] = upper[i, axis] = 0.0
            elif getattr(pose_bone, f"use_ik_limit_{a}"):
                lower[i, axis], upper[i, axis] = getattr(pose_bone, f"ik_min_{a}"), getattr(pose_bone, f"ik_max_{a}")
    return None if np.all(np.isinf(lower)) and np.all(np.isinf(upper)) else (lower, upper)


def current_pose(armature_obj, skel, scale=1.0):
    """The armature's pose as evaluated now (``pose_bone.matrix_basis``), in the skeleton's units."""
    basis = np.stack([_matrix(armature_obj.pose.bones[name].matrix_basis) for name in skel.names])
    R = basis[:, :3, :3] / np.linalg.norm(basis[:, :3, :3], axis=1, keepdims=True)
    return SkeletonPose(R, basis[:, :3, 3] * scale)


def unscaled_locations(locations, scale):
    """Solved locations back in the armature's own units."""
    return np.asarray(locations) / scale


def on_parent_tail(bone) -> bool:
    """The bone's head is its parent's tail: connected, or on it in the rest pose (one joint)."""
    up = bone.parent
    if up is None:
        return False
    return bone.use_connect or (bone.head_local - up.tail_local).length < 1e-4 * max(up.length, 1e-3)


def children_at_tail(armature_obj) -> dict:
    """{bone name: [names of its children whose head is its tail]}, the joints a chain runs through."""
    return {bone.name: [child.name for child in bone.children if on_parent_tail(child)] for bone in armature_obj.data.bones}
