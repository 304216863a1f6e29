"""Motion predicted for the tracked lines: where a prediction says each line's bone is on each
frame, and the 2D similarity that carries points along with it."""
import numpy as np


def similarity_motion(segments_from, segments_to, points):
    """Move points with the 2D similarity that takes each segment to its successor.

    segments_*: (L, 2, 2); points: (L, K, 2). Lines whose segments are not finite or degenerate
    keep their points where they are.
    """
    z = points[..., 0] + 1j * points[..., 1]
    a0, b0 = (segments_from[:, i, 0] + 1j * segments_from[:, i, 1] for i in (0, 1))
    a1, b1 = (segments_to[:, i, 0] + 1j * segments_to[:, i, 1] for i in (0, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        scale_rotation = (b1 - a1) / (b0 - a0)
    moved = scale_rotation[:, None] * (z - a0[:, None]) + a1[:, None]
    usable = np.isfinite(moved)
    z = np.where(usable, moved, z)
    return np.stack([z.real, z.imag], axis=-1)


def as_prediction(prediction, frames, line_count):
    """Normalise a prediction (None, a (F, L, 2, 2) array or a callable frame -> (L, 2, 2)) to a
    callable returning an (L, 2, 2) array (NaN where nothing is predicted)."""
    if prediction is None:
        return None
    if callable(prediction):
        return lambda frame: _checked_prediction(prediction(frame), line_count)
    table = np.asarray(prediction, float)
    if table.shape != (len(frames), line_count, 2, 2):
        raise ValueError(f"prediction must have shape {(len(frames), line_count, 2, 2)}, got {table.shape}")
    first = frames[0]
    return lambda frame: table[frame - first]


def _checked_prediction(value, line_count):
    if value is None:
        return np.full((line_count, 2, 2), np.nan)
    value = np.asarray(value, float)
    if value.shape != (line_count, 2, 2):
        raise ValueError(f"a prediction must have shape {(line_count, 2, 2)}, got {value.shape}")
    return value
