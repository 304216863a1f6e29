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
