"""Depth flips: the mirror pose of a bone that projects onto the same image (Taylor, CVIU 2000).

A bone's tail seen in the image lies on a ray from the camera centre; with the head and the bone
length fixed, the ray meets the sphere around the head twice: the bone points towards the camera
or away from it, and the image cannot tell which. ``mirror_poses`` builds, for each candidate set of
bones, the pose with those bones on their other branch and every other bone below them kept on its
own branch with its tail on the same viewing ray, so the image of every joint is unchanged. The articulated fit then
chooses between the branches by temporal continuity and joint limits (the residual alone cannot)
and reports bones whose choice is close as ambiguous, with the alternative pose for the add-on's
per-bone flip toggle.
"""
from __future__ import annotations

import numpy as np

from .geometry import Pose, vector_from_rotation
from .skeleton import Skeleton, SkeletonPose, rotation_from_y

__all__ = ["mirror_poses", "mirror_angles", "branch_signs", "plausibility"]


def branch_signs(heads_cam, tails_cam) -> np.ndarray:
    """(..., N) +1 where a bone points away from the camera along its tail's viewing ray, else -1."""
    ray = tails_cam / np.linalg.norm(tails_cam, axis=-1, keepdims=True)
    return np.where(np.sum((tails_cam - heads_cam) * ray, axis=-1) >= 0.0, 1.0, -1.0)


def plausibility(skeleton: Skeleton, rotation_vectors, bones, limit_sigma_rad: float):
    """(..., K) rest pull plus joint-limit cost of local rotation vectors (..., K, 3) of ``bones``,
    in the articulated fit's objective units (no rest sigmas: 1 rad)."""
    sigma = np.ones((len(bones), 3)) if skeleton.rest_sigmas is None else skeleton.rest_sigmas[bones]
    cost = 0.5 * np.sum((rotation_vectors / sigma) ** 2, axis=-1)
    if skeleton.limits is not None:
        lower, upper = skeleton.limits
        excess = rotation_vectors - np.clip(rotation_vectors, lower[bones], upper[bones])
        cost = cost + 0.5 * np.sum((excess / limit_sigma_rad) ** 2, axis=-1)
    return cost


def mirror_angles(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose) -> np.ndarray:
    """(N,) radians between each bone's direction and its own mirror (its tail on the other point
    where its viewing ray meets the sphere around its head), children left where they are: a cheap
    screen for which bones have a depth flip worth considering."""
    W, H = skeleton.forward(pose)
    Hc = H @ camera_from_armature.R.T + camera_from_armature.t
    d = (camera_from_armature.R @ W[:, :, 1].T).T
    Tc = Hc + d * skeleton.lengths[:, None]
    ray = Tc / np.linalg.norm(Tc, axis=-1, keepdims=True)
    # The tail moves along its ray by twice its offset from the ray's closest point to the head.
    along = np.sum(d * ray, axis=-1) * skeleton.lengths
    mirrored = d * skeleton.lengths[:, None] - 2.0 * along[:, None] * ray
    cos = np.sum(d * mirrored, axis=-1) / skeleton.lengths
    return np.arccos(np.clip(cos, -1.0, 1.0))


def mirror_poses(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, flips, limit_sigma_rad: float = 0.02):
    """Put bones on their other depth branch, keeping the image of every joint.

    pose: one pose (N bones); flips: (C, N) bool, the bones each candidate flips.
    Returns (poses, angles_rad): poses is a SkeletonPose with leading shape (C,), candidate c
    having its flipped bones on their other branch and every bone below them re-seated with its
    tail on the same viewing ray, on whichever of its two branches makes its local rotation the
    more plausible (``plausibility``: a thigh flipped forward carries the shin to a knee that still
    bends the right way); a re-seated bone keeps its twist about itself. angles_rad (C, N) is the
    angle each bone turned (0 where its ray grazes the sphere around its head: the branches meet).
    """
    flips = np.asarray(flips, dtype=bool)
    Rc, tc = camera_from_armature.R, camera_from_armature.t
    W, H = skeleton.forward(pose)
    Wc = Rc @ W
    Hc = H @ Rc.T + tc
    L = skeleton.lengths
    Tc = Hc + Wc[:, :, 1] * L[:, None]
    rays = Tc / np.linalg.norm(Tc, axis=-1, keepdims=True)
    branch = branch_signs(Hc, Tc)
    # Per bone: the sign of its own branch, then of the other.
    signs = np.stack([branch, -branch])
    # A flip changes where a bone points (its swing), not its twist about itself.
    twists = np.swapaxes(rotation_from_y(pose.rotations[:, :, 1]), -1, -2) @ pose.rotations
    offsets = skeleton.offset_translations + np.einsum("nij,nj->ni", skeleton.offset_rotations, pose.locations)
    rest_frames = np.where((skeleton.parents >= 0)[:, None, None], skeleton.offset_rotations, Rc @ skeleton.offset_rotations)

    C, n = flips.shape
    W_new = np.broadcast_to(Wc, (C, n, 3, 3)).copy()
    H_new = np.broadcast_to(Hc, (C, n, 3)).copy()
    R_new = np.broadcast_to(pose.rotations, (C, n, 3, 3)).copy()
    # moved[c, b]: bone b is flipped or below a flipped bone, so its frame is rebuilt.
    moved = (flips.astype(np.int8) @ skeleton.ancestors.T.astype(np.int8)) > 0
    for level in skeleton.levels:
        cc, k = np.nonzero(moved[:, level])
        if not len(cc):
            continue
        bb = level[k]
        p = skeleton.parents[bb]
        if p[0] >= 0:
            Wp = W_new[cc, p]
            head = H_new[cc, p] + np.einsum("kij,kj->ki", Wp, offsets[bb])
            parent_frame = Wp @ rest_frames[bb]
        else:
            head = H_new[cc, bb]
            parent_frame = rest_frames[bb]
        ray = rays[bb]
        along = np.sum(head * ray, axis=-1)
        root = np.sqrt(np.maximum(along**2 - np.sum(head * head, axis=-1) + L[bb] ** 2, 0.0))
        # Both seats at once: axis 0 is (this branch, the other).
        sign = signs[:, bb]
        direction = (along + sign * root)[..., None] * ray - head
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        seats = rotation_from_y(np.einsum("kji,skj->ski", parent_frame, direction)) @ twists[bb]
        same, other = seats
        costs = plausibility(skeleton, vector_from_rotation(seats), bb, limit_sigma_rad)
        pick_other = flips[cc, bb] | (~flips[cc, bb] & (costs[1] < costs[0]))
        local = np.where(pick_other[:, None, None], other, same)
        H_new[cc, bb] = head
        W_new[cc, bb] = parent_frame @ local
        R_new[cc, bb] = local

    angles = np.arccos(np.clip(np.sum(Wc[None, :, :, 1] * W_new[..., 1], axis=-1), -1.0, 1.0))
    locations = np.broadcast_to(pose.locations, (C, n, 3)).copy()
    return SkeletonPose(R_new, locations), angles
