"""Doubt: where the solved pose is likely wrong, per bone and frame (issue 24 item 3).

A line the solve cannot fit (its residual far above the others') is a line the tracker lost or a
pose the priors could not follow; either way its bone, and the frames the smoothing pass ties to
it, are the ones to check. A bone's doubt on a frame is the largest residual of its lines there,
averaged over the solved frames within ``WINDOW`` of it (a bad line drags its neighbours through
the smoothing pass); a frame's doubt is its bones' largest. Pixels, like the residual.

What it does not see: a limb on its other depth branch fits the image as well as the right one, so
no residual, prior or mirror cost tells it (docs/decisions/solver.md, Doubt); the Depth Review
(``depth_review``) lists those decisions instead.
"""
from __future__ import annotations

import numpy as np

__all__ = ["WINDOW", "bone_doubts", "frame_doubts"]

# Frames either side whose bone residuals a frame's doubt averages.
WINDOW = 2


def bone_doubts(frames, feature_frames, feature_bones, residuals_px, bone_count: int, window: int = WINDOW) -> np.ndarray:
    """(F, bone_count) pixels: each bone's doubt on each of ``frames`` (the solved frame numbers).

    feature_frames, feature_bones, residuals_px: (M,) per feature of the solve, its frame number,
    bone index and residual (NaN or below zero: not used, as a left-out line). A bone without
    lines on a frame counts 0 there; the average runs over the solved frames in the window only.
    """
    frames = np.asarray(frames, dtype=np.int64)
    feature_frames = np.asarray(feature_frames, dtype=np.int64)
    feature_bones = np.asarray(feature_bones, dtype=np.intp)
    residuals = np.asarray(residuals_px, dtype=float)
    worst = np.zeros((len(frames), bone_count))
    order = {int(k): i for i, k in enumerate(frames)}
    row = np.array([order.get(int(k), -1) for k in feature_frames], dtype=np.intp)
    used = (row >= 0) & np.isfinite(residuals) & (residuals >= 0.0)
    np.maximum.at(worst, (row[used], feature_bones[used]), residuals[used])
    doubts = np.empty_like(worst)
    for i, k in enumerate(frames):
        near = np.abs(frames - k) <= window
        doubts[i] = worst[near].mean(axis=0)
    return doubts


def frame_doubts(bone_doubts_px: np.ndarray) -> np.ndarray:
    """(F,) each frame's doubt: its most doubtful bone's (0 for a frame without bones)."""
    bone_doubts_px = np.asarray(bone_doubts_px, dtype=float)
    return bone_doubts_px.max(axis=1) if bone_doubts_px.shape[1] else np.zeros(len(bone_doubts_px))
