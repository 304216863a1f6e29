"""The walker's joint labels on the Sports2D demo video, and the shipped trimmed clip's transform.

``load()`` reads ``tests/data/sports2d_labels.json`` (see ``tests/data/README.md``) into
``Labels``: ``frames[index][joint]`` is an ``(x, y)`` pixel position, or ``None`` for a joint
labelled occluded (hidden behind her own body or the tree trunk) or outside (beyond the frame's
edge); ``labels.state(index, joint)`` tells the three apart. Full-frame pixels of the 1768x994 video: x right, y down, origin at the
top-left corner of the frame (a pixel's centre is at +0.5), as ``addon.coords.normalised_to_pixels``
gives them for a marker. ``index`` is the 0-based frame in the file; Blender shows it as frame
``index + 1`` (a movie clip starting at frame 1).

The shipped clip ``tests/data/footage/sports2d_walk.mp4`` is frames ``TRIM["first"]..TRIM["last"]``
of the video, its top ``TRIM["rows"]`` rows, scaled by ``TRIM["scale"]``: a label (x, y) on frame
``index`` is at ``(x * scale, y * scale)`` on the clip's 0-based frame ``index - first``
(``trimmed()`` does this). numpy and cv2 only: the solver tests (bpy blocked) use it.
"""
import json
import math
import os
from dataclasses import dataclass, field

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
LABELS_PATH = os.path.join(DATA, "sports2d_labels.json")
REPEAT_PATH = os.path.join(DATA, "sports2d_labels_repeat.json")
FOOTAGE = os.path.join(DATA, "footage")
CLIP_NAME = "sports2d_walk.mp4"
CLIP_PATH = os.path.join(FOOTAGE, CLIP_NAME)
SHARED_VIDEO = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data", "sports2d_demo.mp4")

FORMAT = "video_animation_studio.footage_labels"
VIDEO_SIZE = (1768, 994)
VIDEO_FRAMES = 230
JOINTS = (
    "head", "neck",
    "shoulder.L", "elbow.L", "wrist.L", "shoulder.R", "elbow.R", "wrist.R",
    "hip.L", "knee.L", "ankle.L", "toe.L", "hip.R", "knee.R", "ankle.R", "toe.R",
)
# The 2 bottom rows are dropped so that a uniform scale of 1/2 gives even sides (884x496), which
# MPEG-4 needs; no label is near them.
TRIM = {"first": 40, "last": 209, "rows": 992, "scale": 0.5, "fourcc": "mp4v"}


@dataclass
class Labels:
    """frames: {0-based frame: {joint: (x, y) px, or None}}; outside: {(frame, joint)} of the Nones
    that are beyond the frame's edge rather than occluded; size: (width, height)."""

    frames: dict
    size: tuple
    outside: set = field(default_factory=set)
    header: dict = field(default_factory=dict)

    def state(self, index, joint):
        """"visible", "occluded" or "outside"."""
        if self.frames[index][joint] is not None:
            return "visible"
        return "outside" if (index, joint) in self.outside else "occluded"

    def points(self, joint):
        """{frame: (x, y)} of one joint on the frames where it is visible."""
        return {f: j[joint] for f, j in sorted(self.frames.items()) if j.get(joint) is not None}


def read_json(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def write_json(path, data):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)
        f.write("\n")


def new_document():
    """An empty labels document with the header fields ``validate`` requires."""
    return {
        "format": FORMAT,
        "version": 1,
        "video": {"file": "sports2d_demo.mp4", "width": VIDEO_SIZE[0], "height": VIDEO_SIZE[1], "fps": 30, "frames": VIDEO_FRAMES},
        "joints": list(JOINTS),
        "frames": [],
    }


def frame_entry(data, index):
    """The document's entry for frame ``index``, added (in frame order) when missing."""
    for entry in data["frames"]:
        if entry["index"] == index:
            return entry
    entry = {"index": index, "blender_frame": index + 1, "joints": {}}
    data["frames"].append(entry)
    data["frames"].sort(key=lambda e: e["index"])
    return entry


def validate(data):
    """Raise ValueError naming the first thing wrong with a labels document."""
    if data.get("format") != FORMAT or data.get("version") != 1:
        raise ValueError(f"not a {FORMAT} version 1 document")
    if tuple(data.get("joints", ())) != JOINTS:
        raise ValueError(f"the joint list is {data.get('joints')}, expected {list(JOINTS)}")
    width, height = data["video"]["width"], data["video"]["height"]
    seen = set()
    for entry in data["frames"]:
        index = entry["index"]
        if not (isinstance(index, int) and 0 <= index < data["video"]["frames"]):
            raise ValueError(f"frame index {index!r} is not a frame of the video")
        if index in seen:
            raise ValueError(f"frame {index} is labelled twice")
        seen.add(index)
        if entry["blender_frame"] != index + 1:
            raise ValueError(f"frame {index}: blender_frame is {entry['blender_frame']}, expected {index + 1}")
        if set(entry["joints"]) != set(JOINTS):
            missing = sorted(set(JOINTS) - set(entry["joints"]))
            extra = sorted(set(entry["joints"]) - set(JOINTS))
            raise ValueError(f"frame {index}: joints missing {missing}, unknown {extra}")
        for name, joint in entry["joints"].items():
            if joint in ({"occluded": True}, {"outside": True}):
                continue
            if set(joint) != {"x", "y"}:
                raise ValueError(f"frame {index} {name}: expected x and y, occluded: true or outside: true, got {joint}")
            x, y = joint["x"], joint["y"]
            if not (math.isfinite(x) and math.isfinite(y) and 0 <= x <= width and 0 <= y <= height):
                raise ValueError(f"frame {index} {name}: ({x}, {y}) is outside the {width}x{height} frame")


def entry_points(entry):
    """{joint: (x, y) or None (occluded)} of one frame entry of a labels document."""
    return {name: (float(j["x"]), float(j["y"])) if "x" in j else None for name, j in entry["joints"].items()}


def load(path=LABELS_PATH):
    """The labels of ``path`` (validated) as ``Labels``."""
    data = read_json(path)
    validate(data)
    frames = {entry["index"]: entry_points(entry) for entry in data["frames"]}
    outside = {(e["index"], n) for e in data["frames"] for n, j in e["joints"].items() if j.get("outside")}
    header = {k: v for k, v in data.items() if k != "frames"}
    return Labels(frames, (data["video"]["width"], data["video"]["height"]), outside, header)


def trimmed_size():
    """(width, height) of the shipped clip."""
    s = TRIM["scale"]
    return (round(VIDEO_SIZE[0] * s), round(TRIM["rows"] * s))


def trimmed_frame(index):
    """The shipped clip's 0-based frame showing the video's frame ``index`` (None if trimmed away)."""
    return index - TRIM["first"] if TRIM["first"] <= index <= TRIM["last"] else None


def scale_image(image):
    """A full video frame (H, W, 3) -> the shipped clip's frame: top rows kept, scaled."""
    import cv2

    return cv2.resize(image[: TRIM["rows"]], trimmed_size(), interpolation=cv2.INTER_AREA)


def trimmed(labels):
    """``labels`` in the shipped clip's frames (0-based) and pixels."""
    s = TRIM["scale"]
    frames = {}
    for index, joints in labels.frames.items():
        clip_index = trimmed_frame(index)
        if clip_index is not None:
            frames[clip_index] = {n: None if p is None else (p[0] * s, p[1] * s) for n, p in joints.items()}
    outside = {(trimmed_frame(f), j) for f, j in labels.outside if trimmed_frame(f) is not None}
    return Labels(frames, trimmed_size(), outside, labels.header)


def compare(first, second):
    """{joint: {"n", "median_px", "max_px", "occlusion_disagreements"}} over the frames both label:
    distances where both place the joint; disagreements: the frames where one places it and the
    other does not."""
    import numpy as np

    common = sorted(set(first.frames) & set(second.frames))
    table = {}
    for joint in JOINTS:
        dists, disagree = [], []
        for f in common:
            a, b = first.frames[f][joint], second.frames[f][joint]
            if a is not None and b is not None:
                dists.append(math.dist(a, b))
            elif (a is None) != (b is None):
                disagree.append(f)
        table[joint] = {
            "n": len(dists),
            "median_px": float(np.median(dists)) if dists else math.nan,
            "max_px": float(max(dists)) if dists else math.nan,
            "occlusion_disagreements": disagree,
        }
    return table
