"""Input checks that name the array and the problem (invalid input is an exception, not a status)."""
from __future__ import annotations

import numpy as np


def as_finite_array(name: str, value, shape: tuple) -> np.ndarray:
    """Return ``value`` as a float array of ``shape`` (``None`` entries match any length).

    Raises ValueError naming ``name`` when the shape does not match or a value is not finite.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None
    expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, found {arr[where]} at index {where}")
    return arr
