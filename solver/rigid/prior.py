"""Lowe's stabilisation (1991, section 5) of a rigid fit: ``PosePrior``, its checks, and its
residuals and their Jacobian at a pose."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import vector_from_rotation
from ..validation import as_finite_array
from .projection import translation_from_paper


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
    package docstring says, with exact derivatives. Each finite sigma counts as one equation, so a
    part is solvable from fewer image equations than unknowns.
    """

    sigma_rotation_rad: object = np.inf
    sigma_translation: object = np.inf
    sigma_focal_px: object = np.inf
    rotation: object = None
    translation: object = None
    focal_px: object = None


def prior_terms(setup, data, R, p, f):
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
        t, dt = translation_from_paper(p, f, setup.principal)
        eye = np.eye(P).reshape((P, P) + (1,) * (R.ndim - 2))
        jac = np.broadcast_to(eye, (P, P) + R.shape[2:]).copy()
        jac[:3, :3] = dt[:, :3]
        if P == 7:
            jac[:3, 6] = dt[:, 3]
    parts = [t - data["t_target"], rotation]
    if P == 7:
        parts.append((f - data["f_target"])[None])
    return np.concatenate(parts), jac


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


def prior_arrays(prior, B, n_params, R0, t0, f0, lead):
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
