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

__all__ = ["mirror_poses", "mirror_frames", "mirror_angles", "branch_signs", "plausibility"]


def branch_signs(heads_cam, tails_cam) -> np.ndarray:
    """(..., N) +1 where a bone points away from the camera along its tail's viewing ray, else -1."""
    ray = tails_cam / np.linalg.norm(tails_cam, axis=-1, keepdims=True)
    return np.where(np.sum((tails_cam - heads_cam) * ray, axis=-1) >= 0.0, 1.0, -1.0)


def plausibility(skeleton: Skeleton, rotation_vectors, bones, limit_sigma_rad: float):
    """(..., K) rest pull plus joint-limit cost of local rotation vectors (..., K, 3) of ``bones``,
    in the articulated fit's objective units (no rest sigmas: 1 rad)."""
    sigma = np.ones((len(bones), 3)) if skeleton.rest_sigmas is None else skeleton.rest_sigmas[bones]
    limits = None if skeleton.limits is None else (skeleton.limits[0][bones], skeleton.limits[1][bones])
    return _plausibility(rotation_vectors, sigma, limits, limit_sigma_rad)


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
    poses, angles, _ = mirror_frames(skeleton, pose, camera_from_armature, flips, limit_sigma_rad)
    return poses, angles


def mirror_frames(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, flips, limit_sigma_rad: float = 0.02, frames=None):
    """``mirror_poses``, and the bone frames of the mirrored poses it builds on the way, in camera
    axes: (poses, angles_rad, (W (C, N, 3, 3), H (C, N, 3))), the ``forward`` of each pose turned
    by ``camera_from_armature`` (equal to it up to roundoff), so a caller that evaluates the
    mirrors in the camera need not run the forward kinematics of the whole batch again. frames:
    those of ``pose`` itself, ``skeleton.forward(pose, (R, t))``, when the caller has them.

    The bones to re-seat are (candidate, bone) pairs, every bone at or below a flipped one. They
    are taken a skeleton level at a time (a bone's seat needs its parent's new frame), but all
    per-pair constants are gathered once, in level order, so that each level reads contiguous
    slices; the new frames are written to the candidates' poses once at the end.
    """
    flips = np.asarray(flips, dtype=bool)
    Rc, tc = camera_from_armature.R, camera_from_armature.t
    Wc, Hc = skeleton.forward(pose, (Rc, tc)) if frames is None else frames
    L = skeleton.lengths
    Tc = Hc + Wc[:, :, 1] * L[:, None]
    rays = Tc / np.linalg.norm(Tc, axis=-1, keepdims=True)
    branch = branch_signs(Hc, Tc)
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

    # Per pair: where its head sits on its parent, its rest frame there (the camera's for a root),
    # its tail's ray, the sign of (its own branch, the other), whether it is flipped, and its twist:
    # a flip changes where a bone points (its swing), not its twist about itself.
    offsets = (skeleton.offset_translations + np.einsum("nij,nj->ni", skeleton.offset_rotations, pose.locations))[bb]
    rest_frames = np.where((skeleton.parents >= 0)[:, None, None], skeleton.offset_rotations, Rc @ skeleton.offset_rotations)[bb]
    ray = rays[bb]
    length2 = L[bb] ** 2
    signs = np.stack([branch, -branch])[:, bb]
    flipped = flips[cc, bb]
    twists = (np.swapaxes(rotation_from_y(pose.rotations[:, :, 1]), -1, -2) @ pose.rotations)[bb]
    sigma = np.ones((len(bb), 3)) if skeleton.rest_sigmas is None else skeleton.rest_sigmas[bb]
    limits = None if skeleton.limits is None else (skeleton.limits[0][bb], skeleton.limits[1][bb])

    for start, stop in zip(bounds[:-1], bounds[1:]):
        if start == stop:
            continue
        at = slice(start, stop)
        if skeleton.parents[bb[start]] >= 0:
            Wp = W_all[parent_slot[at]]
            head = H_all[parent_slot[at]] + np.einsum("kij,kj->ki", Wp, offsets[at])
            parent_frame = Wp @ rest_frames[at]
        else:  # the roots' level: a root's head does not move
            head = Hc[bb[at]]
            parent_frame = rest_frames[at]
        along = np.einsum("ki,ki->k", head, ray[at])
        root = np.sqrt(np.maximum(along * along - np.einsum("ki,ki->k", head, head) + length2[at], 0.0))
        # Both seats at once: axis 0 is (this branch, the other).
        direction = (along + signs[:, at] * root)[..., None] * ray[at] - head
        direction /= np.sqrt(np.einsum("ski,ski->sk", direction, direction))[..., None]
        seats = rotation_from_y(np.einsum("kji,skj->ski", parent_frame, direction)) @ twists[at]
        costs = _plausibility(vector_from_rotation(seats), sigma[at], None if limits is None else (limits[0][at], limits[1][at]),
                              limit_sigma_rad)
        # A flipped bone takes the other seat; a bone below it the more plausible of the two.
        local = np.where((flipped[at] | (costs[1] < costs[0]))[:, None, None], seats[1], seats[0])
        H_all[n + start : n + stop] = head
        W_all[n + start : n + stop] = parent_frame @ local
        R_pairs[at] = local

    W_new = np.broadcast_to(Wc, (C, n, 3, 3)).copy()
    H_new = np.broadcast_to(Hc, (C, n, 3)).copy()
    R_new = np.broadcast_to(pose.rotations, (C, n, 3, 3)).copy()
    W_new[cc, bb] = W_all[n:]
    H_new[cc, bb] = H_all[n:]
    R_new[cc, bb] = R_pairs
    angles = np.arccos(np.clip(np.sum(Wc[None, :, :, 1] * W_new[..., 1], axis=-1), -1.0, 1.0))
    locations = np.broadcast_to(pose.locations, (C, n, 3)).copy()
    return SkeletonPose(R_new, locations), angles, (W_new, H_new)


def _plausibility(rotation_vectors, sigma, limits, limit_sigma_rad):
    """``plausibility`` with each pair's rest sigmas (..., K, 3) and limits ((K, 3), (K, 3)) or
    None already gathered."""
    q = rotation_vectors / sigma
    cost = np.einsum("...i,...i->...", q, q)
    if limits is not None:
        excess = (rotation_vectors - np.minimum(np.maximum(rotation_vectors, limits[0]), limits[1])) / limit_sigma_rad
        cost = cost + np.einsum("...i,...i->...", excess, excess)
    return 0.5 * cost
