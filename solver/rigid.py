"""Rigid fit of one part (a bone): Lowe's projection-parameter fit from point and line matches.

The seed paper (Lao & Pan 1999, sections 1.1, 1.2, 2.1) applies Lowe's Newton iteration: the
correction ``h`` of the pose parameters solves ``J h = -r`` in the least-squares sense, the pose
moves by ``h``, repeat. Here the iteration is Levenberg-Marquardt with Lowe's 1991 stabilisation
(``lsq``), optionally robust (iteratively reweighted).

Parameters and their order (``FitResult.parameters``, the covariance's axes):

- ``projection="perspective"`` (default): exact pinhole, ``u = f (x + tx) / (z + tz) + cx`` with
  ``(x, y, z) = R p``. Parameters ``(tx, ty, tz, phi_x, phi_y, phi_z[, f])``.
- ``projection="paper"``: the paper's Eq. 3-4, ``u = f x / (z + Dz) + Dx``, with Table 2's
  derivatives (which are exact for this model). Parameters ``(Dx, Dy, Dz, phi_x, phi_y, phi_z[, f])``;
  ``Dx, Dy`` in pixels (they include the principal point). The result is converted to a pinhole
  pose with the same ``R`` and ``t = ((Dx - cx) Dz / f, (Dy - cy) Dz / f, Dz)``: the pinhole pose
  that puts the model origin where the paper model puts it (image position and depth). The two
  models agree exactly only for points at the origin's depth (``z = 0``) or on the optical axis;
  elsewhere the paper model shifts a point by ``f tx z / (Dz (z + Dz))`` pixels, and the fitted
  rotation absorbs that (``tests/solver/test_rigid.py`` measures the bias on off-axis parts).

``phi`` are small rotations about the camera axes through the model origin, applied as
``R <- rotation_from_vector(phi) @ R`` (the paper's Table 1), so ``d (R p) / d phi = -skew(R p)``.

Residuals (pixels, predicted minus measured), in this order: each point's ``(du, dv)``, then for
each line the signed distances of the image segment's two endpoints from the infinite line through
the projected model segment (normal form, differentiated exactly through the normal), so an image
segment may be any visible stretch of the model segment.

The iteration: Levenberg-Marquardt (``lsq``) with lambda starting at 1e-3, divided by ten after
an accepted step and multiplied by ten after a rejected one. It stops, "converged", when a lightly
damped step falls below 1e-10 (relative) or promises less than 1e-10 of the objective; "diverged"
when no step lowers the objective (lambda above 1e10), when the part runs off beyond 1000 times its
starting distance, or when the start already puts it behind the camera; "ill_conditioned" when the
features leave a combination of parameters free (condition number of the Jacobi-scaled normal
matrix above 1e12; the covariance is then inf); "max_iterations" otherwise.
"""
from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import numpy as np

from . import lsq
from .blas import single_threaded
from .geometry import (
    Camera, Pose, _line_distances, _rotation_entries, rotation_from_vector, vector_from_rotation,
)
from .validation import as_finite_array

__all__ = [
    "PROJECTIONS",
    "STATUSES",
    "DEFAULT_ROBUST_SCALE_PX",
    "PosePrior",
    "FitResult",
    "BatchFitResult",
    "fit_pose",
    "fit_pose_batch",
    "feature_residuals",
]

PROJECTIONS = ("perspective", "paper")
STATUSES = ("converged", "max_iterations", "diverged", "ill_conditioned")
_CONVERGED, _MAX_ITERATIONS, _DIVERGED, _ILL_CONDITIONED, _BAD_START, _RAN_AWAY = range(6)
# A start behind the camera and a part running off to infinity are "diverged" with their own messages.
_STATUS_NAMES = STATUSES + ("diverged", "diverged")

# Tukey's biweight at 4.685 and Huber at 1.345 noise sigmas are 95 % efficient on Gaussian noise;
# a bare kind assumes 1 px image noise.
DEFAULT_ROBUST_SCALE_PX = {"huber": 1.345, "tukey": 4.685}

# A step below this (radians; translation relative to the part's distance; focal relative) ends
# the iteration: noise-free fits then land within ~1e-12 of the truth.
_STEP_TOLERANCE = 1e-10
# A lightly damped step that promises less than this relative decrease of the objective ends the
# fit without being taken: the pose is then within sqrt(tolerance * degrees of freedom) standard
# deviations of the minimum (3e-3 for 8 points), far below the noise. Noisy points get there in
# three or four steps from 15 degrees off (the steps' decreases fall about a thousandfold each);
# noise-free fits, whose every step promises about the whole objective, stop on the step size.
_DECREASE_TOLERANCE = 1e-6
# A part whose depth grows past this many times its starting distance has run off to infinity
# (features that a vanishing part fits best, such as image points that coincide).
_RUNAWAY = 1e3


@dataclass(frozen=True)
class PosePrior:
    """Lowe's stabilisation (1991, section 5): pull each pose parameter towards a target.

    sigma_rotation_rad: scalar or (3,), about the camera x, y, z axes; sigma_translation: scalar
    or (3,), model units along camera x, y, z; sigma_focal_px: scalar (only with solve_focal).
    ``np.inf`` (the default) leaves a parameter free. Targets ``rotation`` (3, 3), ``translation``
    (3,) and ``focal_px`` default to the initial pose and the camera's focal length (pass the
    previous frame's pose as the initial pose to stabilise towards it). With ``fit_pose_batch``
    every field may carry the leading batch axis.

    A stabilisation row weighted ``1 / sigma`` counts against image residuals of unit weight per
    pixel: ``sigma_translation=0.01`` makes one centimetre of translation (model in metres) cost
    as much as a 1 px residual. The rotation rows use the rotation vector of
    ``R @ rotation.T`` (camera axes), whose gradient is exact for an isotropic sigma. With
    ``projection="paper"`` the translation rows act on ``t`` converted from ``(Dx, Dy, Dz)`` as the
    module docstring says, with exact derivatives. Each finite sigma counts as one equation, so a
    part is solvable from fewer image equations than unknowns.
    """

    sigma_rotation_rad: object = np.inf
    sigma_translation: object = np.inf
    sigma_focal_px: object = np.inf
    rotation: object = None
    translation: object = None
    focal_px: object = None


@dataclass(frozen=True)
class FitResult:
    """The outcome of ``fit_pose``.

    pose: the fitted model -> camera Pose; camera: the input camera, with the refined focal length
    when solve_focal; status: one of STATUSES, explained in message; iterations: linear solves
    (accepted and rejected steps); rms_px: root mean square residual over the features, weighted
    by the feature weights (outliers included); residuals_px: (2N + 2M,) in the module's order;
    covariance: (P, P) over ``parameters``, ``inv(J^T W J / s^2 + prior)`` with ``s^2`` the
    weighted residual variance (1 px^2 when there are no more equations than unknowns), all inf
    when the features do not determine the pose; condition_number: 1-norm condition number of the
    Jacobi-scaled normal matrix at the solution. When the initial pose already puts the part
    behind the camera, status is "diverged", the pose is the initial one and residuals, rms and
    condition number are NaN.
    """

    pose: Pose
    camera: Camera
    status: str
    message: str
    iterations: int
    rms_px: float
    residuals_px: np.ndarray
    covariance: np.ndarray
    condition_number: float
    projection: str
    n_points: int

    @property
    def point_residuals_px(self) -> np.ndarray:
        """(N, 2) predicted minus measured image points."""
        return self.residuals_px[: 2 * self.n_points].reshape(-1, 2)

    @property
    def line_residuals_px(self) -> np.ndarray:
        """(M, 2) signed distances of each image segment's endpoints from its projected model line."""
        return self.residuals_px[2 * self.n_points :].reshape(-1, 2)

    @property
    def parameters(self) -> tuple:
        return _parameter_names(self.projection, self.covariance.shape[-1] == 7)


@dataclass(frozen=True)
class BatchFitResult:
    """The outcome of ``fit_pose_batch``: FitResult's fields with a leading batch axis B.

    pose: Pose with R (B, 3, 3), t (B, 3); focal_px: (B,); status: (B,) strings; iterations,
    rms_px, condition_number: (B,); residuals_px: (B, 2N + 2M), zero for masked features;
    covariance: (B, P, P). ``result[i]`` is problem i as a FitResult, ``result.messages`` the
    messages (formatted on demand, so a large batch pays nothing for them).
    """

    pose: Pose
    camera: Camera
    focal_px: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    rms_px: np.ndarray
    residuals_px: np.ndarray
    covariance: np.ndarray
    condition_number: np.ndarray
    projection: str
    n_points: int
    _codes: np.ndarray
    _behind: np.ndarray

    def __len__(self) -> int:
        return len(self.status)

    @property
    def messages(self) -> list:
        return [self._message(i) for i in range(len(self))]

    def _message(self, i: int) -> str:
        return _message(
            int(self._codes[i]), int(self.iterations[i]), float(self.rms_px[i]), float(self.condition_number[i]), self._behind[i]
        )

    def __getitem__(self, i: int) -> FitResult:
        return FitResult(
            pose=Pose(self.pose.R[i], self.pose.t[i]),
            camera=self.camera.with_focal(self.focal_px[i]) if self.covariance.shape[-1] == 7 else self.camera,
            status=str(self.status[i]),
            message=self._message(i),
            iterations=int(self.iterations[i]),
            rms_px=float(self.rms_px[i]),
            residuals_px=self.residuals_px[i],
            covariance=self.covariance[i],
            condition_number=float(self.condition_number[i]),
            projection=self.projection,
            n_points=self.n_points,
        )

    @property
    def parameters(self) -> tuple:
        return _parameter_names(self.projection, self.covariance.shape[-1] == 7)


def _parameter_names(projection: str, with_focal: bool) -> tuple:
    position = ("tx", "ty", "tz") if projection == "perspective" else ("Dx", "Dy", "Dz")
    return position + ("phi_x", "phi_y", "phi_z") + (("focal_px",) if with_focal else ())


def _message(code, iterations, rms, cond, behind) -> str:
    if code == _BAD_START:
        count, total = behind
        if count:
            return (
                f"the initial pose puts {count} of {total} model points (points and segment endpoints) behind the "
                "camera (depth <= 0): give an initial pose with the whole part in front of the camera"
            )
        return (
            "at the initial pose a model segment projects to a single point (it points at the camera) or the "
            "focal length is not positive: give another initial pose"
        )
    if code == _ILL_CONDITIONED:
        return (
            f"the features do not determine the pose: condition number {cond:.3g} > {lsq.ILL_CONDITIONED:.0e} "
            "(points or lines nearly collinear, or focal length from a shallow part); add features or a prior"
        )
    fit = f"rms {rms:.3g} px, condition number {cond:.3g}"
    if code == _CONVERGED:
        return f"converged in {iterations} iterations, {fit}"
    if code == _MAX_ITERATIONS:
        return f"stopped after {iterations} iterations before the step fell below {_STEP_TOLERANCE:g}, {fit}"
    if code == _RAN_AWAY:
        return (
            f"the part ran off to more than {_RUNAWAY:g} times its starting distance after {iterations} iterations, "
            f"{fit}: the features fit a vanishing part best; check the correspondences or the initial pose"
        )
    return (
        f"no step lowers the error any more (damping above {lsq.LAMBDA_MAX:.0e}) after {iterations} iterations, "
        f"{fit}: the initial pose is probably too far off"
    )


@dataclass(frozen=True)
class _Setup:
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


def _parse_robust(robust):
    if robust is None:
        return None, 1.0
    kind, scale = (robust, DEFAULT_ROBUST_SCALE_PX.get(robust)) if isinstance(robust, str) else tuple(robust)
    if kind not in ("huber", "tukey"):
        raise ValueError(f"robust must be None, 'huber', 'tukey' or (kind, scale_px), got {robust!r}")
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"robust scale must be a positive number of pixels, got {scale!r}")
    return kind, scale


def _robust_weights(setup, r, scale):
    """IRLS weights (K, ...) at each problem's current threshold, None for plain least squares."""
    return None if setup.robust is None else lsq.robust_weights(r, setup.robust, scale)


def _robust_rho(setup, r, scale):
    return 0.5 * r * r if setup.robust is None else lsq.robust_cost(r, setup.robust, scale)


# Tukey's threshold at 4.685 noise sigmas, the sigma estimated as 1.4826 median |r| (the MAD of
# Gaussian residuals): a start many pixels off sees its inliers inside the threshold.
_TUKEY_SPREAD = 4.685 * 1.4826
# A graduated threshold that shrank by less than this between two converged fits stops shrinking.
_SHRINK = 0.95


def _starting_threshold(setup, data, r):
    """Robust threshold per problem at the start of a fit, and whether it is the final one.

    Huber is convex enough to start at its own scale. Tukey gives zero weight beyond its
    threshold, so from a start many pixels off it would ignore every feature: it starts at a
    threshold read from the residuals themselves and shrinks it, fit after fit, to its scale.
    """
    if setup.robust != "tukey":
        return np.full(r.shape[1:], setup.robust_scale), np.ones(r.shape[1:], dtype=bool)
    return _graduate(setup, data, r, np.full(r.shape[1:], np.inf))


def _graduate(setup, data, r, threshold):
    """The next Tukey threshold after a converged fit at ``threshold``, and whether it is final."""
    spread = np.abs(r)
    if setup.has_mask:
        spread = np.where(data["mask"], spread, np.nan)
    with np.errstate(invalid="ignore"):
        adaptive = _TUKEY_SPREAD * (np.nanmedian(spread, axis=0) if setup.has_mask else np.median(spread, axis=0))
    final = (adaptive <= setup.robust_scale) | ~(adaptive < _SHRINK * threshold)
    return np.where(final, setup.robust_scale, adaptive), final


def _column(v, ndim):
    """A (C,) vector shaped (C, 1, ...) to broadcast against (C, ...) arrays of ``ndim`` axes."""
    return v.reshape(v.shape + (1,) * (ndim - 1))


def _translation_from_paper(D, f, principal):
    """Paper parameters D (3, ...) -> pinhole t (3, ...) (module docstring) and d t / d (D, f) (3, 4, ...)."""
    Dz = D[2]
    offset = D[:2] - _column(principal, D.ndim)
    t = np.concatenate([offset * (Dz / f), Dz[None]])
    jac = np.zeros((3, 4) + D.shape[1:])
    jac[0, 0] = jac[1, 1] = Dz / f
    jac[:2, 2] = offset / f
    jac[2, 2] = 1.0
    jac[:2, 3] = -offset * (Dz / (f * f))
    return t, jac


def _paper_from_translation(t, f, principal):
    with np.errstate(divide="ignore", invalid="ignore"):
        uv0 = f[..., None] * t[..., :2] / t[..., 2:3] + principal
    return np.concatenate([uv0, t[..., 2:3]], axis=-1)


# Layout of every array in the iteration ("structure of arrays"): components and features first,
# problems last, e.g. model points (3, N'), Jacobian (P, K), normal matrix (P, P) for one problem
# and (3, N', B), (P, K, B), (P, P, B) for B problems. Each quantity is then one numpy operation
# on a whole array whatever the batch, the batch runs along the contiguous axis, and one problem
# is simply the layout with no batch axis. Residual rows: every point's du, then every point's
# dv, then each line's two endpoint distances; ``_Setup.order`` restores the public order.


def _rotate(R, X):
    """R (3, 3, ...) applied to X (3, N, ...): (3, N, ...)."""
    if R.ndim == 2:
        return R @ X
    # One pass without temporaries (the broadcast products are three times slower at B = 2000).
    return np.einsum("ij...,jn...->in...", R, X)


def _compose(A, R):
    """Matrix product A @ R of (3, 3, ...) stacks."""
    if R.ndim == 2:
        return A @ R
    return np.einsum("ij...,jk...->ik...", A, R)


def _project(setup, data, R, p, f):
    """Image points uv (2, N', ...), d uv / d (position, phi[, f]) G (P, 2, N', ...), depths (N', ...).

    ``d uv / d X_cam = (f / z) [[1, 0, -x/z], [0, 1, -y/z]]`` times ``d X_cam / d (position, phi)
    = [I | -skew(R p)]`` (the paper's Table 1; for the paper model du/dDx = 1, Table 2). Every
    entry of G is one of the factors ``s = (a x, a y, a)`` (``a = f / z``, ``x, y`` the normalised
    image point) or of their products with ``R p``, or a sum of two of them: one product of a
    constant matrix (``_G_FROM_FACTORS``) with the stacked factors gives all of G, in a handful of
    numpy calls for one problem or many.
    """
    perspective = setup.projection == "perspective"
    Y = _rotate(R, data["X"])
    if perspective:
        X_cam = Y + p[:, None]
        depth = X_cam[2]
        xy = X_cam[:2]
    else:
        # The paper model moves the depth by Dz but shifts the image by Dx, Dy (Eq. 4).
        depth = Y[2] + p[2]
        xy = Y[:2]
    inv_depth = 1.0 / depth
    xy = xy * inv_depth
    a = f * inv_depth
    shape = xy.shape[1:]
    factors = np.empty((12,) + shape)
    np.multiply(a, xy, out=factors[:2])
    factors[2] = a
    np.multiply(factors[:3, None], Y[None], out=factors[3:].reshape((3, 3) + shape))
    if R.ndim == 2:
        # One problem: one matrix product.
        G = (_G_FROM_FACTORS @ factors).reshape((6, 2) + shape)
        if setup.n_params == 7:
            G = np.concatenate([G, xy[None]])
    else:
        # Not matmul (BLAS spreads this thin product over threads, at several times the CPU
        # time): the same product over the nonzero coefficients, one numpy call per entry.
        G = np.empty((setup.n_params, 2) + shape)
        for out, terms in zip(G[:6].reshape((12,) + shape), _G_TERMS):
            if not terms:
                out[...] = 0.0
                continue
            np.multiply(factors[terms[0][0]], terms[0][1], out=out)
            if len(terms) == 2:
                column, sign = terms[1]
                (np.add if sign > 0.0 else np.subtract)(out, factors[column], out=out)
        if setup.n_params == 7:
            G[6] = xy
    if not perspective:
        G[0, 0] = G[1, 1] = 1.0
    uv = f * xy
    uv += setup.offset if perspective else p[:2, None]
    return uv, G, depth


def _g_from_factors():
    """(12, 12): rows G[k, c] (parameter k, image axis c) from the factors of ``_project``: s_0..2 =
    (a x, a y, a), then s_i Y_j at 3 + 3 i + j. Coefficients 0 and +-1, so G is exact."""
    ax, ay, a = 0, 1, 2
    s = lambda i, j: 3 + 3 * i + j  # noqa: E731
    X_, Y_, Z_ = 0, 1, 2
    rows = {
        (0, 0): {a: 1}, (1, 1): {a: 1},
        (2, 0): {ax: -1}, (2, 1): {ay: -1},
        (3, 0): {s(ax, Y_): -1}, (3, 1): {s(ay, Y_): -1, s(a, Z_): -1},
        (4, 0): {s(ax, X_): 1, s(a, Z_): 1}, (4, 1): {s(ay, X_): 1},
        (5, 0): {s(a, Y_): -1}, (5, 1): {s(a, X_): 1},
    }
    C = np.zeros((12, 12))
    for (k, c), terms in rows.items():
        for column, value in terms.items():
            C[2 * k + c, column] = value
    C.flags.writeable = False
    return C


_G_FROM_FACTORS = _g_from_factors()
# Each row's nonzero (column, coefficient) pairs, for the batch (coefficients are +-1).
_G_TERMS = tuple(tuple((int(i), float(row[i])) for i in np.flatnonzero(row)) for row in _G_FROM_FACTORS)


def _evaluate(setup, data, R, p, f):
    """Residuals (K, ...), Jacobian (P, K, ...) and whether the state is usable (...)."""
    n, m, P = setup.n_points, setup.n_lines, setup.n_params
    lead = R.shape[2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv, G, depth = _project(setup, data, R, p, f)
        if m:
            Ga, Gb = G[:, :, n::2, None], G[:, :, n + 1 :: 2, None]
            a, b, q = uv[:, n::2, None], uv[:, n + 1 :: 2, None], data["q"]
            dist, (dax, day), (dbx, dby) = _line_distances(a[0], a[1], b[0], b[1], q[0], q[1])
            Jl = (dax * Ga[:, 0] + day * Ga[:, 1] + dbx * Gb[:, 0] + dby * Gb[:, 1]).reshape((P, 2 * m) + lead)
            dist = dist.reshape((2 * m,) + lead)
            if n:
                r = np.concatenate([(uv[:, :n] - data["uv"]).reshape((2 * n,) + lead), dist])
                J = np.concatenate([G[:, :, :n].reshape((P, 2 * n) + lead), Jl], axis=1)
            else:
                r, J = dist, Jl
        else:
            r = (uv - data["uv"]).reshape((2 * n,) + lead)
            J = G.reshape((P, 2 * n) + lead)
    in_front = depth > 0.0
    if setup.has_mask:
        # Masked (padding) features may hold anything, even zero-length segments behind the camera.
        in_front |= ~data["point_mask"]
        r = np.where(data["mask"], r, 0.0)
        J = np.where(data["mask"], J, 0.0)
    valid = in_front.all(axis=0) & (f > 0.0) if lead else bool(in_front.all()) and f > 0.0
    if m:
        # A model segment seen end-on projects to a point: its line, and the distances, vanish.
        valid &= np.isfinite(r).all(axis=0)
    return r, J, valid


def _prior_terms(setup, data, R, p, f):
    """Stabilisation residuals (P, ...), current minus target, and their Jacobian (P, P, ...) or None."""
    Rt = data["R_target"]
    if R.ndim == 2:
        rotation = vector_from_rotation(R @ Rt.T)
    else:
        rotation = vector_from_rotation(np.einsum("ikb,jkb->bij", R, Rt)).T
    P = setup.n_params
    if setup.projection == "perspective":
        t, jac = p, None
    else:
        t, dt = _translation_from_paper(p, f, setup.principal)
        eye = np.eye(P).reshape((P, P) + (1,) * (R.ndim - 2))
        jac = np.broadcast_to(eye, (P, P) + R.shape[2:]).copy()
        jac[:3, :3] = dt[:, :3]
        if P == 7:
            jac[:3, 6] = dt[:, 3]
    parts = [t - data["t_target"], rotation]
    if P == 7:
        parts.append((f - data["f_target"])[None])
    return np.concatenate(parts), jac


def _objective(setup, data, r, threshold, prior_residual):
    if setup.robust is None and data["w"] is None:
        cost = 0.5 * _dot(r, r)
    else:
        rho = _robust_rho(setup, r, threshold)
        cost = (rho if data["w"] is None else rho * data["w"]).sum(axis=0)
    if setup.has_prior:
        cost = cost + 0.5 * _dot(data["precision"] * prior_residual, prior_residual)
    return cost


def _retract(R, p, f, h):
    if R.ndim == 2:
        R = rotation_from_vector(h[3:6]) @ R
    else:
        R = _compose(rotation_from_vector(h[3:6].T).transpose(1, 2, 0), R)
    return R, p + h[:3], (f + h[6] if len(h) == 7 else f)


def _stopping(g, h, inv_scale, cost, lam):
    """Whether the fit is done without taking step h: only while the damping is light (heavy
    damping shrinks every step), when the step is below _STEP_TOLERANCE or the decrease the
    Gauss-Newton model promises (-g.h / 2 for a lightly damped step) is below
    _DECREASE_TOLERANCE of the objective."""
    if h.ndim == 1:
        # One problem: plain floats (the same tests, without array round trips).
        if not lam <= lsq.LAMBDA_INITIAL:
            return False
        return float(np.abs(h * inv_scale).max()) <= _STEP_TOLERANCE or -0.5 * float(g @ h) <= _DECREASE_TOLERANCE * cost
    light = lam <= lsq.LAMBDA_INITIAL
    small = np.abs(h * inv_scale).max(axis=0) <= _STEP_TOLERANCE
    return light & (small | (-0.5 * _dot(g, h) <= _DECREASE_TOLERANCE * cost))


def _dot(a, b):
    """Dot product over the first axis: one call for one problem."""
    return a @ b if a.ndim == 1 else (a * b).sum(axis=0)


_STATE = ("R", "p", "f", "r", "J", "rp", "Jp", "threshold")


def _combined_weights(feature_w, robust_w):
    if feature_w is None:
        return robust_w
    return feature_w if robust_w is None else feature_w * robust_w


def _normal_equations(setup, data, J, r, threshold, rp, Jp, precision=None):
    """A, g of the (robustly reweighted, stabilised) normal equations, in the layout of J."""
    A, g = lsq._normal_equations_last(J, r, _combined_weights(data["w"], _robust_weights(setup, r, threshold)))
    if setup.has_prior:
        A, g = lsq._add_prior_last(A, g, data["precision"] if precision is None else precision, rp, Jp)
    return A, g


def _iterate(setup, data, R, p, f, max_iterations):
    """Levenberg-Marquardt over all problems at once (problems on the last axis); finished
    problems leave the working set.

    Returns the final state per problem (``_STATE`` keys, residuals and Jacobians included),
    iterations, status codes and, for starts behind the camera, (points behind, points) counts.
    """
    B = R.shape[-1]
    r, J, valid = _evaluate(setup, data, R, p, f)
    rp, Jp = _prior_terms(setup, data, R, p, f) if setup.has_prior else (None, None)
    work = dict(data, R=R, p=p, f=f, r=r, J=J, rp=rp, Jp=Jp)
    work["threshold"], work["final"] = _starting_threshold(setup, data, r)
    work["index"] = np.arange(B)
    work["lam"] = np.full(B, lsq.LAMBDA_INITIAL)
    work["cost"] = _objective(setup, work, r, work["threshold"], rp)
    out = {key: None if work[key] is None else work[key].copy() for key in _STATE}
    out["iterations"] = np.zeros(B, dtype=int)
    codes = np.where(valid, _MAX_ITERATIONS, _BAD_START)
    behind = np.zeros((B, 2), dtype=int)
    if not valid.all():
        X = data["X"]
        depth = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + p[2]
        used = data["point_mask"] if setup.has_mask else np.ones(depth.shape, dtype=bool)
        behind[:, 0] = np.sum((depth <= 0.0) & used, axis=0)
        behind[:, 1] = np.sum(used, axis=0)
        work = _take(work, valid)
    iteration = 0
    while iteration < max_iterations and len(work["index"]):
        iteration += 1
        R, p, f, r, lam = work["R"], work["p"], work["f"], work["r"], work["lam"]
        A, g = _normal_equations(setup, work, work["J"], r, work["threshold"], work["rp"], work["Jp"])
        h = lsq._solve_damped_last(A, g, lam)
        small = _stopping(g, h, work["inv_scale"], work["cost"], lam)
        converged = small
        diverged = ran_away = None
        if not small.all():
            R_t, p_t, f_t = _retract(R, p, f, h)
            r_t, J_t, valid_t = _evaluate(setup, work, R_t, p_t, f_t)
            rp_t, Jp_t = _prior_terms(setup, work, R_t, p_t, f_t) if setup.has_prior else (None, None)
            cost_t = _objective(setup, work, r_t, work["threshold"], rp_t)
            # Ties count as progress; an unusable trial (behind the camera, NaN) compares False.
            accept = valid_t & (cost_t <= work["cost"]) & ~small
            trial = {"R": R_t, "p": p_t, "f": f_t, "r": r_t, "J": J_t, "rp": rp_t, "Jp": Jp_t, "cost": cost_t}
            if accept.all():
                work.update((key, new) for key, new in trial.items() if new is not None)
                work["lam"] = lsq.lowered(lam)
            else:
                if accept.any():
                    for key, new in trial.items():
                        if new is not None:
                            work[key] = np.where(accept, new, work[key])
                work["lam"] = lsq.next_lambda(lam, accept)
                diverged = ~converged & (work["lam"] > lsq.LAMBDA_MAX)
            ran_away = accept & ~converged & (np.abs(work["p"][2]) * work["inv_scale"][2] > _RUNAWAY)
            if ran_away.any():
                diverged = ran_away if diverged is None else diverged | ran_away
            else:
                ran_away = None
        all_converged = converged.all()
        regraduate = converged & ~work["final"]
        if regraduate.any():
            threshold, final = _graduate(setup, work, work["r"], work["threshold"])
            work["threshold"] = np.where(regraduate, threshold, work["threshold"])
            work["final"] = work["final"] | (regraduate & final)
            work["lam"] = np.where(regraduate, lsq.LAMBDA_INITIAL, work["lam"])
            work["cost"] = _objective(setup, work, work["r"], work["threshold"], work["rp"])
            converged = converged & ~regraduate
            all_converged = converged.all()
        if all_converged:
            codes[work["index"]] = _CONVERGED
            break
        done = converged if diverged is None else converged | diverged
        if done.any():
            _store(out, work, done, iteration)
            code = np.where(converged, _CONVERGED, _DIVERGED if ran_away is None else np.where(ran_away, _RAN_AWAY, _DIVERGED))
            codes[work["index"][done]] = code[done]
            work = _take(work, ~done)
    _store(out, work, np.ones(len(work["index"]), dtype=bool), iteration)
    return out, codes, behind


def _iterate_single(setup, data, R, p, f, max_iterations):
    """``_iterate`` for one problem (no batch axis), in plain control flow: the lean path of
    ``fit_pose`` and the reference that ``fit_pose_batch`` must reproduce. Returns the same
    values as ``_iterate``, for the one problem."""
    r, J, valid = _evaluate(setup, data, R, p, f)
    rp, Jp = _prior_terms(setup, data, R, p, f) if setup.has_prior else (None, None)
    threshold, final = _starting_threshold(setup, data, r)
    threshold, final = float(threshold), bool(final)
    code, iteration = (_MAX_ITERATIONS if valid else _BAD_START), 0
    inv_scale = data["inv_scale"]
    if valid:
        cost = float(_objective(setup, data, r, threshold, rp))
        lam = lsq.LAMBDA_INITIAL
        while iteration < max_iterations:
            iteration += 1
            A, g = _normal_equations(setup, data, J, r, threshold, rp, Jp)
            h = lsq._solve_damped_last(A, g, lam)
            small = _stopping(g, h, inv_scale, cost, lam)
            if not small:
                R_t, p_t, f_t = _retract(R, p, f, h)
                r_t, J_t, valid_t = _evaluate(setup, data, R_t, p_t, f_t)
                rp_t, Jp_t = _prior_terms(setup, data, R_t, p_t, f_t) if setup.has_prior else (None, None)
                cost_t = float(_objective(setup, data, r_t, threshold, rp_t)) if valid_t else np.inf
                if valid_t and cost_t <= cost:
                    R, p, f, r, J, rp, Jp, cost = R_t, p_t, f_t, r_t, J_t, rp_t, Jp_t, cost_t
                    lam = lsq.lowered(lam)
                    if abs(p[2]) * inv_scale[2] > _RUNAWAY:
                        code = _RAN_AWAY
                        break
                else:
                    lam = lsq.raised(lam)
                    if lam > lsq.LAMBDA_MAX:
                        code = _DIVERGED
                        break
            if small:
                if final:
                    code = _CONVERGED
                    break
                threshold, final = _graduate(setup, data, r, threshold)
                threshold, final = float(threshold), bool(final)
                lam = lsq.LAMBDA_INITIAL
                cost = float(_objective(setup, data, r, threshold, rp))
    state = {"R": R, "p": p, "f": f, "r": r, "J": J, "rp": rp, "Jp": Jp, "threshold": threshold, "iterations": iteration}
    behind = (0, 0)
    if not valid:
        used = data["point_mask"] if setup.has_mask else np.ones(data["X"].shape[1], dtype=bool)
        behind = int(((R[2] @ data["X"] + p[2] <= 0.0) & used).sum()), int(used.sum())
    return state, np.array(code), behind


def _store(out, work, which, iteration):
    index = work["index"][which]
    for key in _STATE:
        if out[key] is not None:
            out[key][..., index] = work[key][..., which]
    out["iterations"][index] = iteration


def _take(work, keep):
    return {key: None if value is None else value[..., keep] for key, value in work.items()}


def _finish(setup, data, state, codes, behind):
    """Conditioning and covariance at the solution, the statuses they imply, the result (still in
    the iteration's layout; ``_public`` converts it)."""
    R, p, f, r, J = state["R"], state["p"], state["f"], state["r"], state["J"]
    P = setup.n_params
    bad_start = codes == _BAD_START
    if bad_start.any():
        # Nothing was fitted: keep the numbers of a start behind the camera out of the arithmetic.
        r = np.where(bad_start, 0.0, r)
        J = np.where(bad_start, 1.0, J)
    w = data["w"]
    weights = _combined_weights(w, _robust_weights(setup, r, state["threshold"]))
    A, g = lsq._normal_equations_last(J, r, weights)
    if weights is None:
        squares, equations = _dot(r, r), r.shape[0]
    else:
        squares, equations = _dot(weights * r, r), (weights > 0.0).sum(axis=0)
    dof = equations - P
    one = r.ndim == 1
    if one:
        variance = float(squares) / int(dof) if dof > 0 else 1.0
    else:
        variance = np.where(dof > 0, squares / np.maximum(dof, 1), 1.0)
    # inv(A / s^2 + prior) = s^2 inv(A + s^2 prior), which stays finite for a noise-free fit (s = 0).
    if setup.has_prior:
        A, _ = lsq._add_prior_last(A, g, data["precision"] * variance, state["rp"], state["Jp"])
    inverse, cond = lsq._scaled_inverse_last(A)
    # A fit that ran off or stalled says so; ill-conditioning there is a consequence, not the cause.
    if one:
        determined = cond <= lsq.ILL_CONDITIONED
        covariance = variance * inverse if determined else np.full((P, P), np.inf)
        if not determined and int(codes) in (_CONVERGED, _MAX_ITERATIONS):
            codes = np.array(_ILL_CONDITIONED)
    else:
        determined = cond <= lsq.ILL_CONDITIONED
        with np.errstate(invalid="ignore"):
            covariance = np.where(determined, variance * inverse, np.inf)
        codes = np.where(((codes == _CONVERGED) | (codes == _MAX_ITERATIONS)) & ~determined, _ILL_CONDITIONED, codes)
    rms = np.sqrt(_dot(r, r) / r.shape[0] if w is None else _dot(w * r, r) / w.sum(axis=0))
    t = p if setup.projection == "perspective" else _translation_from_paper(p, f, setup.principal)[0]
    if bad_start.any():
        r = np.where(bad_start, np.nan, r)
        rms = np.where(bad_start, np.nan, rms)
        cond = np.where(bad_start, np.nan, cond)
        t = np.where(bad_start, data["t0"], t)
    return {
        "R": R, "t": t, "f": f, "codes": codes, "iterations": state["iterations"], "rms": rms, "r": r,
        "covariance": covariance, "cond": cond, "behind": behind,
    }


def _public(setup, out):
    """``_finish``'s result in the public layout: the batch axis first, residuals in feature order."""
    r = out["r"][setup.order]
    if np.ndim(out["f"]):
        out = dict(out, R=out["R"].transpose(2, 0, 1), t=out["t"].T, r=r.T, covariance=out["covariance"].transpose(2, 0, 1))
    else:
        out = dict(out, r=r)
    return out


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


def _sigmas(name, value, B, n, lead):
    shape = (B, n)
    try:
        s = np.broadcast_to(np.asarray(value, dtype=float), shape)
    except ValueError:
        expected = f"a scalar, ({n},) or (B, {n})" if lead else f"a scalar or ({n},)"
        raise ValueError(f"prior {name} must be {expected}, got shape {np.shape(value)}") from None
    if np.any(np.isnan(s)) or np.any(s <= 0.0):
        raise ValueError(f"prior {name} must be positive (np.inf for a free parameter), got {value!r}")
    return s


def _prior_arrays(prior, B, n_params, R0, t0, f0, lead):
    if not isinstance(prior, PosePrior):
        raise ValueError(f"prior must be a PosePrior or None, got {type(prior).__name__}")
    parts = [
        _sigmas("sigma_translation", prior.sigma_translation, B, 3, lead),
        _sigmas("sigma_rotation_rad", prior.sigma_rotation_rad, B, 3, lead),
    ]
    focal_sigma = _sigmas("sigma_focal_px", prior.sigma_focal_px, B, 1, lead)
    if n_params == 7:
        parts.append(focal_sigma)
    elif np.any(np.isfinite(focal_sigma)):
        raise ValueError("prior sigma_focal_px needs solve_focal=True (the focal length is fixed otherwise)")
    precision = 1.0 / np.concatenate(parts, axis=-1) ** 2

    def target(name, value, default, shape):
        if value is None:
            return default
        arr = np.asarray(value, dtype=float)
        if arr.shape == shape:
            arr = np.broadcast_to(arr, (B,) + shape)
        elif not lead:
            as_finite_array(f"prior {name}", arr, shape)
        return as_finite_array(f"prior {name}", arr, (B,) + shape)

    R_target = target("rotation", prior.rotation, R0, (3, 3))
    if np.max(np.abs(R_target @ np.swapaxes(R_target, -1, -2) - np.eye(3))) > 1e-6 or np.any(np.linalg.det(R_target) <= 0.0):
        raise ValueError("prior rotation must be a rotation matrix (orthonormal, determinant +1)")
    return {
        "precision": precision,
        "R_target": R_target,
        "t_target": target("translation", prior.translation, t0, (3,)),
        "f_target": target("focal_px", prior.focal_px, f0, ()),
    }


def _prepare(camera, pose, points, lines, weights, projection, solve_focal, prior, robust, lead):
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
    prior_data = None if prior is None else _prior_arrays(prior, B, n_params, R0, t0, f0, lead)
    point_used = None if point_w is None else point_w > 0.0
    line_used = None if line_w is None else line_w > 0.0
    stabilised = np.zeros(B, dtype=int) if prior_data is None else (prior_data["precision"] > 0.0).sum(axis=-1)
    counts = tuple(
        np.full(B, n) if used is None else used.sum(axis=-1) for used, n in ((point_used, n_points), (line_used, n_lines))
    ) + (stabilised,)
    robust_kind, robust_scale = _parse_robust(robust)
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
        p0 = _paper_from_translation(t0, f0, camera.principal)
        scale[:, 0] = scale[:, 1] = f0
        scale[:, 2] = distance
    if solve_focal:
        scale[:, 6] = f0
    data["inv_scale"] = 1.0 / np.maximum(scale, 1e-300)
    return setup, _layout(data, lead), R0, p0, f0, counts


@functools.lru_cache(maxsize=256)
def _setup(projection, principal_px, n_points, n_lines, n_params, robust_kind, robust_scale, has_prior, has_mask, batch_axes):
    """The ``_Setup`` of these settings, built once (its arrays are read-only)."""
    principal = np.array(principal_px, dtype=float)
    principal.flags.writeable = False
    return _Setup(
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


def _fit(camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, lead):
    """Validate once, fit every problem, return the setup and the per-problem arrays of ``_finish``."""
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations!r}")
    setup, data, R0, p0, f0, (used_points, used_lines, stabilised) = _prepare(
        camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, lead
    )
    equations = 2 * (used_points + used_lines)
    short = equations + stabilised < setup.n_params
    if short.any():
        b = int(np.argmax(short))
        at = f"problem {b}: " if lead else ""
        raise ValueError(
            f"{at}{int(used_points[b])} points and {int(used_lines[b])} lines give {int(equations[b])} equations "
            f"and the prior {int(stabilised[b])} for {setup.n_params} unknowns "
            f"({', '.join(_parameter_names(projection, solve_focal))}): add features or a prior"
        )
    if lead:
        state, codes, behind = _iterate(setup, data, R0.transpose(1, 2, 0).copy(), p0.T.copy(), f0, int(max_iterations))
    else:
        state, codes, behind = _iterate_single(setup, data, R0[0], p0[0], f0[0], int(max_iterations))
    return setup, _public(setup, _finish(setup, data, state, codes, behind))


def feature_residuals(camera, pose, points=None, lines=None, projection="perspective", solve_focal=False, weights=None):
    """What the fit minimises, at a given pose: residuals (K,) in pixels and their Jacobian (K, P).

    Arguments as ``fit_pose`` (a Pose with a leading batch axis B gives (B, K) and (B, K, P), with
    features shaped as for ``fit_pose_batch``). Rows in the module docstring's order, columns over
    ``FitResult.parameters``, derivatives with respect to the corrections the fit applies. Masked
    (zero-weight) features give zero rows. For checks, diagnostics and plots.
    """
    lead = (None,) if np.ndim(getattr(pose, "R", None)) == 3 else ()
    setup, data, R0, p0, f0, _ = _prepare(camera, pose, points, lines, weights, projection, solve_focal, None, None, lead)
    if lead:
        r, J, _ = _evaluate(setup, data, R0.transpose(1, 2, 0), p0.T, f0)
        return r[setup.order].T, J[:, setup.order].transpose(2, 1, 0)
    r, J, _ = _evaluate(setup, data, R0[0], p0[0], f0[0])
    return r[setup.order], J[:, setup.order].T


# The common case of fit_pose: perspective, points only, fixed focal length, no prior, no robust
# loss, no weights. The same iteration as ``_iterate_single`` (and the same arithmetic up to
# roundoff) in fewer numpy calls: one problem is a few small arrays, so the time is per-call
# overhead, and the 6 x 6 algebra runs on Python floats.


def _plain_points(points, pose, max_iterations):
    """(X (N, 3), uv (N, 2)) ready for ``_fit_plain``, or None to take the general path (which
    also raises any ValueError)."""
    if type(points) is not tuple or len(points) != 2 or type(max_iterations) is not int or max_iterations < 1:
        return None
    X, uv = points
    if type(X) is not np.ndarray or type(uv) is not np.ndarray or X.dtype != np.float64 or uv.dtype != np.float64:
        return None
    if X.ndim != 2 or uv.ndim != 2 or X.shape[1] != 3 or uv.shape[1] != 2 or len(X) != len(uv) or len(X) < 3:
        return None
    if pose.R.ndim != 2:
        return None
    return X, uv


def _rotated(x, y, z, R):
    """rotation_from_vector((x, y, z)) @ R on floats, R and the result row by row (9 floats): a
    single fit's step."""
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = _rotation_entries(x, y, z)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    return [
        k00 * r00 + k01 * r10 + k02 * r20, k00 * r01 + k01 * r11 + k02 * r21, k00 * r02 + k01 * r12 + k02 * r22,
        k10 * r00 + k11 * r10 + k12 * r20, k10 * r01 + k11 * r11 + k12 * r21, k10 * r02 + k11 * r12 + k12 * r22,
        k20 * r00 + k21 * r10 + k22 * r20, k20 * r01 + k21 * r11 + k22 * r21, k20 * r02 + k21 * r12 + k22 * r22,
    ]


def _fit_plain(camera, pose, X, uv, max_iterations):
    """``fit_pose`` on plain points (``_plain_points``), or None when one is not finite (the
    general path then raises the ValueError)."""
    n = len(X)
    f = camera.focal_px
    Xm = np.ascontiguousarray(X.T)
    # Residual = f * xy + (principal - uv), rows (du of every point, dv of every point).
    offset = (np.array(camera.principal_px).reshape(2, 1) - uv.T).ravel()
    extent = float(np.abs(X).max())
    # NaN and infinity carry through both (a sum of huge finite values may overflow: the general path then takes them).
    if not (math.isfinite(extent) and math.isfinite(float(offset.sum()))):
        return None
    R, t = pose.R, pose.t
    distance = max(math.sqrt(float(t @ t)), extent)
    inv_distance = 1.0 / max(distance, 1e-300)
    factors = np.empty((12, n))
    camera_points = np.empty((3, n))
    # [J; r] (7, 2N) of the working state and of a trial, swapped when a step is taken: their
    # one product [J; r] [J; r]^T holds A = J J^T, g = J r and r.r.
    stacks = [np.empty((7, 2 * n)), np.empty((7, 2 * n))]
    # Views made once: on arrays this small each one costs about as much as the arithmetic.
    a_xy, a_row, a_Y, a_three = factors[:2], factors[2], factors[3:].reshape(3, 3, n), factors[:3, None]
    depth, image = camera_points[2], camera_points[:2]
    rows_of = {id(E): (E[:6].reshape(12, n), E[6], E[6].reshape(2, n)) for E in stacks}
    minimum = np.minimum.reduce

    def evaluate(R, t, E):
        jacobian, r, r_uv = rows_of[id(E)]
        Y = R @ Xm
        np.add(Y, t.reshape(3, 1), out=camera_points)
        if not minimum(depth) > 0.0:
            return None
        inv_depth = 1.0 / depth
        xy = image * inv_depth
        np.multiply(xy, f, out=r_uv)
        r += offset
        a = f * inv_depth
        np.multiply(a, xy, out=a_xy)
        a_row[:] = a
        np.multiply(a_three, Y[None], out=a_Y)
        np.matmul(_G_FROM_FACTORS, factors, out=jacobian)
        return E @ E.T

    M = evaluate(R, t, stacks[0])
    current = 0
    code, iteration = _MAX_ITERATIONS, 0
    if M is None:
        code = _BAD_START
    else:
        rows = M.tolist()
        cost = 0.5 * rows[6][6]
        lam = lsq.LAMBDA_INITIAL
        solve = lsq._SOLVE_DAMPED_AUGMENTED[6]
        # The pose as floats too: a step's rotation and translation are a few float products.
        Rf, tf = R.ravel().tolist(), t.tolist()
        while iteration < max_iterations:
            iteration += 1
            try:
                h = solve(rows, lam)
            except ZeroDivisionError:
                h = lsq.solve_damped(M[:6, :6], M[:6, 6], lam).tolist()
            h0, h1, h2, h3, h4, h5 = h
            # _stopping's tests on floats.
            small = lam <= lsq.LAMBDA_INITIAL and (
                max(abs(h0) * inv_distance, abs(h1) * inv_distance, abs(h2) * inv_distance, abs(h3), abs(h4), abs(h5)) <= _STEP_TOLERANCE
                or -0.5 * (rows[0][6] * h0 + rows[1][6] * h1 + rows[2][6] * h2 + rows[3][6] * h3 + rows[4][6] * h4 + rows[5][6] * h5)
                <= _DECREASE_TOLERANCE * cost
            )
            if not small:
                Rf_t = _rotated(h3, h4, h5, Rf)
                tf_t = [tf[0] + h0, tf[1] + h1, tf[2] + h2]
                R_t, t_t = np.array(Rf_t).reshape(3, 3), np.array(tf_t)
                M_t = evaluate(R_t, t_t, stacks[1 - current])
                rows_t = None if M_t is None else M_t.tolist()
                cost_t = np.inf if M_t is None else 0.5 * rows_t[6][6]
                if M_t is not None and cost_t <= cost:
                    R, t, cost, M, rows, Rf, tf = R_t, t_t, cost_t, M_t, rows_t, Rf_t, tf_t
                    current = 1 - current
                    lam = lsq.lowered(lam)
                    if abs(tf[2]) * inv_distance > _RUNAWAY:
                        code = _RAN_AWAY
                        break
                else:
                    lam = lsq.raised(lam)
                    if lam > lsq.LAMBDA_MAX:
                        code = _DIVERGED
                        break
            if small:
                code = _CONVERGED
                break
    if code == _BAD_START:
        depth = R[2] @ Xm + t[2]
        behind = int((depth <= 0.0).sum()), n
        P = 6
        residuals = np.full(2 * n, np.nan)
        rms = cond = np.nan
        covariance = np.full((P, P), np.inf)
    else:
        behind = (0, 0)
        r = stacks[current][6]
        squares = 2.0 * cost
        dof = 2 * n - 6
        variance = squares / dof if dof > 0 else 1.0
        A = M[:6, :6]
        diag = A.diagonal()
        inverse, cond = lsq._scaled_inverse_one(A, diag) if diag.min() > 0.0 else (None, np.inf)
        cond = float(cond)
        if cond <= lsq.ILL_CONDITIONED:
            covariance = variance * inverse
        else:
            covariance = np.full((6, 6), np.inf)
            if code in (_CONVERGED, _MAX_ITERATIONS):
                code = _ILL_CONDITIONED
        rms = math.sqrt(squares / (2 * n))
        residuals = r.reshape(2, n).T.ravel()
    return FitResult(
        # Never the caller's own arrays (a start behind the camera, or no step taken).
        pose=Pose._checked(R.copy() if R is pose.R else R, t.copy() if t is pose.t else t),
        camera=camera,
        status=_STATUS_NAMES[code],
        message=_message(code, iteration, rms, cond, behind),
        iterations=iteration,
        rms_px=rms,
        residuals_px=residuals,
        covariance=covariance,
        condition_number=cond,
        projection="perspective",
        n_points=n,
    )


@single_threaded
def fit_pose(
    camera: Camera,
    initial_pose: Pose,
    points=None,
    lines=None,
    projection: str = "perspective",
    solve_focal: bool = False,
    prior: PosePrior | None = None,
    robust=None,
    max_iterations: int = 50,
    weights=None,
) -> FitResult:
    """Fit the pose of one rigid part to its image features.

    camera: Camera (its focal length is the start, and the answer unless solve_focal).
    initial_pose: Pose with R (3, 3), t (3,), model -> camera; the part must start in front of it.
    points: (model_xyz (N, 3), image_uv (N, 2)) in model units and pixels, or None.
    lines: (model_segments (M, 2, 3), image_segments (M, 2, 2)), or None. An image segment may be
    any visible stretch of its model segment's projection; only its line matters.
    projection: "perspective" (exact pinhole) or "paper" (Eq. 3-4, see the module docstring).
    solve_focal: also fit the focal length (a seventh parameter).
    prior: PosePrior for Lowe's stabilisation, or None.
    robust: None, "huber", "tukey" (scale for 1 px noise, DEFAULT_ROBUST_SCALE_PX) or
    (kind, scale_px) with the threshold in pixels; applied per residual (a point's du and dv,
    a line's two endpoint distances). "tukey" starts with a threshold read from the residuals'
    spread (4.685 x 1.4826 x median |r|) and shrinks it, one converged fit after another, to
    its scale, so that a start many pixels off does not reject every feature.
    max_iterations: limit on linear solves.
    weights: (point_weights (N,), line_weights (M,)), either may be None; a feature's residuals
    count with its weight (0 leaves it out).

    Invalid input raises ValueError naming the array; everything the iteration finds (a start
    behind the camera, no progress, rank deficiency) is the result's status and message.
    """
    if (
        lines is None and weights is None and prior is None and robust is None and not solve_focal
        and projection == "perspective" and type(camera) is Camera and type(initial_pose) is Pose
    ):
        plain = _plain_points(points, initial_pose, max_iterations)
        fit = None if plain is None else _fit_plain(camera, initial_pose, *plain, max_iterations)
        if fit is not None:
            return fit
    setup, out = _fit(camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, ())
    code = int(out["codes"])
    return FitResult(
        pose=Pose(out["R"], out["t"]),
        camera=camera.with_focal(float(out["f"])) if solve_focal else camera,
        status=_STATUS_NAMES[code],
        message=_message(code, out["iterations"], float(out["rms"]), float(out["cond"]), out["behind"]),
        iterations=out["iterations"],
        rms_px=float(out["rms"]),
        residuals_px=out["r"],
        covariance=out["covariance"],
        condition_number=float(out["cond"]),
        projection=projection,
        n_points=setup.n_points,
    )


def _plain_batch(points, poses, max_iterations):
    """(X (B, N, 3), uv (B, N, 2)) ready for ``_fit_plain_batch``, or None to take the general path."""
    if type(points) is not tuple or len(points) != 2 or type(max_iterations) is not int or max_iterations < 1:
        return None
    X, uv = points
    if type(X) is not np.ndarray or type(uv) is not np.ndarray or X.dtype != np.float64 or uv.dtype != np.float64:
        return None
    R = poses.R
    if X.ndim != 3 or uv.ndim != 3 or X.shape[2] != 3 or uv.shape[2] != 2 or X.shape[:2] != uv.shape[:2]:
        return None
    if R.ndim != 3 or len(R) != len(X) or len(X) == 0 or X.shape[1] < 3:
        return None
    if not (np.isfinite(X).all() and np.isfinite(uv).all()):
        return None
    return X, uv


# numpy 2's einsum runs this contraction fastest; numpy 1's is twice as slow as nine products.
_EINSUM_ROTATES = np.lib.NumpyVersion(np.__version__) >= "2.0.0"


def _rotate_many(R, X, Y, tmp):
    """``_rotate`` for many problems into Y: R (3, 3, B), X (3, N, B) -> Y (3, N, B); tmp (N, B)."""
    if _EINSUM_ROTATES:
        return np.einsum("ij...,jn...->in...", R, X, out=Y)
    for i in range(3):
        np.multiply(R[i, 0], X[0], out=Y[i])
        np.multiply(R[i, 1], X[1], out=tmp)
        Y[i] += tmp
        np.multiply(R[i, 2], X[2], out=tmp)
        Y[i] += tmp
    return Y


def _retract_many(R, h, out, K):
    """``_retract``'s rotation for many problems into out: rotation_from_vector(h[3:6]) @ R with
    R (3, 3, B), Rodrigues' formula entry by entry (the arithmetic of ``rotation_from_vector``);
    K (3, 3, B) holds the step's rotation."""
    x, y, z = h[3], h[4], h[5]
    theta2 = x * x + y * y + z * z
    small = theta2 < 1e-16
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.sqrt(theta2)
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / theta2
    if small.any():
        a = np.where(small, 1.0 - theta2 / 6.0, a)
        b = np.where(small, 0.5 - theta2 / 24.0, b)
    ax, ay, az = a * x, a * y, a * z
    bx, by = b * x, b * y
    bxy, bxz, byz = bx * y, bx * z, by * z
    bxx, byy, bzz = bx * x, by * y, b * z * z
    K[0, 0], K[0, 1], K[0, 2] = 1.0 - (byy + bzz), bxy - az, bxz + ay
    K[1, 0], K[1, 1], K[1, 2] = bxy + az, 1.0 - (bxx + bzz), byz - ax
    K[2, 0], K[2, 1], K[2, 2] = bxz - ay, byz + ax, 1.0 - (bxx + byy)
    tmp = np.empty(R.shape[1:])
    for i in range(3):
        np.multiply(K[i, 0], R[0], out=out[i])
        np.multiply(K[i, 1], R[1], out=tmp)
        out[i] += tmp
        np.multiply(K[i, 2], R[2], out=tmp)
        out[i] += tmp
    return out


def _state_buffers(n, B):
    """The arrays of one iteration state of ``_fit_plain_batch`` for B problems of n points."""
    return {"R": np.empty((3, 3, B)), "t": np.empty((3, B)), "r": np.empty((2, n, B)), "cost": np.empty(B),
            "A": np.empty((6, 6, B)), "g": np.empty((6, B))}


def _scratch(scratch, n, B):
    """The temporaries of ``_plain_evaluate``, ``_retract_many`` and the solve for B problems,
    kept in ``scratch`` by B (the working set shrinks as problems finish)."""
    buffers = scratch.get(B)
    if buffers is None:
        buffers = scratch[B] = {
            "UV": np.empty((4, 2, n, B)), "xy": np.empty((2, n, B)), "w": np.empty((n, B)), "Y": np.empty((3, n, B)),
            "K": np.empty((3, 3, B)), "M": np.empty((6, 7, B)), "T": np.empty((6, 7, B)),
        }
    return buffers


# The arrays of the last ``_fit_plain_batch`` in each thread, kept for the next call of the same
# size up to this many bytes (2000 problems of 8 points take 7 MB). A fresh array this large is
# new memory from the system, and on this machine faulting its pages in cost 40 % of a batch.
_WORKSPACE_BYTES = 64 << 20
_WORKSPACE = threading.local()


def _workspace(n, B):
    """Arrays for ``_fit_plain_batch`` on B problems of n points: the inputs in its layout, two
    iteration states (``_state_buffers``), the final normal equations and residuals, and the
    scratch of ``_scratch``; the thread's last ones when their size matches."""
    ws = getattr(_WORKSPACE, "arrays", None)
    if ws is not None and ws["size"] == (n, B):
        return ws
    _WORKSPACE.arrays = None  # let the last ones go before making new ones
    first, second = _state_buffers(n, B), _state_buffers(n, B)
    ws = {
        "size": (n, B), "X": np.empty((3, n, B)), "offset": np.empty((2, n, B)), "pairs": {key: (first[key], second[key]) for key in first},
        "A": np.empty((6, 6, B)), "r": np.empty((2, n, B)), "A_work": np.empty((6, 6, B)), "scratch": {},
    }
    _scratch(ws["scratch"], n, B)
    arrays = [value for value in ws.values() if isinstance(value, np.ndarray)]
    arrays += [a for pair in ws["pairs"].values() for a in pair] + list(ws["scratch"][B].values())
    if sum(a.nbytes for a in arrays) <= _WORKSPACE_BYTES:
        _WORKSPACE.arrays = ws
    return ws


def _plain_evaluate(f, X, offset, state, scratch):
    """Fill ``state`` (``_state_buffers``) at its pose R (3, 3, B), t (3, B): residuals r (2, N, B),
    half their sum of squares cost (B,), the normal equations A (6, 6, B) and g (6, B) of the
    points' Jacobian. Returns whether every point is in front (B,).

    Row ``(k, c)`` of the Jacobian (parameter k, image axis c) is ``a * UV`` with ``a = f / z``:
    ``u = (1, 0, -x, -x Y1, x Y0 + Y2, -Y1)``, ``v = (0, 1, -y, -y Y1 - Y2, y Y0, Y0)`` (the rows of
    ``_G_FROM_FACTORS``), ``(x, y)`` the normalised image point and ``Y = R p``. With the rows
    scaled by ``a`` in place, every entry of ``A = J J^T`` and ``g = J r`` is one fused
    multiply-and-sum over the points (the constant entries of u and v leave sums of ``a`` times
    a row). Every array is written in place: ``scratch`` holds
    the temporaries between calls and the caller reuses the states, because a fresh array this
    large comes from the system each time and costs its page faults (on this 2-core machine
    more than the arithmetic: 1.6 ms against 0.7 ms per call at B = 2000).
    """
    n, B = X.shape[1:]
    buffers = _scratch(scratch, n, B)
    UV, xy, w = buffers["UV"], buffers["xy"], buffers["w"]
    R, t, r, A, g = state["R"], state["t"], state["r"], state["A"], state["g"]
    Y = _rotate_many(R, X, buffers["Y"], w)
    depth = np.add(Y[2], t[2], out=w)
    valid = depth.min(axis=0) > 0.0
    a = np.divide(f, depth, out=w)
    np.add(Y[:2], t[:2, None], out=xy)
    xy *= a
    np.add(xy, offset, out=r)
    xy /= f
    rr = r.reshape(2 * n, B)
    cost = np.einsum("k...,k...->...", rr, rr, out=state["cost"])
    cost *= 0.5
    np.negative(xy, out=UV[0])
    np.multiply(UV[0], Y[1], out=UV[1])
    UV[1, 1] -= Y[2]
    np.multiply(xy, Y[0], out=UV[2])
    UV[2, 0] += Y[2]
    np.negative(Y[1], out=UV[3, 0])
    UV[3, 1] = Y[0]
    # From here UV holds the Jacobian's rows a * UV.
    UV *= a
    np.einsum("n...,n...->...", a, a, out=A[0, 0])
    A[1, 1] = A[0, 0]
    A[0, 1] = A[1, 0] = 0.0
    for c in range(2):
        np.einsum("n...,n...->...", a, r[c], out=g[c])
        for k in range(4):
            np.einsum("n...,n...->...", a, UV[k, c], out=A[c, 2 + k])
            A[2 + k, c] = A[c, 2 + k]
    UV = UV.reshape(4, 2 * n, B)
    for k in range(4):
        for l in range(k, 4):
            np.einsum("k...,k...->...", UV[k], UV[l], out=A[2 + k, 2 + l])
            if l > k:
                A[2 + l, 2 + k] = A[2 + k, 2 + l]
    for k in range(4):
        np.einsum("k...,k...->...", UV[k], rr, out=g[2 + k])
    return valid


def _fit_plain_batch(camera, poses, X, uv, max_iterations):
    """``fit_pose_batch`` on validated plain points (``_plain_batch``): the iteration of ``_iterate``."""
    B, n = X.shape[:2]
    f = camera.focal_px
    ws = _workspace(n, B)
    scratch = ws["scratch"]
    Xm, offset = ws["X"], ws["offset"]
    np.copyto(Xm, X.transpose(2, 1, 0))
    np.subtract(np.array(camera.principal_px).reshape(2, 1, 1), uv.transpose(2, 1, 0), out=offset)
    R0, t0 = poses.R, poses.t
    # The state iterated on and the trial state; a step swaps their arrays.
    state = {key: pair[0] for key, pair in ws["pairs"].items()}
    spare = {key: pair[1] for key, pair in ws["pairs"].items()}
    R, t = state["R"], state["t"]
    np.copyto(R, R0.transpose(1, 2, 0))
    np.copyto(t, t0.T)
    distance = np.maximum(np.sqrt((t * t).sum(axis=0)), np.abs(Xm).reshape(3 * n, B).max(axis=0))
    inv_distance = 1.0 / np.maximum(distance, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        valid = _plain_evaluate(f, Xm, offset, state, scratch)
    codes = np.where(valid, _MAX_ITERATIONS, _BAD_START)
    behind = np.zeros((B, 2), dtype=int)
    # Every problem's final state is stored into these as it finishes (a bad start's is its start);
    # R and t become the result.
    out = {"R": np.empty((3, 3, B)), "t": np.empty((3, B)), "r": ws["r"], "cost": np.empty(B), "A": ws["A"]}
    iterations = np.zeros(B, dtype=int)
    index = np.arange(B)
    lam = np.full(B, lsq.LAMBDA_INITIAL)
    work = dict(state, X=Xm, offset=offset, inv_distance=inv_distance)
    if not valid.all():
        behind[:, 0] = ((R[2, 0] * Xm[0] + R[2, 1] * Xm[1] + R[2, 2] * Xm[2] + t[2]) <= 0.0).sum(axis=0)
        behind[:, 1] = n
        for key in out:
            out[key][..., ~valid] = state[key][..., ~valid]
        work = {key: value[..., valid] for key, value in work.items()}
        index, lam = index[valid], lam[valid]
    iteration = 0

    # Problems that finish leave the working set only once a quarter of it has finished (a
    # gather over every array costs more than a few more problems' arithmetic); until then
    # ``alive`` marks those still iterating.
    alive = np.ones(len(index), dtype=bool)

    def finish(which, code):
        """Store the problems ``which`` (mask over the working set) as done with ``code``."""
        nonlocal work, index, lam, alive
        which = which & alive
        done = index[which]
        if len(index) == B:
            # The working set is still every problem in order: a masked copy, no gather.
            for key in out:
                np.copyto(out[key], work[key], where=which)
        else:
            for key in out:
                out[key][..., done] = work[key][..., which]
        iterations[done] = iteration
        codes[done] = code if np.ndim(code) == 0 else code[which]
        alive = alive & ~which
        count = int(alive.sum())
        if count <= 0.75 * len(alive):
            keep = np.flatnonzero(alive)
            work = {key: value[..., keep] for key, value in work.items()}
            index, lam, alive = index[keep], lam[keep], alive[keep]
            return keep
        return None

    # Finished problems still in the working set may step on to anything: no warnings from them.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        while iteration < max_iterations and len(index):
            iteration += 1
            buffers = _scratch(scratch, n, len(index))
            h = lsq._solve_damped_blocks(work["A"], work["g"], lam, buffers["M"], buffers["T"])
            light = lam <= lsq.LAMBDA_INITIAL
            # _stopping's tests.
            step = np.abs(h[:3]).max(axis=0) * work["inv_distance"]
            decrease = -0.5 * np.einsum("k...,k...->...", work["g"], h)
            small = light & ((np.maximum(step, np.abs(h[3:]).max(axis=0)) <= _STEP_TOLERANCE) | (decrease <= _DECREASE_TOLERANCE * work["cost"]))
            if small.any():
                # Done without a trial.
                if (small | ~alive).all():
                    finish(small, _CONVERGED)
                    break
                keep = finish(small, _CONVERGED)
                if keep is not None:
                    h = h[:, keep]
            if len(spare["cost"]) != len(index):  # the working set was compacted
                spare = _state_buffers(n, len(index))
            trial = spare
            _retract_many(work["R"], h, trial["R"], _scratch(scratch, n, len(index))["K"])
            np.add(work["t"], h[:3], out=trial["t"])
            valid_t = _plain_evaluate(f, work["X"], work["offset"], trial, scratch)
            accept = valid_t & (trial["cost"] <= work["cost"])
            diverged = None
            if accept.all():
                for key in trial:
                    work[key], trial[key] = trial[key], work[key]
                lam = lsq.lowered(lam)
            else:
                if accept.any():
                    # Keep the trial arrays and put the rejected problems' state back.
                    rejected = np.flatnonzero(~accept)
                    for key in trial:
                        trial[key][..., rejected] = work[key][..., rejected]
                        work[key], trial[key] = trial[key], work[key]
                lam = lsq.next_lambda(lam, accept)
                diverged = lam > lsq.LAMBDA_MAX
            ran_away = accept & (np.abs(work["t"][2]) * work["inv_distance"] > _RUNAWAY)
            if ran_away.any():
                diverged = ran_away if diverged is None else diverged | ran_away
            else:
                ran_away = None
            if diverged is not None and diverged.any():
                code = _DIVERGED if ran_away is None else np.where(ran_away, _RAN_AWAY, _DIVERGED)
                if (diverged | ~alive).all():
                    finish(diverged, code)
                    break
                finish(diverged, code)
    keep = np.flatnonzero(alive)
    if len(keep):
        for key in out:
            out[key][..., index[keep]] = work[key][..., keep]
        iterations[index[keep]] = iteration
    for size in [size for size in scratch if size != B]:  # the shrunken working sets'
        del scratch[size]
    # The state's normal equations are the covariance's (no weights): no second pass.
    squares = 2.0 * out["cost"]
    dof = 2 * n - 6
    variance = squares / dof if dof > 0 else np.ones(B)
    bad_start = codes == _BAD_START
    A = out["A"]
    if bad_start.any():
        A[..., bad_start] = 0.0
    inverse, cond = lsq._scaled_inverse_arrays(A, ws["A_work"])
    determined = cond <= lsq.ILL_CONDITIONED
    with np.errstate(invalid="ignore"):
        covariance = inverse * variance
    if not determined.all():
        covariance = np.where(determined, covariance, np.inf)
        codes = np.where(((codes == _CONVERGED) | (codes == _MAX_ITERATIONS)) & ~determined, _ILL_CONDITIONED, codes)
    rms = np.sqrt(squares / (2 * n))
    residuals = out["r"].transpose(2, 1, 0).reshape(B, 2 * n)
    R, t = out["R"].transpose(2, 0, 1), out["t"].T
    if bad_start.any():
        residuals = np.where(bad_start[:, None], np.nan, residuals)
        rms = np.where(bad_start, np.nan, rms)
        cond = np.where(bad_start, np.nan, cond)
        t = np.where(bad_start[:, None], t0, t)
    return BatchFitResult(
        pose=Pose(R, t),
        camera=camera,
        focal_px=np.full(B, f),
        status=np.array(_STATUS_NAMES)[codes],
        iterations=iterations,
        rms_px=rms,
        residuals_px=residuals,
        covariance=covariance.transpose(2, 0, 1),
        condition_number=cond,
        projection="perspective",
        n_points=n,
        _codes=codes,
        _behind=behind,
    )


@single_threaded
def fit_pose_batch(
    camera: Camera,
    initial_poses: Pose,
    points=None,
    lines=None,
    weights=None,
    projection: str = "perspective",
    solve_focal: bool = False,
    prior: PosePrior | None = None,
    robust=None,
    max_iterations: int = 50,
) -> BatchFitResult:
    """``fit_pose`` on B independent problems at once, vectorised over the batch.

    initial_poses: Pose with R (B, 3, 3), t (B, 3); points: (X (B, N, 3), uv (B, N, 2));
    lines: (L (B, M, 2, 3), l (B, M, 2, 2)); weights: (point_weights (B, N), line_weights (B, M)),
    0 for padding, so problems with fewer features fit in one array (padding may hold any finite
    values). All problems share the camera and the settings; prior fields may carry the batch axis.
    Each problem gets the same answer as ``fit_pose`` on its unpadded features.
    """
    if (
        lines is None and weights is None and prior is None and robust is None and not solve_focal
        and projection == "perspective" and type(camera) is Camera and type(initial_poses) is Pose
    ):
        plain = _plain_batch(points, initial_poses, max_iterations)
        if plain is not None:
            return _fit_plain_batch(camera, initial_poses, *plain, max_iterations)
    setup, out = _fit(camera, initial_poses, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, (None,))
    return BatchFitResult(
        pose=Pose(out["R"], out["t"]),
        camera=camera,
        focal_px=out["f"],
        status=np.array(_STATUS_NAMES)[out["codes"]],
        iterations=out["iterations"],
        rms_px=out["rms"],
        residuals_px=out["r"],
        covariance=out["covariance"],
        condition_number=out["cond"],
        projection=projection,
        n_points=setup.n_points,
        _codes=out["codes"],
        _behind=out["behind"],
    )
