"""Input checks and preparation of a rigid fit: every argument validated once (a ValueError that
names the array), and the problems laid out for the iteration (``projection`` describes the layout)."""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..geometry import Camera, Pose
from ..validation import as_finite_array
from .prior import prior_arrays
from .projection import PROJECTIONS, paper_from_translation, parameter_names
from .robust import parse_robust


@dataclass(frozen=True)
class Setup:
    """What every problem of one call shares."""

    projection: str
    principal: np.ndarray
    n_points: int
    n_lines: int
    n_params: int
    robust: str | None
    robust_scale: float
    has_prior: bool
    has_mask: bool
    # The principal point shaped to broadcast against image points (2, N'[, B]).
    offset: np.ndarray
    # Residual rows in the public order (each point's du, dv, then the lines'), from the iteration's.
    order: np.ndarray


def _pair(name, value, first, second):
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair ({first}, {second})") from None
    return a, b


def _features(points, lines, lead, B):
    """Validated (X, uv) and (L, l) with a leading batch axis, None for an absent kind."""
    arrays = []
    for name, value, names, shapes in (
        ("points", points, ("model_xyz", "image_uv"), ((None, 3), (None, 2))),
        ("lines", lines, ("model_segments", "image_segments"), ((None, 2, 3), (None, 2, 2))),
    ):
        if value is None:
            arrays += [None, None]
            continue
        model, image = _pair(name, value, *names)
        model = as_finite_array(f"{name} {names[0]}", model, lead + shapes[0])
        image = as_finite_array(f"{name} {names[1]}", image, lead + shapes[1])
        if model.shape[: len(lead) + 1] != image.shape[: len(lead) + 1]:
            raise ValueError(
                f"{name} {names[0]} {model.shape} and {names[1]} {image.shape} must hold the same number of "
                f"{'problems and ' if lead else ''}features"
            )
        if not lead:
            model, image = model[None], image[None]
        elif len(model) != B:
            raise ValueError(f"{name} {names[0]} holds {len(model)} problems but the initial poses hold {B}")
        arrays += [model, image]
    return arrays


def _feature_weights(weights, counts, lead, B):
    """(B, N) point and (B, M) line weights, or None where every weight is 1."""
    if weights is None:
        return None, None
    pairs = zip(("weights point_weights", "weights line_weights"), _pair("weights", weights, "point_weights", "line_weights"), counts)
    out = []
    for name, value, n in pairs:
        if value is None:
            out.append(None)
            continue
        w = as_finite_array(name, value, lead + (n,))
        if (w < 0.0).any():
            raise ValueError(f"{name} must not be negative, found {w.min()}")
        out.append(w if lead else w[None])
    return out


def _check_segments(L, l, line_w, lead):
    for name, segments in (("lines model_segments", L), ("lines image_segments", l)):
        d = segments[..., 1, :] - segments[..., 0, :]
        size = 1.0 + np.abs(segments).max(axis=(-1, -2))
        short = (d * d).sum(axis=-1) <= (1e-12 * size) ** 2
        if line_w is not None:
            short &= line_w > 0.0
        if short.any():
            b, m = (int(i) for i in np.argwhere(short)[0])
            at = f"problem {b}, segment {m}" if lead else f"segment {m}"
            raise ValueError(f"{name}: {at} has zero length (its two endpoints coincide)")


def prepare(camera, pose, points, lines, weights, projection, solve_focal, prior, robust, lead):
    """Validate once and lay out every problem: (setup, data, R, p, f) with a leading batch axis,
    and the (points, lines, prior rows) each problem uses, for the equation count."""
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
    if not isinstance(pose, Pose):
        raise ValueError(f"pose must be a Pose, got {type(pose).__name__}")
    if projection not in PROJECTIONS:
        raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
    if points is None and lines is None:
        raise ValueError("give points=(model_xyz, image_uv), lines=(model_segments, image_segments) or both")
    R0, t0 = pose.R, pose.t
    if R0.ndim != 2 + len(lead):
        raise ValueError(f"pose R must have shape {'(B, 3, 3)' if lead else '(3, 3)'}, got {R0.shape}")
    if not lead:
        R0, t0 = R0[None], t0[None]
    B = len(R0)
    X, uv, L, l = _features(points, lines, lead, B)
    n_points = 0 if X is None else X.shape[1]
    n_lines = 0 if L is None else L.shape[1]
    point_w, line_w = _feature_weights(weights, (n_points, n_lines), lead, B)
    if n_lines:
        _check_segments(L, l, line_w, lead)
    n_params = 7 if solve_focal else 6
    f0 = np.full(B, camera.focal_px)
    prior_data = None if prior is None else prior_arrays(prior, B, n_params, R0, t0, f0, lead)
    point_used = None if point_w is None else point_w > 0.0
    line_used = None if line_w is None else line_w > 0.0
    stabilised = np.zeros(B, dtype=int) if prior_data is None else (prior_data["precision"] > 0.0).sum(axis=-1)
    counts = tuple(
        np.full(B, n) if used is None else used.sum(axis=-1) for used, n in ((point_used, n_points), (line_used, n_lines))
    ) + (stabilised,)
    robust_kind, robust_scale = parse_robust(robust)
    if L is not None:
        L = L.reshape(B, 2 * n_lines, 3)
    data = {"X": L if X is None else X if L is None else np.concatenate([X, L], axis=1)}
    data.update(uv=uv, q=l, t0=t0, w=None)
    has_mask = False
    if point_w is not None or line_w is not None:
        pw = np.ones((B, n_points)) if point_w is None else point_w
        lw = np.ones((B, n_lines)) if line_w is None else line_w
        w = np.concatenate([pw, pw, np.repeat(lw, 2, axis=-1)], axis=-1)
        has_mask = not np.all(w > 0.0)
        if has_mask:
            point_used = np.full((B, n_points), True) if point_used is None else point_used
            line_used = np.full((B, n_lines), True) if line_used is None else line_used
            data["mask"] = w > 0.0
            data["point_mask"] = np.concatenate([point_used, np.repeat(line_used, 2, axis=-1)], axis=-1)
        if (w != 1.0).any():
            data["w"] = w
    has_prior = prior_data is not None and bool((prior_data["precision"] > 0.0).any())
    if has_prior:
        data.update(prior_data)
    setup = _setup(
        projection, camera.principal_px, n_points, n_lines, n_params, robust_kind, robust_scale, has_prior, has_mask, len(lead)
    )
    distance = np.maximum(np.sqrt((t0 * t0).sum(axis=-1)), np.abs(data["X"]).max(axis=(1, 2)))
    scale = np.ones((B, n_params))
    if projection == "perspective":
        p0 = t0.copy()
        scale[:, :3] = distance[:, None]
    else:
        p0 = paper_from_translation(t0, f0, camera.principal)
        scale[:, 0] = scale[:, 1] = f0
        scale[:, 2] = distance
    if solve_focal:
        scale[:, 6] = f0
    data["inv_scale"] = 1.0 / np.maximum(scale, 1e-300)
    return setup, _layout(data, lead), R0, p0, f0, counts


@functools.lru_cache(maxsize=256)
def _setup(projection, principal_px, n_points, n_lines, n_params, robust_kind, robust_scale, has_prior, has_mask, batch_axes):
    """The ``Setup`` of these settings, built once (its arrays are read-only)."""
    principal = np.array(principal_px, dtype=float)
    principal.flags.writeable = False
    return Setup(
        projection, principal, n_points, n_lines, n_params, robust_kind, robust_scale, has_prior, has_mask,
        principal.reshape((2, 1) + (1,) * batch_axes), _residual_order(n_points, n_lines),
    )


@functools.lru_cache(maxsize=64)
def _residual_order(n_points, n_lines):
    order = np.arange(2 * (n_points + n_lines))
    order[: 2 * n_points] = order[: 2 * n_points].reshape(2, n_points).T.ravel()
    order.flags.writeable = False
    return order


# Axis orders from the validated (batch-first) arrays to the iteration's layout (the batch axis
# 0 moves last); other arrays reverse their axes. One problem drops the batch axis first.
_LAYOUT = {"X": (2, 1, 0), "uv": (2, 1, 0), "q": (3, 1, 2, 0), "R_target": (1, 2, 0)}
_LAYOUT_ONE = {"X": (1, 0), "uv": (1, 0), "q": (2, 0, 1), "R_target": (0, 1)}


def _layout(data, lead):
    """Validated arrays with a leading batch axis -> components first, problems last (see
    ``_rotate``); one problem (no ``lead``) drops the batch axis."""
    out = {}
    for key, value in data.items():
        if value is not None:
            if lead:
                value = np.ascontiguousarray(value.transpose(_LAYOUT.get(key, tuple(range(value.ndim))[::-1])))
            else:
                value = value[0]
                if value.ndim > 1 and key != "R_target":
                    value = np.ascontiguousarray(value.transpose(_LAYOUT_ONE.get(key, tuple(range(value.ndim))[::-1])))
        out[key] = value
    return out


def check_solvable(setup, counts, lead):
    """Raise a ValueError naming the first problem whose features and prior rows (``prepare``'s
    counts) give fewer equations than the fit has unknowns."""
    used_points, used_lines, stabilised = counts
    equations = 2 * (used_points + used_lines)
    short = equations + stabilised < setup.n_params
    if short.any():
        b = int(np.argmax(short))
        at = f"problem {b}: " if lead else ""
        raise ValueError(
            f"{at}{int(used_points[b])} points and {int(used_lines[b])} lines give {int(equations[b])} equations "
            f"and the prior {int(stabilised[b])} for {setup.n_params} unknowns "
            f"({', '.join(parameter_names(setup.projection, setup.n_params == 7))}): add features or a prior"
        )
