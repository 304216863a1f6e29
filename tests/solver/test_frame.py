"""One frame of the whole-body solve: Jacobians, recovery, per-bone mode, statuses and bad input."""
import dataclasses
import warnings

import numpy as np
import pytest

from video_animation_studio.solver.frame import Frame, View, frame_problem, plane_bones
from video_animation_studio.solver.objective import ImageRows, PlaneRows, Priors, Problem
from video_animation_studio.solver.per_bone import PoseRows
from video_animation_studio.solver import Feature, FeatureSet, SolveSettings, flip_bone, solve_frame
from video_animation_studio.solver.flips import branch_signs, mirror_poses
from video_animation_studio.solver.geometry import Camera, Pose, rotation_from_vector
from video_animation_studio.solver.skeleton import SkeletonPose
from skeleton_scenes import look_at_camera, pose_features, project, stick_camera, stick_figure, stick_pose

# Priors too weak to move anything, and an iteration run to the end: for exact recovery.
EXACT = SolveSettings(rest_sigma_rad=1e4, rotation_sigma_rad=1e4, location_sigma_m=1e4, step_tolerance=1e-11, cost_tolerance=0.0, max_iterations=60)


@pytest.fixture
def scene():
    sk = stick_figure()
    rng = np.random.default_rng(0)
    pose = stick_pose(sk, rng)
    camera, cfa = stick_camera()
    return sk, pose, camera, cfa, rng


def joint_error(sk, pose, truth):
    h, t = sk.joints(pose)
    h0, t0 = sk.joints(truth)
    return max(np.abs(h - h0).max(), np.abs(t - t0).max())


def finite_difference(f, problem, pose, focal, eps=1e-6):
    P = problem.n_params
    cols = []
    for k in range(P):
        h = np.zeros(P)
        h[k] = eps
        cols.append((f(*problem.apply(pose, focal, h)) - f(*problem.apply(pose, focal, -h))) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("style, solve_focal", [("joints", False), ("lines", True), ("rich", True)])
def test_image_rows_jacobian_matches_finite_differences(scene, style, solve_focal):
    sk, pose, camera, cfa, rng = scene
    view = View.of(camera, cfa, solve_focal)
    fs = pose_features(sk, pose, camera, cfa, style, noise_px=2.0)
    rows = ImageRows(sk, view, fs, 1.0)
    problem = Problem(sk, view, [rows], Priors(sk, SolveSettings(), None, 1.0, view), SolveSettings())
    start = sk.apply_step(pose, rng.normal(0, 0.1, sk.parameter_count))
    r, J = rows.linearise(start, camera.focal_px * 1.05)
    Jn = finite_difference(lambda p, f: rows.residuals(p, f)[0], problem, start, camera.focal_px * 1.05)
    err = np.abs(J - Jn).max()
    print(f"{style}: image Jacobian {J.shape} vs finite differences max {err:.1e} of {np.abs(J).max():.0f}")
    assert err < 1e-5 * np.abs(J).max()


@pytest.mark.parametrize("full_precision", [True, False])
def test_objective_gradient_matches_finite_differences_with_every_prior(scene, full_precision):
    """With a caller's full precision of the prior, and with the sigmas (block-diagonal rows)."""
    sk, pose, camera, cfa, rng = scene
    view = View.of(camera, cfa, False)
    fs = pose_features(sk, pose, camera, cfa, "joints", noise_px=1.0)
    target = sk.apply_step(pose, rng.normal(0, 0.2, sk.parameter_count))
    information = np.cov(rng.normal(size=(sk.parameter_count, 200))) * 50.0 if full_precision else None
    settings = SolveSettings(robust="huber")
    priors = Priors(sk, settings, target, 1.0, view, information)
    problem = Problem(sk, view, [ImageRows(sk, view, fs, 1.0)], priors, settings)
    # Far enough from the target that the knee limits are active.
    at = sk.apply_step(pose, rng.normal(0, 0.3, sk.parameter_count))
    _, g = problem.normal_equations(at, camera.focal_px)
    gn = finite_difference(lambda p, f: problem.objective(p, f), problem, at, camera.focal_px)
    assert np.abs(g - gn).max() < 1e-6 * np.abs(g).max()


def test_sigma_priors_build_the_same_rows_as_their_diagonal_precision(scene):
    """The temporal sigmas' block-diagonal rows against the same prior as a full (diagonal)
    precision matrix, which goes through the dense products: objective, A and g agree."""
    sk, pose, camera, cfa, rng = scene
    view = View.of(camera, cfa, False)
    settings = SolveSettings()
    target = sk.apply_step(pose, rng.normal(0, 0.2, sk.parameter_count))
    sigmas = Priors(sk, settings, target, 1.7, view)
    full = Priors(sk, settings, target, 1.7, view, sigmas.information)
    at = sk.apply_step(pose, rng.normal(0, 0.3, sk.parameter_count))
    batch = sk.apply_step(pose, rng.normal(0, 0.3, sk.parameter_count))
    for rest in (True, False):
        out = []
        for priors in (sigmas, full):
            A, g = np.zeros((sk.parameter_count,) * 2), np.zeros(sk.parameter_count)
            priors.add(A, g, at, camera.focal_px, rest)
            out.append((A, g))
        (A1, g1), (A2, g2) = out
        np.testing.assert_allclose(A1, A2, rtol=0, atol=1e-9 * np.abs(A2).max())
        np.testing.assert_allclose(g1, g2, rtol=0, atol=1e-9 * np.abs(g2).max())
    poses = SkeletonPose(np.stack([at.rotations, batch.rotations]), np.stack([at.locations, batch.locations]))
    np.testing.assert_allclose(sigmas.cost(poses, camera.focal_px), full.cost(poses, camera.focal_px), rtol=1e-12)


def test_frame_information_is_computed_when_read_and_kept(scene):
    """FrameResult.information: the normal matrix of the frame's rows (the image's and the plane
    pull's) and the temporal rows at the solved pose, the same numbers as the problem's own,
    computed on the first read and then kept."""
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "joints", noise_px=1.0)
    prior = sk.apply_step(pose, rng.normal(0, 0.05, sk.parameter_count))
    r = solve_frame(sk, camera, cfa, fs, prior)
    assert callable(vars(r)["_information"])  # not computed yet
    view = View.of(camera, cfa, False)
    settings = SolveSettings()
    image = ImageRows(sk, view, fs, 1.0)
    rows = [image, PlaneRows(sk, image, plane_bones(Frame(sk, settings, "articulated", (view.with_features(fs),), 0)), settings.plane_sigma)]
    problem = Problem(sk, view, rows, Priors(sk, settings, prior, 1.0, view), settings)
    expected = problem.information(r.pose, camera.focal_px)
    assert r.information.shape == (sk.parameter_count,) * 2 and np.array_equal(r.information, expected)
    assert r.information is r.information


def test_per_bone_pose_rows_jacobian_matches_finite_differences(scene):
    sk, pose, camera, cfa, rng = scene
    view = View.of(camera, cfa, False)
    bones = np.array([0, 3, 4, 8])
    W, H = sk.forward(pose)
    R_fit = cfa.R @ W[bones] @ rotation_from_vector(rng.normal(0, 0.1, (4, 3)))
    t_fit = H[bones] @ cfa.R.T + cfa.t + rng.normal(0, 0.02, (4, 3))
    A = rng.normal(size=(4, 6, 6))
    rows = PoseRows(sk, view, bones, R_fit, t_fit, A @ A.transpose(0, 2, 1) + np.eye(6))
    problem = Problem(sk, view, [rows], Priors(sk, SolveSettings(), None, 1.0, view), SolveSettings())
    _, J = rows.linearise(pose, camera.focal_px)
    Jn = finite_difference(lambda p, f: rows.residuals(p, f)[0], problem, pose, camera.focal_px)
    assert np.abs(J - Jn).max() < 1e-5 * np.abs(J).max()


def test_per_bone_mode_takes_a_rigid_fit_that_barely_sees_the_bones_twist():
    """Three lines on a forearm, the two along its surface within 1 mm of its axis: its rigid fit
    hardly sees the twist about itself (information with a condition number near 1e11, like a
    finger's on the CMU walk with three lines per bone), and factoring that information by
    Cholesky failed on rounding in 11 of these 50 frames (LinAlgError out of solve_frame). Every
    frame is now solved, and the lines that add next to nothing leave the pose where the
    forearm's axis line alone puts it (10 poses, 1 px noise: 59 mm either way, the per-bone
    mode's own spread on this figure)."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    b = sk.bone_index("fore.L")
    near_axis, axis_only = [], []
    for seed in range(10):
        pose = stick_pose(sk, np.random.default_rng(seed))
        fs = pose_features(sk, pose, camera, cfa, "rich", noise_px=1.0, seed=seed)
        side = (fs.bone == b) & ~fs.endpoints_are_joints
        axis_only.append(joint_error(sk, solve_frame(sk, camera, cfa, fs.select(~side), pose, mode="per_bone").pose, pose))
        W, H = sk.forward(pose)
        rng = np.random.default_rng(100 + seed)
        for radius in (1e-3, 3e-4, 1e-4, 3e-5, 1e-5):
            model = fs.model.copy()
            model[side, :, 0] = np.sign(fs.model[side, :, 0]) * radius
            model[side, :, 2] = np.sign(fs.model[side, :, 2]) * radius
            image = fs.image.copy()
            image[side] = project(camera, cfa, (H[b] + model[side] @ W[b].T).reshape(-1, 3)).reshape(-1, 2, 2) \
                + rng.normal(0.0, 1.0, (int(side.sum()), 2, 2))
            r = solve_frame(sk, camera, cfa, dataclasses.replace(fs, model=model, image=image), pose, mode="per_bone")
            assert r.status == "solved" and r.bone_method[b] == "rigid", r.message
            near_axis.append(joint_error(sk, r.pose, pose))
    print(f"per-bone mode, a forearm's surface lines 1e-3 to 1e-5 m off its axis: joints off by {1000 * np.mean(near_axis):.1f} mm "
          f"on average, {1000 * np.mean(axis_only):.1f} mm with its axis line alone")
    assert np.all(np.isfinite(near_axis)) and np.mean(near_axis) < np.mean(axis_only) + 0.005


def exact_view():
    """A camera whose armature-to-camera transform has exact 0 / 1 entries (x_c = x, y_c = 1 - z,
    z_c = y + 4), so that projections of simple points are exact in floating point."""
    camera = Camera(focal_px=1024.0, principal_px=(640.0, 360.0))
    return camera, Pose(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), np.array([0.0, 1.0, 4.0]))


def test_per_bone_mode_takes_a_rigid_fit_with_no_residual_at_all():
    """Points on the pelvis seen exactly, with exact 0 / 1 entries in the camera so that the rigid
    fit's residual is exactly zero: its variance, and so its covariance, is zero, and inverting that
    raised LinAlgError (a pipeline that films its own rig feeds exact features). The fit is now
    taken as it is, and the pelvis lands where the points say."""
    sk = stick_figure()
    pose = sk.rest_pose()
    camera, cfa = exact_view()
    local = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.25, 0.25, 2.0]])
    cam = np.stack([local[:, 0], -local[:, 1], 4.0 - local[:, 2]], axis=1)
    uv = 1024.0 * cam[:, :2] / cam[:, 2:] + [640.0, 360.0]
    fs = FeatureSet.from_arrays(sk, np.zeros(len(local), int), ["pelvis"] * len(local), ["point"] * len(local),
                                np.repeat(uv[:, None], 2, axis=1), np.repeat(local[:, None], 2, axis=1))
    r = solve_frame(sk, camera, cfa, fs, pose, mode="per_bone")
    assert r.status == "solved" and r.bone_method[0] == "rigid", r.message
    assert np.abs(r.residuals_px).max() < 1e-6 and joint_error(sk, r.pose, pose) < 1e-9


@pytest.mark.parametrize("mode", ["articulated", "per_bone"])
def test_three_lines_per_bone_recover_the_pose_exactly(scene, mode):
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "rich")
    start = sk.apply_step(pose, rng.normal(0, 0.1, sk.parameter_count))
    r = solve_frame(sk, camera, cfa, fs, start, mode=mode, settings=EXACT)
    err = joint_error(sk, r.pose, pose)
    print(f"{mode}: {r.message}; joints off by {err:.1e} m")
    assert r.status == "solved" and err < 1e-5
    assert set(r.bone_method) == {"rigid" if mode == "per_bone" else "articulated"}


def test_one_line_per_bone_is_solvable_and_keys_unit_quaternions(scene):
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "joints", noise_px=1.0, seed=3)
    r = solve_frame(sk, camera, cfa, fs, pose)
    err = joint_error(sk, r.pose, pose)
    print(f"one line per bone, 1 px, prior at the truth: {r.message}; worst joint {1000 * err:.1f} mm")
    assert r.status == "solved" and 0.3 < r.rms_px < 2.0 and err < 0.05
    np.testing.assert_allclose(np.linalg.norm(r.quaternions, axis=1), 1.0)
    np.testing.assert_allclose(r.root_location, r.pose.locations[0])
    assert r.residuals_px.shape == (len(fs),) and np.all(np.isfinite(r.residuals_px))


def test_focal_length_is_refined_when_asked(scene):
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "rich")
    wrong = camera.with_focal(camera.focal_px * 1.1)
    r = solve_frame(sk, wrong, cfa, fs, pose, settings=SolveSettings(solve_focal=True, step_tolerance=1e-10, cost_tolerance=0.0))
    print(f"focal {wrong.focal_px:.0f} -> {r.camera.focal_px:.1f} px (truth {camera.focal_px:.0f})")
    assert abs(r.camera.focal_px - camera.focal_px) < 1e-3 * camera.focal_px


def test_a_solved_focal_length_stays_positive():
    """The camera rolled half a turn about its axis: the image is mirrored about its centre, which
    a focal length of -f fits exactly, and the solve ran there and then raised ValueError building
    the result's Camera. The focal length now stays positive and the frame is a status (solved,
    here at a focal length of about 15 k px: the prior is half a turn off the image, and the
    video alone barely sees the focal length of a body far away)."""
    sk = stick_figure()
    pose = stick_pose(sk, np.random.default_rng(0))
    camera, cfa = stick_camera()
    fs = pose_features(sk, pose, camera, cfa, "joints", noise_px=1.0)
    roll = np.diag([-1.0, -1.0, 1.0])
    rolled = Pose(roll @ cfa.R, roll @ cfa.t)
    r = solve_frame(sk, camera, rolled, fs, pose, settings=SolveSettings(solve_focal=True))
    print(f"camera rolled half a turn, focal solved: {r.message}; focal {r.camera.focal_px:.0f} px")
    assert r.status == "solved" and r.rms_px < 2.0 and r.camera.focal_px > 0.0


@pytest.mark.parametrize("R", [np.zeros((3, 3)), np.outer([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), np.diag([1.0, 1.0, -1.0]),
                               2.0 * np.eye(3)], ids=["zero", "rank one", "mirror", "scaled"])
def test_a_camera_transform_that_is_not_a_rotation_is_refused(scene, R):
    """A zero or rank-one matrix led to lines of no length and NaN residuals in a failed frame; a
    mirror or a scale is not a camera pose either. Refused, naming the fix."""
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "lines")
    with pytest.raises(ValueError, match="camera_from_armature.R must be a rotation"):
        solve_frame(sk, camera, Pose(R, cfa.t), fs, pose)


@pytest.mark.parametrize("mode", ["articulated", "per_bone"])
def test_a_line_seen_end_on_at_the_start_is_no_nan(mode):
    """A pelvis line whose model segment lies exactly along a viewing ray at the prior pose projects
    to a point: it has no normal, numpy warned about 0 / 0, the NaN objective looked like a body
    behind the camera without being recovered like one, and the frame failed with a NaN residual.
    Now it is scored inf, recovered from the features, and nothing in the result is NaN."""
    sk = stick_figure()
    camera, cfa = exact_view()
    # Bone-local (0.5, 0, 0) and (1, 0, -4) go to camera (0.5, 0, 4) and (1, 0, 8): one ray.
    fs = FeatureSet.from_arrays(sk, [0], ["pelvis"], ["line"], np.array([[[760.0, 340.0], [760.0, 380.0]]]),
                                np.array([[[0.5, 0.0, 0.0], [1.0, 0.0, -4.0]]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        r = solve_frame(sk, camera, cfa, fs, sk.rest_pose(), mode=mode)
    assert r.status == "solved" and r.recovered, r.message
    assert np.all(np.isfinite(r.residuals_px)) and np.isfinite(r.rms_px) and not np.isnan(r.flip_cost).any()


def test_robust_loss_shrugs_off_a_wrong_line(scene):
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "rich", noise_px=0.5)
    image = fs.image.copy()
    image[2] += 60.0
    bad = FeatureSet(fs.frame, fs.bone, fs.is_line, image, fs.model, fs.endpoints_are_joints, fs.weight, fs.index)
    plain = joint_error(sk, solve_frame(sk, camera, cfa, bad, pose).pose, pose)
    robust = solve_frame(sk, camera, cfa, bad, pose, settings=SolveSettings(robust="tukey"))
    print(f"60 px outlier: worst joint {1000 * plain:.0f} mm plain, {1000 * joint_error(sk, robust.pose, pose):.1f} mm with Tukey")
    assert joint_error(sk, robust.pose, pose) < 0.25 * plain
    assert robust.residuals_px[2] > 40.0 and np.median(robust.residuals_px) < 1.0


def test_features_accept_names_explicit_model_points_and_map_back(scene):
    sk, pose, camera, cfa, rng = scene
    W, H = sk.forward(pose)
    knee_local = np.array([0.0, 0.2, 0.03])
    knee = H[4] + W[4] @ knee_local
    feats = [Feature(7, name, "line", project(camera, cfa, np.stack([H[i], H[i] + W[i, :, 1] * sk.lengths[i]])), endpoints_are_joints=True)
             for i, name in enumerate(sk.names)]
    feats.append(Feature(7, "shin.L", "point", project(camera, cfa, knee[None])[0], model=knee_local, weight=2.0))
    r = solve_frame(sk, camera, cfa, feats, pose)
    assert r.frame == 7 and list(r.feature_index) == list(range(len(feats)))
    assert r.residuals_px.max() < 0.5


def test_unknown_bones_are_refused_naming_the_bone(scene):
    sk, pose, camera, cfa, _ = scene
    with pytest.raises(ValueError, match="'tail.L'"):
        solve_frame(sk, camera, cfa, [Feature(0, "tail.L", "line", [[0, 0], [10, 10]])], pose)
    with pytest.raises(ValueError, match="'wing'"):
        FeatureSet.from_arrays(sk, [0], ["wing"], ["line"], np.zeros((1, 2, 2)) + [[0, 0], [5, 5]])


@pytest.mark.parametrize(
    "feature, message",
    [
        (Feature(0, "head", "curve", [[0, 0], [1, 1]]), "kind"),
        (Feature(0, "head", "line", [[0, 0], [0, 0]]), "zero length"),
        (Feature(0, "head", "line", [[0, 0], [np.nan, 1]]), "finite"),
        (Feature(0, "head", "point", [1, 2], weight=-1.0), "weight"),
        (Feature(1.5, "head", "point", [1, 2]), "frame"),
    ],
)
def test_bad_features_are_refused_with_a_reason(scene, feature, message):
    sk, pose, camera, cfa, _ = scene
    with pytest.raises(ValueError, match=message):
        FeatureSet.from_features(sk, [feature])


def test_a_line_shorter_than_the_one_tolerance_is_refused_in_the_image_and_on_the_model(scene):
    sk, _, _, _, _ = scene
    from video_animation_studio.solver.features import MIN_LINE_LENGTH

    FeatureSet.from_features(sk, [Feature(0, "head", "line", [[0, 0], [2 * MIN_LINE_LENGTH, 0]])])
    with pytest.raises(ValueError, match="zero length in the image"):
        FeatureSet.from_features(sk, [Feature(0, "head", "line", [[0, 0], [0.5 * MIN_LINE_LENGTH, 0]])])
    with pytest.raises(ValueError, match="feature 0 .*zero length in the model"):
        FeatureSet.from_features(sk, [Feature(0, "head", "line", [[0, 0], [10, 0]], model=[[0, 0, 0], [0, 0.5 * MIN_LINE_LENGTH, 0]])])


def test_disabled_features_are_left_out_and_the_others_keep_their_numbers(scene):
    """A disabled feature is the user's, kept but not solved; results and messages name the
    others by their place in the caller's list (the add-on's collection indices)."""
    sk, pose, camera, cfa, _ = scene
    full = pose_features(sk, pose, camera, cfa, "joints")
    listed = [Feature(int(full.frame[m]), int(full.bone[m]), "line", full.image[m], full.model[m], True) for m in range(len(full))]
    listed[3] = dataclasses.replace(listed[3], enabled=False)
    fs = FeatureSet.from_features(sk, listed)
    assert len(fs) == len(full) - 1 and 3 not in fs.index and list(fs.index) == [m for m in range(len(listed)) if m != 3]
    r = solve_frame(sk, camera, cfa, fs, pose)
    assert list(r.feature_index) == list(fs.index)
    listed[5] = dataclasses.replace(listed[5], weight=-1.0)
    with pytest.raises(ValueError, match="feature 5: weight"):
        FeatureSet.from_features(sk, listed)
    numbered = FeatureSet.from_arrays(sk, full.frame, full.bone, np.full(len(full), "line"), full.image, full.model,
                                      index=np.arange(len(full)) + 100)
    assert list(solve_frame(sk, camera, cfa, numbered, pose).feature_index) == list(range(100, 100 + len(full)))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda fs: {"image": np.where(np.arange(len(fs))[:, None, None] == 2, np.nan, fs.image)}, "feature 2 .*image .*finite"),
        (lambda fs: {"model": np.where(np.arange(len(fs))[:, None, None] == 1, np.inf, fs.model)}, "feature 1 .*model .*finite"),
        (lambda fs: {"weight": np.where(np.arange(len(fs)) == 0, -5.0, fs.weight)}, "feature 0: weight"),
        (lambda fs: {"bone": np.where(np.arange(len(fs)) == 0, -1, fs.bone)}, "bone -1"),
    ],
    ids=["NaN image", "inf model", "negative weight", "bone -1"],
)
def test_a_feature_set_changed_in_place_is_checked_too(scene, change, message):
    """A FeatureSet built directly or changed with ``dataclasses.replace`` skipped the checks of
    from_arrays: a NaN image failed the frame as if the body were behind the camera (with NaN
    residuals), a negative weight ended in a SkeletonPose error, bone -1 in numpy's bincount."""
    sk, pose, camera, cfa, _ = scene
    fs = pose_features(sk, pose, camera, cfa, "lines", noise_px=1.0)
    with pytest.raises(ValueError, match=message):
        solve_frame(sk, camera, cfa, dataclasses.replace(fs, **change(fs)), pose)


def test_a_frame_without_features_holds_its_prior(scene):
    sk, pose, camera, cfa, _ = scene
    r = solve_frame(sk, camera, cfa, FeatureSet.from_features(sk, []), pose, frame=3)
    assert r.status == "no_features" and r.frame == 3 and set(r.bone_status) == {"prior"}
    assert np.all(np.isfinite(r.quaternions)) and np.allclose(r.pose.rotations, pose.rotations)


@pytest.mark.parametrize("mode", ["articulated", "per_bone"])
def test_a_prior_behind_the_camera_is_solved_from_the_features(scene, mode):
    """The prior (here the whole body: the camera moved 10 m past it) puts every point behind the
    camera, so the warm start cannot even be scored; the frame is solved from the features as a
    lost frame is (the body re-placed on them, then the cold starts), not failed. Before, it
    failed, and a sequence whose initial pose or extrapolated prior lay behind the camera failed
    every frame after it (``test_sequence``). The per-bone mode starts its rigid fits from that
    recovery, as a cold per-bone solve starts from an articulated one."""
    sk, pose, camera, cfa, _ = scene
    fs = pose_features(sk, pose, camera, cfa, "joints")
    behind = Pose(cfa.R, cfa.t - np.array([0.0, 0.0, 10.0]))
    problem = frame_problem(Frame(sk, SolveSettings(), "articulated", (View.of(camera, behind, False, fs),)), None)
    assert problem.objective(pose, camera.focal_px) == np.inf
    r = solve_frame(sk, camera, behind, fs, pose, mode=mode)
    assert r.status == "solved" and r.rms_px < 0.5 and r.recovered, (r.status, r.message, r.rms_px)
    # The same body in front of the camera: its joints in camera axes are the truth's.
    h, t = sk.joints(r.pose)
    h0, t0 = sk.joints(pose)
    in_camera = lambda X, view: X @ view.R.T + view.t
    assert np.abs(in_camera(h, behind) - in_camera(h0, cfa)).max() < 0.05
    assert np.all(np.isfinite(r.quaternions)) and np.all(np.isfinite(r.heads))


def test_a_frame_whose_features_do_not_fit_fails_without_nan(scene):
    """Features no pose of this skeleton makes (scattered at random over the image) fail the frame
    by its rms, with finite numbers and the reason."""
    sk, pose, camera, cfa, rng = scene
    fs = pose_features(sk, pose, camera, cfa, "joints")
    fs = dataclasses.replace(fs, image=rng.uniform(0.0, 700.0, fs.image.shape))
    r = solve_frame(sk, camera, cfa, fs, pose)
    assert r.status == "failed" and "above max_rms_px" in r.message and set(r.bone_status) == {"failed"}
    assert np.all(np.isfinite(r.quaternions)) and np.all(np.isfinite(r.heads))
    # Nor does a prior behind the camera make them fit: the recovery is tried, and a failed frame
    # is never reported as recovered.
    r = solve_frame(sk, camera, Pose(cfa.R, cfa.t - np.array([0.0, 0.0, 10.0])), fs, pose)
    assert r.status == "failed" and not r.recovered and np.all(np.isfinite(r.quaternions))


def test_bones_no_feature_sees_are_held_by_the_prior(scene):
    sk, pose, camera, cfa, _ = scene
    arm = [sk.bone_index(n) for n in ("upper.R", "fore.R")]
    fs = pose_features(sk, pose, camera, cfa, "joints", bones=[i for i in range(len(sk)) if i not in arm])
    r = solve_frame(sk, camera, cfa, fs, pose)
    assert all(r.bone_status[i] == "prior" and r.bone_method[i] == "prior" for i in arm)
    assert r.bone_status[sk.bone_index("spine")] in ("solved", "ambiguous")


def test_mirror_poses_keep_every_joint_image(scene):
    sk, pose, camera, cfa, _ = scene
    # Bones whose children hang from their tails (the spine's arms hang from offsets and would move).
    limbs = [i for i, name in enumerate(sk.names) if name not in ("pelvis", "spine")]
    flips = np.eye(len(sk), dtype=bool)[limbs]
    mirrors, angles = mirror_poses(sk, pose, cfa, flips)
    h0, t0 = sk.joints(pose)
    h, t = sk.joints(mirrors)
    moved = np.abs(project(camera, cfa, t.reshape(-1, 3)) - project(camera, cfa, np.tile(t0, (len(flips), 1)))).max()
    print(f"{len(flips)} single-bone mirrors: joints' images move {moved:.1e} px; mirror angles {np.degrees(angles[np.arange(len(flips)), limbs]).round(0)}")
    assert moved < 1e-6
    np.testing.assert_allclose(np.linalg.norm(t - h, axis=-1), np.broadcast_to(sk.lengths, (len(flips), len(sk))), atol=1e-12)


def test_flip_bone_puts_the_bone_on_its_other_branch_and_fits_as_well(scene):
    sk, pose, camera, cfa, _ = scene
    fs = pose_features(sk, pose, camera, cfa, "joints")
    r = solve_frame(sk, camera, cfa, fs, pose)
    i = int(np.argmax(np.where(np.char.startswith(np.array(sk.names), "upper"), r.flip_angle_deg, 0.0)))
    flipped = flip_bone(sk, camera, cfa, fs, r, sk.names[i])

    def branches(result):
        return branch_signs(cfa.apply(result.heads), cfa.apply(result.tails))

    print(f"flip {sk.names[i]} ({r.flip_angle_deg[i]:.0f} deg): rms {r.rms_px:.3f} -> {flipped.rms_px:.3f} px")
    assert branches(flipped)[i] == -branches(r)[i]
    assert flipped.status == "solved" and flipped.rms_px < 0.1
    assert np.degrees(np.arccos(np.clip(np.dot(flipped.tails[i] - flipped.heads[i], r.tails[i] - r.heads[i]) / sk.lengths[i] ** 2, -1, 1))) > 10.0


def test_an_ambiguous_bone_offers_its_alternative(scene):
    sk, pose, camera, cfa, _ = scene
    fs = pose_features(sk, pose, camera, cfa, "joints")
    # Nothing but the image decides: the mirrors cost the same.
    r = solve_frame(sk, camera, cfa, fs, pose, settings=SolveSettings(rotation_sigma_rad=5.0, location_sigma_m=5.0, rest_sigma_rad=50.0))
    ambiguous = [sk.names[i] for i in np.flatnonzero(r.bone_status == "ambiguous")]
    print(f"ambiguous: {ambiguous}; flip costs {dict(zip(sk.names, r.flip_cost.round(2)))}")
    assert ambiguous and set(ambiguous) == set(r.alternatives)
    for name in ambiguous:
        assert r.flip_angle_deg[sk.bone_index(name)] >= SolveSettings().flip_min_angle_deg
        assert r.alternatives[name].rotations.shape == (len(sk), 3, 3)


def test_a_cold_frame_finds_a_body_turned_sideways(scene):
    sk, _, camera, cfa, rng = scene
    pose = stick_pose(sk, rng, spread=0.2)
    turned = Pose(cfa.R @ rotation_from_vector([0.0, 0.0, np.pi / 2]), cfa.t)
    fs = pose_features(sk, pose, camera, turned, "rich")
    r = solve_frame(sk, camera, turned, fs, None)
    err = joint_error(sk, r.pose, pose)
    print(f"cold start, figure turned 90 deg: {r.message}; worst joint {1000 * err:.1f} mm")
    assert r.status == "solved" and r.rms_px < 0.5 and err < 0.02


def test_invalid_calls_are_refused(scene):
    sk, pose, camera, cfa, _ = scene
    fs = pose_features(sk, pose, camera, cfa, "joints")
    with pytest.raises(ValueError, match="mode"):
        solve_frame(sk, camera, cfa, fs, pose, mode="paper")
    with pytest.raises(ValueError, match="SkeletonPose"):
        solve_frame(sk, camera, cfa, fs, prior=np.eye(3))
    with pytest.raises(ValueError, match="robust"):
        SolveSettings(robust="cauchy")
    two = FeatureSet.from_arrays(sk, [0, 1], ["head", "head"], ["point", "point"], np.ones((2, 2, 2)))
    with pytest.raises(ValueError, match="which frame"):
        solve_frame(sk, camera, cfa, two, pose)
    with pytest.raises(ValueError, match="camera_from_armature"):
        solve_frame(sk, camera, look_at_camera([0, -4, 1], [0, 0, 1]).R, fs, pose)
    with pytest.raises(ValueError, match="Camera"):
        solve_frame(sk, "camera", cfa, fs, pose)
    assert isinstance(camera, Camera)


@pytest.mark.parametrize("settings", [dict(rotation_sigma_rad=1e-200), dict(feature_sigma_px=1e200), dict(limit_sigma_rad=1e-40)])
def test_sigmas_that_would_overflow_are_refused(scene, settings):
    """A sigma's precision is 1 / sigma^2: 1e-200 raised OverflowError out of the solve (review,
    helper-30). Refused when the settings are made, naming the setting and its range."""
    name = next(iter(settings))
    with pytest.raises(ValueError, match=f"SolveSettings {name} must be between 1e-30 and 1e\\+30"):
        SolveSettings(**settings)
    sk, pose, camera, cfa, _ = scene
    with pytest.raises(ValueError, match="prior_scale must be a positive number between"):
        solve_frame(sk, camera, cfa, pose_features(sk, pose, camera, cfa, "joints"), pose, prior_scale=1e-300)


def test_a_frame_with_no_flip_candidates_solves(scene):
    # No bone's mirror reaches flip_min_angle_deg, so the flip check has zero poses to score.
    sk, pose, camera, cfa, _ = scene
    fs = pose_features(sk, pose, camera, cfa, "joints", noise_px=1.0, seed=3)
    r = solve_frame(sk, camera, cfa, fs, pose, settings=SolveSettings(flip_min_angle_deg=180.0))
    assert r.status == "solved" and np.all(np.isfinite(r.residuals_px))
    assert not r.alternatives and "ambiguous" not in set(r.bone_status)
