"""Rendering frames and writing them to video: what the ``render`` command and the demo share.

Frames are rendered to PNG and written to an H.264 MP4 through Blender's own FFmpeg output (the
PNGs as an image strip of a throw-away scene); where that cannot write H.264 OpenCV writes
MPEG-4 Part 2 instead, and says so. Workbench needs an OpenGL
context; without one (no EGL) Blender aborts the whole process instead of raising, so it is first
tried in a throw-away subprocess, and Cycles on the CPU takes over when that dies.
"""
import contextlib
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

from .errors import UserError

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


def overlay_lines(bpy, scene, frame, size, armature=None, view=0):
    """[(start px, end px, BGR colour)] of the features and solved bones on ``frame`` of ``armature``
    (default: every armature with a clip) in ``view`` (an index of ``properties.actor_views``), in output pixels."""
    from . import coords, overlay
    from .keying import RESIDUAL_PROPERTY
    from .properties import actor_views

    lines = []
    chosen = [armature] if armature is not None else [o for o in scene.objects if o.type == 'ARMATURE']
    for armature in (o for o in chosen if o.vas.clip is not None):
        if view >= len(actor_views(armature)):
            continue
        for label in overlay.feature_labels(armature, frame, view):
            r, g, b, _ = label.colour
            lines.append((*coords.normalised_to_pixels(label.image, size), (b * 255, g * 255, r * 255)))
        solved = overlay.model_bones(bpy.context, armature, actor_views(armature)[view]) if RESIDUAL_PROPERTY in armature else None
        if solved is not None:
            for head, tail, (r, g, b, _) in zip(*solved, overlay.bone_colours(armature, frame)):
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


def over_footage(image, footage):
    """A transparent film's render ``image`` (BGRA) laid over ``footage`` (the video's frame, BGR or
    grey, any size: stretched to the render's, as the clip fills the camera frame; None: black), as BGR."""
    import cv2

    image = _as_8_bit(image)
    h, w = image.shape[:2]
    if footage is None:
        background = np.zeros((h, w, 3), np.uint8)
    else:
        footage = _as_8_bit(footage)
        background = cv2.cvtColor(footage, cv2.COLOR_GRAY2BGR) if footage.ndim == 2 else footage[..., :3]
        if background.shape[:2] != (h, w):
            background = cv2.resize(background, (w, h), interpolation=cv2.INTER_AREA)
    if image.ndim != 3 or image.shape[2] != 4:
        return image
    # Blender writes a PNG's alpha straight (not premultiplied).
    alpha = image[..., 3:4].astype(np.float32) / 255.0
    return np.round(image[..., :3] * alpha + background * (1.0 - alpha)).astype(np.uint8)


def _as_8_bit(image):
    """``image`` as uint8: a 16-bit frame (PNG, an image sequence) scaled down, a float one (EXR) from 0-1."""
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image // 257).astype(np.uint8)
    return np.clip(np.round(np.asarray(image, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def set_png_output(render, alpha=False):
    """Write frames as 8-bit PNG (RGBA with ``alpha``); 5.x chooses the image media type before the
    format (a scene saved to output video has only FFMPEG there)."""
    settings = render.image_settings
    if "media_type" in settings.bl_rna.properties:
        settings.media_type = 'IMAGE'
    settings.file_format = 'PNG'
    settings.color_mode = 'RGBA' if alpha else 'RGB'
    settings.color_depth = '8'


def only_armature_rendered(scene, armature):
    """Leave every other armature out of the render, with the objects parented to it or deformed by it."""
    def belongs_to(obj):
        owners = {obj.parent} | {m.object for m in obj.modifiers if m.type == 'ARMATURE'}
        return {o for o in owners if o is not None and o.type == 'ARMATURE'}

    for obj in scene.objects:
        owners = {obj} if obj.type == 'ARMATURE' else belongs_to(obj)
        if owners and armature not in owners:
            obj.hide_render = True


# How far behind what it looks at a side camera stands (it is orthographic: only its direction counts).
SIDE_CAMERA_BACK_M = 20.0


def side_camera(bpy, scene, span_m, yaw, name="Side View"):
    """An orthographic camera showing ``span_m`` metres across its longer side, looking level along
    (-sin yaw, cos yaw, 0) (yaw in radians about Z: 0 looks along +Y, pi/2 along -X); place it with
    ``aim_side_camera``."""
    data = bpy.data.cameras.new(name)
    data.type, data.ortho_scale = 'ORTHO', span_m
    data.clip_end = 5.0 * SIDE_CAMERA_BACK_M
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.rotation_mode = 'XYZ'
    obj.rotation_euler = (math.pi / 2.0, 0.0, yaw)
    return obj


def side_camera_axis(camera_obj):
    """The world direction (3,) a level camera from ``side_camera`` looks along."""
    yaw = camera_obj.rotation_euler[2]
    return np.array([-math.sin(yaw), math.cos(yaw), 0.0])


def aim_side_camera(camera_obj, target, height_m=1.0):
    """Stand the side camera ``SIDE_CAMERA_BACK_M`` behind ``target`` (world (3,); its height is
    ``height_m``, the middle of its picture)."""
    back = np.asarray(target, dtype=float) - SIDE_CAMERA_BACK_M * side_camera_axis(camera_obj)
    camera_obj.location = (back[0], back[1], height_m)


def camera_view_pixels(scene, camera_obj, points, size):
    """(N, 2) pixels (x right, y down) of the world ``points`` in the ``size`` (w, h) picture of
    ``camera_obj`` (the scene's render resolution must have that aspect)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    w, h = size
    view = np.array([tuple(world_to_camera_view(scene, camera_obj, Vector(tuple(p))))[:2] for p in np.asarray(points)])
    return np.column_stack([view[:, 0] * w, (1.0 - view[:, 1]) * h]).reshape(-1, 2)


def mark_side_view(image, camera_obj, scene, towards_camera="<- to the camera"):
    """The floor's line (z = 0) under the side camera's target and which way the video camera is
    (``towards_camera``), drawn on a side-view frame; returns the frame."""
    import cv2

    image = np.ascontiguousarray(image)
    h, w = image.shape[:2]
    floor = np.array(camera_obj.location) + SIDE_CAMERA_BACK_M * side_camera_axis(camera_obj)
    floor[2] = 0.0
    row = int(round(camera_view_pixels(scene, camera_obj, [floor], (w, h))[0, 1]))
    cv2.line(image, (0, row), (w, row), (150, 150, 150), 1, cv2.LINE_AA)
    cv2.putText(image, towards_camera, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (200, 200, 200), 1, cv2.LINE_AA)
    return image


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
