"""The Levenberg-Marquardt iteration of a rigid fit (``lsq``; Lowe's Newton iteration, damped and
stabilised): over many problems at once, finished problems leaving the working set (``iterate``),
and over one problem in plain control flow (``iterate_single``), the reference the batch must
reproduce. Both return status codes; ``results`` names them."""
from __future__ import annotations

import numpy as np

from .. import lsq
from ..geometry import rotation_from_vector
from .prior import prior_terms
from .projection import evaluate
from .robust import graduate, residual_weights, robust_rho, starting_threshold

# The status codes of a fit; a start behind the camera (BAD_START) and a part running off to
# infinity (RAN_AWAY) are "diverged" with their own messages.
CONVERGED, MAX_ITERATIONS, DIVERGED, ILL_CONDITIONED, BAD_START, RAN_AWAY = range(6)


# A step below this (radians; translation relative to the part's distance; focal relative) ends
# the iteration: small enough that noise-free fits land on the truth to roundoff.
STEP_TOLERANCE = 1e-10
# A lightly damped step that promises less than this relative decrease of the objective ends the
# fit without being taken: the pose is then within sqrt(tolerance * degrees of freedom) standard
# deviations of the minimum, far below the noise, a few steps sooner on noisy features (evidence:
# docs/decisions/rigid.md); noise-free fits, whose every step promises about the whole objective,
# stop on the step size.
DECREASE_TOLERANCE = 1e-6
# A part whose depth grows past this many times its starting distance has run off to infinity
# (features that a vanishing part fits best, such as image points that coincide).
RUNAWAY = 1e3


def _compose(A, R):
    """Matrix product A @ R of (3, 3, ...) stacks."""
    if R.ndim == 2:
        return A @ R
    return np.einsum("ij...,jk...->ik...", A, R)


def _objective(setup, data, r, threshold, prior_residual):
    """(...) the features' weighted robust costs plus the prior's ``0.5 sum(P rp^2)``."""
    if setup.robust is None and data["w"] is None:
        cost = 0.5 * dot(r, r)
    else:
        rho = robust_rho(setup, r, threshold)
        cost = (rho if data["w"] is None else rho * data["w"]).sum(axis=0)
    if setup.has_prior:
        cost = cost + 0.5 * dot(data["precision"] * prior_residual, prior_residual)
    return cost


def retract(R, p, f, h):
    """The state after step h (P, ...): ``R <- rotation_from_vector(phi) @ R`` (the paper's Table 1),
    the position and the focal length plus their corrections."""
    if R.ndim == 2:
        R = rotation_from_vector(h[3:6]) @ R
    else:
        R = _compose(rotation_from_vector(h[3:6].T).transpose(1, 2, 0), R)
    return R, p + h[:3], (f + h[6] if len(h) == 7 else f)


def stopping(g, h, inv_scale, cost, lam):
    """Whether the fit is done without taking step h: only while the damping is light (heavy
    damping shrinks every step), when the step is below STEP_TOLERANCE or the decrease the
    Gauss-Newton model promises (-g.h / 2 for a lightly damped step) is below
    DECREASE_TOLERANCE of the objective."""
    if h.ndim == 1:
        # One problem: plain floats (the same tests, without array round trips).
        if not lam <= lsq.LAMBDA_INITIAL:
            return False
        return float(np.abs(h * inv_scale).max()) <= STEP_TOLERANCE or -0.5 * float(g @ h) <= DECREASE_TOLERANCE * cost
    light = lam <= lsq.LAMBDA_INITIAL
    small = np.abs(h * inv_scale).max(axis=0) <= STEP_TOLERANCE
    return light & (small | (-0.5 * dot(g, h) <= DECREASE_TOLERANCE * cost))


def judged(accepted, lam, distance):
    """One problem's lam after a trial step, and the code that ends its fit there or None: an
    accepted step lowers lam, and a part now at ``distance`` (its depth over the starting
    distance) beyond RUNAWAY has run off; a rejected step raises lam, and past LAMBDA_MAX no step
    is left to try."""
    if accepted:
        return lsq.lowered(lam), (RAN_AWAY if distance > RUNAWAY else None)
    lam = lsq.raised(lam)
    return lam, (DIVERGED if lam > lsq.LAMBDA_MAX else None)


def dot(a, b):
    """Dot product over the first axis: one call for one problem."""
    return a @ b if a.ndim == 1 else (a * b).sum(axis=0)


_STATE = ("R", "p", "f", "r", "J", "rp", "Jp", "threshold")


def _normal_equations(setup, data, J, r, threshold, rp, Jp):
    """A, g of the (robustly reweighted, stabilised) normal equations, in the layout of J."""
    A, g = lsq.normal_equations_last(J, r, residual_weights(setup, data, r, threshold))
    if setup.has_prior:
        A, g = lsq.add_prior_last(A, g, data["precision"], rp, Jp)
    return A, g


def iterate(setup, data, R, p, f, max_iterations):
    """Levenberg-Marquardt over all problems at once (problems on the last axis); finished
    problems leave the working set.

    Returns the final state per problem (``_STATE`` keys, residuals and Jacobians included),
    iterations, status codes and, for starts behind the camera, (points behind, points) counts.
    """
    B = R.shape[-1]
    r, J, valid = evaluate(setup, data, R, p, f)
    rp, Jp = prior_terms(setup, data, R, p, f) if setup.has_prior else (None, None)
    work = dict(data, R=R, p=p, f=f, r=r, J=J, rp=rp, Jp=Jp)
    work["threshold"], work["final"] = starting_threshold(setup, data, r)
    work["index"] = np.arange(B)
    work["lam"] = np.full(B, lsq.LAMBDA_INITIAL)
    work["cost"] = _objective(setup, work, r, work["threshold"], rp)
    out = {key: None if work[key] is None else work[key].copy() for key in _STATE}
    out["iterations"] = np.zeros(B, dtype=int)
    codes = np.where(valid, MAX_ITERATIONS, BAD_START)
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
        h = lsq.solve_damped_last(A, g, lam)
        small = stopping(g, h, work["inv_scale"], work["cost"], lam)
        converged = small
        diverged = ran_away = None
        if not small.all():
            R_t, p_t, f_t = retract(R, p, f, h)
            r_t, J_t, valid_t = evaluate(setup, work, R_t, p_t, f_t)
            rp_t, Jp_t = prior_terms(setup, work, R_t, p_t, f_t) if setup.has_prior else (None, None)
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
            ran_away = accept & ~converged & (np.abs(work["p"][2]) * work["inv_scale"][2] > RUNAWAY)
            if ran_away.any():
                diverged = ran_away if diverged is None else diverged | ran_away
            else:
                ran_away = None
        all_converged = converged.all()
        regraduate = converged & ~work["final"]
        if regraduate.any():
            threshold, final = graduate(setup, work, work["r"], work["threshold"])
            work["threshold"] = np.where(regraduate, threshold, work["threshold"])
            work["final"] = work["final"] | (regraduate & final)
            work["lam"] = np.where(regraduate, lsq.LAMBDA_INITIAL, work["lam"])
            work["cost"] = _objective(setup, work, work["r"], work["threshold"], work["rp"])
            converged = converged & ~regraduate
            all_converged = converged.all()
        if all_converged:
            codes[work["index"]] = CONVERGED
            break
        done = converged if diverged is None else converged | diverged
        if done.any():
            _store(out, work, done, iteration)
            code = np.where(converged, CONVERGED, DIVERGED if ran_away is None else np.where(ran_away, RAN_AWAY, DIVERGED))
            codes[work["index"][done]] = code[done]
            work = _take(work, ~done)
    _store(out, work, np.ones(len(work["index"]), dtype=bool), iteration)
    return out, codes, behind


def iterate_single(setup, data, R, p, f, max_iterations):
    """``iterate`` for one problem (no batch axis), in plain control flow: the lean path of
    ``fit_pose`` and the reference that ``fit_pose_batch`` must reproduce. Returns the same
    values as ``iterate``, for the one problem."""
    r, J, valid = evaluate(setup, data, R, p, f)
    rp, Jp = prior_terms(setup, data, R, p, f) if setup.has_prior else (None, None)
    threshold, final = starting_threshold(setup, data, r)
    threshold, final = float(threshold), bool(final)
    code, iteration = (MAX_ITERATIONS if valid else BAD_START), 0
    inv_scale = data["inv_scale"]
    if valid:
        cost = float(_objective(setup, data, r, threshold, rp))
        lam = lsq.LAMBDA_INITIAL
        while iteration < max_iterations:
            iteration += 1
            A, g = _normal_equations(setup, data, J, r, threshold, rp, Jp)
            h = lsq.solve_damped_last(A, g, lam)
            small = stopping(g, h, inv_scale, cost, lam)
            if not small:
                R_t, p_t, f_t = retract(R, p, f, h)
                r_t, J_t, valid_t = evaluate(setup, data, R_t, p_t, f_t)
                rp_t, Jp_t = prior_terms(setup, data, R_t, p_t, f_t) if setup.has_prior else (None, None)
                cost_t = float(_objective(setup, data, r_t, threshold, rp_t)) if valid_t else np.inf
                accepted = valid_t and cost_t <= cost
                if accepted:
                    R, p, f, r, J, rp, Jp, cost = R_t, p_t, f_t, r_t, J_t, rp_t, Jp_t, cost_t
                lam, end = judged(accepted, lam, abs(p[2]) * inv_scale[2])
                if end is not None:
                    code = end
                    break
            if small:
                if final:
                    code = CONVERGED
                    break
                threshold, final = graduate(setup, data, r, threshold)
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
