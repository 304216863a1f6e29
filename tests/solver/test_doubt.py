"""Doubt (``solver.doubt``): the bones and frames whose lines the solve cannot fit."""
import dataclasses

import numpy as np

from video_animation_studio.sample_rigs.body_roles import recognise
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.doubt import SLIDE_CAP_MM, SLIDE_MM, WINDOW, bone_doubts, frame_doubts, stance_bones, stance_slides, with_stance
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


def _feet_moving(moves_mm):
    """heads, tails (F, 4, 3) metres: bones 0-1 the left foot, 2-3 the right, each foot's ends
    moved along x by ``moves_mm`` (F - 1, 2) from the frame before."""
    x = np.vstack([np.zeros(2), np.cumsum(moves_mm, axis=0)]) / 1000.0
    heads = np.zeros((len(x), 4, 3))
    heads[:, :2, 0] = x[:, :1]
    heads[:, 2:, 0] = x[:, 1:]
    tails = heads + np.array([0.0, 0.1, 0.0])
    return heads, tails


def test_the_stance_slide_is_the_stiller_foots_move_averaged_over_the_window():
    """Frames 1, 2, 3, 5, 6 (4 unsolved): the left foot planted while the right swings, then both
    moving (4 and 10 mm a frame, 8 mm over the two frames 3 -> 5): each frame's slide is the stiller
    foot's per frame, the first frame taking the second's, averaged over the solved frames within
    the window; the legs' doubts are weighed by it (up to the cap) and the other bones' are not."""
    frames = np.array([1, 2, 3, 5, 6])
    heads, tails = _feet_moving([[0.0, 30.0], [0.0, 30.0], [8.0, 60.0], [4.0, 10.0]])
    feet = [np.array([0, 1]), np.array([2, 3])]
    raw = [0.0, 0.0, 0.0, 4.0, 4.0]
    np.testing.assert_allclose(stance_slides(frames, heads, tails, feet, window=0), raw)
    np.testing.assert_allclose(stance_slides(frames, heads, tails, feet, window=1), [0.0, 0.0, 0.0, 4.0, 4.0])
    np.testing.assert_allclose(stance_slides(frames, heads, tails, feet, window=2), [0.0, 0.0, 1.0, 8.0 / 3, 4.0])
    assert stance_slides(frames, heads, tails, feet[:1]).tolist() == [0.0] * 5  # one foot: nothing to compare
    assert stance_slides(frames[:1], heads[:1], tails[:1], feet).tolist() == [0.0]
    doubts = np.ones((5, 3))
    weighed = with_stance(doubts, stance_slides(frames, heads, tails, feet, window=0), [0, 2])
    np.testing.assert_allclose(weighed[:, [0, 2]], 1.0 + np.array(raw)[:, None] / SLIDE_MM * np.ones(2))
    np.testing.assert_allclose(weighed[:, 1], 1.0)
    # A slide past the cap (both feet jumping at a branch switch) weighs no more than the cap.
    np.testing.assert_allclose(with_stance(doubts, [0.0, SLIDE_CAP_MM, 300.0, 1.0, 2.0], [1])[:, 1],
                               [1.0, 1.0 + SLIDE_CAP_MM / SLIDE_MM, 1.0 + SLIDE_CAP_MM / SLIDE_MM, 1.2, 1.4])


def test_stance_bones_are_the_feet_by_side_and_every_leg_bone():
    role = ("pelvis", "thigh", "shin", "foot", "toe", "thigh", "shin", "foot", "offset", "upper_arm")
    side = (None, "L", "L", "L", "L", "R", "R", "R", "L", "L")
    feet, legs = stance_bones(role, side)
    assert [f.tolist() for f in feet] == [[3, 4], [7]] and legs.tolist() == [1, 2, 3, 4, 5, 6, 7]


def test_the_stance_slide_finds_more_of_the_frames_one_view_gets_wrong():
    """The CMU walk through the importer with the body model, from rest, one joint line per bone,
    1 px, smoothing and both ways (the add-on's defaults), three-quarter view, 60 frames, seeds 0-3:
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
    for seed in range(4):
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
        slides = stance_slides(numbers_solved, np.stack([r.heads for r in solved]), np.stack([r.tails for r in solved]), feet)
        without.append(np.corrcoef(frame_doubts(doubts), worst)[0, 1])
        with_.append(np.corrcoef(frame_doubts(with_stance(doubts, slides, legs)), worst)[0, 1])
    print(f"r with the worst main joint per draw: residual {np.round(without, 2)}, with the stance {np.round(with_, 2)}")
    assert np.mean(with_) >= 0.45 and np.mean(with_) >= np.mean(without) + 0.2, (without, with_)
