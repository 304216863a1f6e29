"""The rigid fit's three calls: ``fit_pose``, ``fit_pose_batch`` and ``feature_residuals`` (the
package docstring says what they compute). Each checks its input once, then fits (the fast path
or the general one) or evaluates, and returns its result."""
from __future__ import annotations

import numpy as np

from ..blas import single_threaded
from ..geometry import Camera, Pose
from .fast_path import fit_many, fit_one, plain_points
from .inputs import check_solvable, prepare
from .iteration import iterate, iterate_single
from .prior import PosePrior
from .projection import evaluate
from .results import STATUS_NAMES, BatchFitResult, FitResult, finish, message, public_layout


def _fit(camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, lead):
    """Validate once, fit every problem, return the setup and the per-problem arrays of ``finish``."""
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations!r}")
    setup, data, R0, p0, f0, counts = prepare(camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, lead)
    check_solvable(setup, counts, lead)
    if lead:
        state, codes, behind = iterate(setup, data, R0.transpose(1, 2, 0).copy(), p0.T.copy(), f0, int(max_iterations))
    else:
        state, codes, behind = iterate_single(setup, data, R0[0], p0[0], f0[0], int(max_iterations))
    return setup, public_layout(setup, finish(setup, data, state, codes, behind))


def feature_residuals(camera, pose, points=None, lines=None, projection="perspective", solve_focal=False, weights=None):
    """What the fit minimises, at a given pose: residuals (K,) in pixels and their Jacobian (K, P).

    Arguments as ``fit_pose`` (a Pose with a leading batch axis B gives (B, K) and (B, K, P), with
    features shaped as for ``fit_pose_batch``). Rows in the package docstring's order, columns over
    ``FitResult.parameters``, derivatives with respect to the corrections the fit applies. Masked
    (zero-weight) features give zero rows. For checks, diagnostics and plots.
    """
    lead = (None,) if np.ndim(getattr(pose, "R", None)) == 3 else ()
    setup, data, R0, p0, f0, _ = prepare(camera, pose, points, lines, weights, projection, solve_focal, None, None, lead)
    if lead:
        r, J, _ = evaluate(setup, data, R0.transpose(1, 2, 0), p0.T, f0)
        return r[setup.order].T, J[:, setup.order].transpose(2, 1, 0)
    r, J, _ = evaluate(setup, data, R0[0], p0[0], f0[0])
    return r[setup.order], J[:, setup.order].T


@single_threaded
def fit_pose(
    camera: Camera,
    initial_pose: Pose,
    points=None,
    lines=None,
    projection: str = "perspective",
    solve_focal: bool = False,
    prior: PosePrior | None = None,
    robust=None,
    max_iterations: int = 50,
    weights=None,
) -> FitResult:
    """Fit the pose of one rigid part to its image features.

    camera: Camera (its focal length is the start, and the answer unless solve_focal).
    initial_pose: Pose with R (3, 3), t (3,), model -> camera; the part must start in front of it.
    points: (model_xyz (N, 3), image_uv (N, 2)) in model units and pixels, or None.
    lines: (model_segments (M, 2, 3), image_segments (M, 2, 2)), or None. An image segment may be
    any visible stretch of its model segment's projection; only its line matters.
    projection: "perspective" (exact pinhole) or "paper" (Eq. 3-4, see the package docstring).
    solve_focal: also fit the focal length (a seventh parameter).
    prior: PosePrior for Lowe's stabilisation, or None.
    robust: None, "huber", "tukey" (scale for 1 px noise, DEFAULT_ROBUST_SCALE_PX) or
    (kind, scale_px) with the threshold in pixels; applied per residual (a point's du and dv,
    a line's two endpoint distances). "tukey" starts with a threshold read from the residuals'
    spread (4.685 x 1.4826 x median |r|) and shrinks it, one converged fit after another, to
    its scale, so that a start many pixels off does not reject every feature.
    max_iterations: limit on linear solves.
    weights: (point_weights (N,), line_weights (M,)), either may be None; a feature's residuals
    count with its weight (0 leaves it out).

    Invalid input raises ValueError naming the array; everything the iteration finds (a start
    behind the camera, no progress, rank deficiency) is the result's status and message.
    """
    plain = plain_points(camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, False)
    if plain is not None:
        return fit_one(camera, initial_pose, *plain, max_iterations)
    setup, out = _fit(camera, initial_pose, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, ())
    code = int(out["codes"])
    return FitResult(
        pose=Pose(out["R"], out["t"]),
        camera=camera.with_focal(float(out["f"])) if solve_focal else camera,
        status=STATUS_NAMES[code],
        message=message(code, out["iterations"], float(out["rms"]), float(out["cond"]), out["behind"]),
        iterations=out["iterations"],
        rms_px=float(out["rms"]),
        residuals_px=out["r"],
        covariance=out["covariance"],
        condition_number=float(out["cond"]),
        projection=projection,
        n_points=setup.n_points,
    )


@single_threaded
def fit_pose_batch(
    camera: Camera,
    initial_poses: Pose,
    points=None,
    lines=None,
    weights=None,
    projection: str = "perspective",
    solve_focal: bool = False,
    prior: PosePrior | None = None,
    robust=None,
    max_iterations: int = 50,
) -> BatchFitResult:
    """``fit_pose`` on B independent problems at once, vectorised over the batch.

    initial_poses: Pose with R (B, 3, 3), t (B, 3); points: (X (B, N, 3), uv (B, N, 2));
    lines: (L (B, M, 2, 3), l (B, M, 2, 2)); weights: (point_weights (B, N), line_weights (B, M)),
    0 for padding, so problems with fewer features fit in one array (padding may hold any finite
    values). All problems share the camera and the settings; prior fields may carry the batch axis.
    Each problem gets the same answer as ``fit_pose`` on its unpadded features.
    """
    plain = plain_points(camera, initial_poses, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, True)
    if plain is not None:
        return fit_many(camera, initial_poses, *plain, max_iterations)
    setup, out = _fit(camera, initial_poses, points, lines, weights, projection, solve_focal, prior, robust, max_iterations, (None,))
    return BatchFitResult(
        pose=Pose(out["R"], out["t"]),
        camera=camera,
        focal_px=out["f"],
        status=np.array(STATUS_NAMES)[out["codes"]],
        iterations=out["iterations"],
        rms_px=out["rms"],
        residuals_px=out["r"],
        covariance=out["covariance"],
        condition_number=out["cond"],
        projection=projection,
        n_points=setup.n_points,
        _codes=out["codes"],
        _behind=out["behind"],
    )
