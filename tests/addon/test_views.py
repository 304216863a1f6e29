"""Several cameras (issue 23): views on an actor, their features, one solve over them, calibration."""
import json
import math

import numpy as np
import pytest

from scene_helpers import add_video_rig, filmed_features, installed, swinging_walk

FRAMES = list(range(1, 13))


def _second_camera(bpy, rig, movie_file, name="Side Camera"):
    """A second camera looking at the rig from its side, its video loaded as the rig's second view."""
    data = bpy.data.cameras.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    first = rig.vas.camera
    obj.location = (4.0, 0.5, 1.0)
    obj.rotation_euler = (math.radians(90.0), 0.0, math.radians(90.0))
    data.lens = first.data.lens
    bpy.context.view_layer.update()
    assert bpy.ops.vas.load_video(filepath=str(movie_file), camera=obj.name) == {"FINISHED"}
    return obj


@pytest.fixture
def two_views(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    camera = bpy.context.scene.camera
    camera.location, camera.rotation_euler = (0.3, -4.0, 1.0), (math.radians(90.0), 0.0, 0.0)
    bpy.context.view_layer.update()
    side = _second_camera(bpy, rig, movie_file)
    return bpy, rig, side


def test_load_video_with_a_camera_adds_a_view_and_the_first_view_stays(two_views, movie_file):
    bpy, rig, side = two_views
    views = installed("properties").actor_views(rig)
    assert [v.camera for v in views] == [bpy.context.scene.camera, side]
    assert views[1].clip is not None and views[1].frame_offset == 0
    assert rig.vas.camera == bpy.context.scene.camera, "the first view is the rig's Camera as before"
    # Loading for the same camera again replaces its clip, no third view.
    assert bpy.ops.vas.load_video(filepath=str(movie_file), camera=side.name) == {"FINISHED"}
    assert len(rig.vas.views) == 1
    with pytest.raises(RuntimeError, match="No camera object 'Nope'"):
        bpy.ops.vas.load_video(filepath=str(movie_file), camera="Nope")


def test_a_solve_over_two_views_fits_each(two_views):
    bpy, rig, side = two_views
    filmed_features(bpy, rig, FRAMES, swinging_walk)
    filmed_features(bpy, rig, FRAMES, swinging_walk, view=1)
    summary = installed("ops_solve").solve(bpy.context, rig, FRAMES[0], FRAMES[-1])
    assert summary.keyed == FRAMES
    assert summary.view_names == (bpy.context.scene.camera.name, side.name)
    per_view = summary.view_rms()
    assert set(per_view) == set(summary.view_names) and max(per_view.values()) < 0.5, per_view
    assert "Side Camera" in summary.message()
    report = installed("commands.solve").report(summary)
    assert set(report["views"]) == set(summary.view_names) and set(report["frames"][0]["views"]) == set(summary.view_names)


def test_a_view_half_a_frame_out_of_step_solves_with_its_sub_frame_shift(two_views):
    """The side camera started half a frame after the first (its frame j shows the walk at j + 0.5):
    with Sub-frame Shift 0.5 its lines are interpolated onto the first view's frames and the two
    fit together; taken frame for frame they do not."""
    bpy, rig, side = two_views
    filmed_features(bpy, rig, FRAMES, swinging_walk)
    filmed_features(bpy, rig, range(FRAMES[0] - 1, FRAMES[-1] + 1), lambda j: swinging_walk(j + 0.5), view=1)
    assert installed("properties").view_clock(rig, installed("properties").actor_views(rig)[1]) == (1.0, 0.0)
    ops_solve = installed("ops_solve")
    out_of_step = ops_solve.solve(bpy.context, rig, FRAMES[0], FRAMES[-1]).view_rms()
    rig.vas.views[0].sub_frame = 0.5
    in_step = ops_solve.solve(bpy.context, rig, FRAMES[0], FRAMES[-1])
    assert in_step.keyed == FRAMES
    rms = in_step.view_rms()
    print(f"\nside view rms: {out_of_step[side.name]:.2f} px taken frame for frame, {rms[side.name]:.2f} px shifted half a frame")
    assert max(rms.values()) < 0.5 < out_of_step[side.name], (rms, out_of_step)


def test_a_view_filmed_at_twice_the_frame_rate_solves_on_the_first_views_frames(blender, movie_file, tmp_path):
    """The side camera's video at 48 fps against the first view's 24: each of its frames is half a
    scene frame (``view_clock``), its lines on the scene's frames are every other one of its own,
    and the two views fit together."""
    import cv2

    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    fast = tmp_path / "fast.mp4"
    writer = cv2.VideoWriter(str(fast), cv2.VideoWriter_fourcc(*"mp4v"), 48.0, (320, 240))
    for i in range(96):
        writer.write(np.full((240, 320, 3), 40 + i % 50, np.uint8))
    writer.release()
    camera = bpy.context.scene.camera
    camera.location, camera.rotation_euler = (0.3, -4.0, 1.0), (math.radians(90.0), 0.0, 0.0)
    bpy.context.view_layer.update()
    side = _second_camera(bpy, rig, fast)
    properties = installed("properties")
    assert properties.view_clock(rig, properties.actor_views(rig)[1]) == (0.5, 0.0)
    filmed_features(bpy, rig, FRAMES, swinging_walk)
    filmed_features(bpy, rig, range(2 * FRAMES[0], 2 * FRAMES[-1] + 1), lambda j: swinging_walk(0.5 * j), view=1)
    summary = installed("ops_solve").solve(bpy.context, rig, FRAMES[0], FRAMES[-1])
    assert summary.keyed == FRAMES
    rms = summary.view_rms()
    assert max(rms.values()) < 0.5, rms


def _file(views=None, feature_view=None, version=2):
    feature = {"frame": 1, "bone": "Shin.L", "kind": "line", "image": [[100.0, 100.0], [110.0, 200.0]], "model": "bone"}
    if feature_view is not None:
        feature["view"] = feature_view
    data = {"format": "video_animation_studio.features", "version": version, "image_size": [320, 240], "features": [feature]}
    if views is not None:
        data["views"] = views
    return json.dumps(data)


def test_features_go_to_their_view_and_an_unknown_view_is_refused(two_views):
    bpy, rig, side = two_views
    ops_features = installed("ops_features")
    ops_features.import_features(bpy.context, rig, _file(version=1))
    assert [f.view for f in rig.vas.features] == [0], "a version 1 file goes to the first view"
    ops_features.import_features(bpy.context, rig, _file([{"camera": side.name, "image_size": [640, 480], "frame_offset": 2,
                                                           "sub_frame": 0.25}], side.name))
    assert sorted(f.view for f in rig.vas.features) == [0, 1], "the first view's line stays, the side view's is added"
    side_line = next(f for f in rig.vas.features if f.view == 1)
    assert np.allclose(tuple(side_line.image)[:2], (100.0 / 640, 1 - 100.0 / 480), atol=1e-6), "pixels of the view's own image size"
    assert rig.vas.views[0].frame_offset == 2 and rig.vas.views[0].sub_frame == pytest.approx(0.25)
    before = len(rig.vas.features)
    with pytest.raises(installed("errors").UserError, match="'sub_frame' must be a fraction of a frame between -1 and 1, got 3"):
        ops_features.import_features(bpy.context, rig, _file([{"camera": side.name, "sub_frame": 3}], side.name))
    with pytest.raises(installed("errors").UserError, match="no view filmed by camera 'Top Camera'"):
        ops_features.import_features(bpy.context, rig, _file(feature_view="Top Camera"))
    assert len(rig.vas.features) == before, "nothing imported"
    # Export names the view, and reads back the same.
    text = ops_features.export_features(bpy.context, rig)
    data = json.loads(text)
    assert data["version"] == 2 and [f.get("view") for f in data["features"]] == [None, side.name]
    assert data["views"][0]["camera"] == side.name and data["views"][0]["frame_offset"] == 2 and data["views"][0]["sub_frame"] == 0.25


def test_calibrate_recovers_a_second_camera_moved_off(two_views, tmp_path):
    bpy, rig, side = two_views
    from mathutils import Euler, Matrix

    frames = list(range(1, 25))
    filmed_features(bpy, rig, frames, swinging_walk)
    filmed_features(bpy, rig, frames, swinging_walk, view=1)
    truth = np.array(side.matrix_world)
    side.location = side.location + type(side.location)((0.05, -0.04, 0.03))
    side.rotation_euler = Euler((side.rotation_euler.x + math.radians(3.0), side.rotation_euler.y, side.rotation_euler.z - math.radians(2.0)))
    bpy.context.view_layer.update()
    calibrated = installed("ops_solve").calibrate_views(bpy.context, rig, frames[0], frames[-1])
    assert len(calibrated) == 1 and calibrated[0].applied, calibrated[0].result.message
    got = np.array(side.matrix_world)
    turn = np.degrees(np.arccos(np.clip((np.trace(got[:3, :3].T @ truth[:3, :3]) - 1) / 2, -1, 1)))
    assert turn < 0.2 and np.linalg.norm(got[:3, 3] - truth[:3, 3]) < 0.01, (turn, got[:3, 3] - truth[:3, 3])
    assert calibrated[0].result.rms_px < 0.5


def test_the_calibrate_command_sets_the_camera_or_refuses_a_fit_that_does_not_fit(two_views, tmp_path, capsys):
    bpy, rig, side = two_views
    frames = list(range(1, 25))
    filmed_features(bpy, rig, frames, swinging_walk)
    filmed_features(bpy, rig, frames, swinging_walk, view=1)
    side.location = side.location + type(side.location)((0.03, 0.0, -0.02))
    name = rig.name  # the command opens the file again: the objects held here go
    scene = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene))
    cli = installed("cli")
    out, report = tmp_path / "out.blend", tmp_path / "r.json"
    assert cli.main(["calibrate", str(scene), "--armature", name, "--frames", "1-24", "--output", str(out),
                     "--report", str(report)]) == 0
    assert "calibrate: view Side Camera: second camera calibrated" in capsys.readouterr().out
    assert json.loads(report.read_text())["views"][0]["status"] == "calibrated" and out.exists()
    # The side view's lines scattered by some 15 px (another take, bad tracking): reported, not applied, nothing saved.
    bpy.ops.wm.open_mainfile(filepath=str(scene))
    rig = bpy.data.objects[name]
    rng = np.random.default_rng(3)
    for f in rig.vas.features:
        if f.view == 1:
            f.image = tuple(np.array(f.image) + rng.normal(0.0, 0.05, 4))
    bpy.ops.wm.save_as_mainfile(filepath=str(scene))
    bad = tmp_path / "bad.blend"
    assert cli.main(["calibrate", str(scene), "--armature", name, "--frames", "1-24", "--output", str(bad)]) == 1
    assert "does not fit" in capsys.readouterr().err and not bad.exists()


def test_a_further_views_line_counts_in_the_doubt_on_the_frame_its_offset_puts_it_on(blender, movie_file):
    """A second view three frames behind (offset 3): its shin line on its own frame 7, 9 px off, is
    the shin's doubt on scene frame 10 (the only solved frame in its window), not on frame 7."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    _second_camera(bpy, rig, movie_file)
    rig.vas.views[0].frame_offset = 3
    feature_store = installed("feature_store")
    for frame, view, residual in ((7, 1, 9.0), (10, 0, 1.0)):
        item = feature_store.features_of(rig).add()
        item.frame, item.bone, item.view, item.image = frame, "Shin.L" if view else "Thigh.L", view, (0.1, 0.1, 0.2, 0.2)
        item.residual_px = residual
    names, doubts = feature_store.bone_doubts(rig, [7, 10])
    by_bone = {name: doubts[:, b].tolist() for b, name in enumerate(names)}
    assert by_bone == {"Shin.L": [0.0, 9.0], "Thigh.L": [0.0, 1.0]}, by_bone
