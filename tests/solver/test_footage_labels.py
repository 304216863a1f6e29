"""The walker's labels on the Sports2D video (tests/data/sports2d_labels.json) and the shipped
trimmed clip (tests/data/footage/): well-formed, plausible, and the clip is the documented trim
and scale of the shared video. numpy and cv2 only; the comparisons with the shared video skip
when ../shared/data is absent (a user's fresh clone)."""
import copy
import os

import cv2
import numpy as np
import pytest

import footage_labels as fl

LABELLED = list(range(40, 200, 10))
needs_shared_video = pytest.mark.skipif(
    not os.path.exists(fl.SHARED_VIDEO), reason=f"the shared video {fl.SHARED_VIDEO} is absent (a fresh clone has no ../shared)"
)


@pytest.fixture(scope="module")
def labels():
    return fl.load()


@pytest.fixture(scope="module")
def document():
    return fl.read_json(fl.LABELS_PATH)


def test_the_labels_cover_every_tenth_frame_of_her_walk_with_every_joint(labels):
    assert sorted(labels.frames) == LABELLED
    assert labels.size == fl.VIDEO_SIZE
    for joints in labels.frames.values():
        assert tuple(joints) == fl.JOINTS


def test_the_header_documents_numbering_convention_joints_and_method(document):
    for key in ("frame_numbering", "coordinates", "joint_definitions", "sides", "states", "method"):
        assert document[key], key
    assert set(document["joint_definitions"]) == {j.split(".")[0] for j in fl.JOINTS}
    assert all(e["blender_frame"] == e["index"] + 1 for e in document["frames"])


@pytest.mark.parametrize(
    "break_it, message",
    [
        (lambda d: d["frames"][0]["joints"].pop("knee.L"), "joints missing"),
        (lambda d: d["frames"][0]["joints"].update({"head": {"x": 1800.0, "y": 10.0}}), "outside the 1768x994 frame"),
        (lambda d: d["frames"][0]["joints"].update({"head": {"x": 10.0}}), "expected x and y"),
        (lambda d: d["frames"][1].update({"blender_frame": d["frames"][1]["index"]}), "blender_frame"),
        (lambda d: d["frames"].append(copy.deepcopy(d["frames"][0])), "labelled twice"),
        (lambda d: d.update({"joints": d["joints"][:-1]}), "joint list"),
    ],
)
def test_validate_names_what_is_wrong_with_a_broken_document(document, break_it, message):
    broken = copy.deepcopy(document)
    break_it(broken)
    with pytest.raises(ValueError, match=message):
        fl.validate(broken)


def test_she_is_upright_and_walks_right_to_left(labels):
    """Head above neck above hips above knees above ankles on every frame; her middle moves left."""
    for index, j in labels.frames.items():
        chain = [j["head"], j["neck"], j["hip.L"]]
        for side in ".L", ".R":
            legs = [p for p in (j["knee" + side], j["ankle" + side]) if p is not None]
            ys = [p[1] for p in chain if p is not None] + [p[1] for p in legs]
            assert ys == sorted(ys), f"frame {index}{side}: joints out of top-to-bottom order"
    neck_x = [labels.frames[f]["neck"][0] for f in LABELLED]
    assert all(b < a for a, b in zip(neck_x, neck_x[1:]))


def test_visible_occluded_and_outside_joints_are_told_apart(labels):
    states = [labels.state(f, j) for f in labels.frames for j in fl.JOINTS]
    assert states.count("visible") > 0.75 * len(states)
    # The far shoulder is always behind her torso; at frame 40 the tree trunk hides her back half.
    assert all(labels.state(f, "shoulder.R") == "occluded" for f in labels.frames)
    assert labels.state(40, "knee.R") == "occluded"
    assert labels.state(190, "toe.L") == "outside"


def test_the_repeat_labelling_agrees_within_a_few_pixels(labels):
    repeat = fl.load(fl.REPEAT_PATH)
    assert len(repeat.frames) >= 4 and set(repeat.frames) <= set(labels.frames)
    table = fl.compare(labels, repeat)
    distances = [row["median_px"] for row in table.values() if row["n"]]
    assert np.median(distances) < 6.0
    assert all(not row["occlusion_disagreements"] for row in table.values())


def test_trimmed_labels_are_scaled_and_shifted_to_the_clip(labels):
    clip = fl.trimmed(labels)
    s, first = fl.TRIM["scale"], fl.TRIM["first"]
    assert sorted(clip.frames) == [f - first for f in LABELLED]
    assert clip.size == fl.trimmed_size() == (884, 496)
    x, y = labels.frames[100]["head"]
    assert clip.frames[100 - first]["head"] == pytest.approx((x * s, y * s))
    assert clip.state(190 - first, "toe.L") == "outside"


def _read_frames(path, first, count):
    cap = cv2.VideoCapture(path)
    cap.set(cv2.CAP_PROP_POS_FRAMES, first)
    frames = [cap.read()[1] for _ in range(count)]
    cap.release()
    return frames


def test_the_shipped_clip_has_the_documented_frames_size_and_notice():
    cap = cv2.VideoCapture(fl.CLIP_PATH)
    assert cap.isOpened(), f"cv2 cannot open {fl.CLIP_PATH}"
    count, fps = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), cap.get(cv2.CAP_PROP_FPS)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    assert count == fl.TRIM["last"] - fl.TRIM["first"] + 1 == 170
    assert size == fl.trimmed_size() and size[0] <= 960
    assert fps == pytest.approx(30.0)
    assert os.path.getsize(fl.CLIP_PATH) < 5_000_000
    notice = open(os.path.join(fl.FOOTAGE, "NOTICE"), encoding="utf-8").read()
    assert "frames 40-209" in notice and "scaled by 1/2" in notice
    licence = open(os.path.join(fl.FOOTAGE, "sports2d_LICENSE.txt"), encoding="utf-8").read()
    assert "Copyright (c) 2022, perfanalytics" in licence and "DISCLAIMED" in licence


@needs_shared_video
@pytest.mark.parametrize("index", [40, 100, 190])
def test_a_labelled_frame_scaled_is_the_clips_frame(labels, index):
    """The shared video's frame, cropped and scaled as documented, matches the clip's frame within
    the codec's error around her, and matches it better than its neighbours do (so an off-by-one
    frame or a wrong scale shows)."""
    clip_labels = fl.trimmed(labels).frames[fl.trimmed_frame(index)]
    pts = np.array([p for p in clip_labels.values() if p is not None])
    (x0, y0), (x1, y1) = np.floor(pts.min(axis=0)).astype(int) - 10, np.ceil(pts.max(axis=0)).astype(int) + 10
    x0, y0 = max(x0, 0), max(y0, 0)
    clip_frame = _read_frames(fl.CLIP_PATH, fl.trimmed_frame(index), 1)[0][y0:y1, x0:x1].astype(float)
    originals = _read_frames(fl.SHARED_VIDEO, index - 1, 3)
    errors = [np.abs(fl.scale_image(f)[y0:y1, x0:x1].astype(float) - clip_frame).mean() for f in originals]
    assert errors[1] < 6.0, f"mean error {errors[1]:.1f} grey levels around her"
    assert errors[1] < 0.8 * min(errors[0], errors[2]), errors


@needs_shared_video
def test_the_shared_video_is_the_one_labelled():
    cap = cv2.VideoCapture(fl.SHARED_VIDEO)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert size == fl.VIDEO_SIZE and count == fl.VIDEO_FRAMES
