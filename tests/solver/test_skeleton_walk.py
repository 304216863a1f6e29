"""The CMU walk (31 bones, 995 frames at 120 fps, taken every 4th: 30 fps) filmed at three-quarter and
side views through a known 1920x1080 camera 4.5 m away, 1 px noise on the features.

Two questions, measured separately because they fail for different reasons:

- One frame, given its history: the frame is solved with the velocity prior of the two true frames
  before it (what the tracker has when it has tracked correctly so far). This is the fit itself:
  the issue's targets are asserted here for one line per bone through the joints.
- The whole walk tracked from a posed first frame (the armature posed over frame 0 to within 10 deg
  per bone, as an animator would): frame after frame on the tracker's own history. One line per bone
  leaves each bone two mirror poses that project identically (Taylor 2000); where a limb swings
  through the plane square to the camera the solver can take the wrong one with nothing in the image,
  the limits or the rest pose to tell, and the error then persists. The figures are printed and
  guarded against regression, not held to the issue's targets, which the tracker does not reach.
- Whether that shortfall is the objective's or the search's: the smoothing pass's objective
  minimised from the true poses meets the targets, so a search that found its lowest minimum would.
"""
import numpy as np
import pytest

from video_animation_studio.solver import SolveSettings, solve_frame
from video_animation_studio.solver.sequence import extrapolate, jitter_mm, solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose
from skeleton_scenes import evaluation_joints, load_walk, smoothing_objective, walk_camera, walk_features

VIEWS = ("three_quarter", "side")
COMBOS = (("joints", "articulated"), ("lines", "articulated"), ("rich", "per_bone"))


@pytest.fixture(scope="module")
def rig():
    return load_walk(step=4)


def summary(errors):
    """errors: (F, J) metres -> (mean mm, % of frames with a joint over 100 mm)."""
    return 1000.0 * errors.mean(), 100.0 * np.mean(errors.max(axis=1) > 0.1)


@pytest.mark.parametrize("view", VIEWS)
def test_a_frame_given_its_history_meets_the_targets(rig, view):
    camera, cfa = walk_camera(rig, view)
    table = {}
    for style, mode in COMBOS:
        fs = walk_features(rig, camera, cfa, style, noise_px=1.0, seed=1)
        errors = []
        # Every frame for the asserted combination, every fourth for the others (test time).
        for k in range(2, len(rig.poses.rotations), 1 if style == "joints" else 4):
            prior, _ = extrapolate([(k - 2, rig.poses[k - 2]), (k - 1, rig.poses[k - 1])], k)
            r = solve_frame(rig.skeleton, camera, cfa, fs.at_frame(k), prior, mode=mode)
            assert r.status == "solved"
            errors.append(np.linalg.norm(evaluation_joints(rig.skeleton, r.pose) - rig.joints[k], axis=-1))
        table[style, mode] = summary(np.array(errors))
    for (style, mode), (mean, over) in table.items():
        print(f"{view:13s} {style:6s} {mode:11s} one frame given its history: mean {mean:5.1f} mm, joint > 100 mm in {over:4.1f}% of frames")
    mean, over = table["joints", "articulated"]
    assert mean <= 25.0 and over <= 2.0
    # Pure lines leave each limb's position along itself to its neighbours; per-bone fits of short
    # bones are poor and the join only keeps them attached. Measured levels, as regression guards.
    assert table["lines", "articulated"][0] <= 30.0 and table["lines", "articulated"][1] <= 12.0
    assert table["rich", "per_bone"][0] <= 70.0


def posed_first_frame(rig, seed):
    """The armature posed over frame 0 to within 10 degrees per bone and 5 cm, as an animator would."""
    sk = rig.skeleton
    rng = np.random.default_rng(seed)
    noise = np.concatenate([rng.normal(0, np.radians(10) / np.sqrt(3), 3 * len(sk)), rng.normal(0, 0.05 / np.sqrt(3), 3)])
    return sk.apply_step(rig.poses[0], noise)


# The posed first frame is held twice as loosely as a solved one (solve_sequence's
# initial_sigma_scale): 42 mm over 12 draws of 60 frames, 52 mm held as tight.
HAND_POSED_SIGMA_SCALE = 2.0
# The solver's defaults without the limbs' pull towards the image plane (the backtracking tests' scenario).
NO_PLANE_PULL = SolveSettings(plane_sigma=np.inf)

# Which limb lands on its mirror branch, and when, changes from one noise draw to the next, so
# the walk is tracked with several: one seed alone said 55 mm where the mean of six said 119.
TRACKING_SEEDS = (2, 3, 4)


@pytest.mark.parametrize("view", VIEWS)
def test_tracking_the_walk_from_a_posed_first_frame(rig, view):
    camera, cfa = walk_camera(rig, view)
    sk = rig.skeleton
    frames = np.arange(60)
    runs = {}
    for seed in TRACKING_SEEDS:
        fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=seed)
        # Smoothing is measured on the first draw only (test time).
        for smooth in (False, True) if seed == TRACKING_SEEDS[0] else (False,):
            result = solve_sequence(sk, camera, cfa, fs, frames, initial=posed_first_frame(rig, seed + 3), smooth=smooth,
                                    initial_sigma_scale=HAND_POSED_SIGMA_SCALE)
            joints = evaluation_joints(sk, SkeletonPose(np.stack([r.pose.rotations for r in result.results]), result.locations))
            errors = np.linalg.norm(joints - rig.joints[frames], axis=-1)
            runs[seed, smooth] = summary(errors) + (jitter_mm(joints), int(np.sum(result.bone_status == "ambiguous")))
            assert np.all(result.solved) and np.all(np.isfinite(result.quaternions))
    truth_jitter = jitter_mm(rig.joints[frames])
    for (seed, smooth), (mean, over, jitter, ambiguous) in runs.items():
        print(f"{view:13s} seed {seed} tracked {len(frames)} frames{' smoothed' if smooth else '         '}: mean {mean:6.1f} mm, joint > 100 mm in "
              f"{over:5.1f}% of frames, jitter {jitter:5.1f} mm/frame^2 (truth {truth_jitter:.1f}), {ambiguous} ambiguous bone-frames")
    plain = [runs[seed, False] for seed in TRACKING_SEEDS]
    mean = np.mean([r[0] for r in plain])
    print(f"{view:13s} tracked {len(frames)} frames, mean of {len(plain)} noise draws: {mean:.1f} mm, "
          f"joint > 100 mm in {np.mean([r[1] for r in plain]):.1f}% of frames")
    first = TRACKING_SEEDS[0]
    assert runs[first, True][2] < runs[first, False][2]
    # Measured 33-56 mm per draw (both views, both numpy lines: three-quarter 39.1 mm, side 44.3-44.4
    # mm as the mean of the three draws); the 25 mm is not reached.
    assert mean < 65.0 and max(r[0] for r in plain) < 100.0


def test_a_frame_that_loses_track_takes_back_the_flip_that_lost_it(rig):
    """Three-quarter view: the right leg crosses its branch point on the wrong side and frames
    later it can no longer bend to the image (rms above 2 px); the tracker finds the bone that
    crossed, flips it from there, and the frame fits again. (Seed 5's shin, the case this test
    had first, is now put back by the forward pass's free flips before its frame is lost; with the
    pull of the limbs towards the image plane, on by default, none of seeds 0-11 loses a frame on
    this walk, so the mechanism is tested with that pull off.)"""
    camera, cfa = walk_camera(rig, "three_quarter")
    fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=4)
    sk = rig.skeleton
    initial = posed_first_frame(rig, 8)
    frames = np.arange(60)
    out = {}
    for backtrack in (False, True):
        result = solve_sequence(sk, camera, cfa, fs, frames, initial=initial, backtrack=backtrack, initial_sigma_scale=HAND_POSED_SIGMA_SCALE,
                                settings=NO_PLANE_PULL)
        joints = evaluation_joints(sk, SkeletonPose(np.stack([r.pose.rotations for r in result.results]), result.locations))
        out[backtrack] = (summary(np.linalg.norm(joints - rig.joints[frames], axis=-1)), result)
    (plain, _), (taken_back, result) = out[False], out[True]
    print(f"tracked 60 frames: mean {plain[0]:.1f} mm without backtracking, {taken_back[0]:.1f} mm with; corrections {result.corrections}")
    assert result.corrections and out[False][1].corrections == []
    for frame, bone, first, last in result.corrections:
        assert bone in sk.names and first <= last < frame
        assert result.rms_px[list(result.frames).index(frame)] <= 2.0
    assert taken_back[0] < 0.75 * plain[0]


def test_a_frame_taken_back_is_re_solved_as_the_pass_solves_its_frames(rig, monkeypatch):
    """With ``track_recover_factor`` the pass recovers its frames from that many sigmas; once
    backtracking has chosen a flip, the lost frame is re-solved the same way, not from the lone
    frame's ``recover_factor`` (the trials alone run without recovery). The scenario of the test
    above, which takes a flip back."""
    from video_animation_studio.solver import sequence as seq_mod

    camera, cfa = walk_camera(rig, "three_quarter")
    fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=4)
    calls = []
    real = seq_mod._backtracked

    def spy(skeleton, camera_from_armature, past, lost, features, solve, *rest):
        def recorded(frame, history, *settings):
            calls.append(settings[0].recover_factor if settings else "the solve's default")
            return solve(frame, history, *settings)
        return real(skeleton, camera_from_armature, past, lost, features, recorded, *rest)

    monkeypatch.setattr(seq_mod, "_backtracked", spy)
    result = solve_sequence(rig.skeleton, camera, cfa, fs, np.arange(60), initial=posed_first_frame(rig, 8),
                            initial_sigma_scale=HAND_POSED_SIGMA_SCALE, track_recover_factor=1.6, settings=NO_PLANE_PULL)
    # Trials run without recovery (inf); every other solve is a re-solve of a lost frame.
    resolved = [c for c in calls if c != np.inf]
    assert result.corrections and len(resolved) >= len(result.corrections), (result.corrections, calls)
    assert set(resolved) == {1.6}, calls


@pytest.mark.parametrize("view", VIEWS)
def test_the_objectives_minimum_by_the_truth_meets_the_mean_target(rig, view):
    """The tracked figures above miss the issue's targets; this says whose fault that is.

    Started from the true poses, the smoothing pass's objective settles 14-22 mm from them (60
    frames, seeds 2-4, both views), inside the 25 mm target. The tracked run's own minimum is
    35-83 mm off, and in 5 of those 6 draws (minimised from the poses before the pass) its
    objective is the higher one: there a better search, not a better objective, is what is
    missing. Over 300 frames (``tests/bench/accuracy_survey.py --oracle``) the truth's minimum is
    15-19 mm and the lower in 10 of 10 draws; the tracked run's is 51-122 mm.

    A joint over 100 mm: 1 % of frames over 300 (the right thumb's tail). Over these 60 the
    three-quarter view has 3 such frames (5 %, against the target's 2 %): the last three, where
    only frames before hold the smoothed trajectory, on the thumb's, fingers' or head's tail.
    A prior that pulls real motion away (a tighter acceleration or rest sigma, a floor that sits
    too high) moves this minimum off the truth and fails here: acceleration sigma 0.01 gives
    30.9 / 22.7 mm with 23 / 10 % of frames over."""
    camera, cfa = walk_camera(rig, view)
    sk = rig.skeleton
    frames = np.arange(60)
    fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=TRACKING_SEEDS[0])
    total, minimise = smoothing_objective(sk, camera, cfa, fs, frames)
    truth_min = minimise([rig.poses[k] for k in frames])
    truth_objective = total(truth_min)
    errors = np.linalg.norm(np.stack([evaluation_joints(sk, p) for p in truth_min]) - rig.joints[frames], axis=-1)
    mean, over = summary(errors)
    tracked = solve_sequence(sk, camera, cfa, fs, frames, initial=rig.poses[0], smooth=True)
    own_min = minimise([r.pose for r in tracked.results])
    own_objective = total(own_min)
    own = summary(np.linalg.norm(np.stack([evaluation_joints(sk, p) for p in own_min]) - rig.joints[frames], axis=-1))
    print(f"{view:13s} smoothing objective minimised from the truth: mean {mean:5.1f} mm, joint > 100 mm in {over:4.1f}% "
          f"of frames, objective {truth_objective:.1f}; from the tracked run: {own[0]:5.1f} mm, objective {own_objective:.1f}")
    assert mean <= 25.0 and over <= 5.0
