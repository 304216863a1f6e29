"""Rigs as users have them: the CMU walk as Blender's BVH importer leaves it (its bones, its rolls,
no joint limits, no rest sigmas), the true motion in that rig's bone frames, and the errors a
solve is scored by (the Human3.6M-style main joints and every joint, in millimetres).

Nothing here is read from the motion the solves are scored against: the rig is the importer's,
the motion only the truth. Test helpers only (numpy; bpy is blocked in tests/solver).

What Blender's importer (``io_anim_bvh``, ``import_bvh.bvh_node_dict2armature``) does, and so
what ``user_rig`` copies (tests/addon/test_bvh_scenes.py checks it against the real importer):

- It builds the armature in the file's own axes (Y up), every edit bone with roll 0, then sets
  the object's matrix to the axis conversion (forward -Z, up Y) and applies it
  (``transform_apply(rotation=True)``), which turns every bone frame with it. So each bone's
  ``matrix_local`` is ``BLENDER_FROM_BVH @`` its zero-roll frame in BVH axes, not the zero-roll
  frame in Blender's Z-up axes: the rolls are those of that rotation (in size: under 1 degree on
  the spine, neck and head, 0 on the wrists and thumbs, 160-164 on the hip joints, thighs and
  shins, 44-45 on the feet, 62-64 on the collars, 180 on the upper arms, forearms, hands and
  fingers, which hang straight down the file's -Y, and on the toes, which point straight along
  Blender's -Y: on -Y the zero-roll frame is a half turn about Z).
- A bone's tail is its one child's head, the mean of its children's heads, or its end site; a
  tail within 1 mm of its head is moved 0.1 (the file's units) up the file's Y axis (Blender's
  Z). That differs from ``skeleton_scenes.walk_rig`` on Hips, Chest2 and the wrists (walk_rig
  gives them 5 cm along the parent); no joint that errors are measured on moves.
- Blender's frame 1 is the file's first motion frame; frame k is motion row k - 1.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pytest

from video_animation_studio.solver.depth_hints import hint_depths
from video_animation_studio.solver.geometry import vector_from_rotation
from video_animation_studio.solver.skeleton import Skeleton, SkeletonPose, rest_matrices_from_bones, rotation_from_y
from skeleton_scenes import BLENDER_FROM_BVH, WALK_BVH, Bvh, WalkRig, bvh_local_transforms, evaluation_joints, read_bvh

# The importer's thresholds: a tail within this of its head (file units) is moved up by ZERO_TAIL_LIFT.
ZERO_TAIL = 0.001
ZERO_TAIL_LIFT = 0.1
# walk_rig's rule for a bone a feature line can be drawn on: its real tail (a joint) this far from its head.
LINED_LENGTH = 0.02
# Blender's vec_roll_to_mat3_normalized: a direction this close to -Y takes the half turn about Z.
_SAFE_THETA = 6.1e-3
_CRITICAL_XZ = 2.5e-4


@dataclass
class UserRig(WalkRig):
    """A ``WalkRig`` (so ``walk_camera`` and ``walk_features`` take it) with the importer's rolls."""

    rolls: np.ndarray = None  # (N,) radians: the edit bones' roll as the importer leaves it


def _blender_zero_roll(d):
    """(N, 3) unit directions -> (N, 3, 3) Blender's zero-roll bone frames, with Blender's own
    threshold for directions near -Y (rotation_from_y's is tighter)."""
    B = rotation_from_y(d)
    near = (1.0 + d[:, 1] <= _SAFE_THETA) & (d[:, 0] ** 2 + d[:, 2] ** 2 <= _CRITICAL_XZ**2)
    B[near] = np.diag([-1.0, -1.0, 1.0])
    return B


def importer_bones(bvh: Bvh):
    """(heads, tails, rolls, lined) of the armature Blender's BVH importer makes: (N, 3) metres in
    Blender's Z-up armature space, (N,) radians, (N,) bool (the tail is a real joint at least
    LINED_LENGTH from the head, so a user can draw a line on the bone)."""
    J = len(bvh.names)
    heads_bvh = np.zeros((J, 3))
    for j, p in enumerate(bvh.parents):
        heads_bvh[j] = bvh.offsets[j] + (heads_bvh[p] if p >= 0 else 0.0)
    tails_bvh = heads_bvh.copy()
    for j in range(J):
        children = np.flatnonzero(bvh.parents == j)
        if children.size:
            tails_bvh[j] = heads_bvh[children].mean(axis=0)
        elif j in bvh.end_sites:
            tails_bvh[j] = heads_bvh[j] + bvh.end_sites[j]
    real = np.linalg.norm(tails_bvh - heads_bvh, axis=1)
    lined = real > LINED_LENGTH
    # The importer's fix for a zero-length node: its tail moved up the file's Y.
    tails_bvh[real <= ZERO_TAIL, 1] += ZERO_TAIL_LIFT
    d_bvh = tails_bvh - heads_bvh
    d_bvh /= np.linalg.norm(d_bvh, axis=1)[:, None]
    # Zero roll in the file's axes, then the whole armature turned to Z up (transform_apply).
    frames = BLENDER_FROM_BVH @ _blender_zero_roll(d_bvh)
    heads, tails = heads_bvh @ BLENDER_FROM_BVH.T, tails_bvh @ BLENDER_FROM_BVH.T
    # Roll: the turn about the bone's Y from Blender's zero-roll frame to the importer's.
    zero = rest_matrices_from_bones(heads, tails)[:, :3, :3]
    turn = vector_from_rotation(frames @ np.swapaxes(zero, -1, -2))
    rolls = np.einsum("ni,ni->n", turn, zero[:, :, 1])
    rest = rest_matrices_from_bones(heads, tails, rolls)
    assert np.abs(rest[:, :3, :3] - frames).max() < 1e-9, "the rolls do not reproduce the importer's frames"
    return heads, tails, rolls, lined


def user_rig(bvh: Bvh, step: int = 3) -> UserRig:
    """The BVH as Blender's importer leaves it (no limits, no rest sigmas) and its motion every
    ``step`` frames in that rig's bone frames (frame i is the file's motion row step * i, Blender's
    frame step * i + 1)."""
    bvh = Bvh(bvh.names, bvh.parents, bvh.offsets, bvh.channels, bvh.end_sites, bvh.motion[::step], bvh.frame_time * step)
    heads, tails, rolls, lined = importer_bones(bvh)
    skeleton = Skeleton(bvh.names, bvh.parents, heads, tails, rest_matrices_from_bones(heads, tails, rolls))
    R_bvh, T_bvh = bvh_local_transforms(bvh)
    R_bl = BLENDER_FROM_BVH @ R_bvh @ BLENDER_FROM_BVH.T
    # The capture's rotations in each bone's rest frame (the importer's rest^-1 R rest).
    C = skeleton.rest_matrices[:, :3, :3]
    local = np.swapaxes(C, -1, -2) @ R_bl @ C
    loc = np.zeros(T_bvh.shape)
    root = int(skeleton.roots[0])
    loc[:, root] = (T_bvh[:, root] @ BLENDER_FROM_BVH.T - heads[root]) @ C[root]
    poses = SkeletonPose(local, loc)
    return UserRig(skeleton, lined, poses, evaluation_joints(skeleton, poses), 1.0 / bvh.frame_time, rolls)


def cmu_user_rig(step: int = 3) -> UserRig:
    """``user_rig`` of the CMU walk in ../shared/data; skips when the file is absent."""
    if not os.path.exists(WALK_BVH):
        pytest.skip(f"CMU walk not found at {os.path.normpath(WALK_BVH)} (shared data is not part of a fresh clone)")
    return user_rig(read_bvh(WALK_BVH), step)


# The Human3.6M-style main joints on the CMU rig, in Human3.6M's order: (label, bone, end). CMU
# names a bone by the joint at its head; the neck is the Neck bone's head (the neck's base at
# shoulder height, above lowerneck's at the thorax), the head top the Head bone's tail (its end site).
MAIN_JOINTS = (
    ("pelvis", "Hips", "head"),
    ("right hip", "RightHip", "head"),
    ("right knee", "RightKnee", "head"),
    ("right ankle", "RightAnkle", "head"),
    ("left hip", "LeftHip", "head"),
    ("left knee", "LeftKnee", "head"),
    ("left ankle", "LeftAnkle", "head"),
    ("neck", "Neck", "head"),
    ("head top", "Head", "tail"),
    ("left shoulder", "LeftShoulder", "head"),
    ("left elbow", "LeftElbow", "head"),
    ("left wrist", "LeftWrist", "head"),
    ("right shoulder", "RightShoulder", "head"),
    ("right elbow", "RightElbow", "head"),
    ("right wrist", "RightWrist", "head"),
)


def main_joints(skeleton: Skeleton, poses: SkeletonPose) -> np.ndarray:
    """(..., 15, 3) armature-space positions of MAIN_JOINTS, found by bone name."""
    H, T = skeleton.joints(poses)
    bones = [skeleton.bone_index(bone) for _, bone, _ in MAIN_JOINTS]
    tail = np.array([end == "tail" for _, _, end in MAIN_JOINTS])
    return np.where(tail[:, None], T[..., bones, :], H[..., bones, :])


def _same_joints(truth: Skeleton, solved: Skeleton):
    """ValueError unless the two rigs have the same bones and the same measured joints at rest
    (heads and leaf tails): rest frames, and the tails of bones with children, may differ."""
    if truth.names != solved.names or not np.array_equal(truth.parents, solved.parents):
        raise ValueError("the solved skeleton has other bones than the truth's")
    leaves = np.setdiff1d(np.arange(len(truth)), truth.parents)
    if np.abs(truth.heads - solved.heads).max() > 1e-9 or np.abs(truth.tails[leaves] - solved.tails[leaves]).max() > 1e-9:
        raise ValueError("the solved skeleton's joints differ from the truth's at rest")


def joint_errors(truth_skeleton: Skeleton, truth_poses: SkeletonPose, solved_skeleton: Skeleton, solved_poses: SkeletonPose):
    """(main (F, 15), all (F, J)) millimetres: each joint's distance from the truth, the main joints
    (MAIN_JOINTS) and every ``evaluation_joints`` joint. Positions only, never rotations: the
    solved skeleton may have other rest frames than the truth's."""
    _same_joints(truth_skeleton, solved_skeleton)
    main = np.linalg.norm(main_joints(solved_skeleton, solved_poses) - main_joints(truth_skeleton, truth_poses), axis=-1)
    every = np.linalg.norm(evaluation_joints(solved_skeleton, solved_poses) - evaluation_joints(truth_skeleton, truth_poses), axis=-1)
    return 1000.0 * main, 1000.0 * every


# The body model's roles whose depth decisions a simulated user settles (the Depth Review's limbs).
LIMB_ROLES = ("thigh", "shin", "foot", "upper_arm", "forearm")
# A person sees the ghost differ from the video only where the truth's bone leaves the plane facing
# the camera: its ends in depth this share of its length apart or more.
SEEN_DEPTH = 1.0 / 6.0


def truth_of(skeleton: Skeleton, decision, truth_pose: SkeletonPose, camera_from_armature):
    """(the truth's branch on the decision's ``frame_clear``, "nearer" or "farther"; whether a
    person sees it: SEEN_DEPTH), truth_pose: the truth on that frame."""
    b = skeleton.bone_index(decision.bone)
    depth = hint_depths(skeleton, truth_pose, camera_from_armature.R, camera_from_armature.t, np.array([b]))[0]
    return ("nearer" if depth < 0.0 else "farther"), bool(abs(depth) >= SEEN_DEPTH * skeleton.lengths[b])


def visibly_wrong(skeleton: Skeleton, decision, truth_pose: SkeletonPose, camera_from_armature) -> bool:
    """The decision took the other branch than the truth's, where a person sees it (``truth_of``)."""
    truly, seen = truth_of(skeleton, decision, truth_pose, camera_from_armature)
    return decision.taken != truly and seen
