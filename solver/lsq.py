"""Least-squares machinery shared by the rigid fit (``rigid``) and the articulated fit.

Every function broadcasts over leading batch axes ``...``: one problem has leading shape (),
B problems have (B,). Nothing here loops over problems in Python.

Conventions
-----------
- Residuals ``r`` are predicted minus measured (pixels for image features). ``J = d r / d h``
  is the Jacobian with respect to the correction ``h`` of the current parameters.
- A Gauss-Newton / Levenberg-Marquardt step solves

      (A + lam * D) h = -g,   A = J^T W J + Jp^T P Jp,   g = J^T W r + Jp^T P rp

  where ``W`` holds per-residual weights (feature weights times IRLS weights), ``P`` the prior
  precisions ``1 / sigma^2`` and ``rp`` the prior residuals (current value minus target), as
  Lowe 1991 section 5: a stabilisation row weighted ``1 / sigma`` adds ``1 / sigma^2`` to the
  diagonal of the normal matrix, so a part stays solvable with fewer equations than unknowns.
  ``D = diag(A)`` (Marquardt's scaling, floored so unobserved parameters are still damped): the
  damping acts on the correction only, so the converged solution does not depend on ``lam``.
- The objective is ``sum(w * robust_cost(r)) + 0.5 * sum(P * rp^2)``; accept a step when it lowers
  the objective (then ``lam`` drops, ``next_lambda``), otherwise reject it and raise ``lam``.

Functions
---------
robust_weights(residuals, kind, scale) -> (..., K) IRLS weights in [0, 1]
robust_cost(residuals, kind, scale)    -> (..., K) rho(r); 0.5 r^2 for kind None
normal_equations(J, r, weights=None)   -> A (..., P, P), g (..., P)
add_prior(A, g, precision, residual, jacobian=None) -> A, g with the stabilisation rows added
prior_cost(precision, residual)        -> (...) 0.5 * sum(P * rp^2)
solve_damped(A, g, lam)                -> h (..., P)
next_lambda(lam, accepted)             -> lam lowered where accepted, raised elsewhere
scaled_condition_number(A)             -> (...) condition number of A after Jacobi scaling
covariance(A, residual_variance)       -> (..., P, P) residual_variance * A^-1
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "ROBUST_KINDS",
    "LAMBDA_INITIAL",
    "LAMBDA_MAX",
    "ILL_CONDITIONED",
    "robust_weights",
    "robust_cost",
    "normal_equations",
    "add_prior",
    "prior_cost",
    "solve_damped",
    "next_lambda",
    "scaled_condition_number",
    "covariance",
]

ROBUST_KINDS = (None, "huber", "tukey")

# Small enough that a successful run is Gauss-Newton (Lowe's Newton iteration) within a few steps.
LAMBDA_INITIAL = 1e-3
LAMBDA_MIN = 1e-12
# Past this the step is ~1e-10 of a gradient step: no descent direction is left to try.
LAMBDA_MAX = 1e10
LAMBDA_UP = 10.0
LAMBDA_DOWN = 0.1
# Jacobi-scaled condition number of the normal matrix beyond which the solution is not determined:
# cond(A) = cond(J)^2, so this is cond(J) = 1e6, where 1 px noise moves parameters by ~1e6 x.
ILL_CONDITIONED = 1e12
# Relative floor of the damping diagonal, so a parameter no residual sees is still damped.
_DIAGONAL_FLOOR = 1e-9

# Tukey's biweight at 4.685 sigma and Huber at 1.345 sigma are 95% efficient on Gaussian noise;
# ``scale`` is the threshold itself in pixels, so callers pick it directly.


def _check_kind(kind, scale):
    if kind not in ROBUST_KINDS:
        raise ValueError(f"robust kind must be one of {ROBUST_KINDS}, got {kind!r}")
    if kind is not None and not np.all(np.asarray(scale, dtype=float) > 0.0):
        raise ValueError(f"robust scale must be a positive number of pixels, got {scale!r}")


def robust_weights(residuals, kind, scale):
    """IRLS weights ``rho'(r) / r`` for each residual.

    residuals: (..., K); kind: None, "huber" or "tukey"; scale: threshold in the residuals' units
    (pixels), scalar or broadcastable to residuals. Huber: 1 inside the threshold, ``scale/|r|``
    outside. Tukey: ``(1 - (r/scale)^2)^2`` inside, 0 outside. kind None: all ones.
    """
    _check_kind(kind, scale)
    r = np.asarray(residuals, dtype=float)
    if kind is None:
        return np.ones_like(r)
    a = np.abs(r)
    if kind == "huber":
        return np.minimum(1.0, scale / np.maximum(a, 1e-300))
    u = np.minimum(a / scale, 1.0)
    return (1.0 - u * u) ** 2


def robust_cost(residuals, kind, scale):
    """rho(r) per residual, consistent with ``robust_weights`` (rho'(r) = w(r) r).

    kind None: r^2 / 2. Huber: r^2 / 2 inside, ``scale (|r| - scale / 2)`` outside.
    Tukey: ``scale^2 / 6 (1 - (1 - (r/scale)^2)^3)`` inside, ``scale^2 / 6`` outside.
    """
    _check_kind(kind, scale)
    r = np.asarray(residuals, dtype=float)
    if kind is None:
        return 0.5 * r * r
    a = np.abs(r)
    if kind == "huber":
        return np.where(a <= scale, 0.5 * r * r, scale * (a - 0.5 * scale))
    u = np.minimum(a / scale, 1.0)
    return (scale * scale / 6.0) * (1.0 - (1.0 - u * u) ** 3)


def normal_equations(J, r, weights=None):
    """J: (..., K, P), r: (..., K), weights: (..., K) or None -> A = J^T W J, g = J^T W r."""
    Jw = J if weights is None else J * weights[..., :, None]
    JwT = np.swapaxes(Jw, -1, -2)
    return JwT @ J, (JwT @ r[..., :, None])[..., 0]


def add_prior(A, g, precision, residual, jacobian=None):
    """Add Lowe's stabilisation rows ``sqrt(P) (rp + Jp h)`` to the normal equations.

    precision: (..., Q) = 1 / sigma^2 (0 for a free parameter); residual: (..., Q) current value
    minus target; jacobian: (..., Q, P) = d rp / d h, or None for the identity (Q == P, each row
    on its own parameter). Returns new A (..., P, P) and g (..., P).
    """
    precision = np.asarray(precision, dtype=float)
    residual = np.asarray(residual, dtype=float)
    if jacobian is None:
        P = A.shape[-1]
        A = A.copy()
        A[..., np.arange(P), np.arange(P)] += precision
        return A, g + precision * residual
    JpT = np.swapaxes(jacobian, -1, -2)
    A = A + (JpT * precision[..., None, :]) @ jacobian
    return A, g + (JpT @ (precision * residual)[..., :, None])[..., 0]


def prior_cost(precision, residual):
    """(..., Q), (..., Q) -> (...): 0.5 * sum(P * rp^2), the stabilisation part of the objective."""
    return 0.5 * np.sum(precision * residual * residual, axis=-1)


def solve_damped(A, g, lam):
    """Levenberg-Marquardt step: solve ``(A + lam * D) h = -g`` with ``D = diag(A)`` floored.

    A: (..., P, P) symmetric positive semi-definite; g: (..., P); lam: scalar or (...) > 0.
    The floor (1e-9 of the largest diagonal entry, or 1 when A is zero) makes the system positive
    definite for any lam > 0, so a rank-deficient problem still yields a bounded step; detect rank
    deficiency with ``scaled_condition_number``.
    """
    P = A.shape[-1]
    diag = A[..., np.arange(P), np.arange(P)]
    top = np.max(diag, axis=-1, keepdims=True)
    floor = np.where(top > 0.0, _DIAGONAL_FLOOR * top, 1.0)
    damped = A.copy()
    damped[..., np.arange(P), np.arange(P)] += np.asarray(lam, dtype=float)[..., None] * np.maximum(diag, floor)
    return np.linalg.solve(damped, -g[..., :, None])[..., 0]


def next_lambda(lam, accepted):
    """Lower lam tenfold where the step was accepted, raise it tenfold where it was rejected."""
    return np.where(accepted, np.maximum(lam * LAMBDA_DOWN, LAMBDA_MIN), lam * LAMBDA_UP)


def scaled_condition_number(A):
    """(..., P, P) -> (...): 2-norm condition number of ``S A S`` with ``S = diag(A)^-1/2``.

    The scaling removes the units (radians against metres against pixels of focal length), so
    the number measures how well the features determine the parameters. A parameter that no
    residual or prior sees (zero diagonal), or an exactly singular A, gives inf.
    """
    P = A.shape[-1]
    diag = A[..., np.arange(P), np.arange(P)]
    seen = np.all(diag > 0.0, axis=-1)
    s = 1.0 / np.sqrt(np.where(diag > 0.0, diag, 1.0))
    eig = np.linalg.eigvalsh(A * s[..., :, None] * s[..., None, :])
    low, high = eig[..., 0], eig[..., -1]
    with np.errstate(divide="ignore"):
        cond = np.where(low > 0.0, high / np.where(low > 0.0, low, 1.0), np.inf)
    return np.where(seen, cond, np.inf)


def covariance(A, residual_variance):
    """Parameter covariance ``residual_variance * A^-1`` for a well-conditioned A (..., P, P).

    residual_variance: scalar or (...), e.g. the weighted sum of squared residuals over the
    degrees of freedom. Call only where ``scaled_condition_number(A) <= ILL_CONDITIONED``.
    """
    return np.asarray(residual_variance, dtype=float)[..., None, None] * np.linalg.inv(A)
