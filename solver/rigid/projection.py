"""Where a part's model points land in the image under the two projection models, the residuals
of its point and line features there, and their exact Jacobians (the package docstring states the
models and the residuals' order).

Layout of every array in the iteration ("structure of arrays"): components and features first,
problems last, e.g. model points (3, N'), Jacobian (P, K), normal matrix (P, P) for one problem
and (3, N', B), (P, K, B), (P, P, B) for B problems. Each quantity is then one numpy operation
on a whole array whatever the batch, the batch runs along the contiguous axis, and one problem
is simply the layout with no batch axis. Residual rows: every point's du, then every point's
dv, then each line's two endpoint distances; ``Setup.order`` restores the public order.
"""
from __future__ import annotations

import numpy as np

from ..geometry import _line_distances


PROJECTIONS = ("perspective", "paper")


def parameter_names(projection: str, with_focal: bool) -> tuple:
    position = ("tx", "ty", "tz") if projection == "perspective" else ("Dx", "Dy", "Dz")
    return position + ("phi_x", "phi_y", "phi_z") + (("focal_px",) if with_focal else ())


def _column(v, ndim):
    """A (C,) vector shaped (C, 1, ...) to broadcast against (C, ...) arrays of ``ndim`` axes."""
    return v.reshape(v.shape + (1,) * (ndim - 1))


def translation_from_paper(D, f, principal):
    """Paper parameters D (3, ...) -> pinhole t (3, ...) (package docstring) and d t / d (D, f) (3, 4, ...)."""
    Dz = D[2]
    offset = D[:2] - _column(principal, D.ndim)
    t = np.concatenate([offset * (Dz / f), Dz[None]])
    jac = np.zeros((3, 4) + D.shape[1:])
    jac[0, 0] = jac[1, 1] = Dz / f
    jac[:2, 2] = offset / f
    jac[2, 2] = 1.0
    jac[:2, 3] = -offset * (Dz / (f * f))
    return t, jac


def paper_from_translation(t, f, principal):
    with np.errstate(divide="ignore", invalid="ignore"):
        uv0 = f[..., None] * t[..., :2] / t[..., 2:3] + principal
    return np.concatenate([uv0, t[..., 2:3]], axis=-1)


def _rotate(R, X):
    """R (3, 3, ...) applied to X (3, N, ...): (3, N, ...)."""
    if R.ndim == 2:
        return R @ X
    # One pass without temporaries (the broadcast products make three).
    return np.einsum("ij...,jn...->in...", R, X)


def _project(setup, data, R, p, f):
    """Image points uv (2, N', ...), d uv / d (position, phi[, f]) G (P, 2, N', ...), depths (N', ...).

    ``d uv / d X_cam = (f / z) [[1, 0, -x/z], [0, 1, -y/z]]`` times ``d X_cam / d (position, phi)
    = [I | -skew(R p)]`` (the paper's Table 1; for the paper model du/dDx = 1, Table 2). Every
    entry of G is one of the factors ``s = (a x, a y, a)`` (``a = f / z``, ``x, y`` the normalised
    image point) or of their products with ``R p``, or a sum of two of them: one product of a
    constant matrix (``G_FROM_FACTORS``) with the stacked factors gives all of G, in a handful of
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
        G = (G_FROM_FACTORS @ factors).reshape((6, 2) + shape)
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


G_FROM_FACTORS = _g_from_factors()
# Each row's nonzero (column, coefficient) pairs, for the batch (coefficients are +-1).
_G_TERMS = tuple(tuple((int(i), float(row[i])) for i in np.flatnonzero(row)) for row in G_FROM_FACTORS)


def evaluate(setup, data, R, p, f):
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
