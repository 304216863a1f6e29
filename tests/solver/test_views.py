"""Several cameras (views) of one performance solved together: the image rows of every view
summed, each view reported, every mode and pass with two views; the CMU walk's figures."""
import dataclasses

import numpy as np
import pytest

from video_animation_studio.solver import FeatureSet, SolveSettings
from video_animation_studio.solver.frame import Frame, View, frame_problem
from video_animation_studio.solver.geometry import Camera, rotation_from_vector
from video_animation_studio.solver.skeleton import SkeletonPose
from video_animation_studio.solver.sequence import solve_sequence
from skeleton_scenes import look_at_camera, pose_features, stick_camera, stick_figure
from test_sequence import LOSING, errors, motion_features, stick_motion


def side_camera(distance=4.0):
    """A second camera 90 degrees round from ``stick_camera``, with another lens and image size."""
    return Camera(focal_px=1500.0, image_size=(1920, 1080)), look_at_camera([0.8 * distance, -0.6 * distance, 1.2], [0.0, 0.0, 1.0])


def two_views(sk, motion, noise_px=1.0):
    """Cameras, transforms and joint-line features of ``motion`` in both views (other noise in each)."""
    (c1, p1), (c2, p2) = stick_camera(), side_camera()
    f1 = motion_features(sk, motion, c1, p1, "joints", noise_px)
    f2 = motion_features(sk, motion, c2, p2, "joints", 0.0)
    rng = np.random.default_rng(99)
    f2 = dataclasses.replace(f2, image=f2.image + rng.normal(0.0, noise_px, f2.image.shape))
    return [c1, c2], [p1, p2], [f1, f2]


def one_pose_views(sk, pose, noise_px):
    """Both views' cameras, transforms and features of one pose (frame 0)."""
    (c1, p1), (c2, p2) = stick_camera(), side_camera()
    sets = [pose_features(sk, pose, c, p, "joints", noise_px=noise_px, seed=s) for s, (c, p) in enumerate(((c1, p1), (c2, p2)))]
    return [c1, c2], [p1, p2], sets


def random_pose(sk, rng):
    return sk.apply_step(sk.rest_pose(), np.concatenate([rng.normal(0, 0.3, 3 * len(sk)), rng.normal(0, 0.1, 3)]))


@pytest.mark.parametrize("solve_focal", [False, True])
def test_two_views_gradient_and_normal_matrix_match_finite_differences(solve_focal):
    """The summed objective's gradient and Gauss-Newton matrix (the second view projecting with its
    own fixed focal length, its focal column zero) against central differences of the residuals."""
    sk = stick_figure()
    rng = np.random.default_rng(3)
    pose, truth = random_pose(sk, rng), random_pose(sk, rng)
    cameras, poses, (f1, f2) = one_pose_views(sk, truth, 0.0)
    v1 = View.of(cameras[0], poses[0], solve_focal, f1, 0)
    v2 = View.of(cameras[1], poses[1], False, f2, 1)
    frame = Frame(sk, SolveSettings(feature_sigma_px=1.0), "articulated", (v1, v2), 0)
    problem = frame_problem(frame, pose)
    focal = 1250.0
    A, g = problem.normal_equations(pose, focal, rest=False)
    P = problem.n_params
    assert P == sk.parameter_count + int(solve_focal)

    def residuals(h):
        p, f = problem.apply(pose, focal, h)
        return np.concatenate([rows.residuals(p, f)[0] for rows in problem.rows])

    r0 = residuals(np.zeros(P))
    J = np.stack([(residuals(e) - residuals(-e)) / 2e-6 for e in 1e-6 * np.eye(P)], axis=-1)
    w = np.concatenate([rows.weights for rows in problem.rows])
    assert np.allclose(g, J.T @ (w * r0), rtol=1e-5, atol=1e-4 * np.abs(g).max())
    assert np.allclose(A, J.T @ (w[:, None] * J), rtol=1e-5, atol=1e-5 * np.abs(A).max())
    # The second view's rows see its own focal length, not the one the problem passes.
    second = problem.rows[1]
    assert np.array_equal(second.residuals(pose, focal)[0], second.residuals(pose, 2 * focal)[0])


def test_mirror_frames_in_the_first_camera_score_the_second_view_as_its_own_kinematics():
    """``flip_search.mirrors`` hands the batch's bone frames in the first camera's axes to every
    row: the second view turns them into its own (the same residuals as from the poses)."""
    sk = stick_figure()
    rng = np.random.default_rng(5)
    poses_batch = [random_pose(sk, rng) for _ in range(3)]
    cameras, cfas, (f1, f2) = one_pose_views(sk, poses_batch[0], 0.5)
    frame = Frame(sk, SolveSettings(), "articulated", (View.of(cameras[0], cfas[0], False, f1, 0), View.of(cameras[1], cfas[1], False, f2, 1)), 0)
    batch = SkeletonPose(np.stack([p.rotations for p in poses_batch]), np.stack([p.locations for p in poses_batch]))
    frames = sk.forward(batch, (cfas[0].R, cfas[0].t))
    second = frame_problem(frame, None).rows[1]
    direct, ok = second.residuals(batch, 1200.0)
    handed, ok2 = second.residuals(batch, 1200.0, frames=frames)
    assert ok.all() and ok2.all() and np.abs(direct - handed).max() < 1e-9


def test_two_views_settle_the_depth_one_view_leaves_to_the_priors():
    sk = stick_figure()
    motion = stick_motion(sk, 30)
    cameras, cfas, sets = two_views(sk, motion)
    one = solve_sequence(sk, cameras[0], cfas[0], sets[0], initial=motion[0])
    two = solve_sequence(sk, cameras, cfas, sets, initial=motion[0])
    e1, e2 = errors(sk, one, motion, one.frames), errors(sk, two, motion, two.frames)
    print(f"stick walk, 30 frames: one view {1000 * e1.mean():.1f} mm, two views {1000 * e2.mean():.1f} mm")
    assert np.all(two.solved) and e2.mean() < 0.5 * e1.mean() and e2.mean() < 0.02
    # Every view reported: residuals per feature of both views, each view's rms near the noise.
    r = two.results[3]
    assert len(r.residuals_px) == len(sets[0].at_frame(3)) + len(sets[1].at_frame(3))
    assert np.array_equal(np.bincount(r.feature_view), [len(sets[0].at_frame(3)), len(sets[1].at_frame(3))])
    for v in (0, 1):
        assert 0.5 < np.median(two.view_rms_px(v)) < 2.0
    # With a second camera a limb's mirror no longer fits: no bone is ambiguous.
    assert not np.any(np.stack(two.bone_status) == "ambiguous")


def test_a_frame_seen_by_one_view_only_solves_as_with_that_camera_alone():
    sk = stick_figure()
    motion = stick_motion(sk, 12)
    cameras, cfas, (f1, f2) = two_views(sk, motion)
    empty = f1.select(np.zeros(len(f1), dtype=bool))
    alone = solve_sequence(sk, cameras[1], cfas[1], f2, initial=motion[0], smooth=True)
    both = solve_sequence(sk, cameras, cfas, [empty, f2], initial=motion[0], smooth=True)
    assert np.array_equal(alone.quaternions, both.quaternions) and np.array_equal(alone.rms_px, both.rms_px)
    assert all(np.all(r.feature_view == 1) and list(r.view_rms_px) == [1] for r in both.results)
    # Frames seen by either view alone, in turns: all solved, each reported in its own view.
    turns = solve_sequence(sk, cameras, cfas, [f1.select(f1.frame % 2 == 0), f2.select(f2.frame % 2 == 1)], initial=motion[0])
    assert np.all(turns.solved)
    assert np.all(np.isnan(turns.view_rms_px(1)[::2])) and np.all(np.isnan(turns.view_rms_px(0)[1::2]))


@pytest.mark.parametrize("options", [dict(mode="per_bone", style="rich"), dict(both_ways=True), dict(smooth=True, restarts=3, settings=LOSING),
                                     dict(settings=SolveSettings(solve_focal=True, focal_sigma_px=100.0))],
                         ids=["per_bone", "both_ways", "smooth_restarts", "solve_focal"])
def test_every_pass_works_with_two_views(options):
    sk = stick_figure()
    motion = stick_motion(sk, 16)
    style = options.pop("style", "joints")
    (c1, p1), (c2, p2) = stick_camera(), side_camera()
    sets = [motion_features(sk, motion, c, p, style, 0.5) for c, p in ((c1, p1), (c2, p2))]
    initial = None if options.get("both_ways") else motion[0]
    result = solve_sequence(sk, [c1, c2], [p1, p2], sets, initial=initial, **options)
    e = errors(sk, result, motion, result.frames)
    print(f"{options}: {1000 * e.mean():.1f} mm, rms {result.rms_px.mean():.2f} px")
    assert np.all(result.solved) and e.mean() < 0.03
    if "settings" in options and options["settings"].solve_focal:
        # The first view's focal length is solved, the second's is held.
        assert all(abs(r.camera.focal_px - c1.focal_px) < 100.0 for r in result.results)


def test_views_must_come_as_lists_of_the_same_length():
    sk = stick_figure()
    motion = stick_motion(sk, 3)
    cameras, cfas, sets = two_views(sk, motion)
    with pytest.raises(ValueError, match="camera must be a list of 2"):
        solve_sequence(sk, cameras[0], cfas, sets)
    with pytest.raises(ValueError, match="camera_from_armature must be a list of 2, one per view, got 1"):
        solve_sequence(sk, cameras, cfas[:1], sets)
    with pytest.raises(ValueError, match="camera_from_armature of view 1 has no entry for frame 2"):
        solve_sequence(sk, cameras, [cfas[0], {0: cfas[1], 1: cfas[1]}], sets)


def test_a_moving_second_camera_takes_its_pose_per_frame():
    sk = stick_figure()
    motion = stick_motion(sk, 10)
    (c1, p1), (c2, _) = stick_camera(), side_camera()
    orbit = {k: look_at_camera([3.2 * np.cos(0.1 * k - 0.6), 3.2 * np.sin(0.1 * k - 0.6), 1.2], [0.0, 0.0, 1.0]) for k in range(10)}
    f1 = motion_features(sk, motion, c1, p1, "joints", 0.5)
    sets = [pose_features(sk, motion[k], c2, orbit[k], "joints", noise_px=0.5, seed=50 + k, frame=k) for k in range(10)]
    f2 = FeatureSet(*(np.concatenate([getattr(s, f) for s in sets]) for f in FeatureSet.__dataclass_fields__))
    result = solve_sequence(sk, [c1, c2], [p1, orbit], [f1, f2], initial=motion[0])
    assert np.all(result.solved) and np.nanmax(result.view_rms_px(1)) < 1.5 and errors(sk, result, motion, result.frames).mean() < 0.02


# The shared CMU walk, the user's rig with the body model, from rest (issue 23's set-up).

@pytest.fixture(scope="module")
def walk():
    from user_rigs import cmu_user_rig
    import sys
    import os
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "bench"))
    from body_survey import body_model_row
    user = cmu_user_rig(step=3)
    model, missing = body_model_row(user)
    assert model is not None, missing
    return user, model


def turned_camera(rig, degrees):
    """The three-quarter walk camera turned ``degrees`` about the vertical through the walk's middle."""
    from skeleton_scenes import walk_camera
    camera, cfa = walk_camera(rig, "three_quarter")
    centre = rig.joints[:, 0].mean(axis=0)
    eye = -cfa.R.T @ cfa.t
    turn = rotation_from_vector(np.array([0.0, 0.0, np.radians(degrees)]))
    return camera, look_at_camera(centre + turn @ (eye - centre), centre)


def walk_errors(walk, second, frames, draws):
    """Mean main-joint mm and the worst frame's worst main joint over ``draws`` noise draws of the
    first ``frames`` frames seen from the three-quarter camera and ``second`` (camera, cfa)."""
    from skeleton_scenes import walk_camera, walk_features
    from user_rigs import joint_errors
    from body_survey import stacked
    user, model = walk
    c1, p1 = walk_camera(user, "three_quarter")
    c2, p2 = second
    means, worst = [], 0.0
    for seed in range(draws):
        f1 = walk_features(user, c1, p1, "joints", noise_px=1.0, seed=seed)
        f2 = walk_features(user, c2, p2, "joints", noise_px=1.0, seed=1000 + seed)
        chosen = f1.frames[:frames]
        result = solve_sequence(model, [c1, c2], [p1, p2], [f1, f2], chosen, smooth=True)
        main, _ = joint_errors(user.skeleton, user.poses[chosen], model, stacked(result.results))
        means.append(main.mean())
        worst = max(worst, main.max())
    return float(np.mean(means)), float(worst)


def test_the_walk_from_three_quarter_and_side_meets_the_targets(walk):
    """60 frames here (the 300-frame figures: tests/bench/views_bench.py): target 15 mm mean, no
    main joint over 100 mm."""
    from skeleton_scenes import walk_camera
    mean, worst = walk_errors(walk, walk_camera(walk[0], "side"), 60, 4)
    print(f"three-quarter + side, 60 frames, 4 draws: main joints {mean:.1f} mm mean, {worst:.0f} mm worst")
    assert mean <= 15.0 and worst <= 100.0


def test_the_walk_from_two_cameras_thirty_degrees_apart_meets_the_target(walk):
    mean, worst = walk_errors(walk, turned_camera(walk[0], 30.0), 60, 4)
    print(f"three-quarter + 30 degrees round, 60 frames, 4 draws: main joints {mean:.1f} mm mean, {worst:.0f} mm worst")
    assert mean <= 25.0


def test_the_plant_pass_takes_frames_seen_by_one_view_of_two():
    """Feet on Floor with smoothing when the views take turns: each frame's cameras are its own."""
    from video_animation_studio.solver import GroundContact

    sk = stick_figure()
    motion = stick_motion(sk, 12)
    cameras, cfas, (f1, f2) = two_views(sk, motion)
    ground = GroundContact(("shin.L", "shin.R"), plane=((0.0, 0.0, 1.0), 0.0))
    sets = [f1, f2.select(f2.frame % 2 == 1)]
    result = solve_sequence(sk, cameras, cfas, sets, initial=motion[0], smooth=True, settings=SolveSettings(ground=ground))
    assert np.all(result.solved)
    assert result.planted.shape == (len(result.frames), 4)
