"""A further view's features on the scene's frames when its frame rate or its step differs (``solver.resample``)."""
import numpy as np
import pytest

from video_animation_studio.solver.features import Feature, FeatureSet
from video_animation_studio.solver.resample import on_scene_frames
from video_animation_studio.solver.sequence import solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose

from skeleton_scenes import walk_camera, walk_features
from user_rigs import cmu_user_rig


def _moving_lines(skeleton, frames):
    """A line on bone 1 whose ends move 2 px a frame, and a point on bone 2 on the even frames only."""
    features = []
    for j in frames:
        features.append(Feature(int(j), skeleton.names[1], "line", ((10.0 + 2 * j, 5.0), (20.0 + 2 * j, 5.0)), "bone"))
        if j % 2 == 0:
            features.append(Feature(int(j), skeleton.names[2], "point", (1.0 * j, 0.0), (0.0, 0.0, 0.0)))
    return FeatureSet.from_features(skeleton, features)


def test_whole_frames_move_and_a_half_frame_interpolates_between_the_two_around_it():
    user = cmu_user_rig(step=3)
    fs = _moving_lines(user.skeleton, range(0, 6))
    assert on_scene_frames(fs) is fs
    moved = on_scene_frames(fs, 1.0, 3.0)
    np.testing.assert_array_equal(moved.frame, fs.frame + 3)
    half = on_scene_frames(fs, 1.0, 0.5)  # scene frame k shows this view's frame k - 0.5
    lines = half.is_line
    np.testing.assert_array_equal(half.frame[lines], [1, 2, 3, 4, 5])
    np.testing.assert_allclose(half.image[lines][:, 0, 0], [10.0 + 2 * (k - 0.5) for k in range(1, 6)])
    assert not (~lines).any(), "the point is on every other frame only: no pair to interpolate"
    # A view at twice the scene's rate (rate 0.5: half a scene frame per frame of it): every other frame, exactly.
    fast = on_scene_frames(fs, 0.5, 0.0)
    np.testing.assert_array_equal(fast.frame[fast.is_line], [0, 1, 2])
    np.testing.assert_allclose(fast.image[fast.is_line][:, 0, 0], [10.0, 14.0, 18.0])
    assert fast.index[fast.is_line].tolist() == fs.index[fs.is_line][[0, 2, 4]].tolist()
    with pytest.raises(ValueError, match="positive"):
        on_scene_frames(fs, 0.0, 0.0)


def test_a_second_view_at_another_frame_rate_solves_with_the_first():
    """The CMU walk's side view filmed at 1.5 times the rate of the three-quarter view and 0.4 of a
    frame out of step (its lines made at the instants it shows, interpolated from the capture):
    moved onto the first view's frames, the two solve to the walk within 20 mm on every frame."""
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    cam1, cfa1 = walk_camera(user, "three_quarter")
    cam2, cfa2 = walk_camera(user, "side")
    frames = np.arange(0, 30)
    fs1 = walk_features(user, cam1, cfa1, "joints", noise_px=0.5, seed=0)
    fs1 = fs1.select(np.isin(fs1.frame, frames))
    # The side view's frame j shows scene time t = j / 1.5 + 0.4: its lines are the capture's, interpolated at t.
    rate, offset = 1.0 / 1.5, 0.4
    every = walk_features(user, cam2, cfa2, "joints", noise_px=0.0, seed=0)
    own = []
    for j in range(0, int((frames[-1] - offset) / rate) + 1):
        t = rate * j + offset
        a = int(np.floor(t))
        if a + 1 > frames[-1]:
            break
        w = t - a
        lo, hi = every.select(every.frame == a), every.select(every.frame == a + 1)
        own.append((j, lo, (1 - w) * lo.image + w * hi.image))
    fs2 = FeatureSet(*[np.concatenate([getattr(lo, name) if name not in ("frame", "image") else
                                       (np.full(len(lo), j) if name == "frame" else img) for j, lo, img in own])
                       for name in FeatureSet.__dataclass_fields__])
    on_first = on_scene_frames(fs2, rate, offset)
    assert set(on_first.frame.tolist()) <= set(frames.tolist()) and len(set(on_first.frame.tolist())) >= 25
    initial = SkeletonPose(user.poses.rotations[0], user.poses.locations[0])
    result = solve_sequence(sk, [cam1, cam2], [cfa1, cfa2], [fs1, on_first], frames, smooth=True, initial=initial)
    solved = np.array([r.solved for r in result.results])
    H = result.heads
    truth = sk.joints(SkeletonPose(user.poses.rotations[frames], user.poses.locations[frames]))[0]
    error = np.linalg.norm(H - truth, axis=-1).max(axis=1) * 1000
    print(f"worst joint per frame: median {np.median(error):.1f} mm, max {error.max():.1f} mm")
    assert solved.all() and error.max() < 20.0, error
