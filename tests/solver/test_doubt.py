"""Doubt (``solver.doubt``): the bones and frames whose lines the solve cannot fit."""
import dataclasses

import numpy as np
import pytest

from video_animation_studio.sample_rigs.body_roles import recognise
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.doubt import (SLIDE_CAP_MM, SLIDE_MM, WINDOW, bone_doubts, foot_ends, frame_doubts, stance_bones,
                                                 stance_slides, with_stance)
from video_animation_studio.solver.sequence import solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose

from skeleton_scenes import walk_camera, walk_features
from user_rigs import cmu_user_rig, joint_errors


def test_a_bones_doubt_is_its_worst_line_averaged_over_the_window():
    """Two bones on frames 1..6 (frame 4 not solved): bone 0's worst line on frame 3 (9 px, its other
    line 1 px) is averaged over the solved frames within the window; a left-out line (NaN, -1) and
    a line on an unsolved frame count nothing."""
    frames = np.array([1, 2, 3, 5, 6])
    feature_frames = np.array([3, 3, 3, 4, 5, 6])
    feature_bones = np.array([0, 0, 1, 0, 1, 1])
    residuals = np.array([9.0, 1.0, np.nan, 50.0, -1.0, 2.0])
    doubts = bone_doubts(frames, feature_frames, feature_bones, residuals, 2, window=1)
    np.testing.assert_allclose(doubts[:, 0], [0.0, 9.0 / 3, 9.0 / 2, 0.0, 0.0])  # frame 3's neighbours: 2 (and 4, unsolved)
    np.testing.assert_allclose(doubts[:, 1], [0.0, 0.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(frame_doubts(doubts), np.maximum(doubts[:, 0], doubts[:, 1]))
    assert frame_doubts(np.zeros((3, 0))).tolist() == [0.0, 0.0, 0.0]


def test_a_lost_line_makes_its_bone_and_frames_the_doubted_ones():
    """The CMU walk (side view, 40 frames), one joint line per bone and 1 px noise, the left shin's
    line pushed 40 px off on frames 16-20 as a tracker that lost it leaves it: that shin is the most
    doubted bone there, and those frames' doubt stands far above the rest."""
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    camera, cfa = walk_camera(user, "side")
    fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=0)
    frames = fs.frames[:40]
    shin = sk.bone_index("LeftKnee")
    lost = (fs.bone == shin) & np.isin(fs.frame, frames[15:20])
    image = fs.image.copy()
    image[lost, 1] += np.array([40.0, 0.0])
    fs = dataclasses.replace(fs, image=image)
    result = solve_sequence(sk, camera, cfa, fs, frames, smooth=True, initial=SkeletonPose(user.poses.rotations[0], user.poses.locations[0]))
    solved = [r for r in result.results if r.solved]
    numbers = np.concatenate([np.full(len(r.feature_index), r.frame) for r in solved])
    index = np.concatenate([r.feature_index for r in solved])
    residuals = np.concatenate([r.residuals_px for r in solved])
    position = {int(i): m for m, i in enumerate(fs.index)}
    bones = fs.bone[[position[int(i)] for i in index]]
    doubts = bone_doubts([r.frame for r in solved], numbers, bones, residuals, len(sk))
    per_frame = frame_doubts(doubts)
    assert np.all(np.argmax(doubts[15:20], axis=1) == shin)
    assert per_frame[15:20].min() > 4.0 * np.median(np.r_[per_frame[:15 - WINDOW], per_frame[20 + WINDOW:]])


def test_the_stance_slide_is_the_stiller_foots_move_averaged_over_the_window():
    """Frames 1, 2, 3, 5, 6 (4 unsolved). The left foot slides along x (30, 30 mm a frame, 8 mm over
    the two frames 3 -> 5, then 4); the right one spins about its middle, its ends 0.1 m apart (0.02
    rad a frame, then 0.2), so its ends move though their mean stays put. Each frame's slide is the
    stiller foot's move per frame, the mean of its ends' moves (the right foot's first, then the
    left's), the first frame taking the second's, averaged over the solved frames within the window;
    the legs' doubts are weighed by it (up to the cap) and the other bones' are not."""
    frames = np.array([1, 2, 3, 5, 6])
    left_x = np.array([0.0, 30.0, 60.0, 68.0, 72.0]) / 1000.0
    shift = np.stack([left_x, 0 * left_x, 0 * left_x], axis=-1)[:, None]
    left = np.stack([np.zeros((5, 3)), np.tile([0.0, 0.1, 0.0], (5, 1))], axis=1) + shift
    angle = np.array([0.0, 0.02, 0.04, 0.44, 0.64])
    half = 0.05 * np.stack([np.cos(angle), np.sin(angle), 0 * angle], axis=-1)
    right = np.stack([-half, half], axis=1)
    chord = lambda turn: 2.0 * 0.05 * np.sin(turn / 2.0) * 1000.0  # noqa: E731 - mm an end moves, turned by ``turn``
    raw = [chord(0.02), chord(0.02), chord(0.02), 4.0, 4.0]
    assert chord(0.4) / 2 > 4.0 and chord(0.2) > 4.0, "the left foot is the stiller one on frames 5 and 6"
    np.testing.assert_allclose(stance_slides(frames, [left, right], window=0), raw)
    np.testing.assert_allclose(stance_slides(frames, [left, right], window=2),
                               [np.mean(raw[:3]), np.mean(raw[:3]), np.mean(raw[:4]), np.mean(raw[2:]), np.mean(raw[3:])])
    assert stance_slides(frames, [left]).tolist() == [0.0] * 5  # one foot: nothing to compare
    assert stance_slides(frames[:1], [left[:1], right[:1]]).tolist() == [0.0]
    for bad in ([1, 2, 2, 5, 6], [1, 3, 2, 5, 6]):
        with pytest.raises(ValueError, match="increasing order"):
            stance_slides(bad, [left, right])
    with pytest.raises(ValueError, match="finite"):
        stance_slides(frames, [left, np.where(np.arange(5)[:, None, None] == 2, np.nan, right)])
    doubts = np.ones((5, 3))
    weighed = with_stance(doubts, raw, [0, 2])
    np.testing.assert_allclose(weighed[:, [0, 2]], 1.0 + np.array(raw)[:, None] / SLIDE_MM * np.ones(2))
    np.testing.assert_allclose(weighed[:, 1], 1.0)
    # A slide past the cap (both feet jumping at a branch switch) weighs no more than the cap.
    np.testing.assert_allclose(with_stance(doubts, [0.0, SLIDE_CAP_MM, 300.0, 1.0, 2.0], [1])[:, 1],
                               [1.0, 1.0 + SLIDE_CAP_MM / SLIDE_MM, 1.0 + SLIDE_CAP_MM / SLIDE_MM, 1.2, 1.4])


def test_foot_ends_are_each_foots_bones_heads_and_tails():
    heads, tails = np.arange(2 * 4 * 3.0).reshape(2, 4, 3), -np.arange(2 * 4 * 3.0).reshape(2, 4, 3)
    left, right = foot_ends(heads, tails, [np.array([0, 1]), np.array([3]), np.array([], dtype=np.intp)])
    np.testing.assert_array_equal(left, np.concatenate([heads[:, [0, 1]], tails[:, [0, 1]]], axis=1))
    np.testing.assert_array_equal(right, np.concatenate([heads[:, [3]], tails[:, [3]]], axis=1))


def test_stance_bones_are_the_feet_by_side_and_every_leg_bone():
    role = ("pelvis", "thigh", "shin", "foot", "toe", "thigh", "shin", "foot", "offset", "upper_arm")
    side = (None, "L", "L", "L", "L", "R", "R", "R", "L", "L")
    feet, legs = stance_bones(role, side)
    assert [f.tolist() for f in feet] == [[3, 4], [7]] and legs.tolist() == [1, 2, 3, 4, 5, 6, 7]


def test_the_stance_slide_finds_more_of_the_frames_one_view_gets_wrong():
    """The CMU walk through the importer with the body model, from rest, one joint line per bone,
    1 px, smoothing and both ways (the add-on's defaults), three-quarter view, 60 frames, seeds 0-7:
    every line fits, so the residual barely sees where the pose is off; the feet's slide sees more.
    The frame's doubt with the stance follows the frame's worst main joint (Pearson r, mean over the
    draws) clearly better than the residual's alone."""
    user = cmu_user_rig(step=3)
    roles = recognise(user.skeleton.names, user.skeleton.parents, user.skeleton.heads, user.skeleton.tails)
    model = body_model(user.skeleton, roles.role, roles.side)
    sk = model.skeleton
    feet, legs = stance_bones(model.role, model.side)
    camera, cfa = walk_camera(user, "three_quarter")
    without, with_ = [], []
    for seed in range(8):  # one draw's r ranges -0.2 to 0.8: four left the mean to noise
        fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
        frames = fs.frames[:60]
        solved = [r for r in solve_sequence(sk, camera, cfa, fs, frames, smooth=True, both_ways=True).results if r.solved]
        poses = SkeletonPose(np.stack([r.pose.rotations for r in solved]), np.stack([r.pose.locations for r in solved]))
        truth = SkeletonPose(user.poses.rotations[:60], user.poses.locations[:60])
        worst = joint_errors(user.skeleton, truth, sk, poses)[0].max(axis=1)
        numbers = np.concatenate([np.full(len(r.feature_index), r.frame) for r in solved])
        position = {int(i): m for m, i in enumerate(fs.index)}
        bones = fs.bone[[position[int(i)] for i in np.concatenate([r.feature_index for r in solved])]]
        numbers_solved = [r.frame for r in solved]
        doubts = bone_doubts(numbers_solved, numbers, bones, np.concatenate([r.residuals_px for r in solved]), len(sk))
        ends = foot_ends(np.stack([r.heads for r in solved]), np.stack([r.tails for r in solved]), feet)
        slides = stance_slides(numbers_solved, ends)
        without.append(np.corrcoef(frame_doubts(doubts), worst)[0, 1])
        with_.append(np.corrcoef(frame_doubts(with_stance(doubts, slides, legs)), worst)[0, 1])
    print(f"r with the worst main joint per draw: residual {np.round(without, 2)}, with the stance {np.round(with_, 2)}")
    assert np.mean(with_) >= 0.45 and np.mean(with_) >= np.mean(without) + 0.2, (without, with_)
