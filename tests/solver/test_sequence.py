"""Frames in time: the velocity prior, gaps, the smoothing pass and jitter."""
import dataclasses
import pathlib
import sys
import warnings

import numpy as np
import pytest

from video_animation_studio.solver import sequence as seq_mod
from video_animation_studio.solver import smoothing
from video_animation_studio.solver.frame import Frame, View, frame_problem
from video_animation_studio.solver import FeatureSet, SolveSettings, solve_frame
from video_animation_studio.solver.geometry import rotation_from_vector
from video_animation_studio.solver.sequence import continuous_quaternions, extrapolate, jitter_mm, solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose
from skeleton_scenes import pose_features, stick_camera, stick_figure


# A tracker that calls anything above 1 px rms lost track: the stick walk with 1 px noise then loses
# it on most frames, so restarts run (with the default 2 sigmas it never does, and none would).
LOSING = SolveSettings(recover_factor=1.0)


def stick_motion(sk, frames=40):
    """A smooth swing of every limb (about 0.3 rad at 1.5 Hz over 30 fps) while the body walks."""
    t = np.arange(frames) / 30.0
    phase = np.linspace(0.0, np.pi, len(sk))
    rv = 0.3 * np.sin(2 * np.pi * 1.5 * t[:, None, None] + phase[None, :, None]) * np.array([1.0, 0.3, 0.5])
    for i, name in enumerate(sk.names):
        if name.startswith("shin"):
            rv[:, i] = np.stack([0.6 + 0.4 * np.sin(2 * np.pi * 1.5 * t + phase[i]), 0 * t, 0 * t], axis=-1)
    loc = np.zeros((frames, len(sk), 3))
    loc[:, 0] = np.stack([0.4 * t, 0.02 * np.sin(2 * np.pi * 3 * t), 0 * t], axis=-1)
    return SkeletonPose(rotation_from_vector(rv), loc)


def motion_features(sk, motion, camera, cfa, style, noise_px, skip=()):
    sets = [pose_features(sk, motion[k], camera, cfa, style, noise_px=noise_px, seed=k, frame=k)
            for k in range(len(motion.rotations)) if k not in skip]
    return FeatureSet(*(np.concatenate([getattr(s, f) for s in sets]) for f in FeatureSet.__dataclass_fields__))


def errors(sk, result, motion, frames):
    h, t = sk.joints(SkeletonPose(np.stack([r.pose.rotations for r in result.results]), result.locations))
    h0, t0 = sk.joints(motion[np.asarray(frames)])
    return np.maximum(np.linalg.norm(h - h0, axis=-1), np.linalg.norm(t - t0, axis=-1))


def test_banded_solve_matches_a_dense_solve():
    rng = np.random.default_rng(0)
    F, P = 7, 5
    B = np.zeros((F * P, F * P))
    for k in range(F):
        for j in range(k, min(F, k + 3)):
            block = rng.normal(size=(P, P))
            B[k * P:(k + 1) * P, j * P:(j + 1) * P] = block
    A = B @ B.T + np.eye(F * P)
    # Keep the band: A's blocks beyond the second superdiagonal are dropped, so make A banded.
    for k in range(F):
        for j in range(F):
            if abs(k - j) > 2:
                A[k * P:(k + 1) * P, j * P:(j + 1) * P] = 0.0
    A += np.eye(F * P) * F * P * 10
    D = np.stack([A[k * P:(k + 1) * P, k * P:(k + 1) * P] for k in range(F)])
    U1 = np.stack([A[k * P:(k + 1) * P, (k + 1) * P:(k + 2) * P] for k in range(F - 1)])
    U2 = np.stack([A[k * P:(k + 1) * P, (k + 2) * P:(k + 3) * P] for k in range(F - 2)])
    b = rng.normal(size=(F, P))
    np.testing.assert_allclose(smoothing.banded_solve(D, U1, U2, b).ravel(), np.linalg.solve(A, b.ravel()), atol=1e-12)


def random_run(seed, F=6):
    """The stick figure over F frames of random poses, and the smoothing pass's acceleration prior."""
    sk = stick_figure()
    rng = np.random.default_rng(seed)
    R = rotation_from_vector(rng.normal(0, 0.5, (F, len(sk), 3)))
    loc = rng.normal(0, 0.1, (F, len(sk), 3))
    return sk, R, loc, smoothing.Acceleration(sk, 0.05, 0.01)


def test_acceleration_prior_gradient_matches_finite_differences():
    F = 6
    sk, R, loc, acc = random_run(1, F)
    P = sk.parameter_count
    D, U1, U2, g = np.zeros((F, P, P)), np.zeros((F - 1, P, P)), np.zeros((F - 2, P, P)), np.zeros((F, P))
    acc.add(D, U1, U2, g, R, loc)
    eps = 1e-6
    for k in (0, 2, 5):
        for p in (0, 7, 3 * len(sk) + 1):
            step = np.zeros(P)
            step[p] = eps
            plus, minus = R.copy(), R.copy()
            plus[k] = sk.apply_step(SkeletonPose(R[k], loc[k]), step).rotations
            minus[k] = sk.apply_step(SkeletonPose(R[k], loc[k]), -step).rotations
            lp, lm = loc.copy(), loc.copy()
            lp[k] = sk.apply_step(SkeletonPose(R[k], loc[k]), step).locations
            lm[k] = sk.apply_step(SkeletonPose(R[k], loc[k]), -step).locations
            fd = (acc.cost(plus, lp) - acc.cost(minus, lm)) / (2 * eps)
            assert abs(fd - g[k, p]) < 1e-6 * max(1.0, abs(g[k, p]))


def test_the_acceleration_prior_over_some_bones_is_the_full_ones_rows_and_columns_of_them():
    """``Acceleration.add(bones=...)``: each bone's accelerations are its own, so the system over a
    limb's bones (the Depth Review's Flip smooths only the limb) is the full system's blocks of
    those parameters, its root's locations with it when it holds the root; its cost differs from
    the full one by the other bones' terms, which it leaves out."""
    F = 6
    sk, R, loc, acc = random_run(2, F)
    P = sk.parameter_count

    def system(bones, Q):
        D, U1, U2, g = np.zeros((F, Q, Q)), np.zeros((F - 1, Q, Q)), np.zeros((F - 2, Q, Q)), np.zeros((F, Q))
        acc.add(D, U1, U2, g, R, loc, bones)
        return D, U1, U2, g

    full = system(None, P)
    for bones in ([7, 8], [0, 3, 4], list(range(len(sk)))):
        keep = np.concatenate([3 * np.array(bones)[:, None] + np.arange(3)] + ([3 * len(sk) + np.arange(3)[None]] if 0 in bones else [])).ravel()
        part = system(np.array(bones), len(keep))
        for whole, sub in zip(full[:3], part[:3]):
            np.testing.assert_array_equal(sub, whole[:, keep][:, :, keep])
        np.testing.assert_array_equal(part[3], full[3][:, keep])
    others = np.setdiff1d(np.arange(len(sk)), [7, 8])
    assert acc.cost(R, loc, np.array([7, 8])) + acc.cost(R, loc, others) == pytest.approx(acc.cost(R, loc), rel=1e-12)


def test_a_smoothing_pass_over_one_limb_leaves_the_rest_of_the_body_as_it_was():
    """``smooth_run(bones=...)`` moves only the bones asked for (every other bone and root keep
    their rotations and locations bit for bit) and lowers the objective; with every bone asked for
    it is the full pass."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 12)
    fs = motion_features(sk, motion, camera, cfa, "joints", 2.0)
    settings = SolveSettings()
    view = View.of(camera, cfa, False)
    frames = [Frame(sk, settings, "articulated", (view.with_features(fs.at_frame(k)),), k) for k in range(12)]
    rng = np.random.default_rng(3)
    poses = [SkeletonPose(motion[k].rotations @ rotation_from_vector(rng.normal(0, 0.05, (len(sk), 3))), motion[k].locations) for k in range(12)]
    problems = [frame_problem(f, p) for f, p in zip(frames, poses)]
    focals = [camera.focal_px] * 12
    acc = smoothing.Acceleration(sk, 0.05, 0.01)
    arm = np.zeros(len(sk), dtype=bool)
    arm[[7, 8]] = True
    smoothed = smoothing.smooth_run(sk, problems, poses, focals, acc, 4, settings.cost_tolerance, bones=arm)

    def total(ps):
        R, loc = np.stack([p.rotations for p in ps]), np.stack([p.locations for p in ps])
        return sum(float(pr.objective(p, f)) for pr, p, f in zip(problems, ps, focals)) + acc.cost(R, loc)

    for before, after in zip(poses, smoothed):
        np.testing.assert_array_equal(after.rotations[~arm], before.rotations[~arm])
        np.testing.assert_array_equal(after.locations, before.locations)
    assert not np.allclose(np.stack([p.rotations for p in smoothed])[:, arm], np.stack([p.rotations for p in poses])[:, arm])
    assert total(smoothed) < total(poses)
    every = smoothing.smooth_run(sk, problems, poses, focals, acc, 4, settings.cost_tolerance, bones=np.ones(len(sk), dtype=bool))
    whole = smoothing.smooth_run(sk, problems, poses, focals, acc, 4, settings.cost_tolerance)
    for a, b in zip(every, whole):
        np.testing.assert_allclose(a.rotations, b.rotations, atol=1e-12)
        np.testing.assert_allclose(a.locations, b.locations, atol=1e-12)


def test_extrapolation_continues_the_last_motion():
    sk = stick_figure()
    turn = rotation_from_vector(np.tile([0.1, 0.0, 0.0], (len(sk), 1)))
    p1 = SkeletonPose(np.broadcast_to(np.eye(3), (len(sk), 3, 3)), np.zeros((len(sk), 3)))
    p2 = SkeletonPose(turn, np.full((len(sk), 3), 0.02))
    pose, scale = extrapolate([(4, p1), (5, p2)], 7, velocity_damping=1.0)
    np.testing.assert_allclose(pose.rotation_vectors[:, 0], 0.3, atol=1e-12)
    np.testing.assert_allclose(pose.locations, 0.06, atol=1e-12)
    assert scale == 2.0
    assert extrapolate([], 3) == (None, 1.0)


def test_quaternions_are_made_continuous_in_time():
    q = np.array([[[1.0, 0, 0, 0]], [[-0.99, -0.1, 0, 0]], [[0.98, 0.2, 0, 0]]])
    c = continuous_quaternions(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=-1) > 0)


def test_jitter_counts_only_consecutive_valid_frames():
    x = np.zeros((6, 1, 3))
    x[3, 0, 0] = 0.01
    assert jitter_mm(x) == pytest.approx(1000 * (0.01 + 0.02 + 0.01) / 4)
    assert jitter_mm(x, valid=np.array([1, 1, 1, 0, 1, 1], bool)) == pytest.approx(0.0)
    assert np.isnan(jitter_mm(x, frames=np.array([0, 2, 4, 6, 8, 10])))


def test_a_frame_without_features_does_not_disturb_its_neighbours():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 12)
    fs = motion_features(sk, motion, camera, cfa, "rich", 0.5, skip=(5,))
    frames = np.arange(12)
    with_gap = solve_sequence(sk, camera, cfa, fs, frames, initial=motion[0])
    skipped = solve_sequence(sk, camera, cfa, fs, np.delete(frames, 5), initial=motion[0])
    assert with_gap.status[5] == "no_features" and list(with_gap.status).count("solved") == 11
    assert set(with_gap.bone_status[5]) == {"prior"} and np.all(np.isfinite(with_gap.quaternions))
    # The empty frame enters no history: the frames around it solve as if it were not asked for.
    for k in (4, 6, 7):
        j = k if k < 5 else k - 1
        np.testing.assert_allclose(with_gap.results[k].pose.rotations, skipped.results[j].pose.rotations, atol=1e-12)


def test_a_pose_behind_the_camera_is_scored_without_warnings():
    """Lines matched line to line, scored at a pose partly behind the camera (a prior far off, a
    mirror candidate that swings a limb past the camera): the objective is inf there, and the
    points behind, set aside, no longer trip numpy's "invalid value encountered in divide" on
    stderr (it printed during the CMU walk's line-to-line survey)."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 6)
    fs = motion_features(sk, motion, camera, cfa, "lines", 0.5)

    def depths(pose):
        return (np.concatenate(sk.joints(pose)) @ cfa.R.T + cfa.t)[:, 2]

    view = View.of(camera, cfa, False)
    one = fs.select(np.flatnonzero(fs.frame == 0))
    problem = frame_problem(Frame(sk, SolveSettings(), "articulated", (view.with_features(one),)), motion[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        # Moved along the camera's view axis (the root bone's axes) until a line is behind it.
        for metres in np.arange(0.0, 20.0, 0.05):
            loc = motion[0].locations.copy()
            loc[0] -= metres * cfa.R[2]
            partly = SkeletonPose(motion[0].rotations, loc)
            if problem.objective(partly, camera.focal_px) == np.inf:
                break
        assert problem.objective(partly, camera.focal_px) == np.inf
        assert np.isfinite(problem.objective(motion[0], camera.focal_px))
    assert depths(partly).max() > 0.0, "part of the body should still be in front of the camera"


@pytest.mark.parametrize("mode", ["articulated", "per_bone"])
def test_an_initial_pose_behind_the_camera_does_not_fail_every_frame(mode):
    """``initial`` placed behind the camera (the armature 14 m from where the video shows it): the
    first frame is solved from its features, and the frames after it track from there. Before,
    the warm start could not be scored, the frame failed without trying the cold starts, and
    since a failed frame does not enter the history every later frame was predicted from the
    same pose behind the camera and failed too."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 6)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.5)
    loc = motion[0].locations.copy()
    loc[0] -= 14.0 * cfa.R[2]  # 14 m along the camera's view axis (the root bone's axes here), towards and past it
    behind = SkeletonPose(motion[0].rotations, loc)
    heads, _ = sk.joints(behind)
    assert np.all((heads @ cfa.R.T + cfa.t)[:, 2] < 0.0), "the initial pose is behind the camera"
    result = solve_sequence(sk, camera, cfa, fs, initial=behind, mode=mode)
    assert list(result.status) == ["solved"] * 6, [r.message for r in result.results]
    assert result.results[0].recovered
    assert errors(sk, result, motion, result.frames).max() < 0.05


def cut_walk(jump=0.6):
    """The stick walk over 14 frames with a cut before frame 8: the body ``jump`` metres further
    sideways from there on. (sk, camera, cfa, motion, features with 1 px noise)."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 14)
    loc = motion.locations.copy()
    loc[8:, 0] += np.array([jump, 0.0, 0.0])
    motion = SkeletonPose(motion.rotations, loc)
    return sk, camera, cfa, motion, motion_features(sk, motion, camera, cfa, "joints", 1.0)


def test_the_frame_after_a_recovered_one_is_predicted_without_the_jump():
    """The body jumps 0.6 m sideways at frame 8 (a cut in the video): the prior no longer fits,
    frame 8 is recovered without it, and frame 9 is predicted from frame 8 at rest. Carrying the
    velocity across the jump sent frame 9 on by another 0.4 m and it landed 131 mm off (1.9 px);
    on the CMU walk a recovered frame's jump, carried on, took the body 1.9 m off over the next
    10 frames while the image still fitted (``accuracy_survey``)."""
    sk, camera, cfa, motion, fs = cut_walk()
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    assert [r.frame for r in result.results if r.recovered] == [8]
    assert "recovered without the prior" in result.results[8].message and "recovered" not in result.results[9].message
    worst = errors(sk, result, motion, result.frames).max(axis=1)
    assert worst[9] < 0.06 and worst[10:].max() < 0.06, worst
    # The smoothing pass rebuilds every frame's result: the frame still says it was recovered. (It
    # smooths across the jump, which pulls frame 8 off, 296 mm and 3.8 px here: splitting the runs
    # at recovered frames cost the CMU walk accuracy, whose recoveries are mostly lost tracks
    # found again, not cuts; README: solve the ranges on either side of a cut separately.)
    smoothed = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True)
    assert [r.frame for r in smoothed.results if r.recovered] == [8] and "recovered" in smoothed.results[8].message


def test_a_tracked_frame_can_be_recovered_from_a_smaller_misfit_than_a_lone_frame():
    """A 0.4 m cut before frame 8: held by its prior the frame fits at 1.75 px, inside a lone
    frame's 2 sigmas. With ``track_recover_factor=1.6`` (``sequence``: Drift) the tracker re-solves
    it without the prior and frames 9-10 land within 32 mm; by default it stays held, and frames
    8-10 come out 143, 86 and 50 mm off. The same frame solved alone, from the same prior, is not
    recovered."""
    sk, camera, cfa, motion, fs = cut_walk(0.4)
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], track_recover_factor=1.6)
    assert [r.frame for r in result.results if r.recovered] == [8]
    assert result.rms_px[8] < 1.6
    new = errors(sk, result, motion, result.frames).max(axis=1)
    lone = solve_frame(sk, camera, cfa, fs, extrapolate([(6, result.results[6].pose), (7, result.results[7].pose)], 8)[0], frame=8)
    assert not lone.recovered and 1.6 < lone.rms_px <= SolveSettings().recover_factor
    held = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    assert not any(r.recovered for r in held.results) and 1.6 < held.rms_px[8] <= 2.0
    old = errors(sk, held, motion, held.frames).max(axis=1)
    assert new[9:11].max() < 0.05 and old[9] > 0.07, (new[8:11], old[8:11])


@pytest.mark.parametrize("bad", [0.0, -1.0, "1.6", True, float("nan")])
def test_track_recover_factor_must_be_a_positive_number(bad):
    sk, camera, cfa, motion, fs = cut_walk(0.4)
    with pytest.raises(ValueError, match="track_recover_factor must be a positive number"):
        solve_sequence(sk, camera, cfa, fs, initial=motion[0], track_recover_factor=bad)


def test_backtracking_does_not_reach_back_across_a_recovered_frame(monkeypatch):
    """A frame lost after a recovered one looks back for a flip no further than the recovered frame:
    the frames before the jump are another motion, and flipping them would also bring the velocity
    across the jump back into the trials' priors. (Held to 1 px so that frame 13 loses track; it
    looked back over frames 3-12.)"""
    sk, camera, cfa, motion, fs = cut_walk()
    searched = {}
    real = seq_mod._backtracked

    def spy(skeleton, camera_from_armature, past, lost, *args):
        searched[lost.frame] = [r.frame for r in past]
        return real(skeleton, camera_from_armature, past, lost, *args)

    monkeypatch.setattr(seq_mod, "_backtracked", spy)
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING)
    assert [r.frame for r in result.results if r.recovered] == [8]
    after = {frame: past for frame, past in searched.items() if frame > 8}
    assert after and all(min(past) >= 8 for past in after.values()), searched
    assert any(min(past) < 8 for frame, past in searched.items() if frame <= 8), searched


def test_progress_can_stop_a_long_solve():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 10)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.0)
    seen = []
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], progress=lambda done, total: seen.append((done, total)) or done == 4)
    assert seen == [(1, 10), (2, 10), (3, 10), (4, 10)] and len(result.frames) == 4


def test_tracking_three_lines_per_bone_and_smoothing_lowers_jitter():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 40)
    fs = motion_features(sk, motion, camera, cfa, "rich", 1.0)
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    smooth = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True)
    truth = np.concatenate(sk.joints(motion), axis=1)
    e_plain, e_smooth = errors(sk, plain, motion, plain.frames), errors(sk, smooth, motion, smooth.frames)
    j_plain, j_smooth, j_truth = plain.jitter_mm(), smooth.jitter_mm(), jitter_mm(truth)
    print(f"stick figure, 3 lines per bone, 1 px: mean {1000 * e_plain.mean():.1f} -> {1000 * e_smooth.mean():.1f} mm smoothed; "
          f"jitter {j_plain:.2f} -> {j_smooth:.2f} mm/frame^2 (truth {j_truth:.2f})")
    assert np.all(plain.solved) and np.all(smooth.solved)
    assert e_plain.mean() < 0.02 and e_smooth.mean() < e_plain.mean()
    assert j_smooth < 0.7 * j_plain


def test_a_lost_frame_that_no_flip_explains_leaves_the_frames_before_it_alone():
    """A feature 100 px off on one frame loses track there; flipping a limb in the frames before
    it cannot make that frame fit, so backtracking changes nothing and reports nothing."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 12)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.3)
    bad = np.flatnonzero((fs.frame == 8) & (fs.bone == sk.bone_index("fore.L")))[0]
    image = fs.image.copy()
    image[bad, 1] += [90.0, -60.0]
    fs = dataclasses.replace(fs, image=image)
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0], backtrack=False)
    searched = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    assert plain.rms_px[8] > 2.0, "the corrupt feature should lose track on its frame"
    assert searched.corrections == []
    for a, b in zip(plain.results, searched.results):
        np.testing.assert_array_equal(a.pose.rotations, b.pose.rotations)


def test_a_stopped_solve_comes_back_unsmoothed():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 12)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    stop = lambda done, total: done == 6  # noqa: E731
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0], progress=stop)
    smoothed = solve_sequence(sk, camera, cfa, fs, initial=motion[0], progress=stop, smooth=True)
    assert len(smoothed.frames) == 6
    for a, b in zip(plain.results, smoothed.results):
        np.testing.assert_array_equal(a.pose.rotations, b.pose.rotations)


def test_a_run_of_lost_frames_is_searched_once(monkeypatch):
    """Three frames in a row lose track to a bad feature: one backtracking search, not three."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 14)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.3)
    image = fs.image.copy()
    for frame in (8, 9, 10):
        image[np.flatnonzero((fs.frame == frame) & (fs.bone == sk.bone_index("fore.L")))[0], 1] += [90.0, -60.0]
    fs = dataclasses.replace(fs, image=image)
    searches = []
    real = seq_mod._backtracked
    monkeypatch.setattr(seq_mod, "_backtracked", lambda *args: searches.append(args[3].frame) or real(*args))
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    assert all(result.rms_px[k] > 2.0 for k in (8, 9, 10)), result.rms_px
    assert searches == [8] and result.corrections == []


def test_smoothing_joins_the_frame_it_continues_from():
    """A solve continued from a solved (or flipped) frame, ``initial``: the smoothed run holds that
    frame fixed in its acceleration terms, so the join is no rougher than the rest of the run
    (it was about 1.5x the run's mean acceleration when the run was smoothed on its own)."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 20)
    fs = motion_features(sk, motion, camera, cfa, "joints", 2.0)
    result = solve_sequence(sk, camera, cfa, fs, np.arange(1, 20), initial=motion[0], smooth=True)
    rotations = np.concatenate([motion[0].rotations[None], np.stack([r.pose.rotations for r in result.results])])
    h, t = sk.joints(SkeletonPose(rotations, np.concatenate([motion[0].locations[None], result.locations])))
    joints = np.concatenate([h, t], axis=1)
    acceleration = np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1).mean(axis=1)
    print(f"acceleration at the join {1000 * acceleration[0]:.1f} mm/frame^2, in the run {1000 * acceleration[1:].mean():.1f}")
    assert acceleration[0] <= acceleration[1:].mean()


def test_a_hand_posed_initial_is_held_more_loosely_when_asked():
    """initial_sigma_scale widens the first frame's hold on ``initial`` only: a start posed to
    within some degrees lets the image pull the first frame further from it, towards the truth."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 6)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.5)
    rng = np.random.default_rng(7)
    posed = sk.apply_step(motion[0], np.concatenate([rng.normal(0.0, np.radians(10.0), 3 * len(sk)), np.zeros(3)]))
    frames = np.arange(1, 6)
    tight = solve_sequence(sk, camera, cfa, fs, frames, initial=posed)
    loose = solve_sequence(sk, camera, cfa, fs, frames, initial=posed, initial_sigma_scale=2.0)
    first_tight, first_loose = (errors(sk, r, motion, frames)[0].mean() for r in (tight, loose))
    print(f"first frame after a hand-posed start: {1000 * first_tight:.1f} mm held as tight as a solved frame, {1000 * first_loose:.1f} mm twice as loose")
    assert first_loose < first_tight
    with pytest.raises(ValueError, match="initial_sigma_scale"):
        solve_sequence(sk, camera, cfa, fs, frames, initial=posed, initial_sigma_scale=0.0)


def test_progress_covers_the_smoothing_pass_and_can_stop_it():
    """With smoothing the steps are twice the frames: the frames up to half way, then the pass
    (iterations and rebuilt frames), ending at the total; True during the pass returns the frames
    as the frame-by-frame solve left them."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 10)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    seen = []
    smoothed = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True, progress=lambda done, total: seen.append((done, total)))
    done = [d for d, _ in seen]
    assert {t for _, t in seen} == {20} and done[:10] == list(range(1, 11)) and done[-1] == 20
    assert np.all(np.diff(done) >= 0) and len(done) > 12, seen
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    stopped = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True, progress=lambda done, total: done > 12)
    assert len(stopped.frames) == 10
    for a, b, c in zip(plain.results, stopped.results, smoothed.results):
        np.testing.assert_array_equal(a.pose.rotations, b.pose.rotations)
    assert not all(np.array_equal(a.pose.rotations, c.pose.rotations) for a, c in zip(plain.results, smoothed.results))


def test_restarts_keep_the_run_the_objective_scores_lowest():
    """A first pass that loses track is run again: three forward passes at damping 0.7, 0.6 and
    0.8; the one kept is, bit for bit, the single solve at the damping whose objective is the
    lowest, and each pass's objective is reported."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 16)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, restarts=3)
    dampings = [d for d, _ in result.restarts]
    objectives = np.array([o for _, o in result.restarts])
    np.testing.assert_allclose(dampings, [0.7, 0.6, 0.8])
    assert np.all(np.isfinite(objectives)) and len(set(objectives)) == 3
    single = {d: solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, velocity_damping=d) for d in dampings}
    kept = single[dampings[int(np.argmin(objectives))]]
    np.testing.assert_array_equal(result.quaternions, kept.quaternions)
    np.testing.assert_array_equal(result.locations, kept.locations)
    assert result.corrections == kept.corrections
    # Each objective is the smoothing pass's own (frames' image rows, rest pull and limits plus the
    # acceleration prior, joined to the initial pose the pass holds), summed here independently.
    settings = LOSING
    view = View.of(camera, cfa, False)
    acceleration = smoothing.Acceleration(sk, 0.05, 0.01)
    for d, objective in result.restarts:
        poses = [r.pose for r in single[d].results]
        frames_cost = sum(float(frame_problem(Frame(sk, settings, "articulated", (view.with_features(fs.select(np.flatnonzero(fs.frame == r.frame))),)),
                                              None).objective(r.pose, camera.focal_px)) for r in single[d].results)
        joined = [motion[0]] + poses
        expected = frames_cost + acceleration.cost(np.stack([p.rotations for p in joined]), np.stack([p.locations for p in joined]))
        assert objective == pytest.approx(expected, rel=1e-12)
    # The passes differ, so the choice is a real one.
    assert not np.array_equal(single[0.6].quaternions, single[0.8].quaternions)
    # Without restarts: the one pass, unscored, as before.
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING)
    assert plain.restarts == [(0.7, None)]
    np.testing.assert_array_equal(plain.quaternions, single[0.7].quaternions)


def test_restart_dampings_stay_inside_zero_to_one_and_never_repeat():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 6)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, velocity_damping=0.95, restarts=4)
    assert [d for d, _ in result.restarts] == [0.95, 0.85, 0.75, 0.65]
    assert seq_mod._restart_dampings(1.0, 3) == [1.0, 0.9, 0.8]
    # The 0.1 steps inside [0, 1] run out at 11 passes.
    every = seq_mod._restart_dampings(0.7, 20)
    assert len(every) == 11 and len(set(every)) == 11 and min(every) == 0.0 and max(every) == 1.0
    # When the dampings run out, the passes and the progress total are the ones there are.
    seen = []
    solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, velocity_damping=1.0, restarts=12,
                   progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (66, 66)
    # The first pass keeps the damping exactly as given (no rounding), so restarts=1 is the plain solve.
    assert seq_mod._restart_dampings(1 / 3, 2)[0] == 1 / 3


def test_progress_covers_every_restart_and_a_stop_keeps_the_complete_runs():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 8)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    seen = []
    solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, restarts=2, smooth=True, progress=lambda done, total: seen.append((done, total)))
    done = [d for d, _ in seen]
    assert {t for _, t in seen} == {24} and done[:16] == list(range(1, 17)) and done[-1] == 24
    # Stopped in the second pass: the first comes back whole, unsmoothed and unscored against it.
    first = solve_sequence(sk, camera, cfa, fs, initial=motion[0])
    stopped = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, restarts=2, smooth=True, progress=lambda done, total: done == 11)
    assert len(stopped.frames) == 8 and len(stopped.restarts) == 1
    np.testing.assert_array_equal(stopped.quaternions, first.quaternions)
    # Stopped in the first pass: the frames solved so far, as without restarts.
    early = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, restarts=2, progress=lambda done, total: done == 3)
    assert len(early.frames) == 3


def test_a_first_pass_that_never_loses_track_is_kept_without_restarts():
    """Restarts only run after a pass that lost track: this walk fits on every frame, so restarts=3
    is the plain solve, unscored, and the progress total shrinks to one pass and the smoothing."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 8)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True)
    assert not any(seq_mod._lost(r, SolveSettings()) for r in plain.results)
    seen = []
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True, restarts=3,
                            progress=lambda done, total: seen.append((done, total)))
    assert result.restarts == [(0.7, None)]
    np.testing.assert_array_equal(result.quaternions, plain.quaternions)
    assert [t for _, t in seen[:8]] == [32] * 8 and {t for _, t in seen[8:]} == {16} and seen[-1] == (16, 16)


def record_pass_dampings(monkeypatch):
    """Patch sequence.extrapolate to note the velocity damping of every prior it makes: the list's
    last entry is the damping of the pass being solved (restarts differ by nothing else)."""
    damping = []
    real_extrapolate = seq_mod.extrapolate

    def extrapolate(history, frame, velocity_damping=0.7):
        damping.append(velocity_damping)
        return real_extrapolate(history, frame, velocity_damping)

    monkeypatch.setattr(seq_mod, "extrapolate", extrapolate)
    return damping


def test_a_later_pass_that_keeps_track_does_not_end_the_restarts(monkeypatch):
    """Only the first pass decides whether restarts run: here only the first loses track (as
    _lost is told), and all three passes still run and are scored."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 8)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    damping = record_pass_dampings(monkeypatch)
    monkeypatch.setattr(seq_mod, "_lost", lambda result, settings: damping[-1] == 0.7 and result.frame == 5)
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], restarts=3)
    assert [d for d, _ in result.restarts] == [0.7, 0.6, 0.8] and all(o is not None for _, o in result.restarts)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_restarts_must_be_a_whole_number_of_at_least_one(bad):
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 3)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.0)
    with pytest.raises(ValueError, match="restarts must be a whole number of at least 1"):
        solve_sequence(sk, camera, cfa, fs, initial=motion[0], restarts=bad)


def test_a_pass_that_leaves_a_frame_unsolved_ranks_after_one_that_solves_them_all(monkeypatch):
    """The objective sums solved frames only, so a pass that failed a frame could look cheapest:
    passes rank by their unsolved frames first. Here the pass at damping 0.8, the one kept when
    all solve, fails frame 8: it still scores lowest, and the all-solved pass at 0.7 is kept."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 16)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    plain = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING)
    damping = record_pass_dampings(monkeypatch)
    real_solve = seq_mod.solve_one

    def solve_one(frame, *args, **kwargs):
        result = real_solve(frame, *args, **kwargs)
        return dataclasses.replace(result, status="failed") if frame.number == 8 and damping[-1] == 0.8 else result

    monkeypatch.setattr(seq_mod, "solve_one", solve_one)
    result = solve_sequence(sk, camera, cfa, fs, initial=motion[0], settings=LOSING, restarts=3)
    objective = dict(result.restarts)
    assert min(objective, key=objective.get) == 0.8, result.restarts
    assert result.status[8] == "solved"
    np.testing.assert_array_equal(result.quaternions, plain.quaternions)


def test_a_cold_start_is_solved_both_ways_and_the_better_direction_kept():
    """No initial pose: the frames are solved from the first and from the last, and the pass the
    smoothing objective ranks first is kept, in the frames' own numbers and order. (A draw where
    the backward pass wins; with the limbs' pull towards the image plane, on by default, the
    forward pass wins on it instead, so the choice is tested with that pull off.)"""
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 10)
    fs = motion_features(sk, motion, camera, cfa, "lines", 3.0)
    settings = SolveSettings(plane_sigma=np.inf)
    seen = []
    both = solve_sequence(sk, camera, cfa, fs, smooth=True, both_ways=True, settings=settings,
                          progress=lambda done, total: seen.append((done, total)))
    forward = solve_sequence(sk, camera, cfa, fs, smooth=True, both_ways=False, settings=settings)
    negated = dataclasses.replace(fs, frame=-fs.frame)
    backward = solve_sequence(sk, camera, cfa, negated, -fs.frames[::-1], smooth=True, both_ways=False, settings=settings)
    view = View.of(camera, cfa, False)
    frames = [Frame(sk, settings, "articulated", (view.with_features(fs.at_frame(int(k))),), int(k)) for k in fs.frames]
    acceleration = smoothing.Acceleration(sk, 0.05, 0.01)
    cost_forward = smoothing.run_objective(frames, forward.results, acceleration)
    flipped_back = [dataclasses.replace(r, frame=-r.frame) for r in reversed(backward.results)]
    cost_backward = smoothing.run_objective(frames, flipped_back, acceleration)
    kept = backward if cost_backward < cost_forward else forward
    assert both.backward and cost_backward < cost_forward
    np.testing.assert_array_equal(both.frames, fs.frames)
    np.testing.assert_array_equal(both.locations, kept.locations[::-1] if both.backward else kept.locations)
    assert [r.frame for r in both.results] == list(fs.frames)
    assert all(r.message.startswith(f"frame {r.frame}") for r in both.results)
    # Progress runs once through both passes.
    assert [d for d, _ in seen] == sorted(d for d, _ in seen) and seen[-1][0] == seen[-1][1]
    # A warm start (initial given) runs one way only.
    warm = solve_sequence(sk, camera, cfa, fs, initial=motion[0], both_ways=True)
    np.testing.assert_array_equal(warm.quaternions, solve_sequence(sk, camera, cfa, fs, initial=motion[0], both_ways=False).quaternions)
    assert not warm.backward


def _same_solves(a, b):
    assert a.backward == b.backward
    for x, y in zip(a.results, b.results, strict=True):
        assert x.frame == y.frame and x.iterations == y.iterations and x.status == y.status
        for name in ("rotations", "locations"):
            np.testing.assert_array_equal(getattr(x.pose, name), getattr(y.pose, name))
        np.testing.assert_array_equal(x.residuals_px, y.residuals_px)
    # What is computed from a result later (the Depth Review's information) comes back too.
    np.testing.assert_array_equal(a.results[-1].information, b.results[-1].information)


def test_the_second_pass_in_another_process_is_the_same_solve_and_falls_back_here(monkeypatch):
    """Solve Both Ways' backward pass in a second Python process (``second_process``, the add-on's
    way) gives the very solve of both passes here, its progress as before; a stop while it works
    ends it; where that process cannot start (no interpreter, one core), or fails (it exits,
    another NumPy), the pass runs here after the first, said in a warning, and the solve is the same."""
    from video_animation_studio.solver import parallel

    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, seq_mod.SECOND_PROCESS_FRAMES + 6)
    fs = motion_features(sk, motion, camera, cfa, "lines", 2.0)
    told, seen, answered, cancelled = [], [], [], []
    here = solve_sequence(sk, camera, cfa, fs, smooth=True, both_ways=True, progress=lambda done, total: told.append((done, total)))

    def both_elsewhere(**options):
        return solve_sequence(sk, camera, cfa, fs, smooth=True, both_ways=True, second_process=True, **options)

    result, cancel = parallel.Running.result, parallel.Running.cancel
    with monkeypatch.context() as m:
        m.setattr(parallel, "_cores", lambda: 2)  # (one core is tried below)
        m.setattr(parallel.Running, "result", lambda self: answered.append(result(self)) or answered[-1])
        m.setattr(parallel.Running, "cancel", lambda self: cancelled.append(True) or cancel(self))
        _same_solves(here, both_elsewhere(progress=lambda done, total: seen.append((done, total))))
        assert len(answered) == 1 and answered[0].backward, "the backward pass came from the other process, whole"
        # Progress as before: the forward pass's half, then the backward one's (as its lines come), to the end.
        total = told[-1][1]
        assert [t for t in seen if t[0] <= total // 2] == [t for t in told if t[0] <= total // 2]
        assert [d for d, _ in seen] == sorted(d for d, _ in seen) and seen[-1] == (total, total)
        # Stopped (Esc) while the other process works: it is ended, and the first pass returned as it stands.
        stopped = solve_sequence(sk, camera, cfa, fs, both_ways=True, second_process=True, progress=lambda done, total: done >= total - 1)
        assert cancelled == [True] and not stopped.backward
        _same_solves(stopped, solve_sequence(sk, camera, cfa, fs))
        # A module path entry that is not text (an add-on's pathlib.Path) is left out, not a failure.
        m.setattr(sys, "path", sys.path + [pathlib.Path("/nowhere")])
        before = len(answered)
        _same_solves(here, both_elsewhere())
        assert len(answered) == before + 1
    with monkeypatch.context() as m:
        m.setattr(parallel, "_cores", lambda: 1)
        assert parallel.start(jitter_mm, [], []) is None, "one core: no second process"
        _same_solves(here, both_elsewhere())
    with monkeypatch.context() as m:
        m.setattr(parallel, "_interpreter", lambda: None)
        _same_solves(here, both_elsewhere())
    with monkeypatch.context() as m:
        m.setattr(parallel, "_cores", lambda: 2)
        m.setattr(np, "__version__", "0.0")  # another NumPy there would round otherwise
        with pytest.raises(parallel.Unavailable, match="in the process that asked"):
            parallel.start(jitter_mm, [], []).result()
    with monkeypatch.context() as m:
        m.setattr(parallel, "_cores", lambda: 2)
        m.setattr(parallel, "_BOOT", "import sys; sys.exit(3)")
        with pytest.raises(parallel.Unavailable, match="status 3"):
            parallel.start(jitter_mm, [], []).result()
        with pytest.warns(RuntimeWarning, match="second pass runs here, after the first: the other process ended with status 3"):
            _same_solves(here, both_elsewhere())


def _orbit(frames, distance=4.0):
    """{frame: Pose}: a handheld camera circling the figure by 0.8 rad and rising 0.6 m over the frames."""
    from skeleton_scenes import look_at_camera

    out = {}
    for k in range(frames):
        a = -2.2 + 0.8 * k / frames
        out[k] = look_at_camera([distance * np.cos(a), distance * np.sin(a), 1.3 + 0.6 * k / frames], [0.0, 0.0, 1.0])
    return out


@pytest.mark.parametrize("both_ways", [False, True])
def test_a_moving_camera_is_solved_with_its_pose_on_each_frame(both_ways):
    """A camera that moves (an animated camera, or an armature parented to a moving object): the
    solve takes camera_from_armature per frame and finds the motion; given the first frame's pose
    for every frame, as the add-on did, the root takes the camera's motion: the image fits, the
    body is far off in space."""
    sk = stick_figure()
    camera, _ = stick_camera()
    motion = stick_motion(sk, 24)
    poses = _orbit(24)
    sets = [pose_features(sk, motion[k], camera, poses[k], "joints", noise_px=0.5, seed=k, frame=k) for k in range(24)]
    fs = FeatureSet(*(np.concatenate([getattr(s, f) for s in sets]) for f in FeatureSet.__dataclass_fields__))
    moving = solve_sequence(sk, camera, poses, fs, initial=None if both_ways else motion[0], both_ways=both_ways)
    still = solve_sequence(sk, camera, poses[0], fs, initial=None if both_ways else motion[0], both_ways=both_ways)
    e_moving, e_still = errors(sk, moving, motion, moving.frames), errors(sk, still, motion, still.frames)
    print(f"moving camera: rms {np.max(moving.rms_px):.2f} px max, joints {1000 * e_moving.mean():.1f} mm mean; "
          f"with the first frame's camera {np.max(still.rms_px):.2f} px max, joints {1000 * e_still.max():.0f} mm max")
    assert np.all(moving.solved) and np.max(moving.rms_px) < 1.5 and e_moving.mean() < 0.05
    # The root takes the camera's motion and the image still fits: right in the image, wrong in space.
    assert e_still.max() > 0.5


def test_one_pose_per_frame_alike_is_the_one_pose_bit_for_bit():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 12)
    fs = motion_features(sk, motion, camera, cfa, "joints", 1.0)
    one = solve_sequence(sk, camera, cfa, fs, initial=motion[0], smooth=True, restarts=2)
    each = solve_sequence(sk, {k: camera for k in range(12)}, {k: cfa for k in range(12)}, fs, initial=motion[0], smooth=True,
                          restarts=2)
    assert np.array_equal(one.quaternions, each.quaternions) and np.array_equal(one.rms_px, each.rms_px)
    assert np.array_equal(one.locations, each.locations)


def test_a_per_frame_camera_must_cover_every_frame_with_features():
    sk = stick_figure()
    camera, cfa = stick_camera()
    motion = stick_motion(sk, 4)
    fs = motion_features(sk, motion, camera, cfa, "joints", 0.0)
    with pytest.raises(ValueError, match="camera_from_armature has no entry for frame 3"):
        solve_sequence(sk, camera, {0: cfa, 1: cfa, 2: cfa}, fs)
    with pytest.raises(ValueError, match="camera of frame 1 must be a Camera"):
        solve_sequence(sk, {0: camera, 1: cfa}, cfa, fs)
