"""A synthetic video for the line tracker: a textured 2D figure that walks and swings its limbs.

Each limb is a strip of its own random texture warped onto a textured background, so the truth
(each limb's axis from joint to joint) is known exactly on every frame. Used until the sample
walker can be rendered with a textured body, and by the tracking benchmark at 1280x720.
"""
import cv2
import numpy as np

# name, parent joint, length, width (at 640x360), base angle (deg, image y down), swing (deg), phase
LIMBS = (
    ("Spine", "pelvis", 90, 34, -90, 6, 0.0),
    ("Head", "Spine", 36, 30, -90, 10, 0.7),
    ("UpperArm.L", "Spine", 58, 18, 130, 30, 0.0),
    ("Forearm.L", "UpperArm.L", 52, 15, 20, 25, 0.5),
    ("UpperArm.R", "Spine", 58, 18, 50, -30, 1.0),
    ("Forearm.R", "UpperArm.R", 52, 15, -20, -25, 1.5),
    ("Thigh.L", "pelvis", 72, 24, 110, 15, 3.1),
    ("Shin.L", "Thigh.L", 68, 20, -10, 15, 3.6),
    ("Thigh.R", "pelvis", 72, 24, 70, -15, 0.0),
    ("Shin.R", "Thigh.R", 68, 20, 10, -15, 0.5),
)
NAMES = tuple(limb[0] for limb in LIMBS)
# Legs first, then the spine and head, then the arms in front.
DRAW_ORDER = (6, 7, 8, 9, 0, 1, 2, 3, 4, 5)
PERIOD_FRAMES = 36.0
# Limb ends reach this far past the joints (in units of the limb width), like flesh round a joint.
_PAD = 0.35


def _texture(rng, shape, mean):
    fine = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 1.2)
    coarse = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 3.0)
    image = mean + 55 * fine / fine.std() + 35 * coarse / coarse.std()
    return np.clip(image, 0, 255).astype(np.uint8)


def figure_joints(frame, scale, copies=1):
    """Joint positions (OpenCV pixel-centre coordinates) of every limb of ``copies`` figures.

    Returns (copies, limbs, 2, 2): each limb's start and end joint.
    """
    out = np.zeros((copies, len(LIMBS), 2, 2))
    phase_time = 2 * np.pi * frame / PERIOD_FRAMES
    for c in range(copies):
        # Walks right and back, staying in the picture however long the video.
        pelvis = np.array([140 + 150 * c + 120 * np.sin(frame / 40), 190 + 6 * np.sin(phase_time * 2 + c)]) * scale
        ends, angles = {"pelvis": pelvis}, {"pelvis": 0.0}
        for i, (name, parent, length, _width, base, swing, phase) in enumerate(LIMBS):
            parent_angle = angles[parent] if parent != "pelvis" else 0.0
            angle = np.radians(base + swing * np.sin(phase_time + phase + c)) + (parent_angle if parent not in ("pelvis", "Spine") else 0.0)
            start = ends[parent]
            end = start + length * scale * np.array([np.cos(angle), np.sin(angle)])
            ends[name], angles[name] = end, angle
            out[c, i] = start, end
    return out


def render_frames(count, size=(640, 360), copies=1, seed=7):
    """Yield (BGR image, truth lines (copies * limbs, 2, 2) in our pixel convention) per frame."""
    width, height = size
    scale = width / 640
    rng = np.random.default_rng(seed)
    # A room is smoother and duller than clothes: blurred, low-contrast texture.
    background = cv2.GaussianBlur(_texture(rng, (height, width), 110), (0, 0), 4.0 * scale)
    textures = [
        [_texture(rng, (int(w * scale), int((length + 2 * _PAD * w) * scale)), rng.uniform(80, 170)) for (_n, _p, length, w, *_r) in LIMBS]
        for _ in range(copies)
    ]
    for frame in range(count):
        canvas = background.copy()
        joints = figure_joints(frame, scale, copies)
        for c in range(copies):
            for i in DRAW_ORDER:
                start, end = joints[c, i]
                texture = textures[c][i]
                rows = texture.shape[0]
                direction = (end - start) / np.linalg.norm(end - start)
                normal = np.array([-direction[1], direction[0]])
                pad = _PAD * LIMBS[i][3] * scale
                origin = start - pad * direction - (rows - 1) / 2 * normal
                warp = np.array([[direction[0], normal[0], origin[0]], [direction[1], normal[1], origin[1]]])
                cv2.warpAffine(texture, warp, size, dst=canvas, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        truth = joints.reshape(-1, 2, 2) + 0.5
        yield cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR), truth


def write_movie(path, count, size=(640, 360), copies=1, fps=24.0):
    """Write an MP4 of ``count`` frames; return the truth lines (count, copies * limbs, 2, 2)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    assert writer.isOpened(), "OpenCV could not open an MP4 writer"
    truth = []
    for image, lines in render_frames(count, size, copies):
        writer.write(image)
        truth.append(lines)
    writer.release()
    return np.array(truth)


def write_sequence(folder, count, size=(640, 360), first_number=1):
    """Write PNG files frame_0001.png ...; return (first file path, truth lines)."""
    folder.mkdir(parents=True, exist_ok=True)
    truth = []
    for n, (image, lines) in enumerate(render_frames(count, size)):
        cv2.imwrite(str(folder / f"frame_{first_number + n:04d}.png"), image)
        truth.append(lines)
    return folder / f"frame_{first_number:04d}.png", np.array(truth)
