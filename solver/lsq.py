"""Least-squares machinery shared by the rigid fit (``rigid``) and the frame objective (``objective``).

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
damping(diag, lam, largest)            -> (..., P) lam * floored diag(A), the damping of every step
lowered(lam), raised(lam)              -> lam after an accepted / a rejected step
next_lambda(lam, accepted)             -> lam lowered where accepted, raised elsewhere
levenberg_marquardt(state, cost, ...)  -> the iteration of one problem, for any state and solver
scaled_inverse(A)                      -> A^-1 (..., P, P) and its condition number (...)
scaled_condition_number(A)             -> (...) condition number of A after Jacobi scaling
covariance(A, residual_variance)       -> (..., P, P) residual_variance * A^-1
normal_equations_last, add_prior_last, solve_damped_last, scaled_inverse_last: the same with the
    problems on the last axes (the layout the rigid fit works in)

A status "ill_conditioned" means ``scaled_condition_number(A) > ILL_CONDITIONED``; the inverse
and covariance are then all inf (the features leave some combination of parameters free).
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
    "damping",
    "lowered",
    "raised",
    "next_lambda",
    "levenberg_marquardt",
    "scaled_inverse",
    "scaled_condition_number",
    "covariance",
    "normal_equations_last",
    "add_prior_last",
    "solve_damped_last",
    "scaled_inverse_last",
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
_TINY = 1e-300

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
    if J.ndim == 2:
        # One problem: A = Js^T Js with Js = sqrt(W) J, which numpy computes as a symmetric rank-k
        # update (a product of a matrix with its own transpose), half the work of J^T (W J); the
        # same numbers up to roundoff, exactly so for unit weights.
        if weights is not None:
            s = np.sqrt(weights)
            J = J * s[:, None]
            r = s * r
        return J.T @ J, J.T @ r
    JwT = (J if weights is None else J * weights[..., :, None]).swapaxes(-1, -2)
    if r.ndim == 1:
        return JwT @ J, JwT @ r
    return JwT @ J, (JwT @ r[..., :, None])[..., 0]


# The "last" variants take and give the problems on the LAST axes, parameters and residuals
# first: J (P, K, ...), r (K, ...), A (P, P, ...), g (P, ...). Every operation then runs along the
# contiguous batch axis (numpy is slow along tiny trailing axes), and one problem is the same
# layout without batch axes. The rigid fit works in this layout.


def normal_equations_last(J, r, weights=None):
    """J (P, K, ...), r (K, ...), weights (K, ...) or None -> A (P, P, ...), g (P, ...)."""
    Jw = J if weights is None else J * weights
    if J.ndim == 2:
        return Jw @ J.T, Jw @ r
    # One fused multiply-and-sum per entry: einsum makes no temporary, where the product followed
    # by the sum makes one, and one einsum over all entries is slower (docs/decisions/rigid.md).
    P = len(J)
    A = np.empty((P, P) + J.shape[2:])
    for i in range(P):
        for j in range(i, P):
            np.einsum("k...,k...->...", Jw[i], J[j], out=A[i, j])
            if j > i:
                A[j, i] = A[i, j]
    g = np.empty((P,) + J.shape[2:])
    for i in range(P):
        np.einsum("k...,k...->...", Jw[i], r, out=g[i])
    return A, g


def add_prior_last(A, g, precision, residual, jacobian=None):
    """``add_prior`` in the last-axes layout: precision, residual (Q, ...), jacobian (Q, P, ...) or None."""
    if jacobian is None:
        P = len(A)
        A = A.copy()
        A[np.arange(P), np.arange(P)] += precision
        return A, g + precision * residual
    A = A + np.einsum("qi...,qj...->ij...", jacobian * precision[:, None], jacobian)
    return A, g + np.einsum("qi...,q...->i...", jacobian, precision * residual)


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
    The floor (1e-9 of the largest diagonal entry, and above zero when A is zero) makes the
    system positive definite for any lam > 0, so a rank-deficient problem still yields a bounded
    step; detect rank deficiency with ``scaled_condition_number``.
    """
    if A.ndim == 2:
        # One system: the same arithmetic in fewer numpy calls (fit_pose runs this every iteration).
        diag = A.diagonal()
        M = A.copy()
        M.ravel()[:: len(diag) + 1] += damping(diag, lam, float(np.maximum.reduce(diag)))  # diag.max() without its wrapper
        return np.linalg.solve(M, -g)
    P = A.shape[-1]
    if not _few(A):
        lead = A.shape[:-2]
        lam = np.broadcast_to(np.asarray(lam, dtype=float), lead).reshape(-1)
        h = solve_damped_last(A.reshape(-1, P, P).transpose(1, 2, 0), g.reshape(-1, P).T, lam)
        return h.T.reshape(lead + (P,))
    diag = np.diagonal(A, axis1=-2, axis2=-1)
    added = damping(diag, np.asarray(lam, dtype=float)[..., None], diag.max(axis=-1, keepdims=True))
    return np.linalg.solve(A + added[..., None] * _identity(P), -g[..., :, None])[..., 0]


def solve_damped_last(A, g, lam):
    """``solve_damped`` in the last-axes layout: A (P, P, ...), g (P, ...), lam scalar or (...)."""
    if A.ndim == 2:
        return solve_damped(A, g, lam)
    P = len(A)
    diagonal = np.arange(P), np.arange(P)
    diag = A[diagonal]
    M = np.empty((P, P + 1) + A.shape[2:])
    M[:, :P] = A
    np.negative(g, out=M[:, P])
    M[diagonal] += damping(diag, lam, diag.max(axis=0))
    return _eliminate(M)[:, 0]


_IDENTITIES = {}


def _identity(P):
    if P not in _IDENTITIES:
        _IDENTITIES[P] = np.eye(P)
    return _IDENTITIES[P]


def damping(diag, lam, largest):
    """(..., P) what a Levenberg-Marquardt step adds to the diagonal of A: ``lam`` times Marquardt's
    scaling ``diag`` (A's diagonal), floored at _DIAGONAL_FLOOR of ``largest`` (the largest diagonal
    entry of the system, or of all the systems solved together) and above zero, so that a
    parameter no residual sees is still damped. The one damping rule of every fit here."""
    return np.maximum(diag, _DIAGONAL_FLOOR * largest + _TINY) * lam


def lowered(lam):
    """lam after an accepted step: ten times smaller, not below LAMBDA_MIN (scalar or array)."""
    return np.maximum(lam * LAMBDA_DOWN, LAMBDA_MIN)


def raised(lam):
    """lam after a rejected step: ten times larger (past LAMBDA_MAX no step is left to try)."""
    return lam * LAMBDA_UP


def next_lambda(lam, accepted):
    """Lower lam where the step was accepted, raise it where it was rejected."""
    return np.where(accepted, lowered(lam), raised(lam))


# From this many systems on, elimination vectorised over the batch beats LAPACK's per-matrix calls.
_MANY_SYSTEMS = 16


def _few(A):
    return A.ndim == 2 or A.size < _MANY_SYSTEMS * A.shape[-1] ** 2


def _eliminate(M):
    """Gauss-Jordan on stacked systems, in place, without pivoting: (P, P + K, n) -> x (P, K, n)."""
    P = M.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(P):
            M[k, k:] /= M[k, k].copy()
            M[k + 1 :, k:] -= M[k + 1 :, k, None] * M[k, None, k:]
        for k in range(P - 1, 0, -1):
            M[:k, P:] -= M[:k, k, None] * M[k, None, P:]
    return M[:, P:]


def scaled_inverse(A):
    """(..., P, P) -> (A^-1 (..., P, P), condition number (...)), both via ``S A S``, ``S = diag(A)^-1/2``.

    The scaling removes the units (radians against metres against pixels of focal length), so
    the condition number (1-norm, of ``S A S``) measures how well the features determine the
    parameters. A parameter that no residual or prior sees (zero diagonal), or a singular A,
    gives inf; where the number exceeds ILL_CONDITIONED the inverse is all inf.
    """
    P = A.shape[-1]
    if A.ndim == 2:
        return scaled_inverse_last(A)
    lead = A.shape[:-2]
    inverse, cond = scaled_inverse_last(A.reshape(-1, P, P).transpose(1, 2, 0))
    return inverse.transpose(2, 0, 1).reshape(lead + (P, P)), cond.reshape(lead)


def scaled_inverse_last(A):
    """``scaled_inverse`` in the last-axes layout: A (P, P, ...) -> A^-1 (P, P, ...), cond (...)."""
    P = len(A)
    diagonal = np.arange(P), np.arange(P)
    diag = A[diagonal]
    if A.ndim == 2:
        return _scaled_inverse_one(A, diag) if (diag > 0.0).all() else (np.full((P, P), np.inf), np.inf)
    seen = (diag > 0.0).all(axis=0)
    s = 1.0 / np.sqrt(np.where(diag > 0.0, diag, 1.0))
    ss = s[:, None] * s[None, :]
    scaled = A * ss
    M = np.zeros((P, 2 * P) + A.shape[2:])
    M[:, :P] = scaled
    M[diagonal[0], P + diagonal[1]] = 1.0
    scaled_inv = _eliminate(M)
    cond = np.abs(scaled).sum(axis=0).max(axis=0) * np.abs(scaled_inv).sum(axis=0).max(axis=0)
    cond = np.where(seen & np.isfinite(cond), cond, np.inf)
    inverse = np.where(cond <= ILL_CONDITIONED, scaled_inv * ss, np.inf)
    return inverse, cond


def _scaled_inverse_one(A, diag):
    """``scaled_inverse`` of one matrix in few numpy calls (fit_pose's every result needs it)."""
    s = 1.0 / np.sqrt(diag)
    ss = s[:, None] * s
    scaled = A * ss
    try:
        scaled_inv = np.linalg.inv(scaled)
    except np.linalg.LinAlgError:
        return np.full(A.shape, np.inf), np.inf
    cond = float(np.abs(scaled).sum(axis=0).max() * np.abs(scaled_inv).sum(axis=0).max())
    if not cond <= ILL_CONDITIONED:
        return np.full(A.shape, np.inf), cond if np.isfinite(cond) else np.inf
    return scaled_inv * ss, cond


def scaled_condition_number(A):
    """(..., P, P) -> (...): the condition number of ``scaled_inverse``."""
    return scaled_inverse(A)[1]


def covariance(A, residual_variance):
    """Parameter covariance ``residual_variance * A^-1`` (..., P, P); all inf where A is ill-conditioned.

    residual_variance: scalar or (...), e.g. the weighted sum of squared residuals over the
    degrees of freedom.
    """
    return np.asarray(residual_variance, dtype=float)[..., None, None] * scaled_inverse(A)[0]


def levenberg_marquardt(state, cost, linearise, step, evaluate, converged, max_iterations, tick=None, lam=LAMBDA_INITIAL):
    """Levenberg-Marquardt on one problem whose state is whatever the callables pass around.

    linearise(state) -> the system at state; step(state, system, lam) -> (h, new state), the damped
    step (``solve_damped`` or a structured solver using ``damping``); evaluate(state) -> its
    objective; converged(h, cost, new_cost) -> True to stop after taking this step; tick(): called
    after each accepted step, True stops; lam: the damping to start from. A rejected step raises
    lam and is retried; past LAMBDA_MAX no step is left to try and the iteration ends where it is.
    Returns (state, cost, iterations: the systems built, stopped: True when tick stopped it).
    """
    iterations = 0
    for _ in range(max_iterations):
        system = linearise(state)
        iterations += 1
        while True:
            h, new_state = step(state, system, lam)
            new_cost = evaluate(new_state)
            if new_cost <= cost:
                break
            lam = raised(lam)
            if lam > LAMBDA_MAX:
                return state, cost, iterations, False
        done = converged(h, cost, new_cost)
        state, cost = new_state, new_cost
        lam = lowered(lam)
        if tick is not None and tick():
            return state, cost, iterations, True
        if done:
            break
    return state, cost, iterations, False
