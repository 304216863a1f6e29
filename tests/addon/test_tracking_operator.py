"""vas.track_features and the ``track`` command on the installed extension, with a real clip."""
import importlib
import json
import subprocess
import sys

import numpy as np
import pytest

import tracking_video

FRAMES = 25
SIZE = (640, 360)


@pytest.fixture(scope="module")
def figure(tmp_path_factory):
    path = tmp_path_factory.mktemp("figure") / "figure.mp4"
    return path, tracking_video.write_movie(path, FRAMES, SIZE)


def _installed(module):
    return importlib.import_module(f"bl_ext.user_default.video_animation_studio.addon.{module}")


def _scene_with_lines(bpy, figure, drawn_frames=(1, 13, 25)):
    path, truth = figure
    coords = _installed("coords")
    rig = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.vas.load_video(filepath=str(path)) == {"FINISHED"}
    for frame in drawn_frames:
        for line, bone in enumerate(tracking_video.NAMES):
            item = rig.vas.features.add()
            item.frame, item.bone, item.weight = frame, bone, 2.0
            item.image = tuple(coords.pixels_to_normalised(truth[frame - 1, line], SIZE).ravel())
    return rig


def _add_bones(bpy, rig):
    """A bone per limb of the figure, so the solve and the feature file know the lines' bones."""
    bpy.ops.object.mode_set(mode='EDIT')
    for n, name in enumerate(tracking_video.NAMES):
        bone = rig.data.edit_bones.new(name)
        bone.head, bone.tail = (0.1 * n, 0.0, 0.0), (0.1 * n, 0.0, 0.3)
    bpy.ops.object.mode_set(mode='OBJECT')


def _lines(rig, source):
    return {(item.frame, item.bone): tuple(item.image) for item in rig.vas.features if item.source == source}


def test_tracks_the_frames_between_drawn_lines_and_keeps_them(blender, figure):
    bpy = blender
    _, truth = figure
    coords = _installed("coords")
    rig = _scene_with_lines(bpy, figure)
    drawn_before = _lines(rig, 'DRAWN')

    assert bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES) == {"FINISHED"}

    assert _lines(rig, 'DRAWN') == drawn_before
    tracked = [item for item in rig.vas.features if item.source == 'TRACKED']
    assert {(item.frame, item.bone) for item in tracked} == {
        (frame, bone) for frame in range(1, FRAMES + 1) if frame not in (1, 13, 25) for bone in tracking_video.NAMES
    }
    errors = []
    for item in tracked:
        px = coords.normalised_to_pixels(np.reshape(item.image, (2, 2)), SIZE)
        errors.append(np.linalg.norm(px - truth[item.frame - 1, tracking_video.NAMES.index(item.bone)], axis=1))
        assert 0.0 <= item["confidence"] <= 1.0
        assert item.weight == pytest.approx(2.0 * item["confidence"], rel=1e-5)
    assert np.median(errors) < 2.0 and np.percentile(errors, 95) < 6.0


def test_tracking_again_replaces_tracked_lines_on_the_range_only(blender, figure):
    bpy = blender
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1, 13))
    bpy.ops.vas.track_features(frame_start=1, frame_end=13)
    imported = rig.vas.features.add()
    imported.frame, imported.bone, imported.source = 5, "Spine", 'IMPORTED'
    imported.image = (0.1, 0.1, 0.2, 0.2)
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    first = _lines(rig, 'TRACKED')
    assert len(first) == 10 * (FRAMES - 2) - 1  # the imported Spine line on frame 5 stays the user's
    assert (5, "Spine") not in first and _lines(rig, 'IMPORTED') == {(5, "Spine"): pytest.approx((0.1, 0.1, 0.2, 0.2))}

    bpy.ops.vas.track_features(frame_start=1, frame_end=13)
    again = _lines(rig, 'TRACKED')
    assert len(again) == len(first), "tracking again must replace, not add"
    # Frames past 13 keep the lines of the first run (tracked forwards from frame 13 then as now).
    assert {k: v for k, v in again.items() if k[0] > 13} == {k: v for k, v in first.items() if k[0] > 13}


def test_a_failing_track_changes_nothing(blender, figure, tmp_path):
    bpy = blender
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1, 13))
    before = [tuple(item.image) for item in rig.vas.features]
    # Frames beyond the end of the clip are refused before any work (they were found when the
    # video could not be read there).
    with pytest.raises(RuntimeError, match="Frames 1-40 run outside the clip, which covers scene frames 1-25"):
        bpy.ops.vas.track_features(frame_start=1, frame_end=40)
    assert [tuple(item.image) for item in rig.vas.features] == before
    with pytest.raises(RuntimeError, match="No feature lines are drawn on frames 2-12"):
        bpy.ops.vas.track_features(frame_start=2, frame_end=12)


def test_doubted_lines_list_the_uncertain_tracked_lines(blender, figure):
    bpy = blender
    feature_store = _installed("feature_store")
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1,))
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    confidences = {(item.frame, item.bone): item["confidence"] for item in rig.vas.features if item.source == 'TRACKED'}
    threshold = float(np.median(list(confidences.values())))
    marks = feature_store.doubted_lines(rig, threshold)
    assert marks and [m.frame for m in marks] == sorted(m.frame for m in marks)
    assert {(m.frame, m.bone) for m in marks} == {key for key, c in confidences.items() if c < threshold}
    assert all(rig.vas.features[m.index].bone == m.bone for m in marks)
    panel = bpy.types.CLIP_PT_vas_tracking
    assert panel.bl_category == "Video & Animation" and panel.bl_space_type == 'CLIP_EDITOR'


def test_doubted_lines_can_be_left_out_of_the_solve(blender, figure):
    bpy = blender
    feature_store = _installed("feature_store")
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1, 25))
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    assert all(item.enabled for item in rig.vas.features), "by default every tracked line is used"

    rig.vas.track_leave_doubted_out = True
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    tracked = [item for item in rig.vas.features if item.source == 'TRACKED']
    doubted = {(item.frame, item.bone) for item in tracked if item["confidence"] < feature_store.LOW_CONFIDENCE}
    print(f"{len(doubted)} of {len(tracked)} tracked lines doubted")
    assert doubted and len(doubted) < len(tracked)
    assert {(item.frame, item.bone) for item in tracked if not item.enabled} == doubted
    assert all(item.enabled for item in rig.vas.features if item.source == 'DRAWN')
    # Still listed for redrawing, and left out of what the solve reads.
    assert {(m.frame, m.bone) for m in feature_store.doubted_lines(rig)} == doubted
    _add_bones(bpy, rig)
    rig_module = _installed("rig")
    used = feature_store.solver_features(rig, rig_module.skeleton(rig), SIZE).index
    features = rig.vas.features
    assert {(features[i].frame, features[i].bone) for i in used} == {(f.frame, f.bone) for f in features} - doubted


def test_solved_pose_predicts_where_a_keyed_bone_goes(blender):
    bpy = blender
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    ops_track = _installed("ops_track")
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = SIZE
    data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", data)
    scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode='EDIT')
    bone = data.edit_bones.new("Arm")
    bone.head, bone.tail = (0.0, 0.0, 1.0), (0.4, 0.0, 1.2)
    bpy.ops.object.mode_set(mode='POSE')
    pose_bone = rig.pose.bones["Arm"]
    for frame, x in ((1, 0.0), (3, 0.3)):
        pose_bone.location = (x, 0.0, 0.0)
        pose_bone.keyframe_insert("location", frame=frame)
    rig.vas.camera = scene.camera
    segments = ops_track.solved_pose_segments(scene, rig, ["Arm", "Missing"], range(1, 4), SIZE)
    assert scene.frame_current == 1
    for f in range(3):
        scene.frame_set(f + 1)
        for e, end in enumerate((pose_bone.head, pose_bone.tail)):
            u, v, _ = world_to_camera_view(scene, scene.camera, rig.matrix_world @ Vector(end))
            np.testing.assert_allclose(segments[f, 0, e], (u * SIZE[0], (1 - v) * SIZE[1]), atol=1e-3)
    assert np.isnan(segments[:, 1]).all()
    assert not np.allclose(segments[0, 0], segments[2, 0])


def test_track_command_writes_the_tracked_scene(blender, figure, tmp_path):
    bpy = blender
    _scene_with_lines(bpy, figure, drawn_frames=(1, 13))
    scene_file, output = tmp_path / "scene.blend", tmp_path / "tracked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene_file))

    def track(*args):
        return subprocess.run(
            [sys.executable, "-m", "video_animation_studio", "track", str(scene_file), *args],
            capture_output=True, text=True, timeout=180,
        )

    result = track("--armature", "Rig", "--frames", "1-13", "--output", str(output))
    assert result.returncode == 0, result.stderr
    assert "Tracked 10 feature lines over frames 1-13" in result.stdout
    bpy.ops.wm.open_mainfile(filepath=str(output))
    rig = bpy.data.objects["Rig"]
    assert len(_lines(rig, 'TRACKED')) == 10 * 11 and len(_lines(rig, 'DRAWN')) == 20
    assert not rig.vas.track_leave_doubted_out and all(item.enabled for item in rig.vas.features)

    left_out = track("--armature", "Rig", "--frames", "1-13", "--leave-doubted-out", "--output", str(output))
    assert left_out.returncode == 0, left_out.stderr
    bpy.ops.wm.open_mainfile(filepath=str(output))
    rig = bpy.data.objects["Rig"]
    assert rig.vas.track_leave_doubted_out
    assert {(f.frame, f.bone) for f in rig.vas.features if not f.enabled} == {
        (f.frame, f.bone) for f in rig.vas.features if f.source == 'TRACKED' and f["confidence"] < _installed("feature_store").LOW_CONFIDENCE}

    missing = track("--armature", "Nobody", "--frames", "1-13", "--output", str(output))
    assert missing.returncode == 1
    assert "has no armature object 'Nobody'" in missing.stderr and "Rig" in missing.stderr


def test_lines_share_the_joints_the_armature_connects(blender):
    bpy = blender
    ops_track = _installed("ops_track")
    data = bpy.data.armatures.new("Rig")
    rig = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode='EDIT')
    upper = data.edit_bones.new("Upper")
    upper.head, upper.tail = (0.0, 0.0, 1.0), (0.4, 0.0, 1.0)
    for name, head, tail, connect in (
        ("Lower", (0.4, 0.0, 1.0), (0.8, 0.0, 1.0), True),
        ("Touching", (0.4, 0.0, 1.0), (0.4, 0.0, 1.4), False),  # not connected, but starts on Upper's tail
        ("Apart", (0.0, 0.1, 1.0), (0.0, 0.5, 1.0), False),
    ):
        bone = data.edit_bones.new(name)
        bone.head, bone.tail, bone.parent, bone.use_connect = head, tail, upper, connect
    bpy.ops.object.mode_set(mode='OBJECT')
    for frame in (1, 13):
        for bone, joints in (("Upper", True), ("Lower", True), ("Touching", True), ("Apart", True), ("Lower", False), ("Missing", True)):
            item = rig.vas.features.add()
            item.frame, item.bone, item.endpoints_are_joints = frame, bone, joints
    tracks, _ = _installed("feature_store").drawn_lines(rig.vas.features, 1, 13)
    number = {key[0] + ("" if key[2] else " (axis only)"): n for n, (key, _index) in enumerate(tracks)}
    groups = ops_track.joint_groups(rig, tracks, rig.vas.features)
    # Upper's tail is Lower's and Touching's head; Apart's head is off Upper's tail; a line that only
    # lies along its bone, or whose bone the armature lacks, shares nothing.
    assert [sorted(group) for group in groups] == [sorted([(number["Upper"], 1), (number["Lower"], 0), (number["Touching"], 0)])]


def _line_px(item):
    return _installed("coords").normalised_to_pixels(np.reshape(item.image, (2, 2)), SIZE)


def _only(rig, frame, bone):
    """The one feature on ``frame`` for ``bone`` (the test fails when there are more)."""
    (item,) = [f for f in rig.vas.features if (f.frame, f.bone) == (frame, bone)]
    return item


def test_a_tracked_line_the_user_moves_is_theirs_and_survives_tracking_again(blender, figure):
    bpy = blender
    _, truth = figure
    coords, feature_store = _installed("coords"), _installed("feature_store")
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1, 25))
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    shin = tracking_video.NAMES.index("Shin.L")
    before = {frame: _line_px(_only(rig, frame, "Shin.L")) for frame in (12, 14)}
    item = _only(rig, 13, "Shin.L")
    assert item.source == 'TRACKED' and item["confidence"] < 1.0
    # Moved 8 px across the limb, end by end, as the draw tool's Ctrl+drag does.
    moved = truth[12, shin] + (8.0, 0.0)
    for end in (0, 1):
        feature_store.set_end(item, end, coords.pixels_to_normalised(moved[end], SIZE))
    assert (item.source, "confidence" in item, item.enabled) == ('DRAWN', False, True)
    assert item.weight == pytest.approx(2.0, rel=1e-5), "the weight of the drawn line it followed, at full confidence"
    assert (13, "Shin.L") not in {(m.frame, m.bone) for m in feature_store.doubted_lines(rig)}
    tracks, drawn = feature_store.drawn_lines(rig.vas.features, 1, FRAMES)
    assert {frame for frame, number in drawn if tracks[number][0][0] == "Shin.L"} == {1, 13, 25}, "a frame the tracker starts from"

    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    kept = _only(rig, 13, "Shin.L")
    assert kept.source == 'DRAWN'
    np.testing.assert_allclose(_line_px(kept), moved, atol=1e-3)
    # The frames beside it are tracked from it now: they moved with it.
    shifts = {frame: float(np.mean(_line_px(_only(rig, frame, "Shin.L"))[:, 0] - before[frame][:, 0])) for frame in (12, 14)}
    print("shift of the tracked Shin.L lines beside the moved one (px):", shifts)
    assert all(shift > 4.0 for shift in shifts.values()), shifts


def test_a_line_is_used_or_left_out_from_the_operator_and_tracking_again_keeps_the_choice(blender, figure):
    bpy = blender
    feature_store = _installed("feature_store")
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1, 25))
    rig.vas.track_leave_doubted_out = True
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    features = rig.vas.features
    doubted = next(m for m in feature_store.doubted_lines(rig) if not features[m.index].enabled)
    used = next(i for i, f in enumerate(features) if f.source == 'TRACKED' and f.enabled and f.frame != doubted.frame)
    left_out = (features[used].frame, features[used].bone)

    assert bpy.ops.vas.enable_feature_line(index=doubted.index, enable=True) == {"FINISHED"}
    assert bpy.ops.vas.enable_feature_line(index=used, enable=False) == {"FINISHED"}
    item = _only(rig, doubted.frame, doubted.bone)
    assert (item.enabled, item.source, "confidence" in item) == (True, 'DRAWN', False)
    assert item.weight == pytest.approx(2.0, rel=1e-4)
    image = tuple(item.image)
    assert (_only(rig, *left_out).enabled, _only(rig, *left_out).source) == (False, 'DRAWN')

    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    item = _only(rig, doubted.frame, doubted.bone)
    assert item.enabled and item.source == 'DRAWN' and tuple(item.image) == image
    assert not _only(rig, *left_out).enabled, "no tracked line comes back where the user left one out"
    with pytest.raises(RuntimeError, match="has no feature line 100001"):
        bpy.ops.vas.enable_feature_line(index=100000, enable=True)


def test_a_doubted_line_takes_the_scene_to_its_frame_and_bone(blender, figure):
    bpy = blender
    feature_store = _installed("feature_store")
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1,))
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    mark = feature_store.doubted_lines(rig)[-1]
    assert bpy.context.scene.frame_current != mark.frame
    assert bpy.ops.vas.go_to_feature_line(index=mark.index) == {"FINISHED"}
    assert bpy.context.scene.frame_current == mark.frame
    assert (rig.vas.active_bone, rig.vas.active_feature_index) == (mark.bone, mark.index)


class _Exported:
    """What an export keeps of each feature, sorted by frame and bone: equal when the same to a
    thousandth of a pixel (the file's precision) and single precision."""

    def __init__(self, rig):
        items = sorted(rig.vas.features, key=lambda f: (f.frame, f.bone, f.source))
        self.keys = [(f.frame, f.bone, f.source, f.enabled, "confidence" in f) for f in items]
        self.values = np.array([(*_line_px(f).ravel(), f.get("confidence", -1.0), f.weight) for f in items]).reshape(-1, 6)

    def __eq__(self, other):
        return self.keys == other.keys and np.allclose(self.values, other.values, rtol=1e-6, atol=1e-3)

    def __len__(self):
        return len(self.keys)


def test_importing_a_tracked_scenes_export_replaces_its_lines_or_appends_them(blender, figure, tmp_path):
    bpy = blender
    rig = _scene_with_lines(bpy, figure, drawn_frames=(1, 13, 25))
    _add_bones(bpy, rig)
    rig.vas.track_leave_doubted_out = True
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    path = tmp_path / "features.json"
    assert bpy.ops.vas.export_features(filepath=str(path)) == {"FINISHED"}
    entries = json.loads(path.read_text())["features"]
    tracked = [e for e in entries if e["source"] == "tracked"]
    assert len(tracked) == 10 * (FRAMES - 3) and all(0.0 <= e["confidence"] <= 1.0 for e in tracked)
    assert {e["source"] for e in entries} == {"drawn", "tracked"} and not any("confidence" in e for e in entries if e["source"] == "drawn")
    before = _Exported(rig)

    for _ in range(2):
        assert bpy.ops.vas.import_features(filepath=str(path)) == {"FINISHED"}
        assert _Exported(rig) == before, "Replace (the default) puts the file's lines in place of those on its frames and bones"
    assert bpy.ops.vas.import_features(filepath=str(path), mode='APPEND') == {"FINISHED"}
    assert len(rig.vas.features) == 2 * len(before)
    # The imported tracked lines are tracked lines again: listed as doubted, and replaced by the next Track.
    rig.vas.features.clear()
    bpy.ops.vas.import_features(filepath=str(path))
    assert _Exported(rig) == before
    doubted = _installed("feature_store").doubted_lines(rig)
    assert doubted and all(not rig.vas.features[m.index].enabled for m in doubted)
    bpy.ops.vas.track_features(frame_start=1, frame_end=FRAMES)
    assert len(rig.vas.features) == len(before)
