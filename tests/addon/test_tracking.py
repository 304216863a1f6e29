"""The line tracker (``addon.tracker``) on a synthetic video of a textured figure with known truth.

The tracker needs no Blender; these tests run in the Blender environments because that is where
the extension's OpenCV and numpy versions are pinned.
"""
import subprocess
import sys

import cv2
import numpy as np
import pytest

from video_animation_studio.addon import tracker
from video_animation_studio.addon.errors import UserError

import tracking_video

FRAMES = 49


@pytest.fixture(scope="module")
def figure_movie(tmp_path_factory):
    path = tmp_path_factory.mktemp("figure") / "figure.mp4"
    return path, tracking_video.write_movie(path, FRAMES)


def _drawn_every(truth, every):
    drawn = np.full_like(truth, np.nan)
    drawn[::every] = truth[::every]
    return drawn


def _endpoint_errors(result, truth):
    """(F, L, 2) distances of tracked endpoints to the truth; NaN on drawn or untracked lines."""
    errors = np.linalg.norm(np.nan_to_num(result.endpoints_px - truth, nan=np.inf), axis=3)
    return np.where(result.tracked_mask()[..., None], errors, np.nan)


def test_importing_the_tracker_does_not_import_blender():
    code = "import sys, video_animation_studio.addon.tracker; assert 'bpy' not in sys.modules, 'bpy was imported'"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("frame_start, frame_offset", [(1, 0), (10, 0), (10, 3)])
def test_scene_frames_map_to_the_file_like_blender(tmp_path, frame_start, frame_offset):
    first_file, _ = tracking_video.write_sequence(tmp_path / "seq", 8, size=(64, 48), first_number=5)
    images = [cv2.imread(str(tmp_path / "seq" / f"frame_{5 + i:04d}.png"), cv2.IMREAD_GRAYSCALE) for i in range(8)]
    source = tracker.FrameSource(first_file, is_sequence=True, frame_start=frame_start, frame_offset=frame_offset, block_frames=3)
    assert source.size == (64, 48)
    # Backwards, so every block is reached by seeking rather than by reading on.
    for scene_frame in range(frame_start + 7 - frame_offset, frame_start - 1, -1):
        np.testing.assert_array_equal(source.gray(scene_frame), images[scene_frame - frame_start + frame_offset])
    with pytest.raises(UserError, match="no frame 9"):
        source.gray(frame_start + 8 - frame_offset)
    with pytest.raises(UserError, match="before the start"):
        source.gray(frame_start - frame_offset - 1)


def test_movie_frames_read_backwards_match_reading_forwards(figure_movie):
    path, _ = figure_movie
    forwards = tracker.FrameSource(path, block_frames=8)
    ahead = [forwards.gray(f) for f in range(1, 30)]
    backwards = tracker.FrameSource(path, block_frames=8, cached_blocks=1)
    for f in range(29, 0, -1):
        np.testing.assert_array_equal(backwards.gray(f), ahead[f - 1], err_msg=f"frame {f}")


def test_unreadable_video_is_a_user_error(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(UserError, match="cannot open"):
        tracker.FrameSource(junk)


def test_lines_drawn_every_12th_frame_are_tracked_within_2px_median_6px_p95(figure_movie):
    path, truth = figure_movie
    drawn = _drawn_every(truth, 12)
    result = tracker.LineTracker(tracker.FrameSource(path), 1, FRAMES, drawn).run()

    np.testing.assert_array_equal(result.drawn, np.isfinite(drawn).all(axis=(2, 3)))
    np.testing.assert_array_equal(result.endpoints_px[result.drawn], drawn[result.drawn])
    assert result.tracked_mask().sum() == (~result.drawn).sum(), "some lines were lost"
    errors = _endpoint_errors(result, truth)
    median, p95 = np.nanmedian(errors), np.nanpercentile(errors, 95)
    print(f"\nlines drawn every 12th frame: endpoint error median {median:.2f} px, p95 {p95:.2f} px, max {np.nanmax(errors):.2f} px")
    assert median <= 2.0 and p95 <= 6.0
    # Confidence says where the tracker is unsure: lines more than 1.5 px off are rated lower.
    tracked = result.tracked_mask()
    worst = errors.max(axis=2)[tracked]
    confidence = result.confidence[tracked]
    off = worst > 1.5
    assert off.any() and np.median(confidence[off]) < np.median(confidence[~off]) - 0.3


def test_drift_with_lines_drawn_on_the_first_frame_only(figure_movie):
    path, truth = figure_movie
    drawn = np.full_like(truth, np.nan)
    drawn[0] = truth[0]
    result = tracker.LineTracker(tracker.FrameSource(path), 1, FRAMES, drawn).run()
    errors = _endpoint_errors(result, truth).mean(axis=2)
    print("\ndrift with lines on frame 1 only (endpoint error over the lines still tracked, px):")
    for frame in (6, 12, 24, 36, 48):
        row = errors[frame]
        print(f"  frame {frame + 1:2d}: mean {np.nanmean(row):5.2f}, max {np.nanmax(row):5.2f}, {np.isfinite(row).sum()}/{row.size} lines tracked, confidence {result.confidence[frame].mean():.2f}")
    assert np.isfinite(errors[1:]).mean() > 0.9, "most lines should survive 48 frames"
    assert np.nanmedian(errors[1:13]) < 1.0
    # Only the forward track exists, so confidence can only fall along it.
    assert (np.diff(result.confidence[1:], axis=0) <= 1e-12).all()


def test_vectorised_tracking_matches_tracking_each_line_alone(figure_movie):
    path, truth = figure_movie
    drawn = _drawn_every(truth[:13], 12)
    together = tracker.LineTracker(tracker.FrameSource(path), 1, 13, drawn).run()
    for line in (0, 5, 9):
        alone = tracker.LineTracker(tracker.FrameSource(path), 1, 13, drawn[:, line : line + 1]).run()
        np.testing.assert_allclose(alone.endpoints_px[:, 0], together.endpoints_px[:, line], atol=1e-4)
        np.testing.assert_allclose(alone.confidence[:, 0], together.confidence[:, line], atol=1e-6)


def _bar_video(path, steps, size=(640, 240)):
    """A textured bar that jumps ``steps[i]`` pixels right per frame on a smooth background."""
    rng = np.random.default_rng(3)
    bar = cv2.GaussianBlur(rng.normal(128, 60, (40, 120)).astype(np.float32), (0, 0), 1.2)
    background = cv2.GaussianBlur(rng.normal(110, 30, size[::-1]).astype(np.float32), (0, 0), 6)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, size)
    lines, x = [], 20.0
    for step in [0, *steps]:
        x += step
        frame = background.copy()
        frame[100:140, int(x) : int(x) + 120] = bar
        writer.write(cv2.cvtColor(np.clip(frame, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
        lines.append([[x + 10, 120.0], [x + 110, 120.0]])
    writer.release()
    return np.array(lines)[:, None]


def test_solved_pose_prediction_carries_motion_too_fast_for_optical_flow(tmp_path):
    truth = _bar_video(tmp_path / "bar.mp4", [120, 120, 120])
    drawn = np.full_like(truth, np.nan)
    drawn[0] = truth[0]
    source = tracker.FrameSource(tmp_path / "bar.mp4")
    settings = tracker.TrackSettings(pyramid_levels=2)
    plain = tracker.LineTracker(source, 1, 4, drawn, settings=settings).run()
    # Off by a constant, as a projected bone is from a line drawn beside it: only motion is used.
    predicted = tracker.LineTracker(source, 1, 4, drawn, prediction=truth + [0.0, 15.0], settings=settings).run()
    plain_error = np.linalg.norm(np.nan_to_num(plain.endpoints_px[1:] - truth[1:], nan=1e3), axis=3)
    assert plain_error.max() > 20.0, "the jump should be beyond plain optical flow"
    np.testing.assert_allclose(predicted.endpoints_px[1:], truth[1:], atol=1.0)
    assert (predicted.confidence[1:] > 0.8).all()


def _occluder_video(path, frames=12, size=(320, 200)):
    """A still textured limb with another textured limb sweeping across it, 12 px a frame."""
    rng = np.random.default_rng(5)

    def texture(shape):
        return np.clip(cv2.GaussianBlur(rng.normal(128, 60, shape).astype(np.float32), (0, 0), 1.2), 0, 255)

    background = cv2.GaussianBlur(rng.normal(110, 30, size[::-1]).astype(np.float32), (0, 0), 6)
    limb, occluder = texture((20, 160)), texture((140, 36))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, size)
    for f in range(frames):
        frame = background.copy()
        frame[90:110, 80:240] = limb
        frame[30:170, 60 + 12 * f : 96 + 12 * f] = occluder
        writer.write(cv2.cvtColor(np.clip(frame, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    writer.release()
    return np.array([[[90.0, 100.0], [230.0, 100.0]]])


def test_a_limb_passing_in_front_does_not_drag_the_line_along(tmp_path):
    line = _occluder_video(tmp_path / "occluder.mp4")
    drawn = np.full((12, 1, 2, 2), np.nan)
    drawn[0] = line
    source = tracker.FrameSource(tmp_path / "occluder.mp4")
    without_check = tracker.LineTracker(source, 1, 12, drawn, settings=tracker.TrackSettings(max_patch_rms=0.0)).run()
    result = tracker.LineTracker(source, 1, 12, drawn).run()
    dragged = np.linalg.norm(np.nan_to_num(without_check.endpoints_px[:, 0] - line[0], nan=0.0), axis=2).max()
    assert dragged > 20.0, "without the appearance check the occluder should drag the line"
    # Points that slid onto the occluder no longer look like the limb: the line stays while enough
    # of it shows, and once the occluder covers too much of it the line is rated doubtful.
    errors = np.linalg.norm(result.endpoints_px[:, 0] - line[0], axis=2).max(axis=1)
    assert result.tracked_mask()[:, 0][1:].all()
    assert (errors[:6] < 1.0).all(), errors
    off = errors > 1.0
    assert (result.confidence[off, 0] < 0.1).all(), (errors, result.confidence[:, 0])


def test_a_track_that_misses_the_next_drawn_line_loses_confidence(figure_movie):
    path, truth = figure_movie
    drawn = _drawn_every(truth[:13], 12)
    # The second drawn line of line 0 is drawn 15 px away from where the video puts it.
    drawn[12, 0] += [15.0, 0.0]
    result = tracker.LineTracker(tracker.FrameSource(path), 1, 13, drawn).run()
    plain = tracker.LineTracker(tracker.FrameSource(path), 1, 13, drawn, settings=tracker.TrackSettings(closure_px=0.0)).run()
    assert (result.confidence[1:12, 0] < 0.5 * plain.confidence[1:12, 0]).all()
    np.testing.assert_allclose(result.confidence[1:12, 1:], plain.confidence[1:12, 1:], atol=0.1)


def test_snapping_puts_a_line_on_the_strongest_edge_along_its_normal():
    image = np.full((100, 200), 60, np.uint8)
    image[50:, :] = 200  # edge between rows 49 and 50: y = 50 in corner-origin pixels
    image = cv2.GaussianBlur(image, (0, 0), 1.0)
    settings = tracker.TrackSettings()
    lines = np.array([[[20.0, 52.0], [180.0, 48.5]], [[20.0, 20.0], [180.0, 20.0]]])
    snapped = tracker.snap_to_edges(image, lines, tracker.line_params(settings), settings)
    np.testing.assert_allclose(snapped[0, :, 1], 50.0, atol=0.25)
    np.testing.assert_allclose(snapped[0, :, 0], lines[0, :, 0], atol=0.5)
    # Far from any edge: nothing to snap to, the line stays.
    np.testing.assert_array_equal(snapped[1], lines[1])


def test_line_fit_ignores_points_that_left_the_line():
    settings = tracker.TrackSettings()
    params = tracker.line_params(settings)
    truth = np.array([[[10.0, 10.0], [110.0, 60.0]]])
    points = tracker.points_on_lines(truth, params)
    points[0, 2] += [9.0, -7.0]
    points[0, 6] += [0.0, 25.0]
    fitted, weights, _ = tracker.fit_lines(points, params, np.ones(points.shape[:2]), settings)
    np.testing.assert_allclose(fitted, truth, atol=1e-6)
    assert weights[0, 2] == 0.0 and weights[0, 6] == 0.0


def _jointed_limbs_video(path, frames=12, size=(360, 200)):
    """Two still textured limbs meeting at a joint (x = 160), and a textured bar sweeping over the
    second one from just past the joint, 10 px a frame; returns the two lines (2, 2, 2)."""
    rng = np.random.default_rng(5)

    def texture(shape):
        return np.clip(cv2.GaussianBlur(rng.normal(128, 60, shape).astype(np.float32), (0, 0), 1.2), 0, 255)

    background = cv2.GaussianBlur(rng.normal(110, 30, size[::-1]).astype(np.float32), (0, 0), 6)
    upper, lower, occluder = texture((20, 130)), texture((20, 130)), texture((140, 36))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, size)
    for f in range(frames):
        frame = background.copy()
        frame[90:110, 30:160] = upper
        frame[90:110, 160:290] = lower
        frame[30:170, 165 + 10 * f : 201 + 10 * f] = occluder
        writer.write(cv2.cvtColor(np.clip(frame, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    writer.release()
    return np.array([[[40.0, 100.0], [160.0, 100.0]], [[160.0, 100.0], [280.0, 100.0]]])


def test_a_shared_joint_keeps_a_dragged_line_on_its_partner(tmp_path):
    lines = _jointed_limbs_video(tmp_path / "joint.mp4")
    drawn = np.full((12, 2, 2, 2), np.nan)
    drawn[0] = lines
    source = tracker.FrameSource(tmp_path / "joint.mp4")
    alone = tracker.LineTracker(source, 1, 12, drawn).run()
    # The first line's end and the second line's start are one joint (a bone's tail, its child's head).
    joined = tracker.LineTracker(source, 1, 12, drawn, joints=[[(0, 1), (1, 0)]]).run()
    alone_error = np.linalg.norm(alone.endpoints_px[:, 1, 0] - lines[1, 0], axis=1)
    assert alone_error.max() > 20.0, "on its own the second line should be dragged off the joint"
    joint_error = np.linalg.norm(joined.endpoints_px[:, :, :] - lines, axis=3)
    assert joined.tracked_mask()[1:].all()
    assert (joint_error[:, 1, 0] < 1.0).all(), joint_error[:, 1, 0]
    assert (joint_error[:, 0] < 1.0).all(), "the line in view stays where it is"
    # Its far end, still under the bar, is not vouched for by the joint: wherever it is off (a few
    # pixels since the line fit sheds the points the bar drags), the line stays doubted.
    far_off = joint_error[:, 1, 1] > 1.0
    assert far_off.any() and (joined.confidence[far_off, 1] < 0.3).all(), joined.confidence[:, 1]
    np.testing.assert_array_equal(joined.endpoints_px[0], lines)
    with pytest.raises(ValueError, match="joint"):
        tracker.LineTracker(source, 1, 12, drawn, joints=[[(0, 1), (2, 0)]])


def test_a_shared_joint_does_not_depend_on_the_order_of_the_lines(tmp_path):
    """The same two limbs given in the other order: the dragged line still loses the vote (the
    image at its end no longer looks like its drawn frame), never the line in view."""
    lines = _jointed_limbs_video(tmp_path / "joint.mp4")[::-1].copy()
    drawn = np.full((12, 2, 2, 2), np.nan)
    drawn[0] = lines
    source = tracker.FrameSource(tmp_path / "joint.mp4")
    joined = tracker.LineTracker(source, 1, 12, drawn, joints=[[(1, 1), (0, 0)]]).run()
    joint_error = np.linalg.norm(joined.endpoints_px - lines, axis=3)
    assert (joint_error[:, 0, 0] < 1.0).all(), joint_error[:, 0, 0]
    assert (joint_error[:, 1] < 1.0).all(), "the line in view stays where it is"


def test_an_even_vote_between_far_apart_estimates_moves_nobody():
    estimates = np.array([[[0.0, 0.0], [30.0, 0.0]]])
    joint, _, found = tracker.joints.joint_consensus(estimates, np.array([[0.8, 0.8]]), np.array([[1.0, 1.0]]), 3.0)
    assert not found[0]
    joint, _, found = tracker.joints.joint_consensus(estimates, np.array([[0.9, 0.3]]), np.array([[1.0, 1.0]]), 3.0)
    assert found[0] and np.allclose(joint[0], [0.0, 0.0])


def test_the_appearance_check_samples_any_number_of_lines(tmp_path):
    """Hundreds of lines on a frame (a rig with fingers, several lines a bone) go through OpenCV's
    remap, whose maps must stay under 32767 samples wide."""
    frames = np.full((2, 120, 200), 0, np.uint8)
    rng = np.random.default_rng(2)
    texture = cv2.GaussianBlur(rng.normal(128, 60, (120, 200)).astype(np.float32), (0, 0), 1.2)
    path = tmp_path / "many.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, (200, 120))
    for f in range(len(frames)):
        writer.write(cv2.cvtColor(np.clip(np.roll(texture, f, axis=1), 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    writer.release()
    count = 300
    start = np.stack([rng.uniform(30, 150, count), rng.uniform(20, 100, count)], axis=1)
    lines = np.stack([start, start + [20.0, 5.0]], axis=1)
    drawn = np.full((2, count, 2, 2), np.nan)
    drawn[0] = lines
    result = tracker.LineTracker(tracker.FrameSource(path), 1, 2, drawn).run()
    assert result.tracked_mask()[1].mean() > 0.9
    assert np.nanmedian(np.abs(result.endpoints_px[1, :, :, 0] - lines[:, :, 0] - 1.0)) < 0.5
