"""Rendering frames and writing them to video: what the ``render`` command and the demo share.

Frames are rendered to PNG and written to an H.264 MP4 through Blender's own FFmpeg output (the
PNGs as an image strip of a throw-away scene); where that cannot write H.264 OpenCV writes
MPEG-4 Part 2 instead, and says so. Workbench needs an OpenGL
context; without one (no EGL) Blender aborts the whole process instead of raising, so it is first
tried in a throw-away subprocess, and Cycles on the CPU takes over when that dies.
"""
import contextlib
import os
import subprocess
import sys
import tempfile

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


def overlay_lines(bpy, scene, frame, size, armature=None):
    """[(start px, end px, BGR colour)] of the features and solved bones on ``frame`` of ``armature``
    (default: every armature with a clip), in output pixels."""
    from . import coords, overlay
    from .keying import RESIDUAL_PROPERTY

    lines = []
    chosen = [armature] if armature is not None else [o for o in scene.objects if o.type == 'ARMATURE']
    for armature in (o for o in chosen if o.vas.clip is not None):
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


def only_armature_rendered(scene, armature):
    """Leave every other armature out of the render, with the objects parented to it or deformed by it."""
    def belongs_to(obj):
        owners = {obj.parent} | {m.object for m in obj.modifiers if m.type == 'ARMATURE'}
        return {o for o in owners if o is not None and o.type == 'ARMATURE'}

    for obj in scene.objects:
        owners = {obj} if obj.type == 'ARMATURE' else belongs_to(obj)
        if owners and armature not in owners:
            obj.hide_render = True


# The codecs as OpenCV reads them back from a video (CAP_PROP_FOURCC).
H264_FOURCCS = ("h264", "avc1")


def fourcc_of(path):
    """The four-character code of the video at ``path`` as OpenCV reads it ('h264'), and its frame count."""
    import cv2

    capture = cv2.VideoCapture(path)
    try:
        if not capture.isOpened():
            return "", 0
        code = int(capture.get(cv2.CAP_PROP_FOURCC))
        return code.to_bytes(4, "little").decode("ascii", "replace").lower(), int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()


def _set_video_output(render):
    """H.264 in an MP4 through Blender's FFmpeg; 5.x chooses the video media type before the format."""
    settings = render.image_settings
    if "media_type" in settings.bl_rna.properties:
        settings.media_type = 'VIDEO'
    settings.file_format = 'FFMPEG'
    render.ffmpeg.format = 'MPEG4'
    render.ffmpeg.codec = 'H264'
    render.ffmpeg.constant_rate_factor = 'HIGH'


def encode_h264(frames, path, fps, size):
    """Write the PNG files ``frames`` (in order, ``size`` pixels) to the H.264 MP4 ``path`` with
    Blender's own FFmpeg; True when the video came out whole and H.264."""
    import bpy

    if not frames or not bpy.app.ffmpeg.supported:
        return False
    scene = bpy.data.scenes.new("vas-video")
    try:
        strips = scene.sequence_editor_create()
        strips = strips.strips if hasattr(strips, "strips") else strips.sequences  # 4.5 has both, 5.x only strips
        strip = strips.new_image("frames", frames[0], 1, 1)
        for frame in frames[1:]:
            strip.elements.append(os.path.basename(frame))
        scene.frame_start, scene.frame_end = 1, len(frames)
        render = scene.render
        render.resolution_x, render.resolution_y, render.resolution_percentage = *size, 100
        render.fps = max(int(round(fps)), 1)
        render.fps_base = render.fps / fps
        # The frames are already as they should look: no second view transform.
        scene.view_settings.view_transform = 'Standard'
        scene.view_settings.look = 'None'
        render.use_sequencer = True
        _set_video_output(render)
        render.use_file_extension = False
        render.filepath = path
        bpy.ops.render.render(animation=True, scene=scene.name)
    except (RuntimeError, TypeError, ValueError):
        return False
    finally:
        bpy.data.scenes.remove(scene)
    code, count = fourcc_of(path)
    return code in H264_FOURCCS and count == len(frames)


class _VideoFrames:
    """What ``mp4_writer`` yields: ``write(image)`` keeps each BGR frame as a PNG for the encoder."""

    def __init__(self, directory):
        self.directory = directory
        self.frames = []
        self.codec = None  # 'H.264' or 'MPEG-4 Part 2' once written

    def write(self, image):
        import cv2

        path = os.path.join(self.directory, f"{len(self.frames):06d}.png")
        if not cv2.imwrite(path, image[..., :3] if image.ndim == 3 else image):
            raise UserError(f"Cannot write the video's frame {path}: free some space in the temporary folder")
        self.frames.append(path)


def _write_mpeg4(frames, path, fps, size, unwritable):
    import cv2

    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), tuple(size))
    if not writer.isOpened():
        raise OSError(unwritable)
    try:
        for frame in frames:
            writer.write(cv2.imread(frame))
    finally:
        writer.release()


@contextlib.contextmanager
def mp4_writer(path, fps, size, unwritable):
    """A writer of the MP4 video ``path`` ((width, height) pixels at ``fps``): frames given to its
    ``write`` in the block are encoded as H.264 on leaving it (OpenCV's MPEG-4 Part 2, with a line
    on stderr, where Blender cannot write H.264: no FFmpeg, or an odd size); OSError with the
    message ``unwritable`` when neither can (inside ``files.replacing``, which says so naming the
    video). Its ``codec`` says which was written."""
    with tempfile.TemporaryDirectory(prefix="vas-video-") as directory:
        frames = _VideoFrames(directory)
        yield frames
        if encode_h264(frames.frames, path, fps, size):
            frames.codec = "H.264"
            return
        print(f"video: Blender's FFmpeg did not write {os.path.basename(path)} as H.264 here, so it is MPEG-4 Part 2 "
              "(OpenCV), which some players and browsers do not play", file=sys.stderr, flush=True)
        _write_mpeg4(frames.frames, path, fps, size, unwritable)
        frames.codec = "MPEG-4 Part 2"
