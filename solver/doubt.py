"""Doubt: where the solved pose is likely wrong, per bone and frame (issue 24 item 3).

A line the solve cannot fit (its residual far above the others') is a line the tracker lost or a
pose the priors could not follow; either way its bone, and the frames the smoothing pass ties to
it, are the ones to check. A bone's doubt on a frame is the largest residual of its lines there,
averaged over the solved frames within ``WINDOW`` of it (a bad line drags its neighbours through
the smoothing pass); a frame's doubt is its bones' largest. Pixels, like the residual.

What the residual does not see: a limb on its other depth branch fits the image as well as the
right one, so no residual, prior or mirror cost tells it (docs/decisions/solver.md, Doubt); the Depth
Review (``depth_review``) lists those decisions instead. One consequence of a wrong leg or a
drifting body does show, in the solved motion: a body that stands or walks has a foot that stays
put, and a leg on its mirror branch carries that foot along. So the legs' doubt grows with the
stiller foot's slide (``stance_slides``, ``with_stance``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["WINDOW", "SLIDE_MM", "SLIDE_CAP_MM", "bone_doubts", "frame_doubts", "stance_bones", "stance_slides", "with_stance"]

# Frames either side whose bone residuals a frame's doubt averages.
WINDOW = 2
# A planted foot moves less than this a frame (issue 24's foot-lock target): where the stiller foot
# slides this much, its legs' doubt doubles; past SLIDE_CAP_MM (no planted foot moves so) more slide
# says nothing more (a branch switch jumps the feet by tens of centimetres).
SLIDE_MM = 5.0
SLIDE_CAP_MM = 4.0 * SLIDE_MM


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


def stance_bones(role, side):
    """(feet, legs) from the body model's per-bone ``role`` and ``side``: one index array per side
    with a foot (its foot and toe bones, for ``stance_slides``), and every leg bone (thigh, shin,
    foot, toe: the columns ``with_stance`` weighs)."""
    role, side = list(role), list(side)
    feet = [np.array([b for b, (r, s) in enumerate(zip(role, side)) if r in ("foot", "toe") and s == which], dtype=np.intp)
            for which in sorted({s for r, s in zip(role, side) if r == "foot"})]
    legs = np.array([b for b, r in enumerate(role) if r in ("thigh", "shin", "foot", "toe")], dtype=np.intp)
    return feet, legs


def stance_slides(frames, heads, tails, feet, window: int = WINDOW) -> np.ndarray:
    """(F,) mm a frame: how far the stiller foot moved on each of ``frames`` (solved frame numbers,
    increasing), averaged over the solved frames within ``window``.

    heads, tails: (F, N, 3) armature-space joints in metres of each frame's solved pose; feet: one
    index array per foot (its foot and toe bones). A foot's move is the mean of its bones' ends' moves
    from the solved frame before, per frame between them; the first frame takes the second's. Zeros
    without two feet or two frames.
    """
    frames = np.asarray(frames, dtype=np.int64)
    F = len(frames)
    feet = [np.asarray(f, dtype=np.intp) for f in feet if len(f)]
    if F < 2 or len(feet) < 2:
        return np.zeros(F)
    heads, tails = np.asarray(heads, dtype=float), np.asarray(tails, dtype=float)
    steps = np.diff(frames).astype(float)
    moves = []
    for bones in feet:
        ends = np.concatenate([heads[:, bones], tails[:, bones]], axis=1)
        move = np.linalg.norm(np.diff(ends, axis=0), axis=-1).mean(axis=1) / steps
        moves.append(np.r_[move[0], move])
    stiller = 1000.0 * np.min(moves, axis=0)
    return np.array([stiller[np.abs(frames - k) <= window].mean() for k in frames])


def with_stance(bone_doubts_px, slides_mm, legs) -> np.ndarray:
    """``bone_doubts_px`` (F, B) with the columns ``legs`` (the legs' bones) times 1 + slide /
    SLIDE_MM, the slide taken up to SLIDE_CAP_MM; slides_mm: (F,) ``stance_slides`` of those frames."""
    doubts = np.array(bone_doubts_px, dtype=float)
    legs = np.asarray(legs, dtype=np.intp)
    doubts[:, legs] *= 1.0 + np.minimum(np.asarray(slides_mm, dtype=float), SLIDE_CAP_MM)[:, None] / SLIDE_MM
    return doubts
