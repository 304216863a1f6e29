"""The second camera calibrated from the person, and the frame offset between the views."""
import dataclasses

import numpy as np
import pytest

from video_animation_studio.solver.calibration import aligned_camera, calibrate_and_synchronise, calibrate_camera, camera_moved
from video_animation_studio.solver.frame import View
from video_animation_studio.solver.geometry import Pose, rotation_from_vector
from video_animation_studio.solver.objective import ImageRows
from skeleton_scenes import pose_features, stick_camera, stick_figure
from test_sequence import motion_features, stick_motion
from test_views import side_camera


def angle_deg(a: Pose, b: Pose) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.R @ b.R.T) - 1.0) / 2.0, -1.0, 1.0))))


def centre(p: Pose) -> np.ndarray:
    return -p.R.T @ p.t


def moved_off(cfa: Pose, target, degrees, fraction, seed) -> Pose:
    """The camera turned ``degrees`` about a random axis and moved ``fraction`` of its distance
    further from ``target``: a start as far off as the issue's."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    R = rotation_from_vector(axis / np.linalg.norm(axis) * np.radians(degrees)) @ cfa.R
    eye = target + (1.0 + fraction) * (centre(cfa) - target)
    return Pose(R, -R @ eye)


def test_the_camera_columns_match_finite_differences():
    sk = stick_figure()
    rng = np.random.default_rng(2)
    pose = sk.apply_step(sk.rest_pose(), np.concatenate([rng.normal(0, 0.3, 3 * len(sk)), rng.normal(0, 0.1, 3)]))
    camera, cfa = side_camera()
    fs = pose_features(sk, pose, camera, cfa, "lines", noise_px=2.0)
    fs = dataclasses.replace(fs, endpoints_are_joints=np.arange(len(fs)) % 2 == 0)  # both kinds of rows

    def rows(p, focal_solved=True):
        return ImageRows(sk, View.of(camera, p, focal_solved, fs), fs, 1.0)

    r0, J = rows(cfa).linearise(pose, 1400.0, camera_columns=True)
    P = sk.parameter_count
    assert J.shape == (len(r0), P + 7)
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6
        numeric = (rows(camera_moved(cfa, e)).residuals(pose, 1400.0)[0] - rows(camera_moved(cfa, -e)).residuals(pose, 1400.0)[0]) / 2e-6
        assert np.allclose(J[:, P + i], numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())
    numeric = (rows(cfa).residuals(pose, 1400.0 + 1e-3)[0] - rows(cfa).residuals(pose, 1400.0 - 1e-3)[0]) / 2e-3
    assert np.allclose(J[:, -1], numeric, rtol=1e-5, atol=1e-6)
    # Without camera columns, the same pose columns.
    assert np.array_equal(rows(cfa).linearise(pose, 1400.0)[1], np.delete(J, np.s_[P:P + 6], axis=1))


def test_alignment_recovers_a_rigid_transform():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 3))
    truth = Pose(rotation_from_vector(np.array([0.3, -1.2, 0.5])), np.array([0.2, -0.4, 5.0]))
    b = truth.apply(a)
    found = aligned_camera(a, b)
    assert np.allclose(found.R, truth.R) and np.allclose(found.t, truth.t)


@pytest.fixture(scope="module")
def stick():
    sk = stick_figure()
    motion = stick_motion(sk, 30)
    (c1, p1), (c2, p2) = stick_camera(), side_camera()
    return sk, motion, (c1, p1, motion_features(sk, motion, c1, p1, "joints", 0.5)), (c2, p2, motion_features(sk, motion, c2, p2, "joints", 0.0))


def test_the_focal_length_is_calibrated_with_the_pose_when_asked(stick):
    sk, motion, (c1, p1, f1), (c2, p2, f2) = stick
    rng = np.random.default_rng(4)
    f2 = dataclasses.replace(f2, image=f2.image + rng.normal(0.0, 0.5, f2.image.shape))
    start = moved_off(p2, np.array([0.0, 0.0, 1.0]), 5.0, 0.05, 1)
    result = calibrate_camera(sk, c1, p1, f1, c2.with_focal(1.08 * c2.focal_px), f2, start=start, solve_focal=True)
    print(result.message, f"{angle_deg(result.camera_from_armature, p2):.3f} deg, focal {result.focal_px:.1f} of {c2.focal_px:.1f}")
    assert result.usable and result.rms_px < 1.0
    assert angle_deg(result.camera_from_armature, p2) < 0.3 and abs(result.focal_px / c2.focal_px - 1.0) < 0.01


def test_a_calibration_that_does_not_fit_is_reported_not_used(stick):
    """The second view's bones named left for right (a mirrored person): no camera fits."""
    sk, motion, (c1, p1, f1), (c2, p2, f2) = stick
    swap = {sk.bone_index(a): sk.bone_index(b) for a, b in (("thigh.L", "thigh.R"), ("shin.L", "shin.R"), ("upper.L", "upper.R"),
                                                               ("fore.L", "fore.R"))}
    swap.update({b: a for a, b in swap.items()})
    mirrored = dataclasses.replace(f2, bone=np.array([swap.get(int(b), int(b)) for b in f2.bone]))
    result = calibrate_camera(sk, c1, p1, f1, c2, mirrored, start=p2)
    print(result.message)
    assert not result.usable and result.status == "did_not_fit" and result.rms_px > 3.0 and "does not fit" in result.message
    with pytest.raises(ValueError, match="share 0 frames"):
        calibrate_camera(sk, c1, p1, f1, c2, f2, frame_offset=100)


# The shared CMU walk: three-quarter and side, the user rig with the body model, 1 px noise.

@pytest.fixture(scope="module")
def walk():
    import os
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "bench"))
    from body_survey import body_model_row
    from skeleton_scenes import walk_camera
    from user_rigs import cmu_user_rig
    user = cmu_user_rig(step=3)
    model, missing = body_model_row(user)
    assert model is not None, missing
    return user, model, walk_camera(user, "three_quarter"), walk_camera(user, "side")


def walk_views(walk, seed):
    from skeleton_scenes import walk_features
    user, model, (c1, p1), (c2, p2) = walk
    return (walk_features(user, c1, p1, "joints", noise_px=1.0, seed=seed),
            walk_features(user, c2, p2, "joints", noise_px=1.0, seed=1000 + seed))


def test_the_side_camera_is_calibrated_from_the_walk(walk):
    """60 frames, started 10 degrees and 10 % off, and from nothing (the two single-view solves
    aligned): one draw each here, four started off in tests/bench/views_bench.py. Target: 0.5
    degrees, 1 % of its distance."""
    user, model, (c1, p1), (c2, p2) = walk
    target = user.joints[:, 0].mean(axis=0)
    distance = np.linalg.norm(centre(p2) - target)
    for seed, start in ((0, moved_off(p2, target, 10.0, 0.1, 0)), (2, None)):
        f1, f2 = walk_views(walk, seed)
        result = calibrate_camera(model, c1, p1, f1, c2, f2, f1.frames[:60], start=start)
        turn, moved = angle_deg(result.camera_from_armature, p2), np.linalg.norm(centre(result.camera_from_armature) - centre(p2)) / distance
        print(f"seed {seed}, {'from the single-view solves' if start is None else 'started 10 deg, 10 % off'}: {result.message}; "
              f"{turn:.3f} deg, {100 * moved:.2f} % of the distance off")
        assert result.usable and result.rms_px < 1.5 and turn <= 0.5 and moved <= 0.01


def test_a_three_frame_offset_is_recovered_with_the_calibration(walk):
    user, model, (c1, p1), (c2, p2) = walk
    f1, f2 = walk_views(walk, 3)
    late = dataclasses.replace(f2, frame=f2.frame - 3)  # the second clip started three frames later
    start = moved_off(p2, user.joints[:, 0].mean(axis=0), 10.0, 0.1, 3)
    result, offset, scores = calibrate_and_synchronise(model, c1, p1, f1.select(f1.frame < 45), c2, late, start=start,
                                                       candidates=range(-5, 6))
    print(f"offset {offset}; rms by candidate {({d: round(s, 2) for d, s in scores.items()})}; {result.message}")
    assert offset == 3 and result.usable and angle_deg(result.camera_from_armature, p2) <= 0.5
