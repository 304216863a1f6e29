"""``render SCENE.blend --frames A-B --output VIDEO.mp4 [--engine workbench|cycles] [--size WxH] [--overlay]``.

Frames are rendered to PNG and written to the video with OpenCV, which behaves the same on both
Blender lines (the FFmpeg output settings moved between 4.5 and 5.x). Workbench needs an OpenGL
context; without one (no EGL) Blender aborts the whole process instead of raising, so it is first
tried in a throw-away subprocess, and Cycles on the CPU takes over when that dies.
"""
import os
import shutil
import signal
import subprocess
import sys
import tempfile

import numpy as np

from ..errors import UserError
from ._scene import check_output, open_scene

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


# What the MP4 writer takes: even sizes (an odd one came out a pixel smaller, without a word) of at
# least this many pixels (a 3x3 video was written empty), up to Blender's largest resolution.
_MIN_SIZE, _MAX_SIZE = 16, 65536


def _size(text, scene):
    if not text:
        w, h = scene.render.resolution_x, scene.render.resolution_y
        where = f"the scene's resolution {w}x{h}"
    else:
        try:
            w, h = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise UserError(f"--size must look like 640x360, got '{text}'") from None
        if w <= 0 or h <= 0:
            raise UserError(f"--size must be positive, got '{text}'")
        where = f"--size {text}"
    if not (_MIN_SIZE <= w <= _MAX_SIZE and _MIN_SIZE <= h <= _MAX_SIZE and w % 2 == 0 and h % 2 == 0):
        raise UserError(f"{where}: the video needs an even width and height from {_MIN_SIZE} to {_MAX_SIZE} pixels; "
                        "give one with --size, e.g. 640x360")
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


def _sources(bpy):
    """(role, path) of the files the scene reads: its movie clips."""
    return [(f"movie of clip '{clip.name}'", bpy.path.abspath(clip.filepath)) for clip in bpy.data.movieclips if clip.filepath]


def run(args):
    bpy = open_scene(args.scene)
    check_output(args.output, keep=[("input scene", args.scene)] + _sources(bpy))
    import cv2

    scene = bpy.context.scene
    width, height = _size(args.size, scene)
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    engine = use_engine(scene, args.engine)
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    fps = scene.render.fps / scene.render.fps_base
    first, last = args.frames
    # The video is written beside the frames and moved over --output only when it is whole: a
    # render that fails or is stopped leaves a video that was there before as it was.
    with tempfile.TemporaryDirectory(prefix="vas-render-") as tmp:
        video = os.path.join(tmp, "video" + os.path.splitext(args.output)[1])
        writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not writer.isOpened():
            raise UserError(f"Cannot write the video '{args.output}': give it a .mp4 name")
        # Ctrl-C is taken between frames: raised inside Blender's render (in the engine's Python
        # code) it was printed and swallowed, and the render went on.
        stop = []
        interrupt = signal.signal(signal.SIGINT, lambda *_: stop.append(True))
        try:
            for frame in range(first, last + 1):
                if stop:
                    raise KeyboardInterrupt
                image = render_frame(bpy, scene, frame, tmp)
                if args.overlay:
                    draw_lines(image, overlay_lines(bpy, scene, frame, (width, height)))
                writer.write(image)
                print(f"render: frame {frame} ({frame - first + 1}/{last - first + 1}, {engine})", file=sys.stderr, flush=True)
            if stop:
                raise KeyboardInterrupt
        finally:
            signal.signal(signal.SIGINT, interrupt)
            writer.release()
        written = cv2.VideoCapture(video)
        count = int(written.get(cv2.CAP_PROP_FRAME_COUNT)) if written.isOpened() else 0
        written.release()
        if count != last - first + 1:
            raise UserError(f"The video encoder wrote {count} of {last - first + 1} frames, so '{args.output}' was not written: "
                            "try another --size")
        try:
            shutil.move(video, args.output)
        except OSError as exc:
            raise UserError(f"Cannot write the video '{args.output}' ({exc}): choose another --output") from None
    return 0
