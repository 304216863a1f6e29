"""Feature lines from tracking markers, from annotation strokes, and the draw tool's coordinate mapping."""
import numpy as np
import pytest

from scene_helpers import add_feature, add_video_rig, installed


def _track(clip, name, frames, start, step, muted=()):
    track = clip.tracking.tracks.new(name=name, frame=frames[0])
    for i, frame in enumerate(frames):
        marker = track.markers.find_frame(frame, exact=True) or track.markers.insert_frame(frame, co=(0.0, 0.0))
        marker.co = (start[0] + step[0] * i, start[1] + step[1] * i)
        marker.mute = frame in muted
    return track


def _tracked_rig(bpy, movie_file):
    rig = add_video_rig(bpy, movie_file)
    clip = rig.vas.clip
    frames = list(range(1, 11))
    knee = _track(clip, "Knee", frames, (0.5, 0.5), (0.01, 0.0))
    ankle = _track(clip, "Ankle", frames, (0.52, 0.2), (0.01, 0.001), muted={5})
    for track in clip.tracking.tracks:
        track.select = True
    clip.tracking.tracks.active = knee
    rig.vas.active_bone = "Shin.L"
    return rig, knee, ankle


def test_two_tracks_become_a_line_per_frame_where_both_exist(blender, movie_file):
    bpy = blender
    rig, knee, ankle = _tracked_rig(bpy, movie_file)
    assert bpy.ops.vas.features_from_tracks() == {"FINISHED"}
    features = sorted(rig.vas.features, key=lambda f: f.frame)
    assert [f.frame for f in features] == [1, 2, 3, 4, 6, 7, 8, 9, 10], "frame 5 has a disabled marker"
    f6 = features[4]
    # The active track is the line's start (the bone's head end).
    np.testing.assert_allclose(tuple(f6.image), (*knee.markers.find_frame(6).co, *ankle.markers.find_frame(6).co), atol=1e-7)
    assert all(f.bone == "Shin.L" and f.source == "TRACKS" and f.kind == "LINE" for f in features)
    # Again: nothing new.
    bpy.ops.vas.features_from_tracks()
    assert len(rig.vas.features) == 9


def test_marker_frames_are_clip_frames(blender, movie_file):
    bpy = blender
    rig, _, _ = _tracked_rig(bpy, movie_file)
    rig.vas.clip.frame_start = 20
    bpy.ops.vas.features_from_tracks()
    assert min(f.frame for f in rig.vas.features) == 20


@pytest.mark.parametrize("change, message", [
    (lambda rig: setattr(rig.vas.clip.tracking.tracks[1], "select", False), "Select exactly two tracking markers"),
    (lambda rig: setattr(rig.vas, "active_bone", ""), "Choose the bone to draw for"),
    (lambda rig: setattr(rig.vas, "active_bone", "Tail"), "has no bone 'Tail'"),
])
def test_tracks_refused_with_a_reason(blender, movie_file, change, message):
    bpy = blender
    rig, _, _ = _tracked_rig(bpy, movie_file)
    change(rig)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.vas.features_from_tracks()
    assert len(rig.vas.features) == 0


def test_no_annotation_strokes_is_refused(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    add_feature(rig, 1, "Head", (0.1, 0.1, 0.2, 0.2))
    with pytest.raises(RuntimeError, match="has no annotation strokes"):
        bpy.ops.vas.features_from_annotations()
    assert len(rig.vas.features) == 1


def test_annotation_strokes_become_lines(blender, movie_file):
    bpy = blender
    if "annotation" not in bpy.types.MovieClip.bl_rna.properties or "new" not in bpy.types.AnnotationStrokes.bl_rna.functions:
        pytest.skip("annotation strokes cannot be created from Python on this Blender")
    ops_features = installed("ops_features")
    rig = add_video_rig(bpy, movie_file)
    rig.vas.active_bone = "Head"
    clip = rig.vas.clip
    clip.annotation = bpy.data.annotations.new("Notes")
    frame = clip.annotation.layers.new("Shin.L").frames.new(4)
    straight = [(160.0 + t, 200.0 - 3 * t) for t in np.linspace(0, 40, 9)]
    curved = [(50.0 + t, 50.0 + 0.1 * (t - 20) ** 2) for t in np.linspace(0, 40, 9)]
    for points in (straight, curved):
        stroke = frame.strokes.new()
        stroke.display_mode = "2DSPACE"
        stroke.points.add(len(points))
        for p, co in zip(stroke.points, points):
            p.co = (*co, 0.0)
    other = clip.annotation.layers.new("Note").frames.new(6).strokes.new()
    other.display_mode = "2DSPACE"
    other.points.add(2)
    other.points[0].co, other.points[1].co = (10.0, 10.0, 0.0), (10.0, 60.0, 0.0)

    assert bpy.ops.vas.features_from_annotations() == {"FINISHED"}
    lines = {f.frame: f for f in rig.vas.features}
    assert set(lines) == {4, 6}, "the curved stroke is not a line"
    # Strokes are stored in the clip editor's view space: pixels of the 320x240 frame, bottom-left origin.
    np.testing.assert_allclose(tuple(lines[4].image), (160 / 320, 200 / 240, 200 / 320, 80 / 240), atol=1e-6)
    assert lines[4].bone == "Shin.L" and lines[6].bone == "Head", "a layer named after a bone picks it, else the chosen bone"
    bpy.ops.vas.features_from_annotations()
    assert len(rig.vas.features) == 2, "running again replaces the lines it made"
    assert ops_features.clip_annotation(clip) == clip.annotation


def test_straight_line_from_stroke_points(installed_extension):
    straight_line = installed("ops_features").straight_line
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 20)
    points = np.column_stack([10 + 100 * t, 50 - 30 * t]) + rng.normal(scale=0.3, size=(20, 2))
    line = straight_line(points)
    np.testing.assert_allclose(line, [[10, 50], [110, 20]], atol=1.0)
    assert straight_line(points[::-1])[0] == pytest.approx(line[1], abs=1e-9), "the stroke's direction is kept"
    arc = np.column_stack([np.cos(t * np.pi), np.sin(t * np.pi)]) * 50
    assert straight_line(arc) is None
    assert straight_line(points[:1]) is None
    assert straight_line(np.zeros((5, 2))) is None


def test_drawn_position_reaches_the_solver_and_overlay_maps_it_back(blender, movie_file):
    bpy = blender
    overlay, coords = installed("overlay"), installed("coords")
    rig = add_video_rig(bpy, movie_file)
    clip = rig.vas.clip
    clip.display_aspect = (2.0, 1.0)
    size = overlay.view_size(clip)
    assert size == (640.0, 240.0)
    # The draw tool turns a click at view (160, 180) into normalised (0.25, 0.75)...
    uv = overlay.view_to_normalised((160.0, 180.0), size)
    np.testing.assert_allclose(uv, (0.25, 0.75))
    # ...which the solver sees at pixel (80, 60) of the 320x240 clip, top-left origin...
    np.testing.assert_allclose(coords.normalised_to_pixels(uv, clip.size), (80.0, 60.0))
    # ...and the overlay draws back where it was clicked.
    np.testing.assert_allclose(overlay.normalised_to_view(uv, size), (160.0, 180.0))


def test_hit_testing_for_the_draw_tool(installed_extension):
    overlay = installed("overlay")
    starts = np.array([[0.0, 0.0], [100.0, 100.0]])
    ends = np.array([[50.0, 0.0], [100.0, 200.0]])
    assert overlay.nearest_endpoint((98.0, 197.0), starts, ends) == (1, 1)
    assert overlay.nearest_endpoint((25.0, 0.0), starts, ends) is None, "the middle of a line is no endpoint"
    assert overlay.nearest_segment((25.0, 5.0), starts, ends) == 0
    assert overlay.nearest_segment((300.0, 300.0), starts, ends) is None
    assert overlay.nearest_endpoint((0.0, 0.0), np.zeros((0, 2)), np.zeros((0, 2))) is None
    # A press outside the editor's main region (its sidebar, where Draw For is chosen) draws nothing.
    assert overlay.in_region((10.0, 10.0), (400, 300)) and not overlay.in_region((410.0, 10.0), (400, 300))
    assert not overlay.in_region((10.0, -1.0), (400, 300))


def test_overlay_colours(installed_extension):
    overlay = installed("overlay")
    assert overlay.bone_colour("Shin.L") == overlay.bone_colour("Shin.L") != overlay.bone_colour("Shin.R")
    green, red = overlay.residual_colour(0.5), overlay.residual_colour(50.0)
    assert green[1] > green[0] and red[0] > red[1]


def test_draw_handler_lives_with_the_extension(installed_extension):
    import addon_utils

    overlay = installed("overlay")
    assert overlay._handle is not None
    addon_utils.disable(installed_extension, default_set=True)
    assert overlay._handle is None
    addon_utils.enable(installed_extension, default_set=True)
    assert installed("overlay")._handle is not None


def test_draw_tool_needs_the_clip_editor(blender, movie_file):
    bpy = blender
    add_video_rig(bpy, movie_file)
    assert not bpy.ops.vas.draw_feature_line.poll()
