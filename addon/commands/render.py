"""``render SCENE.blend --frames A-B --output VIDEO.mp4 [--engine workbench|cycles] [--size WxH] [--overlay]``.

Frames are rendered to PNG and written to the video with OpenCV, which behaves the same on both
Blender lines (the FFmpeg output settings moved between 4.5 and 5.x). Workbench needs an OpenGL
context; without one (no EGL) Blender aborts the whole process instead of raising, so it is first
tried in a throw-away subprocess, and Cycles on the CPU takes over when that dies.
"""
import os
import subprocess
import sys
import tempfile

import numpy as np

from ..errors import UserError
from ._scene import open_scene

_PROBE = (
    "import bpy; s = bpy.context.scene; s.render.engine = 'BLENDER_WORKBENCH'; "
    "s.render.resolution_x = s.render.resolution_y = 8; bpy.ops.render.render()"
)
_CYCLES_SAMPLES = 16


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


def _size(text, scene):
    if not text:
        return scene.render.resolution_x, scene.render.resolution_y
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size must look like 640x360, got '{text}'") from None
    if w <= 0 or h <= 0:
        raise UserError(f"--size must be positive, got '{text}'")
    return w, h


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
    from .. import coords, overlay
    from ..keying import RESIDUAL_PROPERTY

    lines = []
    for armature in (o for o in scene.objects if o.type == 'ARMATURE' and o.vas.clip is not None):
        indices, image = overlay.frame_features(armature, frame)
        for i, ends in zip(indices, image):
            r, g, b, _ = overlay.bone_colour(armature.vas.features[i].bone)
            lines.append((*coords.normalised_to_pixels(ends, size), (b * 255, g * 255, r * 255)))
        solved = overlay.model_bones(bpy.context, armature) if RESIDUAL_PROPERTY in armature else None
        if solved is not None:
            r, g, b, _ = overlay.residual_colour(float(armature[RESIDUAL_PROPERTY]))
            for head, tail in zip(*solved):
                lines.append((*coords.normalised_to_pixels(np.stack([head, tail]), size), (b * 255, g * 255, r * 255)))
    return lines


def draw_lines(image, lines):
    """Draw ``overlay_lines`` output onto ``image`` (BGR), in place."""
    import cv2

    for start, end, colour in lines:
        cv2.line(image, tuple(int(round(v)) for v in start), tuple(int(round(v)) for v in end), colour, 2, cv2.LINE_AA)


def render_frame(bpy, scene, frame, directory):
    """Render ``frame`` through a PNG in ``directory``; return it as OpenCV reads it (BGR, or BGRA
    when the film is transparent)."""
    import cv2

    scene.frame_set(frame)
    scene.render.filepath = os.path.join(directory, f"{frame:06d}.png")
    bpy.ops.render.render(write_still=True)
    return cv2.imread(scene.render.filepath, cv2.IMREAD_UNCHANGED)


def run(args):
    bpy = open_scene(args.scene)
    import cv2

    scene = bpy.context.scene
    width, height = _size(args.size, scene)
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    engine = use_engine(scene, args.engine)
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    fps = scene.render.fps / scene.render.fps_base
    first, last = args.frames
    writer = cv2.VideoWriter(args.output, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise UserError(f"Cannot write the video '{args.output}': choose an existing folder and a .mp4 name")
    with tempfile.TemporaryDirectory(prefix="vas-render-") as tmp:
        try:
            for frame in range(first, last + 1):
                image = render_frame(bpy, scene, frame, tmp)
                if args.overlay:
                    draw_lines(image, overlay_lines(bpy, scene, frame, (width, height)))
                writer.write(image)
                print(f"render: frame {frame} ({frame - first + 1}/{last - first + 1}, {engine})", file=sys.stderr, flush=True)
        finally:
            writer.release()
    return 0
