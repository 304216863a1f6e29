"""The fault matrix of issue 25: one test per cause of lost data or a silently wrong result, through
the command line (``python -m video_animation_studio``, on the Blender line of this venv). Each
checks the exit status, the message, that every input is as it was (md5), and that every output
reopens."""
import hashlib
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from scene_helpers import add_video_rig, filmed_features, installed

FILMED = [1, 2, 3]


def _walk(frame):
    return {"Hips": (0.0, 0.0, 0.3 + 0.1 * frame), "Shin.L": (-0.3, 0.0, 0.0)}


def _command(*args):
    return [sys.executable, "-m", "video_animation_studio", *(str(a) for a in args)]


def _cli(*args, cwd):
    return subprocess.run(_command(*args), capture_output=True, text=True, cwd=cwd, timeout=300)


def _md5(path):
    return hashlib.md5(open(path, "rb").read()).hexdigest()


def _reopens(bpy, path):
    """The .blend at ``path`` opens in Blender and holds the rig with its features."""
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return "Rig" in bpy.data.objects and len(bpy.data.objects["Rig"].vas.features) > 0


@pytest.fixture
def scene(blender, movie_file, tmp_path):
    """A saved scene with the video, a rig, its camera and lines on frames 1-3; the lines as JSON."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, FILMED, _walk)
    features = tmp_path / "features.json"
    assert bpy.ops.vas.export_features(filepath=str(features)) == {"FINISHED"}
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path, features


def _small_disk(tmp_path, size):
    mount = tmp_path / "small"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mount)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root): the full-disk case is not run")
    return mount


def _fill(folder):
    filler = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:  # unbuffered, to the last block
            os.write(filler, b"\0" * 1024)
    except OSError:
        pass
    finally:
        os.close(filler)


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB file system of its own (a .blend of the test scene is 0.1-0.5 MB), unmounted after."""
    mount = _small_disk(tmp_path, "2m")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


def test_a_save_on_a_full_disk_leaves_the_previous_scene_whole(blender, scene, small_disk, tmp_path):
    """Blender 5.2 said 'Saved as' and exited 0 with a truncated .blend ('Missing DNA block'); 4.5
    refused. Now the save goes to a temporary file beside the output, whose block structure is
    checked before it replaces the output: the previous .blend is untouched, exit 1, and nothing
    half-written is left beside it."""
    path, features = scene
    target = small_disk / "out.blend"
    shutil.copyfile(path, target)
    inputs = {p: _md5(p) for p in (path, features, target)}
    _fill(small_disk)
    result = _cli("features", "import", path, "--armature", "Rig", "--file", features, "--output", target, cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert "Cannot write the scene" in result.stderr and "the file already there is unchanged" in result.stderr, result.stderr
    assert {p: _md5(p) for p in inputs} == inputs
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler", "out.blend"]
    os.remove(small_disk / "filler")
    assert _reopens(blender, target)


def test_a_render_on_a_full_disk_leaves_the_previous_video_whole(scene, small_disk, tmp_path):
    """The video was made in the system's temporary folder and moved over the output, which on
    another file system is a copy that a full disk cut short. Now it is written beside the output,
    its frames counted, then renamed: the previous video stays whole and the error says so."""
    path, features = scene
    video = small_disk / "out.mp4"
    video.write_bytes(b"the video the user already had")
    _fill(small_disk)
    result = _cli("render", path, "--frames", "1-3", "--output", video, "--engine", "cycles", "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert "Cannot write the video" in result.stderr and "unchanged" in result.stderr, result.stderr
    assert video.read_bytes() == b"the video the user already had"
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler", "out.mp4"]


def test_a_render_onto_another_file_system_is_whole_and_counted(scene, small_disk, tmp_path):
    import cv2

    path, _ = scene
    video = small_disk / "out.mp4"
    result = _cli("render", path, "--frames", "1-3", "--output", video, "--engine", "cycles", "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    capture = cv2.VideoCapture(str(video))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    assert sorted(p.name for p in small_disk.iterdir()) == ["out.mp4"]


def test_two_commands_saving_the_same_output_never_lose_it(blender, scene, tmp_path):
    """Both saves went through one 'OUT.blend@': one said 'Cannot change old file', the other exited
    0, and OUT.blend was gone with OUT.blend1 corrupt (14 of 16 overlapping runs on 5.2). Now each
    save has its own temporary name and the output's lock: run ten times, both succeed, and the
    output is whole every time."""
    path, features = scene
    inputs = {p: _md5(p) for p in (path, features)}
    target = tmp_path / "out.blend"
    check = installed("files").check_blend
    for _ in range(10):
        runs = [subprocess.Popen(_command("features", "import", path, "--armature", "Rig", "--file", features, "--output", target),
                                 stderr=subprocess.PIPE, text=True, cwd=tmp_path) for _ in range(2)]
        for run in runs:
            stderr = run.communicate(timeout=300)[1]
            assert run.returncode == 0 and "Traceback" not in stderr, stderr
        check(str(target))
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(("out", ".out"))) == ["out.blend"]
    assert {p: _md5(p) for p in inputs} == inputs
    assert _reopens(blender, target)


def test_a_save_waits_for_the_command_writing_the_same_output(scene, tmp_path):
    """The lock itself: while another holds the output's lock, a command does not write it; it
    writes once the lock is released."""
    path, features = scene
    target = tmp_path / "out.blend"
    files = installed("files")
    with files.output_lock(str(target)):
        run = subprocess.Popen(_command("features", "import", path, "--armature", "Rig", "--file", features, "--output", target),
                               stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        time.sleep(8.0)  # long enough for the command to open the scene and reach its save
        assert run.poll() is None and not target.exists()
    assert run.wait(timeout=300) == 0, run.stderr.read()
    files.check_blend(str(target))


def test_a_command_refuses_an_output_another_holds_for_too_long(blender, tmp_path):
    files = installed("files")
    target = tmp_path / "out.json"
    with files.output_lock(str(target)):
        with pytest.raises(installed("errors").UserError, match="Another command has been writing .* for over 0.2 s"):
            with files.output_lock(str(target), wait_s=0.2):
                pass
    files.write_text(str(target), "{}")
    assert target.read_text() == "{}" and sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_a_cut_blend_is_told_from_a_whole_one(blender, tmp_path):
    """``files.check_blend`` on Blender's own saves, compressed and not, and the same cut short."""
    bpy = blender
    files = installed("files")
    for compress in (False, True):
        whole = tmp_path / f"whole-{compress}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(whole), compress=compress, copy=True)
        files.check_blend(str(whole))
        data = whole.read_bytes()
        for cut in (len(data) - 1, len(data) // 2, 64):
            (tmp_path / "cut.blend").write_bytes(data[:cut])
            with pytest.raises(OSError, match="cut short"):
                files.check_blend(str(tmp_path / "cut.blend"))


SOLVE = ("solve", "{scene}", "--armature", "Rig", "--camera", "Camera", "--frames", "1-3")
# (command line, the message's two roles): each of the first five wrote over the scene's own video
# and exited 0.
OVERWRITES = {
    "solve --output the movie": ((*SOLVE, "--output", "{movie}"), "--output", "is also the movie of clip"),
    "solve --report the movie": ((*SOLVE, "--output", "{new}", "--report", "{movie}"), "--report", "is also the movie of clip"),
    "track --output the movie": (("track", "{scene}", "--armature", "Rig", "--frames", "1-3", "--output", "{movie}"),
                                 "--output", "is also the movie of clip"),
    "features export --file the movie": (("features", "export", "{scene}", "--armature", "Rig", "--file", "{movie}"),
                                         "--file", "is also the movie of clip"),
    "features import --output the movie": (("features", "import", "{scene}", "--armature", "Rig", "--file", "{features}",
                                            "--output", "{movie}"), "--output", "is also the movie of clip"),
    "features import --output the feature file": (("features", "import", "{scene}", "--armature", "Rig", "--file", "{features}",
                                                   "--output", "{features}"), "--output", "is also the --file"),
    "solve --report the --features file": ((*SOLVE, "--features", "{features}", "--output", "{new}", "--report", "{features}"),
                                           "--report", "is also the --features file"),
    "solve --report the --output": ((*SOLVE, "--output", "{new}", "--report", "{new}"), "--report", "is also the --output"),
    "solve --output a hard link to the scene": ((*SOLVE, "--output", "{link}"), "--output", "is also the input scene"),
    "render --output the scene": (("render", "{scene}", "--frames", "1-2", "--output", "{scene}"), "--output",
                                  "is also the input scene"),
}


@pytest.mark.parametrize("case", sorted(OVERWRITES))
def test_no_output_may_be_an_input_or_another_output(scene, movie_file, tmp_path, case):
    path, features = scene
    link = tmp_path / "link.blend"
    os.link(path, link)
    args, role, message = OVERWRITES[case]
    names = dict(scene=path, movie=movie_file, features=features, new=tmp_path / "new.blend", link=link)
    inputs = {p: _md5(p) for p in (path, movie_file, features)}
    before = sorted(os.listdir(tmp_path))
    result = _cli(*(a.format(**names) for a in args), cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert f"{role} '" in result.stderr and message in result.stderr and "which writing it would destroy" in result.stderr, result.stderr
    assert {p: _md5(p) for p in inputs} == inputs and sorted(os.listdir(tmp_path)) == before


def test_export_operator_refuses_the_clips_movie(blender, movie_file):
    bpy = blender
    add_video_rig(bpy, movie_file)
    before = _md5(movie_file)
    with pytest.raises(RuntimeError, match="is also the movie of clip"):
        bpy.ops.vas.export_features(filepath=str(movie_file))
    assert _md5(movie_file) == before


def test_the_demo_refuses_a_folder_of_other_files(tmp_path):
    """The demo wrote its five files into any folder given, over what was there."""
    folder = tmp_path / "shots"
    folder.mkdir()
    (folder / "input.mp4").write_bytes(b"the user's own video")
    result = _cli("demo", "--output", folder, "--frames", "24", cwd=tmp_path)
    assert result.returncode == 1 and "holds files that are not an earlier demo's (input.mp4)" in result.stderr, result.stderr
    assert (folder / "input.mp4").read_bytes() == b"the user's own video" and os.listdir(folder) == ["input.mp4"]


MOVING_FRAMES = range(1, 9)


def _key(obj, frame, **values):
    for name, value in values.items():
        setattr(obj, name, value)
        obj.keyframe_insert(name, frame=frame)


def _moved_solve_error_px(bpy, rig, truth):
    """Solve the filmed frames with the operator; the largest distance in pixels, over every frame,
    bone and end, between the keyed rig reprojected in Blender and the lines it was filmed into."""
    from scene_helpers import projected_bones

    assert bpy.ops.vas.solve(frame_start=MOVING_FRAMES[0], frame_end=MOVING_FRAMES[-1]) == {"FINISHED"}
    return max(float(np.linalg.norm(projected_bones(bpy, rig, frame)[bone] - ends, axis=-1).max())
               for frame, bones in truth.items() for bone, ends in bones.items())


def test_a_rig_parented_to_a_moving_empty_is_solved_on_every_frame(blender, movie_file):
    """The solve used the parent's matrix of the current frame for every frame: the report said
    about 1 px while the rig drifted 139 px off the lines by frame 72. Now camera-from-armature is
    evaluated on each frame with lines."""
    from scene_helpers import swinging_walk

    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    dolly = bpy.data.objects.new("Dolly", None)
    bpy.context.scene.collection.objects.link(dolly)
    rig.parent = dolly
    _key(dolly, 1, location=(0.0, 0.0, 0.0), rotation_euler=(0.0, 0.0, 0.0))
    _key(dolly, 8, location=(1.2, 0.6, 0.1), rotation_euler=(0.0, 0.0, 0.6))
    truth = filmed_features(bpy, rig, MOVING_FRAMES, swinging_walk, moving=True)
    bpy.context.scene.frame_set(1)
    error = _moved_solve_error_px(bpy, rig, truth)
    print(f"rig on a moving parent: {error:.3f} px at most off the lines")
    assert error < 1.5


def test_an_animated_camera_and_lens_are_solved_on_every_frame(blender, movie_file):
    """An animated camera (Blender's own camera solve of a handheld shot is one) was 7-72 px off
    while the residual said 1 px. Its position, rotation and lens are now read on each frame."""
    from scene_helpers import swinging_walk

    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    camera = rig.vas.camera
    start, turn = tuple(camera.location), tuple(camera.rotation_euler)
    _key(camera, 1, location=start, rotation_euler=turn)
    _key(camera, 8, location=(start[0] - 1.0, start[1] + 1.5, start[2] - 0.5), rotation_euler=(turn[0], turn[1], turn[2] + 0.25))
    _key(camera.data, 1, lens=50.0)
    _key(camera.data, 8, lens=38.0)
    truth = filmed_features(bpy, rig, MOVING_FRAMES, swinging_walk, moving=True)
    bpy.context.scene.frame_set(4)
    error = _moved_solve_error_px(bpy, rig, truth)
    print(f"animated camera and lens: {error:.3f} px at most off the lines")
    assert error < 1.5


def test_bone_constraints_that_override_the_keys_are_named_before_solving(scene, tmp_path):
    """A Copy Rotation on a solved bone: the keyed residual said 1 px while the rig did not follow;
    the solve now names the constraint, before solving."""
    import bpy

    path, features = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = bpy.data.objects["Rig"]
    constraint = rig.pose.bones["Shin.L"].constraints.new('COPY_ROTATION')
    constraint.target = rig.vas.camera
    rig.pose.bones["Spine"].constraints.new('DAMPED_TRACK').influence = 0.0  # no influence: not named
    constrained = tmp_path / "constrained.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(constrained))
    result = _cli("solve", constrained, "--armature", "Rig", "--camera", "Camera", "--frames", "1-3", "--output",
                  tmp_path / "out.blend", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    warning = "solve: warning: bone constraints override the solve's keys ('Copy Rotation' (Copy Rotation) on 'Shin.L')"
    assert warning in result.stderr and "Spine" not in result.stderr.split("warning:")[1].split("\n")[0], result.stderr
    assert result.stderr.index(warning) < result.stderr.index("solve: 3/3 frames"), result.stderr


def _feature_file(**changes):
    import json

    data = {"format": "video_animation_studio.features", "version": 1, "image_size": [320, 240],
            "features": [{"frame": 1, "bone": "Shin.L", "kind": "line", "image": [[100, 100], [110, 150]]}]}
    data.update({k: v for k, v in changes.items() if k != "feature"})
    data["features"][0].update(changes.get("feature", {}))
    return json.dumps(data)


NUMBERS = {
    "focal length too large for single precision": (dict(camera={"focal_px": 1e39}), "Feature file camera: 'focal_px' 1e+39 is not"),
    "focal length of a thousandth of a pixel": (dict(camera={"focal_px": 1e-3}), "Feature file camera: 'focal_px' 0.001 is not"),
    "weight beyond single precision": (dict(feature={"weight": 1e39}), "Feature 1 (frame 1, bone 'Shin.L'): 'weight' must be from 0"),
    "image size beyond Blender's": (dict(image_size=[10**6, 240]), "'image_size' must be two whole numbers of pixels from 1 to 65536"),
    "image far off": (dict(feature={"image": [[1e38, 100], [110, 150]]}), "Feature 1 (frame 1, bone 'Shin.L'): 'image' x = 1e+38 px"),
}


@pytest.mark.parametrize("case", sorted(NUMBERS))
def test_numbers_that_single_precision_or_the_scene_cannot_hold_are_refused_naming_the_entry(blender, case):
    changes, message = NUMBERS[case]
    features_io, errors = installed("features_io"), installed("errors")
    with pytest.raises(errors.UserError) as refused:
        features_io.parse(_feature_file(**changes), ["Shin.L"], (1, 48))
    assert message in str(refused.value) and "Nothing was imported" in str(refused.value), str(refused.value)


def test_a_huge_array_is_refused_in_a_short_message(scene, tmp_path):
    """A 5-million-number array where a point belongs gave a 44 MB error message."""
    path, features = scene
    huge = tmp_path / "huge.json"
    huge.write_text(_feature_file(feature={"image": [[float(i), 1.0] for i in range(2_500_000)]}))
    inputs = {p: _md5(p) for p in (path, huge)}
    result = _cli("features", "import", path, "--armature", "Rig", "--file", huge, "--output", tmp_path / "out.blend", cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr[:2000]
    assert "'image' must be a list of 2 points of 2 numbers, got [[0.0, 1.0], [1.0, 1.0]" in result.stderr
    assert "2500000 items" in result.stderr and len(result.stderr) < 600, result.stderr[:2000]
    assert {p: _md5(p) for p in inputs} == inputs and not (tmp_path / "out.blend").exists()


def test_a_lens_blender_would_clamp_is_refused(blender, movie_file, tmp_path):
    """focal_px 4 on a 320 px image wants a 0.45 mm lens on the default 36 mm sensor; Blender clamps
    the lens to 1 mm, and the lines would no longer fit the camera the file describes."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    lens = rig.vas.camera.data.lens
    with pytest.raises(installed("errors").UserError, match="needs focal length 0.45 on camera .*outside Blender's 1 to"):
        installed("ops_features").import_features(bpy.context, rig, _feature_file(camera={"focal_px": 4.0}))
    assert rig.vas.camera.data.lens == lens and len(rig.vas.features) == 0


def test_with_a_clip_frame_offset_the_exported_file_imports_again(blender, movie_file, tmp_path):
    """A clip with frame_offset 3 shows its 48 frames on scene frames -2 to 45 (the tracker reads
    them there); the import's range check ignored the offset and refused the extension's own
    export of lines on those frames."""
    from scene_helpers import add_feature

    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    rig.vas.clip.frame_offset = 3
    assert installed("coords").clip_frame_range(rig.vas.clip) == (-2, 45)
    for frame in (-2, 45):
        add_feature(rig, frame, "Shin.L", (0.3, 0.4, 0.35, 0.6))
    exported = tmp_path / "lines.json"
    assert bpy.ops.vas.export_features(filepath=str(exported)) == {"FINISHED"}
    rig.vas.features.clear()
    assert bpy.ops.vas.import_features(filepath=str(exported)) == {"FINISHED"}
    assert sorted(f.frame for f in rig.vas.features) == [-2, 45]


def test_the_solves_own_keys_do_not_make_the_rig_move(blender, movie_file):
    """After a solve the rig plays the solve's strip on top of an NLA track: that alone (bone keys
    and the residual) is no motion of the object, so a re-solve keeps the one camera-from-armature;
    a key on the object's own location is motion, pushed under the solve or not."""
    from scene_helpers import swinging_walk

    bpy = blender
    ops_solve = installed("ops_solve")
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, MOVING_FRAMES, swinging_walk)
    assert not ops_solve._moves(rig, own_transform_only=True)
    assert bpy.ops.vas.solve(frame_start=MOVING_FRAMES[0], frame_end=MOVING_FRAMES[-1]) == {"FINISHED"}
    assert rig.animation_data.nla_tracks, "the solve plays in its own NLA strip"
    assert not ops_solve._moves(rig, own_transform_only=True)
    _key(rig, 1, location=(0.0, 0.0, 0.0))
    _key(rig, 8, location=(0.5, 0.0, 0.0))
    assert ops_solve._moves(rig, own_transform_only=True)


def test_an_ik_below_the_lined_bones_is_named_with_the_bones_its_chain_moves(scene):
    """An IK on a bone without lines moves the lined bones of its chain: named with them; one
    whose chain stops below them is not."""
    import bpy

    path, _ = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = bpy.data.objects["Rig"]
    ops_solve = installed("ops_solve")
    ik = rig.pose.bones["Shin.L"].constraints.new('IK')
    ik.target, ik.chain_count = rig.vas.camera, 1  # the shin alone
    assert ops_solve.overriding_constraints(rig, {"Thigh.L", "Hips"}) == ""
    ik.chain_count = 2  # shin and thigh
    warning = ops_solve.overriding_constraints(rig, {"Thigh.L", "Hips"})
    assert "'IK' (Ik) on 'Shin.L' moving 'Thigh.L')" in warning, warning
    ik.chain_count = 0  # up to the root
    assert "on 'Shin.L' moving 'Thigh.L', 'Hips'" in ops_solve.overriding_constraints(rig, {"Thigh.L", "Hips"})
