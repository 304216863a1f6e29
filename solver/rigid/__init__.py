"""Rigid fit of one part (a bone): Lowe's projection-parameter fit from point and line matches.

The seed paper (Lao & Pan 1999, sections 1.1, 1.2, 2.1) applies Lowe's Newton iteration: the
correction ``h`` of the pose parameters solves ``J h = -r`` in the least-squares sense, the pose
moves by ``h``, repeat. Here the iteration is Levenberg-Marquardt with Lowe's 1991 stabilisation
(``lsq``), optionally robust (iteratively reweighted).

Parameters and their order (``FitResult.parameters``, the covariance's axes):

- ``projection="perspective"`` (default): exact pinhole, ``u = f (x + tx) / (z + tz) + cx`` with
  ``(x, y, z) = R p``. Parameters ``(tx, ty, tz, phi_x, phi_y, phi_z[, f])``.
- ``projection="paper"``: the paper's Eq. 3-4, ``u = f x / (z + Dz) + Dx``, with Table 2's
  derivatives (which are exact for this model). Parameters ``(Dx, Dy, Dz, phi_x, phi_y, phi_z[, f])``;
  ``Dx, Dy`` in pixels (they include the principal point). The result is converted to a pinhole
  pose with the same ``R`` and ``t = ((Dx - cx) Dz / f, (Dy - cy) Dz / f, Dz)``: the pinhole pose
  that puts the model origin where the paper model puts it (image position and depth). The two
  models agree exactly only for points at the origin's depth (``z = 0``) or on the optical axis;
  elsewhere the paper model shifts a point by ``f tx z / (Dz (z + Dz))`` pixels, and the fitted
  rotation absorbs that (``tests/solver/test_rigid.py`` measures the bias on off-axis parts).

``phi`` are small rotations about the camera axes through the model origin, applied as
``R <- rotation_from_vector(phi) @ R`` (the paper's Table 1), so ``d (R p) / d phi = -skew(R p)``.

Residuals (pixels, predicted minus measured), in this order: each point's ``(du, dv)``, then for
each line the signed distances of the image segment's two endpoints from the infinite line through
the projected model segment (normal form, differentiated exactly through the normal), so an image
segment may be any visible stretch of the model segment.

The iteration: Levenberg-Marquardt (``lsq``) with lambda starting at 1e-3, divided by ten after
an accepted step and multiplied by ten after a rejected one. It stops, "converged", when a lightly
damped step falls below 1e-10 (relative) or promises less than 1e-6 of the objective; "diverged"
when no step lowers the objective (lambda above 1e10), when the part runs off beyond 1000 times its
starting distance, or when the start already puts it behind the camera; "ill_conditioned" when the
features leave a combination of parameters free (condition number of the Jacobi-scaled normal
matrix above 1e12; the covariance is then inf); "max_iterations" otherwise.

Files: ``fit`` (the three calls), ``results`` (what they return, statuses, covariance),
``projection`` (the models, residuals, Jacobians), ``inputs`` (checks and layout), ``prior``,
``robust``, ``iteration`` (Levenberg-Marquardt), ``fast_path`` (points-only fits without options);
the decisions behind them and their evidence: ``docs/decisions/rigid.md``.
"""
from .fit import feature_residuals, fit_pose, fit_pose_batch
from .prior import PosePrior
from .projection import PROJECTIONS
from .results import STATUSES, BatchFitResult, FitResult
from .robust import DEFAULT_ROBUST_SCALE_PX

__all__ = [
    "PROJECTIONS",
    "STATUSES",
    "DEFAULT_ROBUST_SCALE_PX",
    "PosePrior",
    "FitResult",
    "BatchFitResult",
    "fit_pose",
    "fit_pose_batch",
    "feature_residuals",
]
