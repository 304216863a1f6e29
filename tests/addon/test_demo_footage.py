"""``demo --footage`` on a short range of the shipped clip (4 key frames), through the command line
as a clone runs it: the outputs, the solved joints against the labels, and only shipped inputs."""
import importlib
import json
import os
import subprocess
import sys

import cv2
import pytest

import footage_features
import footage_labels as fl

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
RANGE = (1, 31)


@pytest.fixture(scope="module")
def footage_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-footage")
    result = subprocess.run([sys.executable, "-m", "video_animation_studio", "demo", "--footage", "--range",
                             f"{RANGE[0]}-{RANGE[1]}", "--output", str(out)], capture_output=True, text=True, cwd=ROOT,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    with open(out / "report.json", encoding="utf-8") as f:
        report = json.load(f)
    print(f"\ndemo --footage {RANGE}: {json.dumps(report['summary'])}")
    return out, report


def test_the_footage_demo_writes_its_outputs(footage_demo):
    out, report = footage_demo
    assert sorted(os.listdir(out)) == ["contact_sheet.png", "footage.blend", "report.json", "result.mp4"]
    video = cv2.VideoCapture(str(out / "result.mp4"))
    frames = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
    width = int(video.get(cv2.CAP_PROP_FRAME_WIDTH))
    video.release()
    # The clip beside the side view, one video frame per scene frame of the range.
    assert frames == RANGE[1] - RANGE[0] + 1 and width > fl.trimmed_size()[0]
    assert cv2.imread(str(out / "contact_sheet.png")) is not None
    assert [f["frame"] for f in report["frames"]] == list(range(RANGE[0], RANGE[1] + 1))


def test_the_solved_joints_lie_on_the_labels(footage_demo):
    _, report = footage_demo
    summary = report["summary"]
    assert summary["key_frames"] == [1, 11, 21, 31]
    # Measured 1.3 px median on the clip (884 px wide) on both lines; the target is 4 px.
    fit = summary["reprojection_vs_labels"]
    assert fit["n"] >= 40 and fit["median_px"] <= 3.0, fit
    # Held out (frame 11, solved from frames 1, 21 and 31 and interpolated): scored, not bounded
    # tightly: a walk interpolated over 20 frames is off by a stride's swing.
    fair = summary["held_out_reprojection_vs_labels"]
    assert summary["held_out_frames"] == [11] and fair["n"] > 0 and fair["median_px"] < 60.0, fair
    # The same lines with the pose model on the frames between, every frame solved: frame 11 from
    # the video rather than interpolated (measured 8.2 px against 19.1; over the whole walk, 93
    # joints on 7 held-out frames, 5.6 against 15.8 px).
    detected = summary["pose_model_held_out_reprojection_vs_labels"]
    print(f"\nheld-out frame 11: {fair['median_px']} px interpolated, {detected['median_px']} px with the pose model")
    assert detected["n"] == fair["n"] and detected["median_px"] <= 10.0 and detected["median_px"] < fair["median_px"], detected
    assert summary["bone_length_change_max_mm"] < 0.1
    assert summary["focal_px"] == pytest.approx(1260.0)
    assert all("contact" in f and set(f["foot_height_m"]) == {"L", "R"} for f in report["frames"])


def test_the_footage_demo_reads_only_shipped_files(footage_demo):
    _, report = footage_demo
    assert report["inputs"] == ["tests/data/footage/sports2d_walk.mp4", "tests/data/footage/sports2d_walk_features.json",
                                "tests/data/sports2d_labels.json"]
    assert not any("shared" in path for path in report["inputs"])
    assert os.path.isfile(os.path.join(fl.FOOTAGE, "sports2d_LICENSE.txt")) and os.path.isfile(os.path.join(fl.FOOTAGE, "NOTICE"))


def test_the_shipped_feature_lines_are_the_labels_drawn_as_a_user_would():
    # The file is what tests/footage_features.py makes from the labels: no line edited by hand.
    with open(footage_features.PATH, encoding="utf-8") as f:
        assert f.read() == footage_features.document()


def test_the_demo_knows_the_clips_frames_and_scale():
    module = importlib.import_module("video_animation_studio.addon.demo_footage")
    assert (module.CLIP_FIRST_INDEX, module.CLIP_SCALE) == (fl.TRIM["first"], fl.TRIM["scale"])
    labels = fl.trimmed(fl.load())
    read = module.read_labels()
    assert sorted(read) == [f + 1 for f in sorted(labels.frames)]
    assert read[61]["knee.L"] == pytest.approx(labels.frames[60]["knee.L"])


def test_the_installed_extension_says_where_to_get_the_footage(installed_extension, tmp_path):
    # The extension's zip leaves tests/ out (the clip is 3.3 MB): the demo names where to get it.
    module = importlib.import_module(installed_extension + ".addon.demo_footage")
    errors = importlib.import_module(installed_extension + ".addon.errors")
    with pytest.raises(errors.UserError, match="run it from a clone of the project"):
        module.run_footage_demo(str(tmp_path / "out"))
