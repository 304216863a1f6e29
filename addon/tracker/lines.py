"""Lines through tracked points: where a line is sampled, the robust fit of a line to points at
known fractions along it (least median of squares, then Tukey's biweight), and snapping a line
onto the image edge along its normal."""
import cv2
import numpy as np

from .frames import sample


def line_params(settings):
    """(K,) fractions along a line where it is sampled; the ends are left out a little, as a
    drawn line's ends usually sit on joints where the background shows through the window."""
    return np.linspace(0.05, 0.95, settings.points_per_line)


def points_on_lines(endpoints_px, params):
    """(..., 2, 2) lines, (K,) fractions -> (..., K, 2) points."""
    start, end = endpoints_px[..., 0, None, :], endpoints_px[..., 1, None, :]
    t = params[:, None]
    return start + t * (end - start)


def snap_to_edges(gray, lines_px, params, settings):
    """Move each line onto the strongest image edge along its normal, within ``snap_radius_px``.

    gray: (H, W) uint8; lines_px: (M, 2, 2). Each sample point looks along the normal for the
    largest gradient across the line; points without a clear edge (no stronger than twice the
    profile's median) keep their place, and the line is refitted to the points. Lines that cannot
    be refitted are returned unchanged.
    """
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    points = points_on_lines(lines_px, params)  # (M, K, 2)
    direction = lines_px[:, 1] - lines_px[:, 0]
    length = np.linalg.norm(direction, axis=1, keepdims=True)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1) / np.maximum(length, 1e-9)
    step = 0.5
    offsets = np.arange(-settings.snap_radius_px, settings.snap_radius_px + step / 2, step)  # (S,)
    samples = points[:, :, None, :] + offsets[None, None, :, None] * normal[:, None, None, :]
    strength = np.abs(sample(gx, samples) * normal[:, None, None, 0] + sample(gy, samples) * normal[:, None, None, 1])
    best = np.clip(strength.argmax(axis=2), 1, len(offsets) - 2)
    left, centre, right = (np.take_along_axis(strength, (best + d)[..., None], axis=2)[..., 0] for d in (-1, 0, 1))
    curvature = left - 2.0 * centre + right
    # Sub-pixel peak of the parabola through the best sample and its neighbours.
    shift = np.where(curvature < 0, 0.5 * (left - right) / np.where(curvature < 0, curvature, -1.0), 0.0)
    offset = offsets[best] + np.clip(shift, -0.5, 0.5) * step
    clear = centre > 2.0 * np.median(strength, axis=2)
    snapped_points = points + np.where(clear, offset, 0.0)[..., None] * normal[:, None, :]
    snapped, _, _ = fit_lines(snapped_points, params, np.ones(clear.shape), settings)
    return np.where(np.isfinite(snapped).all(axis=(1, 2))[:, None, None], snapped, lines_px)


def fit_lines(points_px, params, weights, settings, iterations=3):
    """Robustly fit lines through points at known fractions along them.

    points_px: (L, K, 2); params: (K,); weights: (L, K) prior weights (0 = unusable point).
    Model: point_k = (1 - t_k) * start + t_k * end, fitted by iteratively reweighted least squares
    with Tukey's biweight, starting from the weights about the least-median line
    (``_least_median_start``). Returns endpoints (L, 2, 2) (NaN where too few points), the final
    weights (L, K) and the residuals (L, K) in pixels.
    """
    basis = np.stack([1.0 - params, params], axis=1)  # (K, 2)
    # Points with no weight may hold anything (a diverged flow search); keep them out of the sums.
    usable = np.isfinite(points_px).all(axis=2) & (weights > 0)
    pts = np.where(usable[..., None], points_px, 0.0)
    w = np.where(usable, weights, 0.0) * _least_median_start(pts, params, usable, settings)
    endpoints = np.full(points_px.shape[:1] + (2, 2), np.nan)
    residuals = np.full(w.shape, np.inf)
    for _ in range(iterations):
        normal = np.einsum("lk,ki,kj->lij", w, basis, basis)  # (L, 2, 2)
        rhs = np.einsum("lk,ki,lkd->lid", w, basis, pts)  # (L, 2, 2)
        solvable = ((w > 0).sum(axis=1) >= settings.min_points) & (np.linalg.det(normal) > 1e-9 * np.maximum(w.sum(axis=1), 1.0) ** 2)
        endpoints[:] = np.nan
        if not solvable.any():
            break
        endpoints[solvable] = np.linalg.solve(normal[solvable], rhs[solvable])
        model = np.einsum("ki,lid->lkd", basis, endpoints)
        residuals = np.linalg.norm(pts - model, axis=2)
        used = w > 0
        scale = _robust_scale(_masked_median(residuals, used), settings)
        # Unsolvable lines (NaN residuals) can have an infinite median; their weights are zeroed below anyway.
        scale = np.where(solvable, scale, settings.min_scale_px)
        w = np.where(used, weights * _biweight(residuals, scale, settings), 0.0)
        w[~solvable] = 0.0
    return endpoints, w, residuals


def _least_median_start(points_px, params, usable, settings):
    """(L, K) Tukey weights of the points about the line through the pair of points whose line
    has the least median residual (least median of squares over every pair).

    Reweighting from a plain least-squares fit cannot shed a few points that slid far along the
    line together (onto a limb sweeping along it, or a foot swinging past): they pull the first
    fit, and with it the scale, enough to stay in and drag the line. The best pair's line lies on
    the majority whenever more than half of the points are good. Lines with fewer than two
    usable points get weight 1 everywhere (the fit then finds them unsolvable anyway).
    """
    first, second = np.triu_indices(len(params), k=1)
    if len(first) == 0:
        return np.ones(usable.shape)
    t0, t1 = params[first], params[second]
    direction = (points_px[:, second] - points_px[:, first]) / (t1 - t0)[None, :, None]  # (L, P, 2)
    start = points_px[:, first] - t0[None, :, None] * direction
    model = start[:, :, None, :] + params[None, None, :, None] * direction[:, :, None, :]  # (L, P, K, 2)
    residuals = np.linalg.norm(model - points_px[:, None], axis=3)
    lines, pairs = residuals.shape[:2]
    in_sums = np.repeat(usable[:, None], pairs, axis=1).reshape(lines * pairs, -1)
    median = _masked_median(residuals.reshape(lines * pairs, -1), in_sums).reshape(lines, pairs)
    median = np.where(usable[:, first] & usable[:, second], median, np.inf)
    best = median.argmin(axis=1)
    rows = np.arange(lines)
    found = np.isfinite(median[rows, best])
    scale = _robust_scale(np.where(found, median[rows, best], 0.0), settings)
    return np.where(found[:, None], _biweight(residuals[rows, best], scale, settings), 1.0)


def _robust_scale(median_px, settings):
    """(L,) robust scales from median residuals: the normal-consistent MAD, floored at
    ``min_scale_px`` (NaN medians, of lines without points, at the floor too)."""
    return np.maximum(np.nan_to_num(median_px * 1.4826, nan=settings.min_scale_px), settings.min_scale_px)


def _biweight(residuals_px, scale_px, settings):
    """(L, K) Tukey's biweight of residuals at each line's scale (L,): 0 beyond tukey_c scales."""
    u = residuals_px / (settings.tukey_c * scale_px[:, None])
    return np.where(u < 1.0, (1.0 - u**2) ** 2, 0.0)


def _masked_median(values, mask):
    """Median of ``values`` (L, K) over ``mask`` per row; NaN for empty rows.

    Sorting with the masked-out entries pushed to the end is several times faster than
    ``np.nanmedian``, which goes through masked arrays.
    """
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    count = mask.sum(axis=1)
    rows = np.arange(len(values))
    low = ordered[rows, np.maximum(count - 1, 0) // 2]
    high = ordered[rows, np.minimum(count // 2, values.shape[1] - 1)]
    return np.where(count > 0, 0.5 * (low + high), np.nan)
