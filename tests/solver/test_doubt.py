"""Doubt (``solver.doubt``): the bones and frames whose lines the solve cannot fit."""
import dataclasses

import numpy as np

from video_animation_studio.solver.doubt import WINDOW, bone_doubts, frame_doubts
from video_animation_studio.solver.sequence import solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose

from skeleton_scenes import walk_camera, walk_features
from user_rigs import cmu_user_rig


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
