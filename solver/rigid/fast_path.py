"""Points-only fits with no options, in fewer numpy calls than the general path."""
from __future__ import annotations

import math
import threading

import numpy as np

from .. import lsq
from ..geometry import Pose, _rotation_entries
from .iteration import BAD_START, CONVERGED, DECREASE_TOLERANCE, DIVERGED, ILL_CONDITIONED, MAX_ITERATIONS, RAN_AWAY, RUNAWAY, STEP_TOLERANCE
from .projection import G_FROM_FACTORS
from .results import STATUS_NAMES, BatchFitResult, FitResult, message


# The common case of fit_pose: perspective, points only, fixed focal length, no prior, no robust
# loss, no weights. The same iteration as ``iterate_single`` (and the same arithmetic up to
# roundoff) in fewer numpy calls: one problem is a few small arrays, so the time is per-call
# overhead, and the 6 x 6 algebra runs on Python floats.


def plain_points(points, pose, max_iterations):
    """(X (N, 3), uv (N, 2)) ready for ``fit_plain``, or None to take the general path (which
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


def fit_plain(camera, pose, X, uv, max_iterations):
    """``fit_pose`` on plain points (``plain_points``), or None when one is not finite (the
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
        np.matmul(G_FROM_FACTORS, factors, out=jacobian)
        return E @ E.T

    M = evaluate(R, t, stacks[0])
    current = 0
    code, iteration = MAX_ITERATIONS, 0
    if M is None:
        code = BAD_START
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
                max(abs(h0) * inv_distance, abs(h1) * inv_distance, abs(h2) * inv_distance, abs(h3), abs(h4), abs(h5)) <= STEP_TOLERANCE
                or -0.5 * (rows[0][6] * h0 + rows[1][6] * h1 + rows[2][6] * h2 + rows[3][6] * h3 + rows[4][6] * h4 + rows[5][6] * h5)
                <= DECREASE_TOLERANCE * cost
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
                    if abs(tf[2]) * inv_distance > RUNAWAY:
                        code = RAN_AWAY
                        break
                else:
                    lam = lsq.raised(lam)
                    if lam > lsq.LAMBDA_MAX:
                        code = DIVERGED
                        break
            if small:
                code = CONVERGED
                break
    if code == BAD_START:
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
            if code in (CONVERGED, MAX_ITERATIONS):
                code = ILL_CONDITIONED
        rms = math.sqrt(squares / (2 * n))
        residuals = r.reshape(2, n).T.ravel()
    return FitResult(
        # Never the caller's own arrays (a start behind the camera, or no step taken).
        pose=Pose._checked(R.copy() if R is pose.R else R, t.copy() if t is pose.t else t),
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


def plain_batch(points, poses, max_iterations):
    """(X (B, N, 3), uv (B, N, 2)) ready for ``fit_plain_batch``, or None to take the general path."""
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
    """The arrays of one iteration state of ``fit_plain_batch`` for B problems of n points."""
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


# The arrays of the last ``fit_plain_batch`` in each thread, kept for the next call of the same
# size up to this many bytes (2000 problems of 8 points take 7 MB). A fresh array this large is
# new memory from the system, and on this machine faulting its pages in cost 40 % of a batch.
_WORKSPACE_BYTES = 64 << 20
_WORKSPACE = threading.local()


def _workspace(n, B):
    """Arrays for ``fit_plain_batch`` on B problems of n points: the inputs in its layout, two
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
    ``G_FROM_FACTORS``), ``(x, y)`` the normalised image point and ``Y = R p``. With the rows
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


def fit_plain_batch(camera, poses, X, uv, max_iterations):
    """``fit_pose_batch`` on validated plain points (``plain_batch``): the iteration of ``iterate``."""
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
    codes = np.where(valid, MAX_ITERATIONS, BAD_START)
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
            small = light & ((np.maximum(step, np.abs(h[3:]).max(axis=0)) <= STEP_TOLERANCE) | (decrease <= DECREASE_TOLERANCE * work["cost"]))
            if small.any():
                # Done without a trial.
                if (small | ~alive).all():
                    finish(small, CONVERGED)
                    break
                keep = finish(small, CONVERGED)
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
            ran_away = accept & (np.abs(work["t"][2]) * work["inv_distance"] > RUNAWAY)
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
    for size in [size for size in scratch if size != B]:  # the shrunken working sets'
        del scratch[size]
    # The state's normal equations are the covariance's (no weights): no second pass.
    squares = 2.0 * out["cost"]
    dof = 2 * n - 6
    variance = squares / dof if dof > 0 else np.ones(B)
    bad_start = codes == BAD_START
    A = out["A"]
    if bad_start.any():
        A[..., bad_start] = 0.0
    inverse, cond = lsq._scaled_inverse_arrays(A, ws["A_work"])
    determined = cond <= lsq.ILL_CONDITIONED
    with np.errstate(invalid="ignore"):
        covariance = inverse * variance
    if not determined.all():
        covariance = np.where(determined, covariance, np.inf)
        codes = np.where(((codes == CONVERGED) | (codes == MAX_ITERATIONS)) & ~determined, ILL_CONDITIONED, codes)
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
        status=np.array(STATUS_NAMES)[codes],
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
