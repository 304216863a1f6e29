"""The paper's per-bone mode (2.2): bones with enough features fitted rigidly, then joined.

Every bone with at least ``RIGID_EQUATIONS`` image equations (three lines, three points, or a line
through its joints and one more line) is fitted alone with ``rigid.fit_pose_batch``. Those poses
are joined into the skeleton by least squares (``PoseRows``): each fitted bone's position and
orientation, weighted by the inverse covariance of its own fit, become observations of the
skeleton parameters, so bone lengths are kept and children stay attached. Bones with fewer
features are solved in the same step from their image features, bones without any stay at the
prior.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .features import bone_equations
from .geometry import Pose, inverse_right_jacobian, vector_from_rotation
from .objective import GroundRows, ImageRows, Problem
from .rigid import fit_pose_batch
from .settings import robust_phases
from .skeleton import Skeleton, SkeletonPose

if TYPE_CHECKING:
    from .frame import View

__all__ = ["RIGID_EQUATIONS", "PoseRows", "rigid_fits", "per_bone_problem"]

# Fewer equations than this and a bone's rigid fit is underdetermined (6 pose parameters).
RIGID_EQUATIONS = 6
# The smallest variance (m^2, rad^2) a rigid fit's covariance is taken to have (``rigid_fits``).
_TINY_VARIANCE = 1e-24


class PoseRows:
    """Per-bone mode: each rigidly fitted bone's pose as an observation of the skeleton.

    Residual per fitted bone: (head - fitted position, log(W @ fitted_R^T)) in camera axes, the
    parameters of ``rigid`` (translation, then rotation about the camera axes), whitened with the
    Cholesky factor of the fit's inverse covariance, so the join weighs each fit by its precision.
    """

    robust = False

    def __init__(self, skeleton: Skeleton, view: View, bones, R_fit, t_fit, information):
        self.skeleton = skeleton
        self.view = view
        self.bones = np.asarray(bones, dtype=np.intp)
        self.R_fit = R_fit
        self.t_fit = t_fit
        # information = V diag(w) V^T, so e^T information e = |diag(sqrt(w)) V^T e|^2. Not a
        # Cholesky factor: a fit that barely sees one direction (a bone's twist about itself, its
        # surface lines close to its axis) has information with a condition number near 1e11, and
        # rounding can leave it not positive definite; a direction rounding puts below zero gets no weight.
        w, V = np.linalg.eigh(0.5 * (information + np.swapaxes(information, -1, -2)))
        self.whiten = np.sqrt(np.clip(w, 0.0, None))[..., :, None] * np.swapaxes(V, -1, -2)
        self.weights = np.ones(6 * len(self.bones))
        self.n_rows = 6 * len(self.bones)

    def detached(self):
        """These rows keep no caches (``Problem.detached``)."""
        return self

    def _errors(self, pose):
        W, H = self.skeleton.forward(pose)
        Wc = self.view.R @ W[..., self.bones, :, :]
        Hc = H[..., self.bones, :] @ self.view.R.T + self.view.t
        rot = vector_from_rotation(Wc @ np.swapaxes(self.R_fit, -1, -2))
        return np.concatenate([Hc - self.t_fit, rot], axis=-1), W, H

    def residuals(self, pose, focal, frames=None):
        """Whitened pose errors; frames (see ``ImageRows.residuals``) are not used."""
        e, _, _ = self._errors(pose)
        r = np.einsum("bij,...bj->...bi", self.whiten, e)
        return r.reshape(r.shape[:-2] + (-1,)), np.ones(r.shape[:-2], dtype=bool)

    def linearise(self, pose, focal):
        e, W, H = self._errors(pose)
        sk = self.skeleton
        Wc = self.view.R @ W
        Hc = H @ self.view.R.T + self.view.t
        J_pos = sk.point_jacobian(Wc, Hc, self.bones, Hc[self.bones], frame=self.view.R)
        # A rotation delta_a of an ancestor turns the bone by omega = Wc_a delta_a (camera axes).
        n = len(sk)
        J_rot = np.zeros((len(self.bones), 3, J_pos.shape[-1]))
        turn = Wc[None] * sk.ancestors[self.bones][:, :, None, None]
        dlog = np.swapaxes(inverse_right_jacobian(e[:, 3:]), -1, -2)
        J_rot[:, :, : 3 * n] = (dlog[:, None] @ turn).transpose(0, 2, 1, 3).reshape(len(self.bones), 3, 3 * n)
        J = np.concatenate([J_pos, J_rot], axis=1)
        if self.view.solve_focal:
            J = np.concatenate([J, np.zeros(J.shape[:2] + (1,))], axis=-1)
        r = np.einsum("bij,bj->bi", self.whiten, e).ravel()
        return r, (self.whiten @ J).reshape(-1, J.shape[-1])


def rigid_fits(frame, base: SkeletonPose):
    skeleton, view, fs, settings = frame.skeleton, frame.view, frame.features, frame.settings
    """The paper's per-part fits: (bones, R (B, 3, 3), t (B, 3), information (B, 6, 6)) for every
    bone with enough features whose fit converged and is well conditioned."""
    fs = fs.select(fs.weight > 0.0)
    bones = np.flatnonzero(bone_equations(skeleton, fs) >= RIGID_EQUATIONS)
    if not len(bones):
        return bones, None, None, None
    joint = fs.is_line & fs.endpoints_are_joints
    pure = fs.is_line & ~fs.endpoints_are_joints
    # Points per feature: a joint line's two endpoints, or a point.
    p_model = np.concatenate([fs.model[joint, 0], fs.model[joint, 1], fs.model[~fs.is_line, 0]])
    p_image = np.concatenate([fs.image[joint, 0], fs.image[joint, 1], fs.image[~fs.is_line, 0]])
    p_bone = np.concatenate([fs.bone[joint], fs.bone[joint], fs.bone[~fs.is_line]])
    p_weight = np.concatenate([fs.weight[joint], fs.weight[joint], fs.weight[~fs.is_line]])
    X, uv, pw = _padded(bones, p_bone, p_model, p_image, p_weight)
    L, l, lw = _padded(bones, fs.bone[pure], fs.model[pure], fs.image[pure], fs.weight[pure])
    W, H = skeleton.forward(base)
    R0 = view.R @ W[bones]
    t0 = H[bones] @ view.R.T + view.t
    kind, scale = robust_phases(settings)[-1]
    fit = fit_pose_batch(
        view.camera,
        Pose(R0, t0),
        points=(X, uv) if X.shape[1] else None,
        lines=(L, l) if L.shape[1] else None,
        weights=(pw if X.shape[1] else None, lw if L.shape[1] else None),
        robust=None if kind is None else (kind, scale),
        max_iterations=settings.max_iterations,
    )
    good = np.isin(fit.status, ("converged", "max_iterations")) & np.all(np.isfinite(fit.covariance), axis=(1, 2))
    cov = fit.covariance[good][:, :6, :6]
    # information = inv(covariance), through its eigen-decomposition with the variances floored: a
    # fit with no residual at all (exact features, variance 0: covariance 0) is held as tightly as
    # floats allow instead of failing to invert. The floor is far below any conditioned fit's.
    c, V = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, -1, -2)))
    c = np.maximum(c, np.maximum(c[..., -1:] * 1e-15, _TINY_VARIANCE))
    information = (V / c[..., None, :]) @ np.swapaxes(V, -1, -2)
    return bones[good], fit.pose.R[good], fit.pose.t[good], information


def _padded(bones, owner, model, image, weight):
    """Group features by bone into (B, K, ...) arrays padded with weight 0 (copies of a real row)."""
    counts = np.array([np.count_nonzero(owner == b) for b in bones])
    K = int(counts.max()) if len(counts) else 0
    shape = (len(bones), K)
    M = np.zeros(shape + model.shape[1:])
    I = np.zeros(shape + image.shape[1:])
    w = np.zeros(shape)
    for k, b in enumerate(bones):
        idx = np.flatnonzero(owner == b)
        if len(idx):
            # Padding repeats a real feature so that no padded line has zero length.
            fill = np.concatenate([idx, np.full(K - len(idx), idx[0])])
            M[k], I[k], w[k, : len(idx)] = model[fill], image[fill], weight[idx]
    return M, I, w


def per_bone_problem(frame, priors, base):
    """The paper's mode: rigid fits of the bones that have enough features (in the first view),
    joined by ``PoseRows``, plus the image rows of the other bones and of every other view.
    Returns (problem, rigid (N,) bool)."""
    skeleton, view, fs, settings = frame.skeleton, frame.view, frame.features, frame.settings
    bones, R_fit, t_fit, info = rigid_fits(frame, base)
    rigid = np.zeros(len(skeleton), dtype=bool)
    rigid[bones] = True
    rest = fs.select(~rigid[fs.bone])
    rows = [PoseRows(skeleton, view, bones, R_fit, t_fit, info)] if len(bones) else []
    if np.any(rest.weight > 0.0):
        rows.append(ImageRows(skeleton, view, rest, settings.feature_sigma_px))
    # The other cameras' features all stay image rows: the rigid fits are the first view's.
    rows += [r for r in frame.image_rows(frame.views[1:]) if np.any(r.features.weight > 0.0)]
    if settings.ground is not None:
        rows.append(GroundRows(skeleton, view, settings.ground))
    return Problem(skeleton, view, rows, priors, settings), rigid
