"""A person's 2D joints on every frame: BlazePose's landmark model run by OpenCV's own DNN module.

The model (``models/pose_landmark_full.tflite``, Apache-2.0, ``models/NOTICE.md``) takes a 256 x
256 crop round the person and gives 33 body landmarks (pixels of the crop), each with a
visibility, a presence score for the person, per-landmark heatmaps, and two landmarks that place
the next frame's crop (the body's centre and a point on its circle). MediaPipe's detector that
finds the first crop needs an operator OpenCV does not read (DENSIFY), so the first crop comes
from the user: the box round the lines drawn on a frame (``box_round``), renewed on every frame
that has drawn lines. No ``bpy``: ``ops_detect`` turns the result into tracked lines.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import UserError

MODEL_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models", "pose_landmark_full.tflite")
INPUT_SIZE = 256
# The landmarks this module reports, by the keypoint names ``keypoints`` reads (OpenPose's), and
# their index among BlazePose's 33.
LANDMARKS = (("Nose", 0), ("LEye", 2), ("REye", 5), ("LEar", 7), ("REar", 8), ("LShoulder", 11), ("RShoulder", 12),
             ("LElbow", 13), ("RElbow", 14), ("LWrist", 15), ("RWrist", 16), ("LHip", 23), ("RHip", 24), ("LKnee", 25),
             ("RKnee", 26), ("LAnkle", 27), ("RAnkle", 28), ("LHeel", 29), ("RHeel", 30), ("LBigToe", 31), ("RBigToe", 32))
NAMES = tuple(name for name, _ in LANDMARKS)
_INDEX = np.array([k for _, k in LANDMARKS])
_CENTRE, _CIRCLE = 33, 34
# The next crop: the body's circle (centre to the circle's landmark) times this, as MediaPipe's
# pose tracking scales it; a crop from drawn lines: their box times this.
CROP_SCALE = 1.25
BOX_SCALE = 1.5
# Below this presence score the crop holds no person: the frame is left undetected.
MIN_PRESENCE = 0.5
# Heatmap refinement: a landmark moves to the heatmap's weighted centre within this many cells
# (of 4 crop pixels) where the heatmap is sure enough.
_HEAT_RADIUS = 3
_HEAT_MIN = 0.5


@dataclass(frozen=True)
class Detection:
    """One frame: xy (K, 2) pixels of the frame (top-left origin, x right, y down; ``NAMES``' order),
    visibility (K,) in [0, 1], presence of the person in the crop, and the next frame's crop
    (centre (2,), side) the landmarks place."""

    xy: np.ndarray
    visibility: np.ndarray
    presence: float
    next_crop: tuple


_NET = None


def model():
    """The landmark network, read once per session."""
    global _NET
    if _NET is None:
        if not os.path.isfile(MODEL_PATH):
            raise UserError(f"The pose model '{MODEL_PATH}' is missing: reinstall the extension")
        _NET = cv2.dnn.readNetFromTFLite(MODEL_PATH)
    return _NET


def box_round(points_px, scale=BOX_SCALE):
    """The crop (centre (2,), side) round (N, 2) pixel points: their box's centre, its longer side
    times ``scale``."""
    points = np.asarray(points_px, dtype=float).reshape(-1, 2)
    low, high = points.min(axis=0), points.max(axis=0)
    return (low + high) / 2.0, float(max(high - low) * scale)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _refined(landmarks, heatmaps):
    """Crop pixel landmarks (33+, 2) moved to their heatmap's local weighted centre where it is sure."""
    out = landmarks.copy()
    cells = heatmaps.shape[-1]
    stride = INPUT_SIZE / cells
    for k in range(33):
        u, v = landmarks[k] / stride
        iu, iv = int(round(u - 0.5)), int(round(v - 0.5))
        x0, x1 = max(iu - _HEAT_RADIUS, 0), min(iu + _HEAT_RADIUS + 1, cells)
        y0, y1 = max(iv - _HEAT_RADIUS, 0), min(iv + _HEAT_RADIUS + 1, cells)
        if x0 >= x1 or y0 >= y1:
            continue
        w = _sigmoid(heatmaps[k, y0:y1, x0:x1])
        if w.max() < _HEAT_MIN:
            continue
        gy, gx = np.mgrid[y0:y1, x0:x1]
        out[k] = np.array([((gx + 0.5) * w).sum(), ((gy + 0.5) * w).sum()]) / w.sum() * stride
    return out


def detect(image_bgr, crop):
    """BlazePose on the square ``crop`` (centre (2,) px, side px) of a BGR frame: a ``Detection``."""
    centre, side = np.asarray(crop[0], dtype=float), float(crop[1])
    k = side / INPUT_SIZE
    # A crop position (pixel edges at integers, as the model's landmarks and our pixels count)
    # -> the frame's: offset + k * (u, v). OpenCV's warp counts from pixel centres, and takes
    # the inverse map.
    offset = centre - k * INPUT_SIZE / 2.0
    shift = offset + 0.5 * k - 0.5
    to_crop = np.array([[1.0 / k, 0.0, -shift[0] / k], [0.0, 1.0 / k, -shift[1] / k]])
    if image_bgr.ndim == 2:  # a grey image sequence
        image_bgr = cv2.cvtColor(image_bgr, cv2.COLOR_GRAY2BGR)
    patch = cv2.warpAffine(image_bgr, to_crop, (INPUT_SIZE, INPUT_SIZE), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    blob = cv2.cvtColor(patch, cv2.COLOR_BGR2RGB).astype(np.float32).transpose(2, 0, 1)[None] / 255.0
    net = model()
    net.setInput(blob)
    outputs = net.forward(net.getUnconnectedOutLayersNames())
    landmarks = next(o for o in outputs if o.size == 39 * 5).reshape(39, 5)
    presence = float(next(o for o in outputs if o.size == 1).ravel()[0])
    heatmaps = next((o[0] for o in outputs if o.ndim == 4 and o.shape[1] == 39), None)
    crop_xy = landmarks[:, :2] if heatmaps is None else np.vstack([_refined(landmarks[:, :2], heatmaps), landmarks[33:, :2]])
    xy = crop_xy * k + offset
    circle = xy[_CIRCLE] - xy[_CENTRE]
    next_crop = (xy[_CENTRE].copy(), float(2.0 * np.hypot(*circle) * CROP_SCALE))
    return Detection(xy[_INDEX], _sigmoid(landmarks[_INDEX, 3]), presence, next_crop)


def detections(image_of, frames, seeds):
    """Detect on the scene ``frames``, yielding (frame, Detection or None: no person) in the order
    run: from the first seed to the last frame, then from the first seed back to the first frame.

    image_of(frame) -> BGR image; seeds: {frame: crop} (``box_round`` of the drawn lines), at
    least one. A seeded frame takes its seed; the others the crop the frame before (in the order
    run) placed. A frame with no person keeps the last crop for the next."""
    if not seeds:
        raise UserError("Detecting joints needs the person's place on one frame: draw the limbs' lines on a frame first")
    frames = sorted(frames)
    first = min(seeds)
    for order in ([f for f in frames if f >= first], [f for f in reversed(frames) if f < first]):
        crop = seeds[first]
        for frame in order:
            crop = seeds.get(frame, crop)
            detection = detect(image_of(frame), crop)
            if detection.presence < MIN_PRESENCE or not detection.next_crop[1] > 1.0:
                yield frame, None
                continue
            crop = detection.next_crop
            yield frame, detection


def detect_frames(image_of, frames, seeds):
    """{frame: Detection or None} of ``detections``."""
    return dict(detections(image_of, frames, seeds))
