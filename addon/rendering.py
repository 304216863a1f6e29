"""Rendering frames and writing them to video: what the ``render`` command and the demo share.

Frames are rendered to PNG and written to the video with OpenCV, which behaves the same on both
Blender lines (the FFmpeg output settings moved between 4.5 and 5.x). Workbench needs an OpenGL
context; without one (no EGL) Blender aborts the whole process instead of raising, so it is first
tried in a throw-away subprocess, and Cycles on the CPU takes over when that dies.
"""
import contextlib
import os
import subprocess
import sys

import numpy as np

_PROBE = (
    "import bpy; s = bpy.context.scene; s.render.engine = 'BLENDER_WORKBENCH'; "
    "s.render.resolution_x = s.render.resolution_y = 8; bpy.ops.render.render()"
)
_CYCLES_SAMPLES = 16
_FAR_PX = 2.0**24


def workbench_works():
    """True when a Workbench render survives in a subprocess of this Blender."""
    import bpy

    # bpy as a Python module has no binary path: this interpreter can import bpy itself.
    if bpy.app.binary_path:
        command = [bpy.app.binary_path, "-b", "--factory-startup", "--python-expr", _PROBE]
    else:
        command = [sys.executable, "-c", _PROBE]
    try:
        return subprocess.run(command, capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def use_engine(scene, engine):
    """Set ``scene`` to render with 'workbench' (when it can start here) or 'cycles'; return the one used."""
    if engine == "workbench":
        if workbench_works():
            scene.render.engine = 'BLENDER_WORKBENCH'
            return "workbench"
        print("render: Workbench cannot start here (no OpenGL/EGL); rendering with Cycles on the CPU", file=sys.stderr)
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = _CYCLES_SAMPLES
    return "cycles"


def overlay_lines(bpy, scene, frame, size):
    """[(start px, end px, BGR colour)] of every armature's features and solved bones on ``frame``, in output pixels."""
    from . import coords, overlay
    from .keying import RESIDUAL_PROPERTY

    lines = []
    for armature in (o for o in scene.objects if o.type == 'ARMATURE' and o.vas.clip is not None):
        for label in overlay.feature_labels(armature, frame):
            r, g, b, _ = label.colour
            lines.append((*coords.normalised_to_pixels(label.image, size), (b * 255, g * 255, r * 255)))
        solved = overlay.model_bones(bpy.context, armature) if RESIDUAL_PROPERTY in armature else None
        if solved is not None:
            r, g, b, _ = overlay.residual_colour(float(armature[RESIDUAL_PROPERTY]))
            for head, tail in zip(*solved):
                lines.append((*coords.normalised_to_pixels(np.stack([head, tail]), size), (b * 255, g * 255, r * 255)))
    return lines


def draw_lines(image, lines):
    """Draw ``overlay_lines`` output onto ``image`` (BGR), in place."""
    import cv2

    def point(p):
        # cv2 takes 32-bit pixel coordinates; a line far off the frame (a bad import) is clipped anyway.
        return tuple(int(round(v)) for v in np.clip(np.asarray(p, dtype=float), -_FAR_PX, _FAR_PX))

    for start, end, colour in lines:
        cv2.line(image, point(start), point(end), colour, 2, cv2.LINE_AA)


def render_frame(bpy, scene, frame, directory):
    """Render ``frame`` through a PNG in ``directory``; return it as OpenCV reads it (BGR, or BGRA
    when the film is transparent)."""
    import cv2

    scene.frame_set(frame)
    scene.render.filepath = os.path.join(directory, f"{frame:06d}.png")
    bpy.ops.render.render(write_still=True)
    return cv2.imread(scene.render.filepath, cv2.IMREAD_UNCHANGED)


@contextlib.contextmanager
def mp4_writer(path, fps, size, unwritable):
    """An OpenCV writer of the MP4 video ``path`` ((width, height) pixels at ``fps``), released on
    leaving the block; OSError with the message ``unwritable`` when it cannot be opened (inside
    ``files.replacing``, which says so naming the video)."""
    import cv2

    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), tuple(size))
    if not writer.isOpened():
        raise OSError(unwritable)
    try:
        yield writer
    finally:
        writer.release()
