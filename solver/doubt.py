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

__all__ = ["WINDOW", "SLIDE_MM", "SLIDE_CAP_MM", "bone_doubts", "frame_doubts", "foot_ends", "stance_bones", "stance_slides",
           "with_stance"]

# Frames either side whose bone residuals a frame's doubt averages.
WINDOW = 2
# A planted foot moves less than this a frame (issue 24's foot-lock target): where the stiller foot
# slides this much, its legs' doubt doubles; past SLIDE_CAP_MM (no planted foot moves so) more slide
# says nothing more (a branch switch jumps the feet further).
SLIDE_MM = 5.0
SLIDE_CAP_MM = 4.0 * SLIDE_MM
# The body model's leg roles (``sample_rigs.body_rig.LEG``; the solver does not import the rig side).
_LEG = ("thigh", "shin", "foot", "toe")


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
    with a foot (its foot and toe bones, for ``foot_ends``), and every leg bone (the columns
    ``with_stance`` weighs)."""
    role, side = list(role), list(side)
    feet = [np.array([b for b, (r, s) in enumerate(zip(role, side)) if r in ("foot", "toe") and s == which], dtype=np.intp)
            for which in sorted({s for r, s in zip(role, side) if r == "foot"})]
    legs = np.array([b for b, r in enumerate(role) if r in _LEG], dtype=np.intp)
    return feet, legs


def foot_ends(heads, tails, feet) -> list:
    """[(F, 2 K, 3)] per foot of ``feet`` (``stance_bones``): its K bones' heads and tails on each
    frame, from heads, tails (F, N, 3) of the solved poses; ``stance_slides`` reads them."""
    heads, tails = np.asarray(heads, dtype=float), np.asarray(tails, dtype=float)
    feet = [np.asarray(f, dtype=np.intp) for f in feet]
    return [np.concatenate([heads[:, bones], tails[:, bones]], axis=1) for bones in feet if len(bones)]


def stance_slides(frames, ends, window: int = WINDOW) -> np.ndarray:
    """(F,) mm a frame: how far the stiller foot moved on each of ``frames`` (solved frame numbers,
    strictly increasing), averaged over the solved frames within ``window``.

    ends: per foot (F, K, 3) metres, its bone ends (``foot_ends``) in axes that stand still. A foot's
    move is the mean of its ends' moves from the solved frame before, per frame between them; the
    first frame takes the second's. Zeros without two feet or two frames. ValueError for frames
    out of order or ends that are not finite.
    """
    frames = np.asarray(frames, dtype=np.int64)
    F = len(frames)
    if F > 1 and not np.all(np.diff(frames) > 0):
        raise ValueError(f"stance_slides needs frames in increasing order, each once, got {frames.tolist()}")
    ends = [np.asarray(e, dtype=float) for e in ends]
    if any(e.shape[:1] != (F,) or e.ndim != 3 or e.shape[2] != 3 for e in ends):
        raise ValueError(f"stance_slides needs each foot's ends as ({F}, K, 3), got {[e.shape for e in ends]}")
    if not all(np.all(np.isfinite(e)) for e in ends):
        raise ValueError("stance_slides needs finite foot positions")
    if F < 2 or len(ends) < 2:
        return np.zeros(F)
    steps = np.diff(frames).astype(float)
    moves = []
    for e in ends:
        move = np.linalg.norm(np.diff(e, axis=0), axis=-1).mean(axis=1) / steps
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
