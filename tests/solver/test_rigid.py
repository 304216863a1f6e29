"""The rigid fit (issue 3): Jacobians, recovery, convergence basin, accuracy against OpenCV,
lines, focal length, outliers, the paper model's bias, priors, batching and bad input.

Every test is seeded; the statistical ones print their figures (run with -s to see them).
"""
import cv2
import numpy as np
import pytest
from rigid_scenes import (
    CAMERA,
    partial_segments,
    perturbed,
    project,
    project_paper,
    random_part,
    random_rotation,
    rotation_error_deg,
)

from video_animation_studio.solver import Pose, PosePrior, fit_pose, fit_pose_batch
from video_animation_studio.solver.geometry import rotation_from_vector
from video_animation_studio.solver.rigid import PROJECTIONS, feature_residuals


def _paper_position(t, camera):
    """The documented conversion, written independently: pinhole t -> paper (Dx, Dy, Dz)."""
    return np.concatenate([camera.focal_px * t[..., :2] / t[..., 2:3] + camera.principal, t[..., 2:3]], axis=-1)


def _translation(D, camera):
    return np.concatenate([(D[..., :2] - camera.principal) * D[..., 2:3] / camera.focal_px, D[..., 2:3]], axis=-1)


def _features(rng, kind, R, t, n=6):
    """Points and/or partial line segments of a part, seen from a pose other than (R, t)."""
    _, _, X, L = random_part(rng, n, n)
    X, L = X * 1.5, L * 1.5
    points = (X, project(R, t, X) + rng.normal(0.0, 3.0, (n, 2))) if kind in ("points", "both") else None
    lines = (L, partial_segments(rng, R, t, L, 3.0)) if kind in ("lines", "both") else None
    return points, lines


def _shifted(pose, camera, projection, k, step):
    """Pose and camera after adding ``step`` to parameter k of the fit's parametrisation."""
    R, t, f = pose.R, pose.t, camera.focal_px
    if 3 <= k < 6:
        e = np.zeros(3)
        e[k - 3] = step
        return Pose(rotation_from_vector(e) @ R, t), camera
    if projection == "perspective":
        if k < 3:
            t = t.copy()
            t[..., k] += step
            return Pose(R, t), camera
        return pose, camera.with_focal(f + step)
    D = _paper_position(t, camera)
    if k < 3:
        D[..., k] += step
        return Pose(R, _translation(D, camera)), camera
    # A new focal length with Dx, Dy, Dz held: the pinhole t they stand for moves with it.
    shifted = camera.with_focal(f + step)
    return Pose(R, _translation(D, shifted)), shifted


@pytest.mark.parametrize("projection", PROJECTIONS)
@pytest.mark.parametrize("solve_focal", [False, True])
@pytest.mark.parametrize("kind", ["points", "lines", "both"])
@pytest.mark.parametrize("batched", [False, True])
def test_jacobian_matches_finite_differences(projection, solve_focal, kind, batched):
    rng = np.random.default_rng(hash((projection, solve_focal, kind, batched)) % 2**32)
    R, t, _, _ = random_part(rng)
    points, lines = _features(rng, kind, R, t)
    # Evaluate away from the solution, so that the line normals' own derivatives matter.
    R1, t1 = perturbed(rng, R, t, 8.0, 0.05)
    if batched:
        B = 3
        pose = Pose(np.stack([R1, R, R1]), np.stack([t1, t1, t]))
        points = None if points is None else tuple(np.stack([a] * B) for a in points)
        lines = None if lines is None else tuple(np.stack([a] * B) for a in lines)
    else:
        pose = Pose(R1, t1)
    r, J = feature_residuals(CAMERA, pose, points, lines, projection, solve_focal)
    steps = [1e-6 * np.linalg.norm(t)] * 3 if projection == "perspective" else [1e-3, 1e-3, 1e-6 * t[2]]
    steps += [1e-6] * 3 + ([1e-3] if solve_focal else [])
    assert J.shape[-1] == len(steps)
    for k, step in enumerate(steps):
        pose_p, cam_p = _shifted(pose, CAMERA, projection, k, step)
        pose_m, cam_m = _shifted(pose, CAMERA, projection, k, -step)
        plus = feature_residuals(cam_p, pose_p, points, lines, projection, solve_focal)[0]
        minus = feature_residuals(cam_m, pose_m, points, lines, projection, solve_focal)[0]
        numeric = (plus - minus) / (2 * step)
        scale = np.abs(J[..., k]).max()
        np.testing.assert_allclose(J[..., k], numeric, atol=1e-6 * scale + 1e-9, rtol=1e-5, err_msg=f"parameter {k}")


def _noise_free(rng, kind, projection):
    R, t, X, L = random_part(rng, 6, 6)
    projector = project if projection == "perspective" else project_paper
    points = (X, projector(R, t, X)) if kind in ("points", "both") else None
    lines = (L, partial_segments(rng, R, t, L, projector=projector)) if kind in ("lines", "both") else None
    return R, t, points, lines


@pytest.mark.parametrize("projection", PROJECTIONS)
@pytest.mark.parametrize("kind", ["points", "lines", "both"])
def test_noise_free_recovery_from_up_to_40_degrees(projection, kind):
    rng = np.random.default_rng(7)
    worst = 0.0
    for degrees in (10, 20, 30, 40):
        for _ in range(5):
            R, t, points, lines = _noise_free(rng, kind, projection)
            R0, t0 = perturbed(rng, R, t, degrees, 0.1)
            fit = fit_pose(CAMERA, Pose(R0, t0), points=points, lines=lines, projection=projection)
            error = np.radians(rotation_error_deg(fit.pose.R, R))
            assert fit.status == "converged", fit.message
            assert error < 1e-8, f"{degrees} deg start: rotation off by {error:.2e} rad"
            assert np.linalg.norm(fit.pose.t - t) < 1e-8 * np.linalg.norm(t)
            worst = max(worst, error)
    print(f"\n{projection} {kind}: worst rotation error {worst:.1e} rad from starts up to 40 deg")


def test_convergence_basin_against_lowe():
    """Lowe (1987, 1991): converges virtually always for rotation errors below 90 deg, in about
    6 iterations at 90 deg. Noise-free 8-point parts, depth 10 % off as well."""
    rng = np.random.default_rng(11)
    trials = 100
    print("\ninitial rotation error | converged to the truth | mean iterations (ours count rejected steps too)")
    rates = {}
    for degrees in range(10, 100, 10):
        parts = [random_part(rng, 8) for _ in range(trials)]
        R = np.stack([p[0] for p in parts])
        t = np.stack([p[1] for p in parts])
        X = np.stack([p[2] for p in parts])
        starts = [perturbed(rng, R[i], t[i], degrees, 0.1) for i in range(trials)]
        fit = fit_pose_batch(
            CAMERA, Pose(np.stack([s[0] for s in starts]), np.stack([s[1] for s in starts])), points=(X, project(R, t, X))
        )
        found = np.radians(rotation_error_deg(fit.pose.R, R)) < 1e-6
        rates[degrees] = found.mean()
        print(f"{degrees:>10} deg {found.mean():>22.0%} {fit.iterations[found].mean():>14.1f}")
    assert min(rates[d] for d in range(10, 90, 10)) >= 0.97
    assert rates[90] >= 0.9


def test_points_match_opencv_iterative_and_sqpnp():
    rng = np.random.default_rng(3)
    errors = {"fit_pose": [], "cv2 ITERATIVE": [], "cv2 SQPNP": []}
    for _ in range(300):
        R, t, X, _ = random_part(rng, 8)
        uv = project(R, t, X) + rng.normal(0.0, 1.0, (8, 2))
        R0, t0 = perturbed(rng, R, t, 15.0)
        fit = fit_pose(CAMERA, Pose(R0, t0), points=(X, uv))
        errors["fit_pose"].append(rotation_error_deg(fit.pose.R, R))
        _, rvec, _ = cv2.solvePnP(X, uv, CAMERA.matrix, None, cv2.Rodrigues(R0)[0], t0.copy(), True, cv2.SOLVEPNP_ITERATIVE)
        errors["cv2 ITERATIVE"].append(rotation_error_deg(cv2.Rodrigues(rvec)[0], R))
        _, rvec, _ = cv2.solvePnP(X, uv, CAMERA.matrix, None, flags=cv2.SOLVEPNP_SQPNP)
        errors["cv2 SQPNP"].append(rotation_error_deg(cv2.Rodrigues(rvec)[0], R))
    median = {k: float(np.median(v)) for k, v in errors.items()}
    failures = {k: int(np.sum(np.array(v) > 5.0)) for k, v in errors.items()}
    print("\n8 points, 1 px noise, 300 problems:", {k: f"median {median[k]:.4f} deg, {failures[k]} over 5 deg" for k in errors})
    assert median["fit_pose"] <= 1.02 * median["cv2 ITERATIVE"]
    assert failures["fit_pose"] <= failures["cv2 ITERATIVE"]


def test_lines_from_partial_segments():
    """Six lines of a 0.8 m part at 3-4 m, each image segment a random 40-100 % stretch of its
    model segment, 1 px noise on the endpoints, starts up to 20 deg off."""
    rng = np.random.default_rng(5)
    errors = []
    for _ in range(500):
        R, t, _, L = random_part(rng, 0, 6, size=0.8, depth=(3.0, 4.0))
        l = partial_segments(rng, R, t, L, 1.0, shortest=0.4)
        R0, t0 = perturbed(rng, R, t, rng.uniform(0.0, 20.0))
        errors.append(rotation_error_deg(fit_pose(CAMERA, Pose(R0, t0), lines=(L, l)).pose.R, R))
    errors = np.array(errors)
    print(f"\n6 partial lines, 1 px: median {np.median(errors):.3f} deg, {np.mean(errors > 5):.1%} over 5 deg")
    assert np.median(errors) <= 1.0
    assert np.mean(errors > 5.0) <= 0.01


def test_focal_length_from_well_spread_points():
    """Sixteen points spread over the whole image at depths 1.5-8 m (focal length and depth are
    only separable when the part is deep), 1 px noise, focal length starting 10 % off."""
    rng = np.random.default_rng(9)
    errors = []
    for _ in range(200):
        pixels = rng.uniform((64, 36), (1216, 684), (16, 2))
        depth = rng.uniform(1.5, 8.0, 16)
        Xc = np.column_stack([(pixels - CAMERA.principal) / CAMERA.focal_px * depth[:, None], depth])
        R, centre = random_rotation(rng), Xc.mean(axis=0)
        X = (Xc - centre) @ R
        uv = pixels + rng.normal(0.0, 1.0, pixels.shape)
        R0, t0 = perturbed(rng, R, centre, 10.0)
        fit = fit_pose(CAMERA.with_focal(1540.0), Pose(R0, t0), points=(X, uv), solve_focal=True)
        errors.append(abs(fit.camera.focal_px / CAMERA.focal_px - 1.0))
    errors = np.array(errors)
    print(f"\nfocal length from 16 points: median error {np.median(errors):.3%}, worst {errors.max():.3%}")
    assert errors.max() < 0.01


def test_tukey_rejects_outlier_lines():
    """Ten lines, two of them (20 %) random segments elsewhere in the image."""
    rng = np.random.default_rng(13)
    robust, plain = [], []
    for _ in range(200):
        R, t, _, L = random_part(rng, 0, 10, size=0.8, depth=(3.0, 4.0))
        l = partial_segments(rng, R, t, L, 1.0, shortest=0.4)
        l[:2] = rng.uniform((0, 0), (1280, 720), (2, 2, 2))
        R0, t0 = perturbed(rng, R, t, 10.0)
        robust.append(rotation_error_deg(fit_pose(CAMERA, Pose(R0, t0), lines=(L, l), robust="tukey").pose.R, R))
        plain.append(rotation_error_deg(fit_pose(CAMERA, Pose(R0, t0), lines=(L, l)).pose.R, R))
    print(f"\n20 % outlier lines: median {np.median(robust):.3f} deg with tukey, {np.median(plain):.3f} deg without")
    assert np.median(robust) < 1.5
    assert np.median(plain) > 3 * np.median(robust)


def test_paper_projection_bias_off_axis():
    """Noise-free pinhole images of a 0.8 m deep part at 4 m, fitted with the paper's Eq. 4: exact
    on the optical axis, a rotation bias that grows with the part's angle off the axis."""
    rng = np.random.default_rng(17)
    R = random_rotation(rng)
    X = rng.uniform(-0.4, 0.4, (10, 3))
    print("\noff-axis angle | paper model: rotation bias, rms | pinhole model: rotation error")
    bias = []
    for offset in (0.0, 0.5, 1.0, 1.5, 2.0):
        t = np.array([offset, 0.0, 4.0])
        uv = project(R, t, X)
        R0, t0 = perturbed(rng, R, t, 5.0)
        paper = fit_pose(CAMERA, Pose(R0, t0), points=(X, uv), projection="paper")
        exact = fit_pose(CAMERA, Pose(R0, t0), points=(X, uv))
        bias.append(rotation_error_deg(paper.pose.R, R))
        print(
            f"{np.degrees(np.arctan2(offset, 4.0)):>10.1f} deg   {bias[-1]:>8.3f} deg, {paper.rms_px:>6.2f} px"
            f"   {rotation_error_deg(exact.pose.R, R):.1e} deg"
        )
        assert exact.status == paper.status == "converged"
        assert rotation_error_deg(exact.pose.R, R) < 1e-6
    assert bias[0] < 1e-6
    assert all(b < c for b, c in zip(bias, bias[1:]))
    assert bias[-1] > 1.0


def test_prior_makes_an_underdetermined_part_solvable():
    rng = np.random.default_rng(19)
    R, t, _, L = random_part(rng, 0, 1)
    lines = (L, project(R, t, L))
    with pytest.raises(ValueError, match=r"0 points and 1 lines give 2 equations and the prior 0 for 6 unknowns"):
        fit_pose(CAMERA, Pose(R, t), lines=lines)
    R0, t0 = perturbed(rng, R, t, 3.0, 0.02)
    prior = PosePrior(sigma_rotation_rad=0.05, sigma_translation=0.05)
    start = np.abs(feature_residuals(CAMERA, Pose(R0, t0), lines=lines)[0]).max()
    fit = fit_pose(CAMERA, Pose(R0, t0), lines=lines, prior=prior)
    assert fit.status == "converged", fit.message
    # The line is fitted (up to the prior's pull); what it leaves free stays near the target (the start).
    assert np.abs(fit.line_residuals_px).max() < min(0.5, 0.05 * start)
    assert rotation_error_deg(fit.pose.R, R0) < 3.0
    assert np.all(np.isfinite(fit.covariance))


def test_prior_strength_moves_the_answer_between_target_and_data():
    rng = np.random.default_rng(23)
    R, t, X, _ = random_part(rng, 8)
    uv = project(R, t, X) + rng.normal(0.0, 1.0, (8, 2))
    target_R, target_t = perturbed(rng, R, t, 4.0, 0.03)
    free = fit_pose(CAMERA, Pose(R, t), points=(X, uv))
    weak = fit_pose(CAMERA, Pose(R, t), points=(X, uv), prior=PosePrior(1e4, 1e4, rotation=target_R, translation=target_t))
    strong = fit_pose(CAMERA, Pose(R, t), points=(X, uv), prior=PosePrior(1e-9, 1e-9, rotation=target_R, translation=target_t))
    assert rotation_error_deg(weak.pose.R, free.pose.R) < 1e-6
    assert rotation_error_deg(strong.pose.R, target_R) < 1e-6
    np.testing.assert_allclose(strong.pose.t, target_t, atol=1e-6)
    # One axis pinned, the others free: only the pinned one follows the target.
    pinned = fit_pose(CAMERA, Pose(R, t), points=(X, uv), prior=PosePrior(sigma_translation=(np.inf, np.inf, 1e-9), translation=target_t))
    assert pinned.pose.t[2] == pytest.approx(target_t[2], abs=1e-6)
    assert abs(pinned.pose.t[0] - target_t[0]) > 1e-4


def test_prior_on_focal_length_and_paper_translation():
    rng = np.random.default_rng(29)
    R, t, X, _ = random_part(rng, 8)
    uv = project(R, t, X) + rng.normal(0.0, 1.0, (8, 2))
    held = fit_pose(CAMERA, Pose(R, t), points=(X, uv), solve_focal=True, prior=PosePrior(sigma_focal_px=1e-6))
    assert held.camera.focal_px == pytest.approx(CAMERA.focal_px, abs=1e-3)
    target = t + np.array([0.05, -0.02, 0.1])
    paper = fit_pose(CAMERA, Pose(R, t), points=(X, uv), projection="paper", prior=PosePrior(sigma_translation=1e-9, translation=target))
    np.testing.assert_allclose(paper.pose.t, target, atol=1e-6)
    with pytest.raises(ValueError, match="sigma_focal_px needs solve_focal=True"):
        fit_pose(CAMERA, Pose(R, t), points=(X, uv), prior=PosePrior(sigma_focal_px=10.0))
    with pytest.raises(ValueError, match="prior sigma_rotation_rad must be positive"):
        fit_pose(CAMERA, Pose(R, t), points=(X, uv), prior=PosePrior(sigma_rotation_rad=-1.0))
    with pytest.raises(ValueError, match="prior rotation must be a rotation matrix"):
        fit_pose(CAMERA, Pose(R, t), points=(X, uv), prior=PosePrior(1.0, rotation=2 * np.eye(3)))


def _padded_batch(rng, settings, B=10):
    """B problems with 3-8 points and 0-5 lines each, padded to one array with weight 0 and junk."""
    problems, X, uv, L, l, pw, lw, R0s, t0s = [], [], [], [], [], [], [], [], []
    for b in range(B):
        n, m = int(rng.integers(3, 9)), int(rng.integers(0, 6))
        R, t, Xb, Lb = random_part(rng, n, m)
        uvb = project(R, t, Xb) + rng.normal(0.0, 1.0, (n, 2))
        lb = partial_segments(rng, R, t, Lb, 1.0)
        if settings.get("robust") and n > 4:
            uvb[0] += 80.0
        R0, t0 = perturbed(rng, R, t, rng.uniform(5.0, 30.0))
        problems.append((n, m, Xb, uvb, Lb, lb, R0, t0))
        # Junk in the padding: points behind the camera, zero-length and NaN-free garbage segments.
        X.append(np.concatenate([Xb, np.tile([[0.0, 0.0, -50.0]], (8 - n, 1))]))
        uv.append(np.concatenate([uvb, np.full((8 - n, 2), 1e4)]))
        L.append(np.concatenate([Lb, np.zeros((5 - m, 2, 3))]))
        l.append(np.concatenate([lb, np.zeros((5 - m, 2, 2))]))
        pw.append(np.arange(8) < n)
        lw.append(np.arange(5) < m)
        R0s.append(R0)
        t0s.append(t0)
    batch = dict(points=(np.stack(X), np.stack(uv)), lines=(np.stack(L), np.stack(l)), weights=(np.stack(pw) * 1.0, np.stack(lw) * 1.0))
    return problems, Pose(np.stack(R0s), np.stack(t0s)), batch


@pytest.mark.parametrize(
    "settings",
    [
        {},
        {"projection": "paper"},
        {"solve_focal": True},
        {"robust": "tukey"},
        {"robust": ("huber", 2.0), "prior": PosePrior(0.2, 0.5)},
        {"projection": "paper", "solve_focal": True, "prior": PosePrior(0.3, 0.5, 200.0)},
    ],
    ids=["plain", "paper", "focal", "tukey", "huber+prior", "paper+focal+prior"],
)
def test_batch_agrees_with_single_fits(settings):
    rng = np.random.default_rng(31)
    problems, poses, batch = _padded_batch(rng, settings)
    result = fit_pose_batch(CAMERA, poses, **batch, **settings)
    assert len(result) == len(problems)
    worst = 0.0
    for b, (n, m, Xb, uvb, Lb, lb, R0, t0) in enumerate(problems):
        single = fit_pose(CAMERA, Pose(R0, t0), points=(Xb, uvb), lines=(Lb, lb) if m else None, **settings)
        one = result[b]
        assert one.status == single.status, (one.message, single.message)
        assert one.iterations == single.iterations
        worst = max(worst, np.abs(one.pose.R - single.pose.R).max(), np.abs(one.pose.t - single.pose.t).max())
        assert one.camera.focal_px == pytest.approx(single.camera.focal_px, abs=1e-9 * single.camera.focal_px)
        np.testing.assert_allclose(one.point_residuals_px[:n], single.point_residuals_px, atol=1e-7)
        np.testing.assert_allclose(one.line_residuals_px[:m], single.line_residuals_px, atol=1e-7)
        assert np.all(one.point_residuals_px[n:] == 0.0) and np.all(one.line_residuals_px[m:] == 0.0)
        np.testing.assert_allclose(one.covariance, single.covariance, rtol=1e-6, atol=1e-15)
    print(f"\n{settings}: largest batch-single difference in R, t: {worst:.1e}")
    assert worst <= 1e-9


def test_covariance_predicts_the_spread_of_the_fits():
    rng = np.random.default_rng(37)
    B = 400
    R, t, X, _ = random_part(rng, 8)
    uv = project(R, t, X) + rng.normal(0.0, 1.0, (B, 8, 2))
    fit = fit_pose_batch(CAMERA, Pose(np.stack([R] * B), np.stack([t] * B)), points=(np.stack([X] * B), uv))
    spread = np.std(fit.pose.t, axis=0)
    predicted = np.sqrt(np.median(np.diagonal(fit.covariance, axis1=1, axis2=2), axis=0))[:3]
    print(f"\ntranslation spread {spread} m, predicted {predicted} m")
    np.testing.assert_allclose(spread, predicted, rtol=0.2)


def test_start_behind_the_camera_is_a_status():
    rng = np.random.default_rng(41)
    R, t, X, _ = random_part(rng, 8)
    start = Pose(R, -t)
    fit = fit_pose(CAMERA, start, points=(X, project(R, t, X)))
    assert fit.status == "diverged"
    assert "8 of 8 model points" in fit.message and "behind the camera" in fit.message
    np.testing.assert_array_equal(fit.pose.t, -t)
    # The result holds its own arrays: changing it leaves the caller's start alone.
    assert not np.shares_memory(fit.pose.R, start.R) and not np.shares_memory(fit.pose.t, start.t)
    assert np.isnan(fit.rms_px) and np.all(np.isinf(fit.covariance))


def test_a_part_running_off_to_infinity_is_diverged_in_single_and_batch_fits():
    rng = np.random.default_rng(61)
    R, t, X, _ = random_part(rng, 8)
    # Image points that all coincide are fitted best by a part infinitely far away.
    uv = np.stack([project(R, t, X), np.tile([[640.0, 360.0]], (8, 1))])
    single = fit_pose(CAMERA, Pose(R, t), points=(X, uv[1]))
    assert single.status == "diverged" and "ran off to more than 1000 times its starting distance" in single.message
    batch = fit_pose_batch(CAMERA, Pose(np.stack([R, R]), np.stack([t, t])), points=(np.stack([X, X]), uv))
    assert list(batch.status) == ["converged", "diverged"]
    assert batch.messages[1] == single.message and batch.iterations[1] == single.iterations


def test_collinear_points_are_ill_conditioned():
    rng = np.random.default_rng(43)
    R, t, _, _ = random_part(rng)
    X = np.outer(np.linspace(-0.3, 0.3, 6), [1.0, 0.5, -0.2])
    R0, t0 = perturbed(rng, R, t, 5.0)
    fit = fit_pose(CAMERA, Pose(R0, t0), points=(X, project(R, t, X)))
    assert fit.status == "ill_conditioned"
    assert "condition number" in fit.message and f"{fit.condition_number:.3g}" in fit.message
    assert fit.condition_number > 1e12
    assert np.all(np.isinf(fit.covariance))
    assert np.all(np.isfinite(fit.pose.R)) and np.all(np.isfinite(fit.pose.t))


def test_iteration_limit_is_a_status():
    rng = np.random.default_rng(47)
    R, t, X, _ = random_part(rng, 8)
    R0, t0 = perturbed(rng, R, t, 40.0)
    fit = fit_pose(CAMERA, Pose(R0, t0), points=(X, project(R, t, X)), max_iterations=2)
    assert fit.status == "max_iterations" and fit.iterations == 2
    assert "stopped after 2 iterations" in fit.message


def test_robust_argument_forms():
    rng = np.random.default_rng(53)
    R, t, X, _ = random_part(rng, 8)
    uv = project(R, t, X)
    for robust in ("huber", "tukey", ("huber", 2.0), ("tukey", 3.0)):
        assert rotation_error_deg(fit_pose(CAMERA, Pose(R, t), points=(X, uv), robust=robust).pose.R, R) < 1e-8
    for robust, match in (("cauchy", "robust must be"), (("tukey", 0.0), "positive"), (("tukey", np.nan), "positive")):
        with pytest.raises(ValueError, match=match):
            fit_pose(CAMERA, Pose(R, t), points=(X, uv), robust=robust)


def _valid_problem():
    rng = np.random.default_rng(59)
    R, t, X, L = random_part(rng, 5, 3)
    return R, t, X, project(R, t, X), L, project(R, t, L)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: a.update(uv=np.where(np.arange(5)[:, None] == 2, np.nan, a["uv"])), r"points image_uv must be finite, found nan at index \(2, 0\)"),
        (lambda a: a.update(X=a["X"][:, :2]), r"points model_xyz must have shape \(N, 3\), got \(5, 2\)"),
        (lambda a: a.update(uv=a["uv"][:4]), "points model_xyz .* and image_uv .* must hold the same number of features"),
        (lambda a: a.update(L=a["L"][:, [0, 0]]), "lines model_segments: segment 0 has zero length"),
        (lambda a: a.update(l=np.concatenate([a["l"][:1], a["l"][1:2, [1, 1]], a["l"][2:]])), "lines image_segments: segment 1 has zero length"),
        (lambda a: a.update(l=np.full((3, 2, 2), np.inf)), "lines image_segments must be finite"),
        (lambda a: a.update(projection="orthographic"), "projection must be one of"),
        (lambda a: a.update(points=None, lines=None), "give points"),
        (lambda a: a.update(lines=None, X=a["X"][:2], uv=a["uv"][:2]), "2 points and 0 lines give 4 equations and the prior 0 for 6 unknowns"),
        (lambda a: a.update(lines=None, X=a["X"][:3], uv=a["uv"][:3], solve_focal=True), "give 6 equations .* for 7 unknowns .*focal_px"),
        (lambda a: a.update(weights=(-np.ones(5), None)), "weights point_weights must not be negative"),
        (lambda a: a.update(max_iterations=0), "max_iterations must be at least 1"),
    ],
)
def test_bad_input_is_a_value_error_naming_the_array(change, match):
    R, t, X, uv, L, l = _valid_problem()
    args = dict(X=X, uv=uv, L=L, l=l, projection="perspective", solve_focal=False, weights=None, max_iterations=50, points=True, lines=True)
    change(args)
    with pytest.raises(ValueError, match=match):
        fit_pose(
            CAMERA,
            Pose(R, t),
            points=(args["X"], args["uv"]) if args["points"] else None,
            lines=(args["L"], args["l"]) if args["lines"] else None,
            projection=args["projection"],
            solve_focal=args["solve_focal"],
            weights=args["weights"],
            max_iterations=args["max_iterations"],
        )


def test_bad_batch_input_names_the_problem():
    R, t, X, uv, L, l = _valid_problem()
    poses = Pose(np.stack([R, R]), np.stack([t, t]))
    weights = (np.array([[1.0] * 5, [1.0, 1.0, 0.0, 0.0, 0.0]]), None)
    with pytest.raises(ValueError, match="problem 1: 2 points and 0 lines give 4 equations"):
        fit_pose_batch(CAMERA, poses, points=(np.stack([X, X]), np.stack([uv, uv])), weights=weights)
    L2 = np.stack([L, L])
    L2[1, 2, 1] = L2[1, 2, 0]
    with pytest.raises(ValueError, match="lines model_segments: problem 1, segment 2 has zero length"):
        fit_pose_batch(CAMERA, poses, lines=(L2, np.stack([l, l])))
    with pytest.raises(ValueError, match="holds 3 problems but the initial poses hold 2"):
        fit_pose_batch(CAMERA, poses, points=(np.stack([X] * 3), np.stack([uv] * 3)))


def test_plain_point_fits_agree_with_the_general_path():
    """fit_pose and fit_pose_batch take a lean path for plain points (perspective, no focal, prior,
    robust loss or weights); unit weights force the general path, which must give the same fits."""
    rng = np.random.default_rng(67)
    B, R0s, t0s, Xs, uvs = 12, [], [], [], []
    for b in range(B):
        R, t, X, _ = random_part(rng, 8)
        uv = project(R, t, X) + rng.normal(0.0, 1.0, (8, 2))
        if b == 3:
            uv = np.tile([[640.0, 360.0]], (8, 1))  # runs off to infinity
        R0, t0 = perturbed(rng, R, t, rng.uniform(5.0, 40.0))
        if b == 5:
            t0 = -t0  # starts behind the camera
        R0s.append(R0), t0s.append(t0), Xs.append(X), uvs.append(uv)
    poses, points = Pose(np.stack(R0s), np.stack(t0s)), (np.stack(Xs), np.stack(uvs))
    lean = fit_pose_batch(CAMERA, poses, points=points)
    general = fit_pose_batch(CAMERA, poses, points=points, weights=(np.ones((B, 8)), None))
    assert list(lean.status) == list(general.status) and lean.messages == general.messages
    np.testing.assert_array_equal(lean.iterations, general.iterations)
    assert lean.status[3] == "diverged" and lean.status[5] == "diverged"
    fine = np.ones(B, dtype=bool)
    fine[[3, 5]] = False
    for name in ("R", "t"):
        np.testing.assert_allclose(getattr(lean.pose, name)[fine], getattr(general.pose, name)[fine], atol=1e-9)
    np.testing.assert_allclose(lean.covariance, general.covariance, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(lean.residuals_px, general.residuals_px, atol=1e-7)
    np.testing.assert_allclose(lean.rms_px, general.rms_px, rtol=1e-9)
    np.testing.assert_allclose(lean.condition_number, general.condition_number, rtol=1e-6)
    for b in range(B):
        one = fit_pose(CAMERA, Pose(R0s[b], t0s[b]), points=(Xs[b], uvs[b]))
        reference = fit_pose(CAMERA, Pose(R0s[b], t0s[b]), points=(Xs[b], uvs[b]), weights=(np.ones(8), None))
        assert one.status == reference.status == lean.status[b] and one.message == reference.message
        assert one.iterations == reference.iterations == lean.iterations[b]
        if fine[b]:
            assert np.abs(one.pose.R - reference.pose.R).max() <= 1e-9 and np.abs(one.pose.R - lean.pose.R[b]).max() <= 1e-9
            assert np.abs(one.pose.t - reference.pose.t).max() <= 1e-9 and np.abs(one.pose.t - lean.pose.t[b]).max() <= 1e-9
        np.testing.assert_allclose(one.covariance, reference.covariance, rtol=1e-6, atol=1e-15)
        np.testing.assert_allclose(one.residuals_px, reference.residuals_px, atol=1e-7)
