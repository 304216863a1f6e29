"""Views in the interface (issue 23): the Video panel's views, drawing, the overlay, the lists and
tracking on the view whose clip the Clip Editor shows, and the bad input a view can hold."""
import contextlib
import math
import os
import re
import shutil

import numpy as np
import pytest

import tracking_video
from scene_helpers import add_video_rig, filmed_features, installed, swinging_walk

FRAMES = list(range(1, 13))


@contextlib.contextmanager
def clip_editor(bpy, clip):
    """The context of a Clip Editor showing ``clip`` (the default screen's largest area turned into one)."""
    window = bpy.context.window
    screen = window.screen
    area = max(screen.areas, key=lambda a: a.width * a.height)
    area.type = 'CLIP_EDITOR'
    space = area.spaces.active
    space.clip = clip
    region = next(r for r in area.regions if r.type == 'WINDOW')
    with bpy.context.temp_override(window=window, screen=screen, area=area, region=region, space_data=space):
        yield space


def _camera(bpy, name, location, rotation_deg):
    obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    bpy.context.scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler = location, tuple(math.radians(a) for a in rotation_deg)
    obj.data.lens = bpy.context.scene.camera.data.lens
    bpy.context.view_layer.update()
    return obj


@pytest.fixture
def two_clips(blender, movie_file, tmp_path):
    """A rig filmed from the front (its clip) and the side (another clip, another camera), with
    joint lines on FRAMES in both views."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    camera = bpy.context.scene.camera
    camera.location, camera.rotation_euler = (0.3, -4.0, 1.0), (math.radians(90.0), 0.0, 0.0)
    bpy.context.view_layer.update()
    side_movie = tmp_path / "side.mp4"
    shutil.copy(movie_file, side_movie)
    side = _camera(bpy, "Side Camera", (4.0, 0.5, 1.0), (90.0, 0.0, 90.0))
    assert bpy.ops.vas.load_video(filepath=str(side_movie), camera=side.name) == {"FINISHED"}
    assert rig.vas.views[0].clip != rig.vas.clip
    filmed_features(bpy, rig, FRAMES, swinging_walk)
    filmed_features(bpy, rig, FRAMES, swinging_walk, view=1)
    return bpy, rig, side


def _state(rig):
    return [(f.frame, f.bone, f.view, tuple(np.round(f.image, 6)), f.source) for f in rig.vas.features]


def test_showing_a_view_puts_its_clip_in_the_clip_editor_and_the_lists_follow_it(two_clips):
    bpy, rig, side = two_clips
    properties, feature_store, overlay = installed("properties"), installed("feature_store"), installed("overlay")
    line_list = installed("line_list")
    side_clip = rig.vas.views[0].clip
    with clip_editor(bpy, rig.vas.clip) as space:
        assert properties.context_view(bpy.context, rig).index == 0
        assert bpy.ops.vas.show_view(index=1) == {"FINISHED"}
        assert space.clip == side_clip and rig.vas.shown_view == 1
        view = properties.context_view(bpy.context, rig)
        assert view.index == 1 and view.camera == side
        # The overlay, the line list and the bone counts hold the shown view's lines only.
        labels = overlay.feature_labels(rig, 3, view.index)
        assert {l.index for l in labels} == {i for i, f in enumerate(rig.vas.features) if f.frame == 3 and f.view == 1}
        shown = line_list.rows_shown(rig.vas.features, 3, view.index)
        assert [i for i, s in enumerate(shown) if s] == sorted(l.index for l in labels) and len(labels) == 5
        assert feature_store.counts_on_frame(rig, 3, 1) == {b.name: 1 for b in rig.data.bones}
        # The solved pose is drawn through the shown view's camera: the side camera puts it elsewhere.
        front = overlay.model_bones(bpy.context, rig, properties.actor_views(rig)[0])
        across = overlay.model_bones(bpy.context, rig, view)
        assert not np.allclose(front[0], across[0], atol=1e-3)
        assert bpy.ops.vas.show_view(index=0) == {"FINISHED"}
        assert space.clip == rig.vas.clip and properties.context_view(bpy.context, rig).index == 0
        with pytest.raises(RuntimeError, match="has no view 3"):
            bpy.ops.vas.show_view(index=2)


def test_two_views_on_one_clip_are_told_apart_by_the_shown_view(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    side = _camera(bpy, "Side Camera", (4.0, 0.5, 1.0), (90.0, 0.0, 90.0))
    assert bpy.ops.vas.load_video(filepath=str(movie_file), camera=side.name) == {"FINISHED"}
    properties = installed("properties")
    assert rig.vas.views[0].clip == rig.vas.clip, "the same file: one clip"
    with clip_editor(bpy, rig.vas.clip):
        assert properties.context_view(bpy.context, rig).index == 0
        bpy.ops.vas.show_view(index=1)
        assert properties.context_view(bpy.context, rig).index == 1


def test_a_line_drawn_on_the_second_views_clip_is_that_views(two_clips):
    bpy, rig, _ = two_clips
    properties, ops_features, draw_tool = installed("properties"), installed("ops_features"), installed("draw_tool")
    with clip_editor(bpy, rig.vas.views[0].clip) as space:
        assert ops_features.draw_unavailable_reason(space, rig) is None
        assert bpy.ops.vas.draw_feature_line.poll()
        view = properties.context_view(bpy.context, rig).index
        assert view == 1
        # What a drag does, with the view the operator holds while drawing (``VAS_OT_draw_feature_line.invoke``).
        for mode in (draw_tool.DRAG_LINES, draw_tool.CLICK_JOINTS):
            edit = draw_tool.AddLine("Spine", (0.4, 0.5), (0.45, 0.7), True, mode == draw_tool.DRAG_LINES)
            index = ops_features.apply_edit(rig.vas.features, 20, edit, view)
            assert rig.vas.features[index].view == 1 and rig.vas.features[index].frame == 20
        indices, _ = installed("feature_store").on_frame(rig, 20, 1)
        assert len(indices) == 2 and installed("feature_store").on_frame(rig, 20, 0)[0] == []


def test_a_clip_that_is_no_view_of_the_armature_is_drawn_into_by_nothing(two_clips, tmp_path, movie_file):
    bpy, rig, _ = two_clips
    ops_features = installed("ops_features")
    other_movie = tmp_path / "other.mp4"
    shutil.copy(movie_file, other_movie)
    other = bpy.data.movieclips.load(str(other_movie))
    before = _state(rig)
    with clip_editor(bpy, other) as space:
        reason = ops_features.draw_unavailable_reason(space, rig)
        assert "none of armature 'Rig''s views" in reason and "Video panel" in reason
        assert not bpy.ops.vas.draw_feature_line.poll()
        assert not bpy.ops.vas.track_features.poll()
        assert installed("properties").context_view(bpy.context, rig) is None
        assert installed("line_list").rows_shown(rig.vas.features, 3, None).sum() == 0
    assert _state(rig) == before


def test_a_further_view_with_lines_goes_only_when_asked_and_comes_back_on_undo(two_clips):
    bpy, rig, side = two_clips
    third = _camera(bpy, "Top Camera", (0.0, 0.0, 6.0), (0.0, 0.0, 0.0))
    assert bpy.ops.vas.load_video(filepath=bpy.path.abspath(rig.vas.clip.filepath), camera=third.name) == {"FINISHED"}
    item = rig.vas.features.add()
    item.frame, item.bone, item.image, item.view = 2, "Spine", (0.1, 0.1, 0.2, 0.3), 2
    rig.vas.shown_view = 2
    before = _state(rig)
    with pytest.raises(RuntimeError, match=r"View 2 \('Side Camera'\) has 60 feature lines: .* Nothing was removed"):
        bpy.ops.vas.remove_view(index=1)
    with pytest.raises(RuntimeError, match="own Clip and Camera"):
        bpy.ops.vas.remove_view(index=0, delete_features=True)
    assert _state(rig) == before and len(rig.vas.views) == 2
    assert "UNDO" in bpy.types.VAS_OT_remove_view.bl_options
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.vas.remove_view(index=1, delete_features=True) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Remove View")
    rig = bpy.data.objects["Rig"]
    assert [v.camera.name for v in rig.vas.views] == ["Top Camera"]
    assert sorted({f.view for f in rig.vas.features}) == [0, 1], "the top view's line is view 1 now"
    assert [(f.frame, f.bone) for f in rig.vas.features if f.view == 1] == [(2, "Spine")]
    assert rig.vas.shown_view == 1, "the shown view is still the top camera's"
    bpy.ops.ed.undo()
    assert _state(bpy.data.objects["Rig"]) == before, "undo brings the view and its lines back"


def test_the_video_panel_draws_every_views_clip_camera_offset_and_sub_frame():
    import ast
    import inspect

    panels = installed("panels")
    tree = ast.parse(inspect.getsource(panels._draw_views))
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)]
    props = {node.args[1].value for node in calls if node.func.attr == "prop" and len(node.args) > 1}
    operators = {node.args[0].value for node in calls if node.func.attr == "operator"}
    assert props == {"clip", "camera", "frame_offset", "sub_frame"} and operators == {"vas.show_view", "vas.remove_view"}
    assert "_draw_views" in inspect.getsource(panels._VideoPanel.draw)


# Tracking per view: the figure's video and its mirror image, a view each.
TRACK_FRAMES, SIZE = 13, (640, 360)


@pytest.fixture
def tracked_views(blender, tmp_path):
    bpy = blender
    coords = installed("coords")
    front_movie, side_movie = tmp_path / "front.mp4", tmp_path / "side.mp4"
    truth = tracking_video.write_movie(front_movie, TRACK_FRAMES, SIZE)
    import cv2

    reader, writer = cv2.VideoCapture(str(front_movie)), cv2.VideoWriter(str(side_movie), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, SIZE)
    while True:
        ok, image = reader.read()
        if not ok:
            break
        writer.write(cv2.flip(image, 1))
    reader.release(), writer.release()
    mirrored = truth.copy()
    mirrored[..., 0] = SIZE[0] - 1 - truth[..., 0]
    rig = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.vas.load_video(filepath=str(front_movie)) == {"FINISHED"}
    side = _camera(bpy, "Side Camera", (4.0, 0.0, 1.0), (90.0, 0.0, 90.0))
    assert bpy.ops.vas.load_video(filepath=str(side_movie), camera=side.name) == {"FINISHED"}
    for view, lines in ((0, truth), (1, mirrored)):
        for frame in (1, TRACK_FRAMES):
            for n, bone in enumerate(tracking_video.NAMES):
                item = rig.vas.features.add()
                item.frame, item.bone, item.view = frame, bone, view
                item.image = tuple(coords.pixels_to_normalised(lines[frame - 1, n], SIZE).ravel())
    return bpy, rig, {0: truth, 1: mirrored}


def _tracked(rig, view):
    return [f for f in rig.vas.features if f.source == 'TRACKED' and f.view == view]


def _tracking_error(rig, view, truth):
    coords = installed("coords")
    return np.median([np.linalg.norm(coords.normalised_to_pixels(np.reshape(f.image, (2, 2)), SIZE)
                                     - truth[f.frame - 1, tracking_video.NAMES.index(f.bone)], axis=1) for f in _tracked(rig, view)])


def test_track_follows_the_shown_views_lines_on_its_clip_only(tracked_views):
    bpy, rig, truth = tracked_views
    with clip_editor(bpy, rig.vas.views[0].clip):
        assert bpy.ops.vas.track_features(frame_start=1, frame_end=TRACK_FRAMES) == {"FINISHED"}
    assert _tracked(rig, 0) == [], "the first view's lines were not tracked"
    assert len(_tracked(rig, 1)) == (TRACK_FRAMES - 2) * len(tracking_video.NAMES)
    assert _tracking_error(rig, 1, truth[1]) < 2.0, "tracked on the side view's (mirrored) video"
    # Named by its camera from anywhere, and every view at once.
    assert bpy.ops.vas.track_features(frame_start=1, frame_end=TRACK_FRAMES, camera=rig.vas.camera.name) == {"FINISHED"}
    assert _tracking_error(rig, 0, truth[0]) < 2.0
    with pytest.raises(RuntimeError, match="no view filmed by 'Nope'"):
        bpy.ops.vas.track_features(frame_start=1, frame_end=TRACK_FRAMES, camera="Nope")
    count = len(rig.vas.features)
    assert bpy.ops.vas.track_features(frame_start=1, frame_end=TRACK_FRAMES, all_views=True) == {"FINISHED"}
    assert len(rig.vas.features) == count, "tracking again replaces each view's tracked lines"


def test_the_track_command_tracks_every_view_or_the_named_one(tracked_views, tmp_path, capsys):
    bpy, rig, truth = tracked_views
    scene, out = tmp_path / "scene.blend", tmp_path / "out.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene))
    cli = installed("cli")
    assert cli.main(["track", str(scene), "--armature", "Rig", "--view", "Side Camera", "--output", str(out)]) == 0
    assert "in view 'Side Camera'" in capsys.readouterr().out
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert _tracked(bpy.data.objects["Rig"], 0) == [] and _tracked(bpy.data.objects["Rig"], 1)
    assert cli.main(["track", str(scene), "--armature", "Rig", "--output", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert _tracking_error(bpy.data.objects["Rig"], 0, truth[0]) < 2.0 and _tracking_error(bpy.data.objects["Rig"], 1, truth[1]) < 2.0
    assert cli.main(["track", str(scene), "--armature", "Rig", "--view", "Nope", "--output", str(out)]) == 1
    assert "no view filmed by 'Nope'" in capsys.readouterr().err


def test_tracking_a_view_whose_video_is_gone_is_refused_and_changes_nothing(tracked_views):
    bpy, rig, _ = tracked_views
    os.remove(bpy.path.abspath(rig.vas.views[0].clip.filepath))
    before = _state(rig)
    with pytest.raises(RuntimeError, match=r"The video of the view 2 \('Side Camera'\).*is not there: put the file back"):
        bpy.ops.vas.track_features(frame_start=1, frame_end=TRACK_FRAMES, all_views=True)
    assert _state(rig) == before


# Bad input in a view, refused by the solve operator and the solve and calibrate commands with nothing changed.
def _break_clip(bpy, rig, side):
    rig.vas.views[0].clip = None


def _break_camera_data(bpy, rig, side):
    rig.vas.views[0].camera = bpy.data.objects.new("Empty", None)


def _break_camera_type(bpy, rig, side):
    mesh = bpy.data.objects.new("Box", bpy.data.meshes.new("Box"))
    rig.vas.views[0].camera = mesh


def _break_offset(bpy, rig, side):
    rig.vas.views[0].frame_offset = 100


def _break_view_index(bpy, rig, side):
    rig.vas.features[-1].view = 4


BAD_VIEWS = [
    (_break_clip, r"View 2 \('Side Camera'\) of armature 'Rig' has no clip: load its video again"),
    (_break_camera_data, r"is filmed by 'Empty', an empty object, not a camera: choose the camera object"),
    (_break_camera_type, r"is filmed by 'Box', a mesh object, not a camera"),
    (_break_offset, r"after its frame offset 100\), none of them a frame the other views have lines on \(1-12\): set its Frame Offset"),
    (_break_view_index, r"has features in view 5, but only 2 views"),
]


@pytest.mark.parametrize("breaking, message", BAD_VIEWS, ids=[b.__name__[7:] for b, _ in BAD_VIEWS])
def test_a_bad_view_is_refused_by_the_solve_and_the_commands_with_nothing_lost(two_clips, tmp_path, capsys, breaking, message):
    bpy, rig, side = two_clips
    breaking(bpy, rig, side)
    before = _state(rig)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.vas.solve(frame_start=1, frame_end=12)
    assert _state(rig) == before and rig.animation_data is None, "no features changed, no keys"
    scene = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene))
    cli = installed("cli")
    for command in (["solve", str(scene), "--armature", "Rig", "--output", str(tmp_path / "solved.blend")],
                    ["calibrate", str(scene), "--armature", "Rig", "--frames", "1-12", "--output", str(tmp_path / "cal.blend")]):
        assert cli.main(command) == 1, command[0]
        err = capsys.readouterr().err
        assert len(re.findall(message, err)) == 1, (command[0], err)
    assert not (tmp_path / "solved.blend").exists() and not (tmp_path / "cal.blend").exists()


def test_calibration_can_start_from_the_camera_as_it_stands(two_clips):
    """``calibrate_views(from_camera=True)`` (``calibrate --from-camera``, the demo's --calibrate):
    the bundle adjustment starts at the camera placed by hand, not at the single-view solves."""
    bpy, rig, side = two_clips
    from mathutils import Euler

    coords = installed("coords")
    truth = np.array(side.matrix_world)
    side.location = side.location + type(side.location)((0.05, -0.04, 0.03))
    side.rotation_euler = Euler((side.rotation_euler.x + math.radians(3.0), side.rotation_euler.y, side.rotation_euler.z - math.radians(2.0)))
    bpy.context.view_layer.update()
    moved = coords.camera_from_armature(side, rig)[0]
    calibrated = installed("ops_solve").calibrate_views(bpy.context, rig, FRAMES[0], FRAMES[-1], from_camera=True)[0]
    assert calibrated.applied, calibrated.result.message
    assert np.allclose(calibrated.result.start.R, moved.R) and np.allclose(calibrated.result.start.t, moved.t)
    got = np.array(side.matrix_world)
    turn = np.degrees(np.arccos(np.clip((np.trace(got[:3, :3].T @ truth[:3, :3]) - 1) / 2, -1, 1)))
    assert turn < 0.2 and np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 0.01, (turn, got[:3, 3] - truth[:3, 3])


def test_the_demos_calibration_start_is_ten_degrees_and_ten_percent_off(blender):
    bpy = blender
    demo = installed("demo")
    camera = _camera(bpy, "Guess", (3.0, -6.0, 1.3), (85.0, 0.0, 30.0))
    placed, middle = np.array(camera.matrix_world), np.array([0.5, -1.0, 0.9])
    demo._move_off(camera, middle, demo.CALIBRATION_START_DEG, demo.CALIBRATION_START_FARTHER)
    degrees, share = demo._camera_error(placed, camera, middle)
    assert degrees == pytest.approx(10.0, abs=1e-4) and share == pytest.approx(0.10, abs=1e-6)


def test_lines_from_tracks_the_doubted_list_and_hint_marks_work_in_the_view_shown(blender, movie_file):
    """With the second view shown: Lines from Tracks reads that view's clip's markers into that
    view, the doubted list and its jumps hold that view's tracked lines only, and a hint's mark
    sits at the bone's tail as that view's camera sees it."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    data = bpy.data.cameras.new("Side Camera")
    side = bpy.data.objects.new("Side Camera", data)
    bpy.context.scene.collection.objects.link(side)
    side.location, side.rotation_euler = (4.0, 0.5, 1.0), (math.radians(90.0), 0.0, math.radians(90.0))
    assert bpy.ops.vas.load_video(filepath=str(movie_file), camera=side.name) == {"FINISHED"}
    # A clip of its own (the same file loaded twice shares one clip): its markers are this view's alone.
    second_clip = bpy.data.movieclips.load(str(movie_file), check_existing=False)
    rig.vas.views[0].clip = second_clip
    rig.vas.shown_view = 1
    properties, feature_store, overlay, ops_track = (installed(n) for n in ("properties", "feature_store", "overlay", "ops_track"))
    view = properties.actor_views(rig)[1]
    for name, start in (("Knee", (0.5, 0.5)), ("Ankle", (0.52, 0.2))):
        track = second_clip.tracking.tracks.new(name=name, frame=1)
        for frame in (1, 2, 3):
            (track.markers.find_frame(frame, exact=True) or track.markers.insert_frame(frame, co=(0.0, 0.0))).co = start
        track.select = True
    second_clip.tracking.tracks.active = second_clip.tracking.tracks["Knee"]
    rig.vas.active_bone = "Shin.L"
    added, _ = installed("ops_features").features_from_tracks(rig, view)
    assert added == 3 and {f.view for f in rig.vas.features} == {1}
    for f, (frame, confidence, in_view) in zip([f for f in rig.vas.features], ((1, 0.2, 1), (2, 0.9, 1), (3, 0.3, 0))):
        f.frame, f.view, f.source = frame, in_view, 'TRACKED'
        f[feature_store.CONFIDENCE_KEY] = confidence
    assert [(m.frame, m.bone) for m in feature_store.doubted_lines(rig, view=1)] == [(1, "Shin.L")]
    assert ops_track.doubted_frame(rig, 0, 'NEXT', 1) == 1 and ops_track.doubted_frame(rig, 1, 'NEXT', 1) is None
    assert ops_track.doubted_frame(rig, 1, 'NEXT') == 3, "without a view every view's lines count"
    bpy.context.scene.frame_set(2)
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=True)
    mark = overlay.hint_markers(bpy.context, rig, view)
    tails = overlay.model_bones(bpy.context, rig, view)[1]
    index = [b.name for b in rig.pose.bones].index("Shin.L")
    assert [m.text for m in mark] == ["N"] and np.allclose(mark[0].image, tails[index])
    assert not np.allclose(overlay.hint_markers(bpy.context, rig)[0].image, tails[index]), "the first view sees it elsewhere"
