"""Keypoints from pose detectors (COCO-17, OpenPose BODY_25 / COCO-18, Sports2D TRC) as joint lines:
files written from the truth of the CMU walk solve as the same lines given directly; a malformed
file is refused naming its entry, and nothing in the scene changes."""
import importlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from scene_helpers import MODULE, add_video_rig, installed

FRAMES = 12
NOISE_PX = 1.0
# The CMU walk names each bone after the joint at its head (LeftShoulder: shoulder to elbow, as
# Blender's BVH importer keeps it): the keypoints are written from those heads, independently of
# the body-role recogniser the import uses.
JOINTS = ("Shoulder", "Elbow", "Wrist", "Hip", "Knee", "Ankle")
SIDES = {"L": "Left", "R": "Right"}
LIMBS = (("Shoulder", "Elbow"), ("Elbow", "Wrist"), ("Hip", "Knee"), ("Knee", "Ankle"))


@pytest.fixture(scope="module")
def hd_movie(tmp_path_factory):
    from bvh_scenes import write_movie

    return write_movie(tmp_path_factory.mktemp("keypoint_video") / "walk_1080p.mp4", FRAMES)


@pytest.fixture
def walk(blender, hd_movie):
    """The CMU walk scene without lines, and its truth's keypoints: {name: (F, 2) px} with 1 px
    noise and a confidence per keypoint and frame."""
    from bvh_scenes import bvh_scene
    from skeleton_scenes import WALK_BVH

    if not os.path.exists(WALK_BVH):
        pytest.skip(f"the CMU walk is not at {os.path.normpath(WALK_BVH)} (shared data is not part of a fresh clone)")
    bpy = blender
    scene = bvh_scene(bpy, hd_movie, frames=FRAMES, noise_px=0.0)
    scene.actor.vas.features.clear()
    coords = installed("coords")
    camera = coords.solver_camera(scene.camera.data, bpy.context.scene.render, tuple(scene.actor.vas.clip.size))
    pose, scale = coords.camera_from_armature(scene.camera, scene.actor)
    index = {b.name: i for i, b in enumerate(scene.actor.data.bones)}
    rng = np.random.default_rng(11)
    points, confidence = {}, {}
    for side, word in SIDES.items():
        for joint in JOINTS:
            heads = scene.joints[:, index[word + joint]]
            points[side + joint] = coords.project(camera, pose, scale, heads) + rng.normal(0.0, NOISE_PX, (FRAMES, 2))
            confidence[side + joint] = rng.uniform(0.6, 1.0, FRAMES)
    return bpy, scene, points, confidence


def _flat(order, points, confidence, f, shift=0.0):
    """[x, y, c] * K of frame ``f`` in ``order``; keypoints the truth does not give are missing (0, 0, 0)."""
    out = []
    for name in order:
        if name in points:
            out += [round(float(points[name][f, 0] + shift), 3), round(float(points[name][f, 1]), 3), round(float(confidence[name][f]), 3)]
        else:
            out += [0.0, 0.0, 0.0]
    return out


def write_coco(path, points, confidence):
    """COCO-17 detections, two people a frame: the walker, and a less confident one 400 px to the right."""
    order = installed("keypoints").COCO_17
    detections = []
    for f in range(FRAMES):
        detections.append({"image_id": f, "category_id": 1, "keypoints": _flat(order, points, confidence, f), "score": 0.9})
        detections.append({"image_id": f, "category_id": 1, "keypoints": _flat(order, points, confidence, f, 400.0), "score": 0.2})
    path.write_text(json.dumps(detections))
    return path


def write_openpose(folder, points, confidence, model):
    keypoints = installed("keypoints")
    order = keypoints.BODY_25 if model == "BODY_25" else keypoints.COCO_18
    folder.mkdir()
    for f in range(FRAMES):
        people = [{"person_id": [-1], "pose_keypoints_2d": _flat(order, points, confidence, f), "face_keypoints_2d": []}]
        (folder / f"walk_{f:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    return folder


def write_trc(path, points):
    """A Sports2D pixel TRC (its header, HALPE_26 names, Frame# from 0, Z = 0, a missing marker empty)."""
    names = ["Hip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "Head", "RShoulder", "RElbow", "RWrist",
             "LShoulder", "LElbow", "LWrist"]
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"40\t40\t{FRAMES}\t{len(names)}\tm\t40\t0\t{FRAMES}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(names)))]
    for f in range(FRAMES):
        cells = [str(f), f"{f / 40:.6f}"]
        for name in names:
            if name in points:
                cells += [f"{points[name][f, 0]:.3f}", f"{points[name][f, 1]:.3f}", "0.0"]
            elif name == "Head" and f == 3:
                cells += ["", "", ""]
            else:
                cells += ["960.0", "300.0", "0.0"]
        lines.append("\t".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def _direct_lines(bpy, scene, points, confidence, with_weights=True):
    """The same joint lines given directly: each CMU limb bone from its head keypoint to its tail keypoint."""
    Feature = importlib.import_module(f"{MODULE}.solver").Feature
    feature_store = installed("feature_store")
    size = tuple(scene.actor.vas.clip.size)
    for f in range(FRAMES):
        for side, word in SIDES.items():
            for head, tail in LIMBS:
                weight = min(confidence[side + head][f], confidence[side + tail][f]) if with_weights else 1.0
                image = np.array([points[side + head][f], points[side + tail][f]])
                feature_store.add(scene.actor.vas.features, Feature(f + 1, word + head, "line", image,
                                                                    endpoints_are_joints=True, weight=weight), size, 'DRAWN')


def _solved_error_mm(bpy, scene):
    from bvh_scenes import keyed_error_mm

    actor = scene.actor
    actor.animation_data_clear()
    summary = installed("ops_solve").solve(bpy.context, actor, 1, FRAMES)
    assert summary.keyed == list(range(1, FRAMES + 1)), summary.message()
    return keyed_error_mm(bpy, scene)


@pytest.mark.parametrize("fmt", ["coco", "body_25", "coco_18", "trc"])
def test_keypoint_files_solve_as_the_same_lines_given_directly(walk, tmp_path, fmt):
    bpy, scene, points, confidence = walk
    actor = scene.actor
    _direct_lines(bpy, scene, points, confidence, with_weights=fmt != "trc")
    direct = _solved_error_mm(bpy, scene)
    expected = [(f.frame, f.bone, tuple(np.round(f.image, 3)), round(f.weight, 3)) for f in actor.vas.features]
    actor.vas.features.clear()
    if fmt == "coco":
        path = write_coco(tmp_path / "walk_coco.json", points, confidence)
    elif fmt == "trc":
        path = write_trc(tmp_path / "walk_px.trc", points)
    else:
        path = write_openpose(tmp_path / fmt, points, confidence, fmt.upper())
    assert bpy.ops.vas.import_keypoints(filepath=str(path)) == {"FINISHED"}
    imported = [(f.frame, f.bone, tuple(np.round(f.image, 3)), round(f.weight, 3)) for f in actor.vas.features]
    assert len(imported) == FRAMES * 8 and all(f.endpoints_are_joints and f.source == 'IMPORTED' for f in actor.vas.features)
    # The same bones, frames and weights (TRC has no confidence: weight 1); images equal to the file's rounding.
    assert sorted(i[:2] for i in imported) == sorted(e[:2] for e in expected)
    by_key = {e[:2]: e for e in expected}
    for frame, bone, image, weight in imported:
        np.testing.assert_allclose(image, by_key[frame, bone][2], atol=2e-3)
        assert weight == pytest.approx(by_key[frame, bone][3], abs=2e-3)
    from_file = _solved_error_mm(bpy, scene)
    print(f"\n{fmt}: mean joint error {from_file:.1f} mm from the file, {direct:.1f} mm from the same lines given directly")
    assert abs(from_file - direct) <= 0.1 * direct, (from_file, direct)

    # Imported again, the file's lines replace the first import's instead of doubling them.
    assert bpy.ops.vas.import_keypoints(filepath=str(path)) == {"FINISHED"}
    assert len(actor.vas.features) == FRAMES * 8


def _state(actor, camera):
    return ([(f.frame, f.bone, tuple(f.image), f.weight, f.source) for f in actor.vas.features], camera.data.lens)


@pytest.mark.parametrize("fmt, damage, message", [
    ("coco", lambda p: p.write_text(json.dumps(json.loads(p.read_text())[:4] + [{"image_id": 2, "keypoints": [1.0] * 50}])),
     "detection 5 (image_id 2): 'keypoints' must be a list of 51 numbers, got 50"),
    ("body_25", lambda p: (p / "walk_000000000003_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [0.0] * 74}]})),
     "OpenPose file 'walk_000000000003_keypoints.json', people[0]: 'pose_keypoints_2d' must hold 75 numbers (BODY_25) or 54"),
    ("trc", lambda p: p.write_text(p.read_text().replace("\n7\t", "\n7\tx\t", 1)),
     "TRC file 'walk_px.trc', line 13: has"),
    ("trc", lambda p: p.write_text(p.read_text().replace("960.0\t300.0\t0.0", "960.0\t300.0\t0.5", 1)),
     "marker 'Hip' has Z = 0.5: this is a 3D marker file"),
])
def test_a_malformed_keypoint_file_is_refused_naming_the_entry_and_nothing_changes(walk, tmp_path, fmt, damage, message):
    bpy, scene, points, confidence = walk
    actor = scene.actor
    _direct_lines(bpy, scene, points, confidence)
    # A first import, so the refused one would have replaced its lines.
    write_coco(tmp_path / "first.json", points, confidence)
    assert bpy.ops.vas.import_keypoints(filepath=str(tmp_path / "first.json")) == {"FINISHED"}
    before = _state(actor, scene.camera)
    path = {"coco": lambda: write_coco(tmp_path / "walk.json", points, confidence),
            "body_25": lambda: write_openpose(tmp_path / "body_25", points, confidence, "BODY_25"),
            "trc": lambda: write_trc(tmp_path / "walk_px.trc", points)}[fmt]()
    damage(path)
    with pytest.raises(RuntimeError, match="Nothing was imported") as refused:
        bpy.ops.vas.import_keypoints(filepath=str(path))
    assert message in str(refused.value)
    assert _state(actor, scene.camera) == before


def test_keypoints_off_the_clip_or_past_its_frames_are_refused(walk, tmp_path):
    bpy, scene, points, confidence = walk
    path = write_coco(tmp_path / "walk.json", points, confidence)
    with pytest.raises(RuntimeError, match="lands on scene frame 37, outside the clip's frames 1-12"):
        bpy.ops.vas.import_keypoints(filepath=str(path), first_frame=37)
    far = {name: xy * 10.0 for name, xy in points.items()}
    write_coco(path, far, confidence)
    with pytest.raises(RuntimeError, match="far outside the 1920x1080 clip"):
        bpy.ops.vas.import_keypoints(filepath=str(path))
    assert len(scene.actor.vas.features) == 0


def test_keypoints_land_on_any_humanoid_by_body_role_left_on_left(blender, movie_file, tmp_path):
    """The Sample Walker's names are not CMU's: the left shoulder-elbow line goes to its left upper
    arm, found by the body-role recogniser, whatever the bones are called."""
    bpy = blender
    walker = installed("sample_rig").build_walker(bpy.context)
    bpy.context.view_layer.objects.active = walker
    assert bpy.ops.vas.load_video(filepath=str(movie_file)) == {"FINISHED"}
    roles = installed("body").recognised(walker, installed("rig").skeleton(walker))
    bone = {(r, s): n for n, r, s in zip(roles.names, roles.role, roles.side)}
    names = installed("keypoints").COCO_17
    points = {n: np.array([[40.0 + 10 * i, 30.0 + 7 * i]]) for i, n in enumerate(names)}
    confidence = {n: np.array([0.8]) for n in names}
    path = tmp_path / "one.json"
    path.write_text(json.dumps([{"image_id": 0, "keypoints": _flat(names, points, confidence, 0)}]))
    count, note = installed("ops_keypoints").import_keypoints(walker, str(path))
    lines = {f.bone: installed("feature_store").image_px(f, tuple(walker.vas.clip.size)) for f in walker.vas.features}
    assert count == 8 and set(lines) == {bone[r, s] for r in ("upper_arm", "forearm", "thigh", "shin") for s in "LR"}, note
    np.testing.assert_allclose(lines[bone["upper_arm", "L"]], [points["LShoulder"][0], points["LElbow"][0]], atol=1e-3)
    np.testing.assert_allclose(lines[bone["shin", "R"]], [points["RKnee"][0], points["RAnkle"][0]], atol=1e-3)


def test_a_rig_that_is_not_a_humanoid_is_told_so(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    path = tmp_path / "one.json"
    path.write_text(json.dumps([{"image_id": 0, "keypoints": [100.0, 100.0, 1.0] * 17}]))
    with pytest.raises(RuntimeError, match="Keypoints need a humanoid rig: armature 'Rig' is not one"):
        bpy.ops.vas.import_keypoints(filepath=str(path))
    assert len(rig.vas.features) == 0


def test_the_command_line_imports_keypoints(walk, tmp_path):
    bpy, scene, points, confidence = walk
    scene_path, out = tmp_path / "walk.blend", tmp_path / "lined.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene_path))
    path = write_trc(tmp_path / "walk_px.trc", points)
    run = subprocess.run([sys.executable, "-m", "video_animation_studio", "features", "import-keypoints", str(scene_path),
                          "--armature", "Actor", "--file", str(path), "--output", str(out)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr
    assert f"features: imported {8 * FRAMES} joint lines (TRC, {FRAMES} frames;" in run.stdout
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert len(bpy.data.objects["Actor"].vas.features) == 8 * FRAMES
