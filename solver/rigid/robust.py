"""The robust loss of a rigid fit: the kind and threshold asked for, the weights and costs of the
residuals, and the graduated threshold with which Tukey's loss starts far from the answer."""
from __future__ import annotations

import numpy as np

from .. import lsq


# Tukey's biweight at 4.685 and Huber at 1.345 noise sigmas are 95 % efficient on Gaussian noise;
# a bare kind assumes 1 px image noise.
DEFAULT_ROBUST_SCALE_PX = {"huber": 1.345, "tukey": 4.685}


def parse_robust(robust):
    if robust is None:
        return None, 1.0
    kind, scale = (robust, DEFAULT_ROBUST_SCALE_PX.get(robust)) if isinstance(robust, str) else tuple(robust)
    if kind not in ("huber", "tukey"):
        raise ValueError(f"robust must be None, 'huber', 'tukey' or (kind, scale_px), got {robust!r}")
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"robust scale must be a positive number of pixels, got {scale!r}")
    return kind, scale


def residual_weights(setup, data, r, threshold):
    """Weights (K, ...) of the residuals in the normal equations: the features' weights times the
    IRLS weights at each problem's threshold; None where every weight is 1."""
    robust = None if setup.robust is None else lsq.robust_weights(r, setup.robust, threshold)
    feature = data["w"]
    if feature is None:
        return robust
    return feature if robust is None else feature * robust


def robust_rho(setup, r, scale):
    return 0.5 * r * r if setup.robust is None else lsq.robust_cost(r, setup.robust, scale)


# Tukey's threshold at 4.685 noise sigmas, the sigma estimated as 1.4826 median |r| (the MAD of
# Gaussian residuals): a start many pixels off sees its inliers inside the threshold.
_TUKEY_SPREAD = 4.685 * 1.4826
# A graduated threshold that shrank by less than this between two converged fits stops shrinking.
_SHRINK = 0.95


def starting_threshold(setup, data, r):
    """Robust threshold per problem at the start of a fit, and whether it is the final one.

    Huber is convex enough to start at its own scale. Tukey gives zero weight beyond its
    threshold, so from a start many pixels off it would ignore every feature: it starts at a
    threshold read from the residuals themselves and shrinks it, fit after fit, to its scale.
    """
    if setup.robust != "tukey":
        return np.full(r.shape[1:], setup.robust_scale), np.ones(r.shape[1:], dtype=bool)
    return graduate(setup, data, r, np.full(r.shape[1:], np.inf))


def graduate(setup, data, r, threshold):
    """The next Tukey threshold after a converged fit at ``threshold``, and whether it is final."""
    spread = np.abs(r)
    if setup.has_mask:
        spread = np.where(data["mask"], spread, np.nan)
    with np.errstate(invalid="ignore"):
        adaptive = _TUKEY_SPREAD * (np.nanmedian(spread, axis=0) if setup.has_mask else np.median(spread, axis=0))
    final = (adaptive <= setup.robust_scale) | ~(adaptive < _SHRINK * threshold)
    return np.where(final, setup.robust_scale, adaptive), final
