"""vas.import_features / vas.export_features: strict, all-or-nothing, and faithful round trips."""
import json

import numpy as np
import pytest

from scene_helpers import add_feature, add_video_rig, installed

# The test movie is 320x240 with 48 frames starting at scene frame 1.
GOOD = {
    "format": "video_animation_studio.features",
    "version": 1,
    "image_size": [640, 480],
    "features": [
        {"frame": 1, "bone": "Shin.L", "kind": "line", "image": [[312.4, 201.1], [318.9, 420.2]], "model": "bone", "endpoints_are_joints": True},
        {"frame": 48, "bone": "Head", "kind": "point", "image": [320.2, 80.5], "model": [0.0, 0.12, 0.0]},
        {"frame": 7, "bone": "Spine", "kind": "line", "image": [[100.0, 100.0], [101.5, 250.0]], "model": [[0.0, 0.0, 0.0], [0.0, 0.3, 0.01]], "weight": 0.5, "enabled": False},
    ],
}


def _with(feature_index=None, **changes):
    data = json.loads(json.dumps(GOOD))
    target = data if feature_index is None else data["features"][feature_index]
    for key, value in changes.items():
        if value is KeyError:
            del target[key]
        else:
            target[key] = value
    return json.dumps(data)


BAD = [
    ("not json", "{ this is not json", "not valid JSON"),
    ("wrong format", _with(format="blender.tracks"), "'format' is \"blender.tracks\""),
    ("newer version", _with(version=3), "version 3 is newer than this add-on reads"),
    ("unknown bone", _with(0, bone="Tail"), "Feature 1 (frame 1, bone 'Tail'): the armature has no bone 'Tail'"),
    ("NaN", _with(2, image=[[100.0, float("nan")], [101.5, 250.0]]), "Feature 3 (frame 7, bone 'Spine'): 'image' must be a finite number"),
    ("missing image", _with(1, image=KeyError), "Feature 2 (frame 48, bone 'Head'): 'image' is missing"),
    ("zero-length line", _with(0, image=[[5.0, 6.0], [5.0, 6.0]]), "Feature 1 (frame 1, bone 'Shin.L'): 'image' is a zero-length line"),
    ("negative frame", _with(1, frame=-3), "Feature 2 (frame -3, bone 'Head'): frame -3 is outside the clip's frames 1-48"),
    ("frame past the clip", _with(2, frame=49), "Feature 3 (frame 49, bone 'Spine'): frame 49 is outside the clip's frames 1-48"),
    ("fractional frame", _with(2, frame=7.5), "Feature 3: 'frame' must be an integer"),
    ("typo in a key", _with(0, endpoint_are_joints=True), "unknown key 'endpoint_are_joints'"),
    ("other image shape", _with(image_size=[640, 640]), "the shapes differ"),
    # From a review of the command line (each raised a Python error, not a message):
    ("nested too deeply", "[" * 100000 + "]" * 100000, "nests its lists or objects too deeply"),
    ("an integer too large", _with(2, image=[[10**400, 100.0], [101.5, 250.0]]), "'image' must be a finite number, got an integer too large"),
    # Accepted, these were stored clamped to single precision, and the overlay's cv2.line refused them.
    ("far off the image", _with(2, image=[[1e15, 100.0], [101.5, 250.0]]), "'image' x = 1e+15 px is far outside the 640x480 image"),
    # Accepted, this was stored as 3.4e38 and the solve ended in a ValueError traceback (issue 25).
    ("model far off its bone", _with(0, model=[[0.0, 0.0, 0.0], [0.0, 1e39, 0.0]]),
     "Feature 1 (frame 1, bone 'Shin.L'): 'model' coordinate 1e+39 m is farther than 100 m from its bone"),
    # Accepted, this became an infinite camera shift, and every later solve and render failed on it.
    ("principal point far off", _with(camera={"focal_px": 888.0, "principal_px": [1e300, 1e300]}),
     "'principal_px' x = 1e+300 px is far outside the 640x480 image"),
    ("unknown source", _with(0, source="guessed"), "Feature 1 (frame 1, bone 'Shin.L'): 'source' must be one of \"drawn\""),
    ("confidence above 1", _with(0, confidence=1.5), "'confidence' must be between 0 and 1, got 1.5"),
    ("confidence not a number", _with(0, confidence="high"), "'confidence' must be a number"),
]


def _write(tmp_path, text, name="features.json"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def _snapshot(rig):
    return [(f.frame, f.bone, f.kind, tuple(f.image), f.source) for f in rig.vas.features]


@pytest.mark.parametrize("case, text, message", BAD, ids=[case for case, _, _ in BAD])
def test_bad_file_is_refused_naming_the_entry_and_changes_nothing(blender, movie_file, tmp_path, case, text, message):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    add_feature(rig, 3, "Thigh.L", (0.4, 0.6, 0.45, 0.3))
    before = _snapshot(rig)
    with pytest.raises(RuntimeError) as info:
        bpy.ops.vas.import_features(filepath=_write(tmp_path, text), mode="REPLACE")
    assert message in str(info.value)
    assert _snapshot(rig) == before


def test_a_feature_file_written_with_a_byte_order_mark_imports(blender, movie_file, tmp_path):
    """Some Windows editors start UTF-8 files with a byte order mark: it was refused as not JSON."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    path = tmp_path / "features.json"
    path.write_text(json.dumps(GOOD), encoding="utf-8-sig")
    assert path.read_bytes()[:3] == b"\xef\xbb\xbf"
    assert bpy.ops.vas.import_features(filepath=str(path)) == {"FINISHED"}
    assert len(rig.vas.features) == len(GOOD["features"])


def test_import_converts_pixels_to_clip_coordinates(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    assert bpy.ops.vas.import_features(filepath=_write(tmp_path, json.dumps(GOOD))) == {"FINISHED"}
    shin, head, spine = rig.vas.features
    # The file is at 640x480, the clip 320x240: normalised coordinates do not depend on the size.
    np.testing.assert_allclose(tuple(shin.image), (312.4 / 640, 1 - 201.1 / 480, 318.9 / 640, 1 - 420.2 / 480), rtol=1e-6)
    assert (shin.kind, shin.use_bone_axis, shin.endpoints_are_joints, shin.source) == ("LINE", True, True, "IMPORTED")
    assert not any("confidence" in f for f in rig.vas.features), "a file without the optional keys imports as it did"
    assert (head.kind, head.use_bone_axis) == ("POINT", False)
    np.testing.assert_allclose(tuple(head.model)[:3], (0.0, 0.12, 0.0), atol=1e-7)
    assert (spine.weight, spine.enabled, spine.endpoints_are_joints) == (0.5, False, False)


def test_export_reproduces_imported_coordinates(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    # Written at the clip's own size, so export (always at the clip's size) gives the same numbers.
    data = json.loads(_with(image_size=[320, 240]))
    bpy.ops.vas.import_features(filepath=_write(tmp_path, json.dumps(data)))
    out = tmp_path / "out.json"
    assert bpy.ops.vas.export_features(filepath=str(out)) == {"FINISHED"}
    import os

    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask, "written whole, with the mode a plain write gives"
    exported = json.loads(out.read_text())
    assert exported["image_size"] == [320, 240]
    # A feature the file said nothing of the origin of goes out as imported.
    assert exported["features"][0] == dict(data["features"][0], source="imported")
    assert exported["features"][1] == dict(data["features"][1], source="imported")
    spine = dict(data["features"][2], endpoints_are_joints=False, source="imported")
    assert exported["features"][2] == spine
    # The scene camera goes out with the features, and reading the file back gives the same lens.
    camera = installed("coords").solver_camera(rig.vas.camera.data, bpy.context.scene.render, (320, 240))
    assert exported["camera"]["focal_px"] == pytest.approx(camera.focal_px)


def test_camera_in_the_file_sets_the_armature_camera(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    text = _with(camera={"focal_px": 800.0, "principal_px": [330.0, 230.0]})
    bpy.ops.vas.import_features(filepath=_write(tmp_path, text))
    camera = installed("coords").solver_camera(rig.vas.camera.data, bpy.context.scene.render, (320, 240))
    # The file is at twice the clip's size.
    assert camera.focal_px == pytest.approx(400.0)
    assert camera.principal_px == pytest.approx((165.0, 115.0))


def test_features_survive_save_and_reload(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    bpy.ops.vas.import_features(filepath=_write(tmp_path, json.dumps(GOOD)))
    add_feature(rig, 5, "Thigh.L", (0.4, 0.6, 0.45, 0.3))
    before = _snapshot(rig)
    path = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(app_template="")
    assert "Rig" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=path)
    rig = bpy.data.objects["Rig"]
    assert _snapshot(rig) == before
    assert rig.vas.clip is not None and rig.vas.camera is not None


def test_import_needs_a_clip(blender, tmp_path):
    bpy = blender
    from scene_helpers import add_rig

    add_rig(bpy)
    with pytest.raises(RuntimeError, match="has no clip: load the video"):
        bpy.ops.vas.import_features(filepath=_write(tmp_path, json.dumps(GOOD)))


def test_operators_need_an_active_armature(blender):
    bpy = blender
    assert bpy.context.active_object.type != "ARMATURE"
    assert not bpy.ops.vas.import_features.poll()
    assert not bpy.ops.vas.export_features.poll()


def test_source_and_confidence_go_out_and_come_back(blender, movie_file, tmp_path):
    bpy = blender
    feature_store = installed("feature_store")
    rig = add_video_rig(bpy, movie_file)
    add_feature(rig, 2, "Thigh.L", (0.4, 0.6, 0.45, 0.3)).source = 'ANNOTATION'
    template = feature_store.line_template(add_feature(rig, 3, "Shin.L", (0.45, 0.3, 0.5, 0.1)))
    feature_store.add_tracked(rig.vas.features, 4, template, (0.46, 0.31, 0.5, 0.12), 0.37, enabled=False)
    path = tmp_path / "features.json"
    bpy.ops.vas.export_features(filepath=str(path))
    entries = json.loads(path.read_text())["features"]
    assert [(e["source"], e.get("confidence")) for e in entries] == [("annotation", None), ("drawn", None), ("tracked", 0.37)]
    rig.vas.features.clear()
    bpy.ops.vas.import_features(filepath=str(path))
    assert [(f.source, f.get("confidence")) for f in rig.vas.features] == [
        ('ANNOTATION', None), ('DRAWN', None), ('TRACKED', pytest.approx(0.37))]
    assert [(m.frame, m.bone) for m in feature_store.doubted_lines(rig)] == [(4, "Shin.L")]
    assert rig.vas.features[2].weight == pytest.approx(0.37) and not rig.vas.features[2].enabled


def test_the_file_knows_every_source_the_data_model_has(installed_extension):
    properties, features_io = installed("properties"), installed("features_io")
    assert features_io.SOURCES == tuple(item[0].lower() for item in properties.FEATURE_SOURCES)


def _hinted(version=2, **hint):
    data = json.loads(_with(version=version))
    data["features"].append({"frame": 7, "bone": "Shin.L", "kind": "depth", "tail": "nearer", **hint})
    return json.dumps(data)


def _hints(rig):
    return [(h.frame, h.bone, h.tail_nearer) for h in installed("hint_store").hints_of(rig)]


DEPTH_BAD = [
    ("depth in version 1", _hinted(version=1), "Feature 4 (frame 7, bone 'Shin.L'): depth hints need a version 2 file"),
    ("tail neither way", _hinted(tail="closer"), "Feature 4 (frame 7, bone 'Shin.L'): a depth hint's 'tail' must be \"nearer\" or \"farther\""),
    ("tail missing", _hinted().replace(', "tail": "nearer"', ""), "'tail' must be \"nearer\" or \"farther\", got null"),
    ("unknown key", _hinted(image=[1.0, 2.0]), "Feature 4 (frame 7, bone 'Shin.L'): unknown key 'image'"),
    ("unknown bone", _hinted(bone="Tail"), "Feature 4 (frame 7, bone 'Tail'): the armature has no bone 'Tail'"),
    ("frame past the clip", _hinted(frame=49), "Feature 4 (frame 49, bone 'Shin.L'): frame 49 is outside the clip's frames 1-48"),
]


@pytest.mark.parametrize("case, text, message", DEPTH_BAD, ids=[case for case, _, _ in DEPTH_BAD])
def test_a_malformed_depth_entry_is_refused_naming_it_and_changes_nothing(blender, movie_file, tmp_path, case, text, message):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    add_feature(rig, 3, "Thigh.L", (0.4, 0.6, 0.45, 0.3))
    bpy.context.scene.frame_set(7)
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=False)
    before = _snapshot(rig), _hints(rig)
    with pytest.raises(RuntimeError) as info:
        bpy.ops.vas.import_features(filepath=_write(tmp_path, text), mode="REPLACE")
    assert message in str(info.value) and "Nothing was imported" in str(info.value)
    assert (_snapshot(rig), _hints(rig)) == before


def test_hints_go_out_in_version_2_and_come_back(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    bpy.ops.vas.import_features(filepath=_write(tmp_path, _with(image_size=[320, 240])))
    path = tmp_path / "plain.json"
    bpy.ops.vas.export_features(filepath=str(path))
    assert json.loads(path.read_text())["version"] == 1, "without hints, the file reads as version 1 everywhere"
    for frame, bone, nearer in ((4, "Shin.L", True), (9, "Thigh.L", False)):
        bpy.context.scene.frame_set(frame)
        bpy.ops.vas.set_depth_hint(bone=bone, tail_nearer=nearer)
    bpy.ops.vas.export_features(filepath=str(path))
    data = json.loads(path.read_text())
    assert data["version"] == 2
    assert data["features"][3:] == [{"frame": 4, "bone": "Shin.L", "kind": "depth", "tail": "nearer"},
                                    {"frame": 9, "bone": "Thigh.L", "kind": "depth", "tail": "farther"}]
    features = _snapshot(rig)
    rig.vas.features.clear()
    bpy.ops.vas.clear_depth_hints()
    bpy.ops.vas.import_features(filepath=str(path))
    assert _snapshot(rig) == features and _hints(rig) == [(4, "Shin.L", True), (9, "Thigh.L", False)]


def test_replace_replaces_the_hints_on_the_files_frames_and_bones_and_append_keeps_them(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    bpy.context.scene.frame_set(7)
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=False)
    bpy.ops.vas.set_depth_hint(bone="Thigh.L", tail_nearer=False)
    file = _write(tmp_path, _hinted())
    bpy.ops.vas.import_features(filepath=file, mode="APPEND")
    assert _hints(rig) == [(7, "Shin.L", False), (7, "Thigh.L", False)], "Append keeps the armature's hints"
    bpy.ops.vas.import_features(filepath=file, mode="REPLACE")
    assert _hints(rig) == [(7, "Shin.L", True), (7, "Thigh.L", False)]
    bpy.ops.vas.import_features(filepath=_write(tmp_path, json.dumps(GOOD), "v1.json"), mode="REPLACE")
    assert _hints(rig) == [(7, "Shin.L", True), (7, "Thigh.L", False)], "a version 1 file leaves the hints alone"
    ops_features = installed("ops_features")
    ops_features.import_features(bpy.context, rig, _hinted(tail="farther"), ops_features.REPLACE_ALL)
    assert _hints(rig) == [(7, "Shin.L", False)], "solve --features: the file's hints are the armature's"
