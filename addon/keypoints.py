"""2D keypoints that pose detectors write, as joint lines on any humanoid rig (no ``bpy``).

``read`` parses COCO-17 keypoint JSON, OpenPose's per-frame ``*_keypoints.json`` (BODY_25 or
COCO-18) or a Sports2D / Pose2Sim ``.trc`` in pixels into one ``Keypoints`` record, refusing the
whole input at the first bad entry and naming it. ``joint_lines`` turns it into the solver's
``Feature`` records: each limb bone's line runs from the keypoint at its head joint to the one at
its tail joint (``LIMB_LINES``), the bones found by their body role (``sample_rigs.body_roles``),
so the same file drives any humanoid rig. The README documents the formats and the map.
"""
import json
import math
import os
import re
from dataclasses import dataclass

import numpy as np

from ..solver import Feature
from ..solver.features import too_short
from . import files
from .errors import UserError

# Keypoint orders, by the names this module uses (OpenPose's).
COCO_17 = ("Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow", "LWrist", "RWrist",
           "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle")
BODY_25 = ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip", "RHip", "RKnee",
           "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar", "LBigToe", "LSmallToe", "LHeel",
           "RBigToe", "RSmallToe", "RHeel")
COCO_18 = ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "RHip", "RKnee", "RAnkle",
           "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar")
OPENPOSE_MODELS = {3 * len(BODY_25): ("OpenPose BODY_25", BODY_25), 3 * len(COCO_18): ("OpenPose COCO-18", COCO_18)}

# Each limb bone's line: its body role, the keypoint at its head joint and the one at its tail
# joint (side prefix L or R). Feet, head and trunk have no keypoint pair at a bone's two ends.
LIMB_LINES = (("upper_arm", "Shoulder", "Elbow"), ("forearm", "Elbow", "Wrist"), ("thigh", "Hip", "Knee"),
              ("shin", "Knee", "Ankle"))
SIDE_WORDS = {"L": "left", "R": "right"}
# COCO annotation visibility flags (0 not labelled, 1 labelled but hidden, 2 visible) as weights.
_VISIBILITY_WEIGHT = {0: 0.0, 1: 0.5, 2: 1.0}
# A keypoint this many image sizes off the image is a unit or video-size mistake.
_FAR_IMAGES = 1
# TRC coordinates that spread less than this (px) over the whole file are metres, not pixels.
_MIN_SPREAD_PX = 5.0


@dataclass(frozen=True)
class Keypoints:
    """fmt: the format read ("COCO-17", "OpenPose BODY_25", "TRC"); names: (K,) keypoint names;
    frames: (F,) the file's frame numbers, ascending; xy: (F, K, 2) pixels, top-left origin, x
    right, y down, NaN where missing; confidence: (F, K) in [0, 1], 0 where missing."""

    fmt: str
    names: tuple
    frames: np.ndarray
    xy: np.ndarray
    confidence: np.ndarray


class KeypointFileError(UserError):
    """The keypoint file is not one this reads; nothing was imported."""


def _fail(where, problem):
    raise KeypointFileError(f"{where}: {problem}. Nothing was imported; fix the file and import it again")


def _numbers(where, name, value, count):
    if not isinstance(value, list) or len(value) != count:
        size = len(value) if isinstance(value, list) else type(value).__name__
        _fail(where, f"'{name}' must be a list of {count} numbers, got {size}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            _fail(where, f"'{name}' holds {json.dumps(v)}, not a finite number")
    return np.asarray(value, dtype=float)


def _triples(where, name, value, count, visibility=False):
    """(count, 2) pixels and (count,) confidences of a flat [x, y, c] * count list."""
    values = _numbers(where, name, value, 3 * count).reshape(count, 3)
    c = values[:, 2]
    if (c < 0).any():
        _fail(where, f"'{name}' has a negative confidence ({c.min():g})")
    if visibility:
        if not np.isin(c, tuple(_VISIBILITY_WEIGHT)).all():
            _fail(where, f"'{name}' visibility flags must be 0, 1 or 2, got {c[~np.isin(c, tuple(_VISIBILITY_WEIGHT))][0]:g}")
        c = np.vectorize(_VISIBILITY_WEIGHT.get)(c).astype(float)
    xy = np.where((c > 0)[:, None], values[:, :2], np.nan)
    return xy, np.minimum(c, 1.0)


def _json(text, where):
    try:
        return json.loads(text, parse_constant=float)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise KeypointFileError(f"{where} is not valid JSON ({exc}). Nothing was imported") from None


def _frame_id(where, value, name):
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        _fail(where, f"'{name}' must be a frame number (an integer from 0), got {json.dumps(value)}")
    return value


def _best(people):
    """{frame: (xy, confidence, score)} keeping the most confident person of each frame."""
    best = {}
    for frame, xy, c, score in people:
        if frame not in best or score > best[frame][2]:
            best[frame] = (xy, c, score)
    return best


def _stack(fmt, names, best, empty_frames=()):
    frames = np.array(sorted(set(best) | set(empty_frames)), dtype=int)
    k = len(names)
    xy = np.full((len(frames), k, 2), np.nan)
    c = np.zeros((len(frames), k))
    for i, frame in enumerate(frames):
        if frame in best:
            xy[i], c[i] = best[frame][0], best[frame][1]
    return Keypoints(fmt, tuple(names), frames, xy, c)


def parse_coco(text, where="COCO keypoint file"):
    """COCO-17 keypoints: a list of detections ``{"image_id": frame, "keypoints": [x, y, c] * 17,
    "score": s}`` (c a confidence), or a COCO dataset ``{"annotations": [{"image_id": frame,
    "keypoints": [x, y, v] * 17}]}`` (v a visibility flag 0, 1, 2). The frame is ``image_id``."""
    data = _json(text, where)
    visibility = isinstance(data, dict)
    entries = data.get("annotations") if visibility else data
    if not isinstance(entries, list):
        _fail(where, "the top level must be a list of detections or an object with a list of 'annotations'")
    people = []
    for i, entry in enumerate(entries):
        at = f"{where}, {'annotation' if visibility else 'detection'} {i + 1}"
        if not isinstance(entry, dict):
            _fail(at, f"must be a JSON object, got {json.dumps(entry)[:40]}")
        frame = _frame_id(at, entry.get("image_id"), "image_id")
        at = f"{at} (image_id {frame})"
        xy, c = _triples(at, "keypoints", entry.get("keypoints"), len(COCO_17), visibility)
        score = entry.get("score", c.sum())
        if isinstance(score, bool) or not isinstance(score, (int, float)):
            _fail(at, f"'score' must be a number, got {json.dumps(score)}")
        people.append((frame, xy, c, float(score)))
    if not people:
        _fail(where, "holds no keypoints")
    return _stack("COCO-17", COCO_17, _best(people))


def _openpose_frame(path):
    """The frame number OpenPose writes in a file's name (``video_000000000012_keypoints.json``)."""
    match = re.search(r"(\d+)_keypoints\.json$", os.path.basename(path))
    return int(match.group(1)) if match else 0


def parse_openpose(texts):
    """OpenPose's per-frame files: ``texts`` {file name: text}, each ``{"people": [{"pose_keypoints_2d":
    [x, y, c] * 25 (BODY_25) or * 18 (COCO-18)}]}``; the frame is the number in the file name."""
    people, empty, model = [], [], None
    for name, text in sorted(texts.items(), key=lambda item: _openpose_frame(item[0])):
        where = f"OpenPose file '{os.path.basename(name)}'"
        data = _json(text, where)
        if not isinstance(data, dict) or not isinstance(data.get("people"), list):
            _fail(where, "must be an object with a list 'people'")
        frame = _openpose_frame(name)
        if not data["people"]:
            empty.append(frame)
        for p, person in enumerate(data["people"]):
            at = f"{where}, people[{p}]"
            values = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
            if not isinstance(values, list) or len(values) not in OPENPOSE_MODELS:
                size = len(values) if isinstance(values, list) else json.dumps(values)[:40]
                _fail(at, f"'pose_keypoints_2d' must hold 75 numbers (BODY_25) or 54 (COCO-18), got {size}")
            this = OPENPOSE_MODELS[len(values)]
            if model is not None and this != model:
                _fail(at, f"is {this[0]} but the files before it are {model[0]}")
            model = this
            xy, c = _triples(at, "pose_keypoints_2d", values, len(model[1]))
            people.append((frame, xy, c, float(c.sum())))
    if model is None:
        raise KeypointFileError(f"The OpenPose files ({len(texts)}) hold no person. Nothing was imported")
    return _stack(model[0], model[1], _best(people), empty)


def parse_trc(text, where="TRC file"):
    """A Sports2D / Pose2Sim marker file in pixels: the OpenSim TRC header (PathFileType; DataRate,
    CameraRate, NumFrames, NumMarkers, Units ...; their values; Frame#, Time and the marker names;
    X1 Y1 Z1 ...), then one tab-separated row per frame: Frame#, Time, X Y Z per marker, x right
    and y down from the image's top-left corner, Z 0, an empty field or NaN where a marker is missing."""
    lines = text.splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        _fail(where, "the first line must start with 'PathFileType' (an OpenSim .trc marker file)")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    header = dict(zip((k.strip() for k in keys), (v.strip() for v in values)))
    try:
        count = int(float(header["NumMarkers"]))
    except (KeyError, ValueError):
        _fail(f"{where}, line 3", f"'NumMarkers' must be a number, got {json.dumps(header.get('NumMarkers'))}")
    fields = lines[3].split("\t")
    if [f.strip() for f in fields[:2]] != ["Frame#", "Time"]:
        _fail(f"{where}, line 4", "must start with the columns 'Frame#' and 'Time'")
    names = tuple(f.strip() for f in fields[2:] if f.strip())
    if len(names) != count:
        _fail(f"{where}, line 4", f"names {len(names)} markers but NumMarkers is {count}")
    rows, frames = [], []
    for number, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.rstrip("\r").split("\t")
        at = f"{where}, line {number}"
        if len(cells) < 2 + 3 * count or any(c.strip() for c in cells[2 + 3 * count:]):
            _fail(at, f"has {len(cells)} columns; Frame#, Time and X Y Z for {count} markers are {2 + 3 * count}")
        try:
            frame = int(float(cells[0]))
            row = np.array([float(c) if c.strip() else np.nan for c in cells[2:2 + 3 * count]]).reshape(count, 3)
        except ValueError:
            _fail(at, "holds a value that is not a number")
        at = f"{at} (Frame# {frame})"
        if np.isinf(row).any():
            _fail(at, "holds an infinite coordinate")
        z = row[:, 2]
        off = np.flatnonzero(np.nan_to_num(z) != 0)
        if len(off):
            _fail(at, f"marker '{names[off[0]]}' has Z = {z[off[0]]:g}: this is a 3D marker file; import the 2D pixel "
                  "file Sports2D writes (Z = 0)")
        frames.append(frame)
        rows.append(row[:, :2])
    if not rows:
        _fail(where, "holds no frames")
    xy = np.array(rows)
    present = ~np.isnan(xy[..., 0])
    if present.any() and np.ptp(xy[present], axis=0).max() < _MIN_SPREAD_PX:
        _fail(where, "its markers spread over less than 5 units: they are in metres, not pixels; import the pixel "
              "file Sports2D writes (*_px.trc)")
    if len(set(frames)) != len(frames):
        _fail(where, f"lists Frame# {next(f for f in frames if frames.count(f) > 1)} twice")
    order = np.argsort(frames)
    return Keypoints("TRC", tuple(_canonical(n) for n in names), np.array(frames)[order], xy[order],
                     present[order].astype(float))


def _canonical(name):
    """A marker name in this module's naming: 'left_shoulder', 'LeftShoulder', 'L_Shoulder' -> 'LShoulder'."""
    key = re.sub(r"[^a-z]", "", name.lower())
    for side, word in SIDE_WORDS.items():
        if key.startswith(word):
            key = side.lower() + key[len(word):]
    known = {n.lower(): n for n in COCO_17 + BODY_25}
    return known.get(key, name)


def _read_text(path):
    return files.read_text(path, "keypoint file", "give a .json or .trc keypoint file")


def read(paths):
    """The keypoints of ``paths``: one file (.json COCO or OpenPose, .trc), a folder of OpenPose
    ``*_keypoints.json`` files, or a list of such files."""
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    if len(paths) == 1 and os.path.isdir(paths[0]):
        folder = paths[0]
        paths = sorted(os.path.join(folder, n) for n in os.listdir(folder) if n.endswith("_keypoints.json"))
        if not paths:
            raise UserError(f"Folder '{folder}' holds no OpenPose *_keypoints.json files")
    if len(paths) == 1 and str(paths[0]).lower().endswith(".trc"):
        return parse_trc(_read_text(paths[0]), f"TRC file '{os.path.basename(paths[0])}'")
    texts = {str(p): _read_text(p) for p in paths}
    if len(paths) == 1:
        data = _json(texts[str(paths[0])], f"Keypoint file '{os.path.basename(paths[0])}'")
        if not (isinstance(data, dict) and "people" in data):
            return parse_coco(texts[str(paths[0])], f"COCO keypoint file '{os.path.basename(paths[0])}'")
    return parse_openpose(texts)


def limb_bones(roles):
    """{(role, side): bone name} of the limb bones ``LIMB_LINES`` names, from a ``BodyRoles``."""
    wanted = {role for role, _, _ in LIMB_LINES}
    return {(role, side): name for name, role, side in zip(roles.names, roles.role, roles.side) if role in wanted}


def joint_lines(keypoints, bones, first_frame, frame_range, image_size):
    """The joint lines of ``keypoints`` on the bones ``bones`` ({(role, side): name}, ``limb_bones``):
    a tuple of ``Feature`` with endpoints_are_joints and the lower confidence of the two keypoints
    as weight, the file's first frame on scene frame ``first_frame``. A line whose keypoints are
    missing or coincide is left out. KeypointFileError for a frame outside ``frame_range`` (first,
    last) or a keypoint off the ``image_size`` (W, H) image."""
    index = {name: k for k, name in enumerate(keypoints.names)}
    pairs = [(bones[role, side], index[side + head], index[side + tail])
             for role, head, tail in LIMB_LINES for side in SIDE_WORDS
             if (role, side) in bones and side + head in index and side + tail in index]
    if not pairs:
        raise KeypointFileError(f"The {keypoints.fmt} keypoints name no limb joints this reads (shoulders, elbows, wrists, "
                                "hips, knees, ankles). Nothing was imported")
    size = np.asarray(image_size, dtype=float)
    scene_frames = keypoints.frames - keypoints.frames[0] + first_frame
    features = []
    for f, frame in enumerate(scene_frames):
        xy = keypoints.xy[f]
        present = ~np.isnan(xy[:, 0])
        off = np.flatnonzero(present & ((xy < -_FAR_IMAGES * size) | (xy > (1 + _FAR_IMAGES) * size)).any(axis=1))
        if len(off):
            _fail(f"{keypoints.fmt} frame {keypoints.frames[f]}", f"keypoint '{keypoints.names[off[0]]}' at "
                  f"({xy[off[0], 0]:g}, {xy[off[0], 1]:g}) px is far outside the {image_size[0]}x{image_size[1]} clip; "
                  "the file was made for another video size")
        for bone, head, tail in pairs:
            if not (present[head] and present[tail]) or too_short(xy[head], xy[tail]):
                continue
            if not frame_range[0] <= frame <= frame_range[1]:
                _fail(f"{keypoints.fmt} frame {keypoints.frames[f]}", f"it lands on scene frame {frame}, outside the "
                      f"clip's frames {frame_range[0]}-{frame_range[1]}; set the first frame")
            weight = float(min(keypoints.confidence[f, head], keypoints.confidence[f, tail]))
            features.append(Feature(int(frame), bone, "line", np.array([xy[head], xy[tail]]), endpoints_are_joints=True,
                                    weight=weight))
    return tuple(features)
