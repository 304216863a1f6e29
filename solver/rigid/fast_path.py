"""Points-only fits with no options in fewer numpy calls: the general path misses the speed targets
of tests/bench/solver_bench.py without them (docs/decisions/rigid.md).

A fit takes this path when it has points and nothing else: perspective projection, fixed focal
length, no lines, weights, prior or robust loss. It runs the general path's iteration (its
stopping test, its step, its damping rule, its statuses) on the same equations, so its answers
are the general path's up to roundoff; the tests compare the two.
"""
from __future__ import annotations

import math

import numpy as np

from .. import lsq
from ..geometry import Camera, Pose
from .iteration import BAD_START, CONVERGED, DIVERGED, MAX_ITERATIONS, RAN_AWAY, RUNAWAY, judged, retract, stopping
from .projection import G_FROM_FACTORS
from .results import STATUS_NAMES, BatchFitResult, FitResult, conditioned, marked_bad_starts, message, residual_variance


def plain_points(camera, pose, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, batched):
    """(X (N, 3), uv (N, 2)), with a leading batch axis when ``batched``, of a fit this path takes;
    None for the general path (which also raises any ValueError)."""
    if (
        lines is not None or weights is not None or prior is not None or robust is not None or solve_focal
        or projection != "perspective" or type(camera) is not Camera or type(pose) is not Pose
        or type(points) is not tuple or len(points) != 2 or type(max_iterations) is not int or max_iterations < 1
    ):
        return None
    X, uv = points
    if type(X) is not np.ndarray or type(uv) is not np.ndarray or X.dtype != np.float64 or uv.dtype != np.float64:
        return None
    lead = pose.R.shape[:-2]
    if len(lead) != int(batched) or X.ndim != 2 + batched or uv.ndim != X.ndim or X.shape[:-2] != lead:
        return None
    if X.shape[-1] != 3 or uv.shape[-1] != 2 or X.shape[:-1] != uv.shape[:-1] or X.shape[-2] < 3 or X.size == 0:
        return None
    if not (np.isfinite(X).all() and np.isfinite(uv).all()):
        return None
    return X, uv


def fit_one(camera, pose, X, uv, max_iterations):
    """``fit_pose`` on plain points (``plain_points``): ``iterate_single``'s iteration on [J; r]
    (7, 2N), built in place, whose one product with itself holds A = J J^T, g = J r and r.r."""
    n = len(X)
    f = camera.focal_px
    Xm = np.ascontiguousarray(X.T)
    # Residual = f * xy + (principal - uv), rows (du of every point, dv of every point).
    offset = (np.array(camera.principal_px).reshape(2, 1) - uv.T).ravel()
    R, t = pose.R, pose.t
    inv_scale = np.ones(6)
    inv_scale[:3] = 1.0 / max(math.sqrt(float(t @ t)), float(np.abs(X).max()), 1e-300)
    factors = np.empty((12, n))
    camera_points = np.empty((3, n))
    # [J; r] of the working state and of a trial, swapped when a step is taken.
    stacks = [np.empty((7, 2 * n)), np.empty((7, 2 * n))]
    # Views made once: on arrays this small each one costs about as much as the arithmetic.
    a_xy, a_row, a_Y, a_three = factors[:2], factors[2], factors[3:].reshape(3, 3, n), factors[:3, None]
    depth, image = camera_points[2], camera_points[:2]
    rows_of = {id(E): (E[:6].reshape(12, n), E[6], E[6].reshape(2, n)) for E in stacks}

    def evaluate(R, t, E):
        """[J; r] [J; r]^T at the pose (R, t), with E filled; None when a point is not in front."""
        jacobian, r, r_uv = rows_of[id(E)]
        Y = R @ Xm
        np.add(Y, t.reshape(3, 1), out=camera_points)
        if not depth.min() > 0.0:
            return None
        inv_depth = 1.0 / depth
        xy = image * inv_depth
        np.multiply(xy, f, out=r_uv)
        r += offset
        a = f * inv_depth
        np.multiply(a, xy, out=a_xy)
        a_row[:] = a
        np.multiply(a_three, Y[None], out=a_Y)
        np.matmul(G_FROM_FACTORS, factors, out=jacobian)
        return E @ E.T

    M = evaluate(R, t, stacks[0])
    current = 0
    code, iteration = MAX_ITERATIONS, 0
    if M is None:
        code = BAD_START
    else:
        cost = 0.5 * float(M[6, 6])
        lam = lsq.LAMBDA_INITIAL
        while iteration < max_iterations:
            iteration += 1
            h = lsq.solve_damped(M[:6, :6], M[:6, 6], lam)
            if stopping(M[:6, 6], h, inv_scale, cost, lam):
                code = CONVERGED
                break
            R_t, t_t, _ = retract(R, t, f, h)
            M_t = evaluate(R_t, t_t, stacks[1 - current])
            accepted = M_t is not None and 0.5 * float(M_t[6, 6]) <= cost
            if accepted:
                R, t, M, cost, current = R_t, t_t, M_t, 0.5 * float(M_t[6, 6]), 1 - current
            lam, end = judged(accepted, lam, abs(t[2]) * inv_scale[2])
            if end is not None:
                code = end
                break
    if code == BAD_START:
        behind = int((R[2] @ Xm + t[2] <= 0.0).sum()), n
        residuals, rms, cond, covariance = np.full(2 * n, np.nan), np.nan, np.nan, np.full((6, 6), np.inf)
    else:
        behind = (0, 0)
        covariance, cond, code = conditioned(M[:6, :6], residual_variance(2.0 * cost, 2 * n - 6), code)
        cond, code = float(cond), int(code)
        rms = math.sqrt(2.0 * cost / (2 * n))
        residuals = stacks[current][6].reshape(2, n).T.ravel()
    return FitResult(
        # Never the caller's own arrays (a start behind the camera, or no step taken).
        pose=Pose(R.copy() if R is pose.R else R, t.copy() if t is pose.t else t),
        camera=camera,
        status=STATUS_NAMES[code],
        message=message(code, iteration, rms, cond, behind),
        iterations=iteration,
        rms_px=rms,
        residuals_px=residuals,
        covariance=covariance,
        condition_number=cond,
        projection="perspective",
        n_points=n,
    )


def _buffers(n, B):
    """The arrays of one iteration state for B problems of n points: the poses R (3, 3, B) and
    t (3, B), and what ``_evaluate_many`` fills at them."""
    return {"R": np.empty((3, 3, B)), "t": np.empty((3, B)), "r": np.empty((2, n, B)), "cost": np.empty(B),
            "A": np.empty((6, 6, B)), "g": np.empty((6, B))}


def _scratch(scratch, n, B):
    """The temporaries of ``_evaluate_many`` and ``_retract_into`` for B problems, kept in
    ``scratch`` by B (the working set shrinks as problems finish)."""
    buffers = scratch.get(B)
    if buffers is None:
        buffers = scratch[B] = {
            "UV": np.empty((4, 2, n, B)), "xy": np.empty((2, n, B)), "w": np.empty((n, B)), "Y": np.empty((3, n, B)),
            "product": np.empty((3, n, B)), "K": np.empty((3, 3, B)),
        }
    return buffers


def _evaluate_many(f, X, offset, state, scratch):
    """Fill ``state`` (``_buffers``) at its poses: residuals r (2, n, B), half their sum of squares
    cost (B,), the normal equations A (6, 6, B) and g (6, B) of the points' Jacobian; whether every
    point of each problem is in front (B,).

    Row ``(k, c)`` of the Jacobian (parameter k, image axis c) is ``a * UV`` with ``a = f / z``:
    ``u = (1, 0, -x, -x Y1, x Y0 + Y2, -Y1)``, ``v = (0, 1, -y, -y Y1 - Y2, y Y0, Y0)`` (the rows of
    ``G_FROM_FACTORS``), ``(x, y)`` the normalised image point and ``Y = R p``. With the rows
    scaled by ``a`` in place, every entry of ``A = J J^T`` and ``g = J r`` is one fused
    multiply-and-sum over the points (the constant entries of u and v leave sums of ``a`` times
    a row). Every array is written in place: a fresh array this large costs its page faults.
    """
    n, B = X.shape[1:]
    buffers = _scratch(scratch, n, B)
    UV, xy, w = buffers["UV"], buffers["xy"], buffers["w"]
    R, t, r, A, g = state["R"], state["t"], state["r"], state["A"], state["g"]
    # Y = R X as three products into the scratch: numpy 1's einsum is slower, numpy 2's no faster.
    Y, product = buffers["Y"], buffers["product"]
    np.multiply(R[:, 0, None], X[0], out=Y)
    for j in (1, 2):
        Y += np.multiply(R[:, j, None], X[j], out=product)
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


def _retract_into(R, t, h, trial, buffers):
    """``retract`` for many problems into the trial's R (3, 3, B) and t (3, B): the step's rotation
    by Rodrigues' formula ``I + a [w]x + b (w w^T - |w|^2 I)`` on the batch axis (the batched
    ``rotation_from_vector`` costs more than a whole evaluation here)."""
    w = h[3:6]
    theta2 = (w * w).sum(axis=0)
    small = theta2 < 1e-16
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.sqrt(theta2)
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
        b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / theta2)
    K = np.multiply(w[:, None] * b, w[None], out=buffers["K"])
    K[_DIAGONAL] += 1.0 - b * theta2
    aw = a * w
    for i, j, k in ((2, 1, 0), (0, 2, 1), (1, 0, 2)):
        K[i, j] += aw[k]
        K[j, i] -= aw[k]
    np.einsum("ij...,jk...->ik...", K, R, out=trial["R"])
    np.add(t, h[:3], out=trial["t"])


_DIAGONAL = (np.arange(3), np.arange(3))


def fit_many(camera, poses, X, uv, max_iterations):
    """``fit_pose_batch`` on plain points (``plain_points``): ``iterate``'s iteration, with A and g
    made from the points directly (``_evaluate_many``) in arrays reused from step to step."""
    B, n = X.shape[:2]
    f = camera.focal_px
    scratch = {}
    Xm = np.ascontiguousarray(X.transpose(2, 1, 0))
    offset = np.array(camera.principal_px).reshape(2, 1, 1) - uv.transpose(2, 1, 0)
    # The state iterated on and the trial state; a step swaps their arrays.
    state, spare = _buffers(n, B), _buffers(n, B)
    R, t = state["R"], state["t"]
    np.copyto(R, poses.R.transpose(1, 2, 0))
    np.copyto(t, poses.t.T)
    inv_scale = np.ones((6, B))
    inv_scale[:3] = 1.0 / np.maximum(np.maximum(np.sqrt((t * t).sum(axis=0)), np.abs(Xm).reshape(3 * n, B).max(axis=0)), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        valid = _evaluate_many(f, Xm, offset, state, scratch)
    codes = np.where(valid, MAX_ITERATIONS, BAD_START)
    behind = np.zeros((B, 2), dtype=int)
    # Every problem's final state is stored into these as it finishes (a bad start's is its start).
    out = {key: np.empty_like(state[key]) for key in ("R", "t", "r", "cost", "A")}
    iterations = np.zeros(B, dtype=int)
    index = np.arange(B)
    lam = np.full(B, lsq.LAMBDA_INITIAL)
    work = dict(state, X=Xm, offset=offset, inv_scale=inv_scale)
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
        """Store the problems ``which`` (mask over the working set) as done with ``code``; the
        positions kept when the working set is compacted, else None."""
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
        if alive.sum() <= 0.75 * len(alive):
            keep = np.flatnonzero(alive)
            work = {key: value[..., keep] for key, value in work.items()}
            index, lam, alive = index[keep], lam[keep], alive[keep]
            return keep
        return None

    # Finished problems still in the working set may step on to anything: no warnings from them.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        while iteration < max_iterations and len(index):
            iteration += 1
            h = lsq.solve_damped_last(work["A"], work["g"], lam)
            small = stopping(work["g"], h, work["inv_scale"], work["cost"], lam)
            if small.any():
                # Done without a trial.
                if (small | ~alive).all():
                    finish(small, CONVERGED)
                    break
                keep = finish(small, CONVERGED)
                if keep is not None:
                    h = h[:, keep]
            if len(spare["cost"]) != len(index):  # the working set was compacted
                spare = _buffers(n, len(index))
            trial = spare
            _retract_into(work["R"], work["t"], h, trial, _scratch(scratch, n, len(index)))
            valid_t = _evaluate_many(f, work["X"], work["offset"], trial, scratch)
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
            ran_away = accept & (np.abs(work["t"][2]) * work["inv_scale"][2] > RUNAWAY)
            if ran_away.any():
                diverged = ran_away if diverged is None else diverged | ran_away
            else:
                ran_away = None
            if diverged is not None and diverged.any():
                code = DIVERGED if ran_away is None else np.where(ran_away, RAN_AWAY, DIVERGED)
                if (diverged | ~alive).all():
                    finish(diverged, code)
                    break
                finish(diverged, code)
    keep = np.flatnonzero(alive)
    if len(keep):
        for key in out:
            out[key][..., index[keep]] = work[key][..., keep]
        iterations[index[keep]] = iteration
    # The state's normal equations are the covariance's (no weights): no second pass.
    squares = 2.0 * out["cost"]
    bad_start = codes == BAD_START
    A = out["A"]
    A[..., bad_start] = 0.0
    covariance, cond, codes = conditioned(A, residual_variance(squares, 2 * n - 6), codes)
    r, rms, t = out["r"].reshape(2 * n, B), np.sqrt(squares / (2 * n)), out["t"]
    if bad_start.any():
        r, rms, cond, t = marked_bad_starts(bad_start, r, rms, cond, t, poses.t.T)
    return BatchFitResult(
        pose=Pose(out["R"].transpose(2, 0, 1), t.T),
        camera=camera,
        focal_px=np.full(B, f),
        status=np.array(STATUS_NAMES)[codes],
        iterations=iterations,
        rms_px=rms,
        residuals_px=r.reshape(2, n, B).transpose(2, 1, 0).reshape(B, 2 * n),
        covariance=covariance.transpose(2, 0, 1),
        condition_number=cond,
        projection="perspective",
        n_points=n,
        _codes=codes,
        _behind=behind,
    )
