"""The solve, features and render commands end to end on a prepared scene, through ``python -m video_animation_studio``.

The subprocess runs the editable checkout (``video_animation_studio``), not the installed zip: the
command line's door is the package on the Python path.
"""
import json
import subprocess
import sys

import pytest

from scene_helpers import add_video_rig, filmed_features, installed, walk_with_a_cut

FILMED = [1, 2, 3, 6]


def _walk(frame):
    return {"Hips": (0.0, 0.0, 0.3 + 0.1 * frame), "Shin.L": (-0.3, 0.0, 0.0)}


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "video_animation_studio", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture
def scene(blender, movie_file, tmp_path):
    """A saved scene: the video, a rig and its camera, features on frames 1-3 and 6; and the features as JSON."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, FILMED, _walk)
    features = tmp_path / "features.json"
    assert bpy.ops.vas.export_features(filepath=str(features)) == {"FINISHED"}
    rig.vas.features.clear()
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path, features


def test_solve_command_keys_saves_and_reports(scene, tmp_path):
    path, features = scene
    out, report = tmp_path / "solved.blend", tmp_path / "report.json"
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                  "--frames", "1-6", "--output", str(out), "--report", str(report), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "solve: 6/6 frames" in result.stderr
    # stdout is the summary alone: Blender's report of the saved copy ('Info: Saved copy as
    # ".solved.blend.<pid>-<hex>.part.blend"', the temporary name) goes to its log.
    assert result.stdout.splitlines() and all(line.startswith("solve: ") for line in result.stdout.splitlines()), result.stdout
    assert "Info:" not in result.stdout + result.stderr and ".part.blend" not in result.stdout + result.stderr, result.stdout
    # Smooth Motion (on by default) reports its pass after the frames.
    assert result.stderr.index("solve: 6/6 frames") < result.stderr.index("solve: smoothing 100%"), result.stderr
    data = json.loads(report.read_text())
    assert data["keyed"] == FILMED and data["no_features"] == [4, 5]
    # No frame lost track here (``test_the_report_lists_the_frames_where_the_solve_lost_track``).
    assert data["recovered"] == [] and not any(f["recovered"] for f in data["frames"])
    frames = {f["frame"]: f for f in data["frames"]}
    assert frames[4]["status"] == "no_features" and frames[4]["rms_px"] is None
    assert frames[2]["rms_px"] < 0.5 and frames[2]["bones"]["Shin.L"] in ("solved", "ambiguous")
    # Each line's residual, by its number in the feature file the solve imported.
    listed = json.loads(features.read_text())["features"]
    assert sorted(map(int, frames[2]["features"])) == [i for i, f in enumerate(listed) if f["frame"] == 2]
    assert max(frames[2]["features"].values()) < 1.0 and frames[4]["features"] == {}

    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = bpy.data.objects["Rig"]
    assert len(rig.vas.features) == 5 * len(FILMED)
    assert installed("keying").solve_strip(rig) is not None, "the solve keyed its own action"
    assert rig.vas.use_smoothing, "without --smooth the scene's own setting is kept"


def test_the_command_lines_progress_runs_through_both_passes_with_the_second_in_another_process(blender, movie_file, tmp_path):
    """36 frames solved both ways (the second pass in another process from 30 frames): the progress
    lines say the frames from the first, then 'again from the last frame' and its frames, once each
    and in that order, as when both passes ran here."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, range(1, 37), lambda frame: _walk(0.3 * frame))
    bpy.context.scene.frame_end = 36
    path = tmp_path / "long.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    result = _cli("solve", str(path), "--smooth", "off", "--output", str(tmp_path / "solved.blend"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("solve: ")]
    ends = [i for i, line in enumerate(lines) if line == "solve: 36/36 frames"]
    again = lines.index("solve: again from the last frame")
    assert len(ends) == 2 and ends[0] < again < ends[1], lines
    assert "RuntimeWarning" not in result.stderr, result.stderr


def test_the_report_lists_the_frames_where_the_solve_lost_track(blender, movie_file, tmp_path):
    """A cut before frame 5 (the body turned 1.2 rad further): the solve loses track there and finds
    the body again from the lines; the summary and the report say which frame, for a pipeline to check."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)

    filmed_features(bpy, rig, range(1, 9), walk_with_a_cut)
    path, out, report = tmp_path / "cut.blend", tmp_path / "solved.blend", tmp_path / "report.json"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    # Solved from the first frame only: from the last, the same cut is met between frames 5 and 4.
    # With the Depth Pull the solve follows this cut without losing track: off, for the report's test.
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--frames", "1-8", "--smooth", "off",
                  "--both-ways", "off", "--depth-pull", "off", "--output", str(out), "--report", str(report), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "lost track and found it again on frames 5 (check the pose there)" in result.stdout, result.stdout
    data = json.loads(report.read_text())
    assert data["recovered"] == [5] and [f["frame"] for f in data["frames"] if f["recovered"]] == [5]
    assert "recovered without the prior" in data["frames"][4]["message"]


def test_solve_command_keeps_the_scenes_smoothing_setting(scene, tmp_path):
    import bpy

    path, features = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.data.objects["Rig"].vas.use_smoothing = False
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    out = tmp_path / "solved.blend"
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                  "--frames", "1-3", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert not bpy.data.objects["Rig"].vas.use_smoothing


def test_solve_command_turns_smoothing_off_and_saves_the_choice(scene, tmp_path):
    path, features = scene
    out = tmp_path / "solved.blend"
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                  "--frames", "1-3", "--smooth", "off", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert not bpy.data.objects["Rig"].vas.use_smoothing


def test_solve_command_sets_restarts_and_saves_the_choice(scene, tmp_path):
    path, features = scene
    out = tmp_path / "solved.blend"
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                  "--frames", "1-3", "--restarts", "2", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    # These lines fit on every frame, so the first pass never loses track and no restart runs:
    # one pass over the frames, then the smoothing pass; from a cold start (Solve Both Ways, the
    # default), all of it again from the last frame.
    lines = [line for line in result.stderr.splitlines() if line.startswith(("solve: 3/3 frames", "solve: smoothing 100%", "solve: again"))]
    assert lines == ["solve: 3/3 frames (pass 1 of up to 2)", "solve: smoothing 100%", "solve: again from the last frame",
                     "solve: 3/3 frames (pass 1 of up to 2)", "solve: smoothing 100%"], result.stderr
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert bpy.data.objects["Rig"].vas.solve_restarts == 2


def test_solve_progress_names_each_pass_and_follows_a_shrinking_total(installed_extension, capsys):
    """The command's progress lines, driven as the solver calls them: 4 frames, up to 2 passes and
    the smoothing pass. When the first pass lost track both passes run (total 12); when it did not,
    the total shrinks to 8 after it and the smoothing follows."""
    progress_for = installed("commands.solve")._progress
    seconds = iter(range(1000))  # a second between calls: every line is due
    both = progress_for(4, 2, True, clock=lambda: next(seconds))
    for done in list(range(1, 9)) + [8, 9, 10, 12]:
        both(done, 12)
    one = progress_for(4, 2, True, clock=lambda: next(seconds))
    for done, total in [(1, 12), (2, 12), (3, 12), (4, 12), (4, 8), (6, 8), (8, 8)]:
        one(done, total)
    lines = capsys.readouterr().err.splitlines()
    frames = [f"solve: {k}/4 frames (pass {p} of up to 2)" for p in (1, 2) for k in range(1, 5)]
    assert lines == [*frames, "solve: smoothing 25%", "solve: smoothing 50%", "solve: smoothing 100%",
                     *frames[:4], "solve: smoothing 50%", "solve: smoothing 100%"], lines


def test_solve_progress_says_at_most_a_line_a_second(installed_extension, capsys):
    """--frames 1-1000000 printed 79,450 progress lines. Now a line is printed at most once a second
    (besides each pass's end): 10,000 frames in 10 s of the clock and their smoothing in 10 more give ten
    lines and four."""
    ticks = iter(range(100_000))
    progress = installed("commands.solve")._progress(10_000, 1, True, clock=lambda: next(ticks) / 1000.0)
    for done in range(1, 20_001):
        progress(done, 20_000)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 14 and lines[-1] == "solve: smoothing 100%" and "solve: 10000/10000 frames" in lines, lines


@pytest.mark.parametrize("value", ["0", "10", "two"])
def test_solve_command_refuses_a_restart_count_outside_one_to_nine(scene, tmp_path, value):
    path, _ = scene
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--frames", "1-3", "--restarts", value,
                  "--output", str(tmp_path / "solved.blend"), cwd=tmp_path)
    assert result.returncode == 2
    assert "restarts must be a whole number from 1 to 9" in result.stderr
    assert not (tmp_path / "solved.blend").exists()


def test_the_command_line_accepts_the_restarts_settings_range(blender):
    """--restarts takes what the panel's Restarts field takes, no more and no less."""
    cli = installed("cli")
    restarts = type(blender.data.objects.new("Rig", blender.data.armatures.new("Rig")).vas).bl_rna.properties["solve_restarts"]
    assert (restarts.hard_min, restarts.hard_max) == cli.RESTARTS == (1, 9)
    assert [cli.restart_count(str(n)) for n in cli.RESTARTS] == list(cli.RESTARTS)


@pytest.mark.parametrize("args, message", [
    (("--armature", "Nobody", "--camera", "Camera"), "no armature object 'Nobody'"),
    (("--armature", "Rig", "--camera", "Rig"), "no camera object 'Rig'"),
])
def test_solve_command_errors_exit_1(scene, tmp_path, args, message):
    path, _ = scene
    result = _cli("solve", str(path), *args, "--frames", "1-3", "--output", str(tmp_path / "o.blend"), cwd=tmp_path)
    assert result.returncode == 1
    assert message in result.stderr
    assert not (tmp_path / "o.blend").exists()


def test_features_import_then_export_round_trip(scene, tmp_path):
    path, features = scene
    imported = tmp_path / "imported.blend"
    result = _cli("features", "import", str(path), "--armature", "Rig", "--file", str(features), "--output", str(imported), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    again = tmp_path / "again.json"
    result = _cli("features", "export", str(imported), "--armature", "Rig", "--file", str(again), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert json.loads(again.read_text())["features"] == json.loads(features.read_text())["features"]


def test_features_import_replaces_the_files_frames_and_bones_unless_appended(scene, tmp_path):
    path, features = scene
    once, twice, appended = (tmp_path / f"{name}.blend" for name in ("once", "twice", "appended"))

    def imported(scene_file, output, *flags):
        result = _cli("features", "import", str(scene_file), "--armature", "Rig", "--file", str(features), "--output", str(output),
                      *flags, cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        return result.stdout

    lines = len(json.loads(features.read_text())["features"])
    imported(path, once)
    note = imported(once, twice)
    assert f"{lines} features on the file's frames and bones were replaced" in note
    imported(twice, appended, "--append")
    again = tmp_path / "again.json"
    for output, count in ((twice, lines), (appended, 2 * lines)):
        assert _cli("features", "export", str(output), "--armature", "Rig", "--file", str(again), cwd=tmp_path).returncode == 0
        assert len(json.loads(again.read_text())["features"]) == count


def _digest(path):
    import hashlib

    return hashlib.md5(path.read_bytes()).hexdigest()


SOLVE = ("solve", "--armature", "Rig", "--camera", "Camera", "--frames", "1-3")


@pytest.mark.parametrize("case", ["output is the scene", "output is a folder", "report is the scene", "features are not text",
                                  "export over the scene", "render over the movie", "odd render size"])
def test_commands_refuse_to_destroy_what_the_user_has(scene, tmp_path, movie_file, case):
    """From a review of the command line: each of these overwrote the user's scene, feature file or
    video (exit 0), or ended in a Python traceback. Now each is an error naming the problem (exit
    1), before any work, and every file is as it was."""
    path, features = scene
    folder = tmp_path / "out"
    folder.mkdir()
    args, message = {
        "output is the scene": ((*SOLVE[:1], str(path), *SOLVE[1:], "--output", str(path)), "is also the input scene"),
        "output is a folder": ((*SOLVE[:1], str(path), *SOLVE[1:], "--output", str(folder)), "is a folder"),
        "report is the scene": ((*SOLVE[:1], str(path), *SOLVE[1:], "--output", str(tmp_path / "solved.blend"), "--report", str(path)),
                                "is also the input scene"),
        "features are not text": ((*SOLVE[:1], str(path), *SOLVE[1:], "--features", str(path), "--output", str(tmp_path / "solved.blend")),
                                  "is not UTF-8 text"),
        "export over the scene": (("features", "export", str(path), "--armature", "Rig", "--file", str(path)), "is also the input scene"),
        "render over the movie": (("render", str(path), "--frames", "1-2", "--output", str(movie_file)), "is also the movie of clip"),
        "odd render size": (("render", str(path), "--frames", "1-2", "--output", str(tmp_path / "odd.mp4"), "--size", "65x48"),
                            "needs an even width and height"),
    }[case]
    before = {p: _digest(p) for p in (path, features, movie_file)}
    result = _cli(*args, cwd=tmp_path)
    assert result.returncode == 1 and message in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert {p: _digest(p) for p in before} == before
    assert not (tmp_path / "solved.blend").exists() and not (tmp_path / "odd.mp4").exists() and list(folder.iterdir()) == []


def test_a_render_stopped_with_ctrl_c_leaves_the_video_that_was_there(scene, tmp_path):
    """Ctrl-C during a render printed a KeyboardInterrupt traceback and left a part-written video
    in place of the one that was there. The video is now written beside the frames and moved into
    place only when whole: the old one stays, and the command says it was interrupted (exit 130)."""
    import signal

    path, _ = scene
    video = tmp_path / "out.mp4"
    video.write_bytes(b"the video the user already had")
    process = subprocess.Popen([sys.executable, "-m", "video_animation_studio", "render", str(path), "--frames", "1-48",
                                "--output", str(video), "--engine", "cycles", "--size", "64x48"],
                               stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    for line in process.stderr:
        if line.startswith("render: frame 2 "):
            process.send_signal(signal.SIGINT)
            break
    rest = process.stderr.read()
    assert process.wait(timeout=300) == 130, rest
    assert "interrupted before it finished" in rest and "Traceback" not in rest, rest
    assert video.read_bytes() == b"the video the user already had"


def test_render_command_writes_a_video(scene, tmp_path):
    import cv2

    path, _ = scene
    video = tmp_path / "out.mp4"
    result = _cli("render", str(path), "--frames", "1-2", "--output", str(video), "--engine", "workbench", "--size", "64x48", "--overlay", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    capture = cv2.VideoCapture(str(video))
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    assert frames == 2 and int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)) == 64


def test_a_range_far_past_the_lines_is_cut_to_them_and_costs_nothing_more(scene, tmp_path):
    """--frames 1-100000000 on lines on frames 1-6: the work is the frames with lines (it ran 177 s
    and was killed at 24 GB before), said in one line; a range with no line at all is refused."""
    import time

    path, features = scene
    out, report = tmp_path / "solved.blend", tmp_path / "report.json"
    started = time.perf_counter()
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                  "--frames", "1-100000000", "--output", str(out), "--report", str(report), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert time.perf_counter() - started < 60.0
    assert "(frames 1-100000000 cut to 1-6, the frames with lines)" in result.stdout, result.stdout
    assert json.loads(report.read_text())["keyed"] == FILMED
    none = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                "--frames", "7-100000000", "--output", str(out), cwd=tmp_path)
    assert none.returncode == 1 and "No feature lines on frames 7-100000000" in none.stderr and "frames 1-6" in none.stderr, none.stderr


@pytest.fixture
def full_disk(tmp_path):
    """A 64 KiB file system, nearly full: a folder where a write runs out of space."""
    mount = tmp_path / "small"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root): the full-disk case is not run")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


def test_an_export_that_runs_out_of_space_leaves_the_previous_file_whole(blender, movie_file, full_disk, tmp_path):
    """features export over an existing feature file on a full disk: before, the file was
    truncated and then half-written; now it is untouched, nothing half-written stays beside it,
    and the error says so."""
    import hashlib
    import os

    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, range(1, 41), _walk)  # 200 lines: an export of some 30 KB
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    target = full_disk / "lines.json"
    target.write_text('{"previous": "feature file"}')
    before = hashlib.md5(target.read_bytes()).hexdigest()
    filler = os.open(full_disk / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:  # fill the disk, unbuffered
            os.write(filler, b"\0" * 1024)
    except OSError:
        pass
    finally:
        os.close(filler)
    result = _cli("features", "export", str(path), "--armature", "Rig", "--file", str(target), cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert "Cannot write the feature file" in result.stderr and "the file already there is unchanged" in result.stderr, result.stderr
    assert hashlib.md5(target.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler", "lines.json"]


def test_solve_defaults_to_the_armatures_camera_and_the_scenes_range(scene, tmp_path):
    """No --camera, --armature or --frames: the armature's Camera setting (not the scene camera, here
    another one), the scene's only armature and its frame range, cut to the frames with lines."""
    import bpy

    path, features = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    other = bpy.data.objects.new("Other Camera", bpy.data.cameras.new("Other Camera"))
    bpy.context.scene.collection.objects.link(other)
    bpy.context.scene.camera = other
    bpy.context.view_layer.objects.active = other
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    out, report = tmp_path / "solved.blend", tmp_path / "report.json"
    result = _cli("solve", str(path), "--features", str(features), "--output", str(out), "--report", str(report), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "solve: armature Rig, camera Camera, frames 1-48" in result.stdout, result.stdout
    assert json.loads(report.read_text())["keyed"] == FILMED


def test_solve_without_a_camera_anywhere_says_to_give_one(scene, tmp_path):
    import bpy

    path, features = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.data.objects["Rig"].vas.camera = None
    bpy.data.objects.remove(bpy.data.objects["Camera"])
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    result = _cli("solve", str(path), "--features", str(features), "--output", str(tmp_path / "o.blend"), cwd=tmp_path)
    assert result.returncode == 1 and "say which with --camera" in result.stderr, result.stderr


def test_an_armature_must_be_named_when_the_scene_has_two(scene, tmp_path):
    import bpy

    path, features = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.data.objects.new("Second", bpy.data.armatures.new("Second"))
    bpy.context.scene.collection.objects.link(bpy.data.objects["Second"])
    bpy.context.view_layer.objects.active = bpy.data.objects["Camera"]
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    result = _cli("features", "export", str(path), "--file", str(tmp_path / "f.json"), cwd=tmp_path)
    assert result.returncode == 1 and "--armature" in result.stderr and "Rig, Second" in result.stderr, result.stderr


@pytest.mark.parametrize("spelling", ["whole_body", "articulated", "per_bone", "scene"])
def test_the_mode_is_spelt_as_the_panel_names_it_and_the_old_spelling_still_works(spelling):
    cli = installed("cli")
    args = cli.build_parser().parse_args(["solve", "s.blend", "--output", "o.blend", "--mode", spelling])
    assert args.mode == {"whole_body": "articulated", "articulated": "articulated", "per_bone": "per_bone", "scene": "scene"}[spelling]
    assert cli.MODE_CHOICES["whole_body"] == "articulated"
    assert cli.main(["solve", "s.blend", "--output", "o.blend", "--mode", "wholebody"]) == 2


def test_the_solve_mode_comes_from_the_scene_unless_given(scene, tmp_path):
    import bpy

    path, features = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.data.objects["Rig"].vas.solve_mode = 'PER_BONE'
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    out = tmp_path / "solved.blend"
    result = _cli("solve", str(path), "--features", str(features), "--frames", "1-3", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    # The per-bone solve keys each bone on its own; the setting is the scene's and stays.
    assert bpy.data.objects["Rig"].vas.solve_mode == 'PER_BONE'
    whole = _cli("solve", str(path), "--features", str(features), "--frames", "1-3", "--mode", "whole_body",
                 "--output", str(tmp_path / "whole.blend"), "--report", str(tmp_path / "r.json"), cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr


def test_render_defaults_to_the_solved_frames_writes_h264_and_keeps_the_terminal_clean(scene, tmp_path):
    """No --frames: the frames the solve keyed (1-6 here), in an H.264 video through Blender's own
    FFmpeg; Blender's per-frame 'Saved:' lines and EGL warnings stay out of the terminal, and the
    summary is the one line on stdout."""
    path, features = scene
    solved = tmp_path / "solved.blend"
    assert _cli("solve", str(path), "--features", str(features), "--frames", "1-6", "--output", str(solved), cwd=tmp_path).returncode == 0
    video = tmp_path / "out.mp4"
    result = _cli("render", str(solved), "--output", str(video), "--size", "64x48", "--overlay", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [f"render: wrote {video}: frames 1-6, 64x48, H.264, workbench, over the footage of "
                                          "clip 'walk.mp4'"], result.stdout
    assert "render: frames 1-6 (the frames Rig's solve keyed), armature Rig" in result.stderr, result.stderr
    for noise in ("Saved:", "EGL", "Read blend", "Append frame"):
        assert noise not in result.stdout + result.stderr, noise
    rendering = installed("rendering")
    assert rendering.fourcc_of(str(video)) in (("h264", 6), ("avc1", 6))


def _video_frames(path):
    import cv2

    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            return frames
        frames.append(image.astype(float))


def test_render_lays_the_footage_behind_the_rig_and_no_footage_leaves_it_out(scene, tmp_path):
    """Issue 24 item 8: the armature's video behind what is rendered (the clip is a camera
    background, which Blender does not render: the rig came out on black), frame for frame; with
    --no-footage the scene alone, as before. The rig has no mesh, so its frames are the clip's."""
    path, _ = scene
    over, alone = tmp_path / "over.mp4", tmp_path / "alone.mp4"
    result = _cli("render", str(path), "--frames", "1-4", "--output", str(over), "--size", "160x120", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("over the footage of clip 'walk.mp4'"), result.stdout
    assert _cli("render", str(path), "--frames", "1-4", "--output", str(alone), "--size", "160x120", "--no-footage",
                cwd=tmp_path).returncode == 0
    rendered, plain = _video_frames(over), _video_frames(alone)
    assert len(rendered) == len(plain) == 4
    for k, (image, without) in enumerate(zip(rendered, plain)):
        # The movie's frame k: grey 40 with a white square from x = 20 + 4k to 60 + 4k, y 100-140 of
        # 320x240, here half that size.
        x0 = 10 + 2 * k
        square, ground = image[55:66, x0 + 5:x0 + 16], image[20:40, 100:150]
        assert square.min() > 180 and abs(ground.mean() - 40) < 8, (k, square.min(), ground.mean())
        # The square is where frame k has it, not where its neighbours do.
        assert image[55:66, x0 - 4:x0 - 1].mean() < 80 and image[55:66, x0 + 21:x0 + 24].mean() < 80, k
        assert without[55:66, x0 + 5:x0 + 16].max() < 120, "without the footage there is no square"


def test_render_past_the_clip_is_on_black_and_through_another_camera_without_the_footage(scene, tmp_path):
    """The clip covers frames 1-48: 49 and 50 render on black, said in a line. Through a camera
    other than the one that filmed the clip nothing would line up: no footage, and which camera to use."""
    import bpy

    path, _ = scene
    video = tmp_path / "past.mp4"
    result = _cli("render", str(path), "--frames", "47-50", "--output", str(video), "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "covers frames 1-48: the frames outside it are rendered on black" in result.stderr, result.stderr
    frames = _video_frames(video)
    # A corner where nothing of the scene is rendered: the clip's grey (40) on 47-48, black after.
    corners = [float(f[:6, :6].mean()) for f in frames]
    assert len(frames) == 4 and min(corners[:2]) > 30 and max(corners[2:]) < 8, corners
    bpy.ops.wm.open_mainfile(filepath=str(path))
    other = bpy.data.objects.new("Other Camera", bpy.data.cameras.new("Other Camera"))
    bpy.context.scene.collection.objects.link(other)
    bpy.context.scene.camera = other
    moved = tmp_path / "other.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(moved))
    result = _cli("render", str(moved), "--frames", "1-2", "--output", str(video), "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "is not the one that filmed 'walk.mp4' ('Camera'): rendered without the footage" in result.stderr, result.stderr
    assert "over the footage" not in result.stdout, result.stdout


def test_the_footage_is_laid_in_8_bits_whatever_the_frames_depth(blender):
    """A 16-bit render (a scene set to 16-bit PNG) or a 16-bit or float image sequence: composited
    in 8 bits, not wrapped round (an opaque grey came out black)."""
    import numpy as np

    over = installed("rendering").over_footage
    clip8 = np.full((4, 6, 3), 40, np.uint8)
    rgba8 = np.zeros((4, 6, 4), np.uint8)
    rgba8[0, 0] = (200, 100, 50, 255)
    expected = clip8.copy()
    expected[0, 0] = (200, 100, 50)
    for render in (rgba8, rgba8.astype(np.uint16) * 257):
        for clip in (clip8, clip8.astype(np.uint16) * 257, clip8.astype(np.float32) / 255.0, clip8[..., 0]):
            got = over(render, clip)
            assert got.dtype == np.uint8 and np.array_equal(got, expected), (render.dtype, clip.dtype, clip.ndim)
    assert np.array_equal(over(rgba8, np.full((8, 12, 3), 40, np.uint8)), expected), "stretched to the render's size"
    assert not over(rgba8, None)[1:].any(), "no frame: black"


def test_render_of_a_scene_set_to_write_video_renders_its_frames_all_the_same(scene, tmp_path):
    """A .blend whose output is FFmpeg video (on 5.x the media type Video, whose formats hold no
    PNG): the frames were set to PNG straight away and Blender 5.x refused ('enum "PNG" not found')."""
    import bpy

    path, _ = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    installed("rendering")._set_video_output(bpy.context.scene.render)
    saved = tmp_path / "video_output.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(saved))
    video = tmp_path / "out.mp4"
    result = _cli("render", str(saved), "--frames", "1-2", "--output", str(video), "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 0 and "internal error" not in result.stderr, result.stderr
    assert installed("rendering").fourcc_of(str(video))[1] == 2


def test_render_without_the_clips_file_names_it_and_the_way_out(scene, tmp_path):
    import bpy

    path, _ = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.data.movieclips[0].filepath = str(tmp_path / "gone.mp4")
    moved = tmp_path / "moved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(moved))
    video = tmp_path / "out.mp4"
    result = _cli("render", str(moved), "--frames", "1-2", "--output", str(video), "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 1 and "gone.mp4" in result.stderr and "--no-footage" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not video.exists()
    assert _cli("render", str(moved), "--frames", "1-2", "--output", str(video), "--size", "64x48", "--no-footage",
                cwd=tmp_path).returncode == 0 and video.exists()


def test_render_defaults_to_the_scenes_range_without_a_solve(scene, tmp_path):
    import bpy

    path, _ = scene
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 4, 6
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    video = tmp_path / "out.mp4"
    result = _cli("render", str(path), "--output", str(video), "--size", "64x48", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "render: frames 4-6 (the scene's frame range)" in result.stderr, result.stderr
    assert installed("rendering").fourcc_of(str(video))[1] == 3


def test_render_leaves_the_other_armatures_out(blender):
    """Rendering one armature (the Actor of the demo's scene, say) hides the others and what they carry or deform."""
    bpy = blender
    rendering = installed("rendering")
    rigs = [bpy.data.objects.new(name, bpy.data.armatures.new(name)) for name in ("Actor", "Truth")]
    bodies = []
    for rig in rigs:
        bpy.context.scene.collection.objects.link(rig)
        child = bpy.data.objects.new(f"{rig.name} body", bpy.data.meshes.new(rig.name))
        child.parent = rig
        deformed = bpy.data.objects.new(f"{rig.name} skin", bpy.data.meshes.new(rig.name + " skin"))
        deformed.modifiers.new("Armature", 'ARMATURE').object = rig
        for obj in (child, deformed):
            bpy.context.scene.collection.objects.link(obj)
        bodies.append((child, deformed))
    rendering.only_armature_rendered(bpy.context.scene, rigs[0])
    assert [o.hide_render for o in (rigs[0], *bodies[0])] == [False, False, False]
    assert [o.hide_render for o in (rigs[1], *bodies[1])] == [True, True, True]
    assert not bpy.data.objects["Cube"].hide_render, "an object of no armature stays"


def test_a_video_blender_cannot_write_as_h264_falls_back_to_mpeg4_and_says_so(blender, tmp_path, capfd):
    """H.264 needs an even size: at 65x49 Blender's FFmpeg refuses, and OpenCV writes MPEG-4 Part 2."""
    import numpy as np

    rendering = installed("rendering")
    for size, codec, fourccs in (((64, 48), "H.264", ("h264", "avc1")), ((65, 49), "MPEG-4 Part 2", ("fmp4", "mp4v"))):
        path = tmp_path / f"{size[0]}.mp4"
        with rendering.mp4_writer(str(path), 24, size, "cannot write") as writer:
            for value in range(0, 250, 50):
                writer.write(np.full((size[1], size[0], 3), value, np.uint8))
        assert writer.codec == codec
        fourcc, count = rendering.fourcc_of(str(path))
        assert fourcc in fourccs and count == 5
    assert "did not write 65.mp4 as H.264" in capfd.readouterr().err


def test_solve_command_turns_the_depth_pull_off_and_saves_the_choice(scene, tmp_path):
    path, features = scene
    out = tmp_path / "solved.blend"
    result = _cli("solve", str(path), "--armature", "Rig", "--camera", "Camera", "--features", str(features),
                  "--frames", "1-3", "--depth-pull", "off", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert not bpy.data.objects["Rig"].vas.use_depth_pull
    bad = _cli("solve", str(path), "--armature", "Rig", "--depth-pull", "maybe", "--output", str(out), cwd=tmp_path)
    assert bad.returncode == 2 and "--depth-pull" in bad.stderr
