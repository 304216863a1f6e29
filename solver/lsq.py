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
damping(diag, lam, largest)            -> (..., P) lam * floored diag(A), the damping of every step
lowered(lam), raised(lam)              -> lam after an accepted / a rejected step
next_lambda(lam, accepted)             -> lam lowered where accepted, raised elsewhere
solve_spd(A, b)                        -> x (..., P, K) for symmetric positive definite A
scaled_inverse(A)                      -> A^-1 (..., P, P) and its condition number (...)
scaled_condition_number(A)             -> (...) condition number of A after Jacobi scaling
covariance(A, residual_variance)       -> (..., P, P) residual_variance * A^-1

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
    "solve_spd",
    "scaled_inverse",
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
    # One fused multiply-and-sum per entry (einsum makes no temporary): twice as fast as the
    # product followed by the sum, and faster than one einsum over all entries.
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
        M.ravel()[:: len(diag) + 1] += damping(diag, lam, float(diag.max()))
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


def _entry(i, j):
    return f"m{min(i, j)}_{max(i, j)}"


def _eliminate_lines(P, rhs):
    """Straight-line Gaussian elimination (no pivoting) of a symmetric system held in the upper
    triangle ``m{i}_{j}`` (and right-hand side ``b{i}`` when ``rhs``): the arithmetic of
    ``_eliminate``'s forward sweep, with the lower triangle read from the upper. Every update
    makes a new value (on arrays: the inputs are never written, so need no copy)."""
    lines = []
    for k in range(P - 1):
        lines.append(f"    p = 1.0 / {_entry(k, k)}")
        for i in range(k + 1, P):
            lines.append(f"    f = {_entry(k, i)} * p")
            for j in range(i, P):
                lines.append(f"    {_entry(i, j)} = {_entry(i, j)} - f * {_entry(k, j)}")
            if rhs:
                lines.append(f"    b{i} = b{i} - f * b{k}")
    return lines


def _damped_solver_source(P, augmented=False):
    """Source of ``solve_damped`` for one P x P system given as nested lists of Python floats
    (``augmented``: one argument, the rows of [A | g] and any rows after them, as a fit's
    [J; r] [J; r]^T holds them): straight-line symmetric Gaussian elimination without
    pivoting. One system costs a few
    microseconds this way against ~10 for ``np.linalg.solve`` (whose LAPACK call may wake
    threads on some builds). Equal to ``solve_damped`` up to roundoff; ``_solve_damped_blocks``
    does the same arithmetic on many systems. A zero pivot raises ZeroDivisionError (the caller
    falls back)."""
    m = _entry
    name = f"_solve_damped_{'augmented' if augmented else 'lists'}_{P}"
    if augmented:
        lines = [f"def {name}(rows, lam):"]
        lines.append("    " + ", ".join(f"r{i}" for i in range(P)) + " = rows[:" + str(P) + "]")
        for i in range(P):
            lines.append("    " + ", ".join("_" if j < i else m(i, j) for j in range(P)) + f", b{i} = r{i}[:{P + 1}]")
    else:
        lines = [f"def {name}(A, g, lam):"]
        lines.append("    " + ", ".join(f"r{i}" for i in range(P)) + " = A")
        for i in range(P):
            lines.append("    " + ", ".join("_" if j < i else m(i, j) for j in range(P)) + f" = r{i}")
        lines.append("    " + ", ".join(f"b{i}" for i in range(P)) + " = g")
    diagonal = ", ".join(m(i, i) for i in range(P))
    lines.append(f"    floor = {_DIAGONAL_FLOOR!r} * max({diagonal}) + {_TINY!r}")
    for i in range(P):
        lines.append(f"    {m(i, i)} = {m(i, i)} + ({m(i, i)} if {m(i, i)} > floor else floor) * lam")
    lines += _eliminate_lines(P, rhs=True)
    for k in range(P - 1, -1, -1):
        terms = "".join(f" - {m(k, j)} * x{j}" for j in range(k + 1, P))
        lines.append(f"    x{k} = (-b{k}{terms}) / {m(k, k)}")
    lines.append("    return [" + ", ".join(f"x{i}" for i in range(P)) + "]")
    return "\n".join(lines) + "\n"


def _inverse_source(P):
    """Source of the inverse of many symmetric positive definite matrices, every entry a (B,)
    array: elimination of the upper triangle, then back substitution for the upper triangle of
    the inverse only (its lower triangle is the same by symmetry, and the eliminated identity
    is zero above the diagonal). Returns the P * P entries of the inverse, row by row."""
    m = _entry
    lines = [f"def _inverse_arrays_{P}(A):"]
    lines.append("    " + ", ".join(f"r{i}" for i in range(P)) + " = A")
    for i in range(P):
        lines.append("    " + ", ".join("_" if j < i else m(i, j) for j in range(P)) + f" = r{i}")
    lines += _eliminate_lines(P, rhs=False)
    x = lambda i, j: f"x{min(i, j)}_{max(i, j)}"  # noqa: E731
    for c in range(P - 1, -1, -1):
        for k in range(c, -1, -1):
            terms = "".join(f" - {m(k, j)} * {x(j, c)}" for j in range(k + 1, P))
            lines.append(f"    {x(k, c)} = ({'1.0' if k == c else ''}{terms}) / {m(k, k)}")
    lines.append("    return (" + ", ".join(x(i, j) for i in range(P) for j in range(P)) + ",)")
    return "\n".join(lines) + "\n"


def _compiled(source, name):
    namespace = {"np": np}
    exec(source, namespace)  # noqa: S102 - generated from the fixed templates above
    return namespace[name]


# solve_damped on one system of lists, by size P: (A as P lists of P floats, g as P floats, lam) -> h as a list.
_SOLVE_DAMPED_LISTS = {P: _compiled(_damped_solver_source(P), f"_solve_damped_lists_{P}") for P in (6, 7)}
# The same on the rows of [A | g] (P lists of at least P + 1 floats, more rows may follow) -> h as a list.
_SOLVE_DAMPED_AUGMENTED = {6: _compiled(_damped_solver_source(6, True), "_solve_damped_augmented_6")}


def _solve_damped_blocks(A, g, lam, M, T):
    """solve_damped on many symmetric systems, A (P, P, B), g (P, B), lam (B,) -> h (P, B), with
    the arithmetic of ``_damped_solver_source``'s straight-line elimination (the same bits as
    ``_SOLVE_DAMPED_LISTS`` on each system) in fewer numpy calls: each pivot updates the whole
    trailing block of [A | -g] at once, the lower triangle too, which is never read (every
    entry read, (k, j) with j > k, is updated exactly as the upper-triangle code does). M and T,
    both (P, P + 1, B), are the caller's work arrays. A zero pivot gives non-finite entries."""
    P = len(A)
    d = np.arange(P)
    M[:, :P] = A
    np.negative(g, out=M[:, P])
    diag = M[d, d]
    floor = _DIAGONAL_FLOOR * diag.max(axis=0) + _TINY
    M[d, d] = diag + np.maximum(diag, floor) * lam
    for k in range(P - 1):
        factors = M[k, k + 1 : P] * (1.0 / M[k, k])
        block = np.multiply(factors[:, None], M[k, None, k + 1 :], out=T[k + 1 :, k + 1 :])
        M[k + 1 :, k + 1 :] -= block
    x = [None] * P
    for k in range(P - 1, -1, -1):
        total = M[k, P]
        for j in range(k + 1, P):
            total = total - M[k, j] * x[j]
        x[k] = total / M[k, k]
    return np.array(x)


_INVERSE_ARRAYS = {6: _compiled(_inverse_source(6), "_inverse_arrays_6")}


def _scaled_inverse_arrays(A, work):
    """``scaled_inverse_last`` for many 6 x 6 matrices A (6, 6, B) by ``_INVERSE_ARRAYS``;
    equal up to roundoff. A is scaled in place (its values are lost); work, an array like A,
    takes the temporaries, and the inverse is a new array."""
    P = len(A)
    diagonal = np.arange(P), np.arange(P)
    diag = A[diagonal]
    seen = (diag > 0.0).all(axis=0)
    s = 1.0 / np.sqrt(np.where(diag > 0.0, diag, 1.0))
    ss = np.multiply(s[:, None], s[None, :], out=work)
    scaled = np.multiply(A, ss, out=A)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        scaled_inv = np.stack(_INVERSE_ARRAYS[P](scaled)).reshape(A.shape)
        cond = np.abs(scaled, out=A).sum(axis=0).max(axis=0) * np.abs(scaled_inv, out=A).sum(axis=0).max(axis=0)
    scaled_inv *= ss
    cond = np.where(seen & np.isfinite(cond), cond, np.inf)
    determined = cond <= ILL_CONDITIONED
    inverse = scaled_inv if determined.all() else np.where(determined, scaled_inv, np.inf)
    return inverse, cond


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


# From this many systems on, elimination vectorised over the batch beats LAPACK's per-matrix calls
# (for 6 x 6 systems about twice as fast at a thousand).
_MANY_SYSTEMS = 16


def solve_spd(A, b):
    """Solve ``A x = b`` for symmetric positive definite A (..., P, P) and b (..., P, K).

    A few systems go to LAPACK; many go through Gaussian elimination vectorised over the batch,
    without pivoting, which positive definite matrices do not need. A singular system yields
    non-finite entries, never an exception.
    """
    if _few(A):
        try:
            return np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            pass
    return _unstacked(_eliminate(_stacked(A, b)), A.shape[:-2])


def _few(A):
    return A.ndim == 2 or A.size < _MANY_SYSTEMS * A.shape[-1] ** 2


def _stacked(A, b):
    """[A | b] with the systems along the last axis, (P, P + K, n): every operation of the
    elimination then runs along contiguous rows of systems."""
    P, K = A.shape[-1], b.shape[-1]
    M = np.empty((P, P + K, A.size // (P * P)))
    M[:, :P] = A.reshape(-1, P, P).transpose(1, 2, 0)
    M[:, P:] = np.broadcast_to(b, A.shape[:-2] + (P, K)).reshape(-1, P, K).transpose(1, 2, 0)
    return M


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


def _unstacked(x, lead):
    return x.transpose(2, 0, 1).reshape(lead + x.shape[:2])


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
        if len(A) in _INVERSE_ARRAYS:
            # A rigid fit's 6 x 6: the batch's straight-line elimination on floats, which also
            # takes less time than LAPACK's call here.
            scaled_inv = np.array(_INVERSE_ARRAYS[len(A)](scaled.tolist())).reshape(A.shape)
        else:
            scaled_inv = np.linalg.inv(scaled)
    except (np.linalg.LinAlgError, ZeroDivisionError):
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
