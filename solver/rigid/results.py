"""What a rigid fit returns: ``FitResult`` and ``BatchFitResult``, the statuses and their
messages, and the conditioning and covariance at the solution, which decide the last status."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import lsq
from ..geometry import Camera, Pose
from .iteration import (
    BAD_START, CONVERGED, ILL_CONDITIONED, MAX_ITERATIONS, RAN_AWAY, RUNAWAY, STEP_TOLERANCE, dot,
)
from .projection import parameter_names, translation_from_paper
from .robust import residual_weights


STATUSES = ("converged", "max_iterations", "diverged", "ill_conditioned")
# The status of each of ``iteration``'s codes: a start behind the camera and a part running off to
# infinity are "diverged" with their own messages.
STATUS_NAMES = STATUSES + ("diverged", "diverged")


@dataclass(frozen=True)
class FitResult:
    """The outcome of ``fit_pose``.

    pose: the fitted model -> camera Pose; camera: the input camera, with the refined focal length
    when solve_focal; status: one of STATUSES, explained in message; iterations: linear solves
    (accepted and rejected steps); rms_px: root mean square residual over the features, weighted
    by the feature weights (outliers included); residuals_px: (2N + 2M,) in the package docstring's order;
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
        return parameter_names(self.projection, self.covariance.shape[-1] == 7)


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
        return message(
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
        return parameter_names(self.projection, self.covariance.shape[-1] == 7)


def message(code, iterations, rms, cond, behind) -> str:
    if code == BAD_START:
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
    if code == ILL_CONDITIONED:
        return (
            f"the features do not determine the pose: condition number {cond:.3g} > {lsq.ILL_CONDITIONED:.0e} "
            "(points or lines nearly collinear, or focal length from a shallow part); add features or a prior"
        )
    fit = f"rms {rms:.3g} px, condition number {cond:.3g}"
    if code == CONVERGED:
        return f"converged in {iterations} iterations, {fit}"
    if code == MAX_ITERATIONS:
        return f"stopped after {iterations} iterations before the step fell below {STEP_TOLERANCE:g}, {fit}"
    if code == RAN_AWAY:
        return (
            f"the part ran off to more than {RUNAWAY:g} times its starting distance after {iterations} iterations, "
            f"{fit}: the features fit a vanishing part best; check the correspondences or the initial pose"
        )
    return (
        f"no step lowers the error any more (damping above {lsq.LAMBDA_MAX:.0e}) after {iterations} iterations, "
        f"{fit}: the initial pose is probably too far off"
    )


def finish(setup, data, state, codes, behind):
    """Conditioning and covariance at the solution, the statuses they imply, the result (still in
    the iteration's layout; ``public_layout`` converts it)."""
    R, p, f, r, J = state["R"], state["p"], state["f"], state["r"], state["J"]
    P = setup.n_params
    bad_start = codes == BAD_START
    if bad_start.any():
        # Nothing was fitted: keep the numbers of a start behind the camera out of the arithmetic.
        r = np.where(bad_start, 0.0, r)
        J = np.where(bad_start, 1.0, J)
    w = data["w"]
    weights = residual_weights(setup, data, r, state["threshold"])
    A, g = lsq.normal_equations_last(J, r, weights)
    if weights is None:
        squares, equations = dot(r, r), r.shape[0]
    else:
        squares, equations = dot(weights * r, r), (weights > 0.0).sum(axis=0)
    variance = residual_variance(squares, equations - P)
    # inv(A / s^2 + prior) = s^2 inv(A + s^2 prior), which stays finite for a noise-free fit (s = 0).
    if setup.has_prior:
        A, _ = lsq.add_prior_last(A, g, data["precision"] * variance, state["rp"], state["Jp"])
    covariance, cond, codes = conditioned(A, variance, codes)
    rms = np.sqrt(dot(r, r) / r.shape[0] if w is None else dot(w * r, r) / w.sum(axis=0))
    t = p if setup.projection == "perspective" else translation_from_paper(p, f, setup.principal)[0]
    if bad_start.any():
        r, rms, cond, t = marked_bad_starts(bad_start, r, rms, cond, t, data["t0"])
    return {
        "R": R, "t": t, "f": f, "codes": codes, "iterations": state["iterations"], "rms": rms, "r": r,
        "covariance": covariance, "cond": cond, "behind": behind,
    }


def residual_variance(squares, dof):
    """The residual variance ``s^2 = squares / dof``, 1 px^2 where there are no more equations
    than unknowns; a float for one problem."""
    if np.ndim(squares) == 0 and np.ndim(dof) == 0:
        return float(squares) / int(dof) if dof > 0 else 1.0
    return np.where(dof > 0, squares / np.maximum(dof, 1), 1.0)


def conditioned(A, variance, codes):
    """The covariance ``variance * A^-1`` (P, P, ...), all inf where the features do not determine
    the pose, the condition number (...), and the codes with such a converged or stopped fit made
    ILL_CONDITIONED (a fit that ran off or stalled says so: ill-conditioning there is a
    consequence, not the cause)."""
    inverse, cond = lsq.scaled_inverse_last(A)
    determined = cond <= lsq.ILL_CONDITIONED
    if np.ndim(cond) == 0:
        covariance = variance * inverse if determined else np.full(A.shape, np.inf)
        if not determined and int(codes) in (CONVERGED, MAX_ITERATIONS):
            codes = np.array(ILL_CONDITIONED)
        return covariance, cond, codes
    with np.errstate(invalid="ignore"):
        covariance = np.where(determined, variance * inverse, np.inf)
    codes = np.where(((codes == CONVERGED) | (codes == MAX_ITERATIONS)) & ~determined, ILL_CONDITIONED, codes)
    return covariance, cond, codes


def marked_bad_starts(bad_start, r, rms, cond, t, t0):
    """Residuals, rms and condition number NaN and the pose's translation the start's where the
    start put the part behind the camera (nothing was fitted)."""
    return np.where(bad_start, np.nan, r), np.where(bad_start, np.nan, rms), np.where(bad_start, np.nan, cond), np.where(bad_start, t0, t)


def public_layout(setup, out):
    """``finish``'s result in the public layout: the batch axis first, residuals in feature order."""
    r = out["r"][setup.order]
    if np.ndim(out["f"]):
        out = dict(out, R=out["R"].transpose(2, 0, 1), t=out["t"].T, r=r.T, covariance=out["covariance"].transpose(2, 0, 1))
    else:
        out = dict(out, r=r)
    return out
