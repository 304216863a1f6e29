"""``render SCENE.blend [--armature A] [--frames A-B] --output VIDEO.mp4 [--engine workbench|cycles] [--size WxH] [--overlay]
[--no-footage]``: the armature's video behind what is rendered, unless --no-footage.

How frames are rendered and written, and how the engine is chosen: ``addon.rendering``.
"""
import contextlib
import signal
import tempfile

from .. import files
from ..errors import UserError
from ..keying import RESIDUAL_PATH, channelbag
from ..coords import clip_frame_range
from ..rendering import (draw_lines, mp4_writer, only_armature_rendered, over_footage, overlay_lines, render_frame, set_png_output,
                         use_engine)
from ._scene import choose_armature, open_checked, progress, say, scene_range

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


def solved_range(armature):
    """(first, last) of the frames the armature's solve keyed, or None."""
    bag = channelbag(armature, create=False)
    fcurve = bag.fcurves.find(RESIDUAL_PATH) if bag else None
    if fcurve is None or not len(fcurve.keyframe_points):
        return None
    frames = [int(round(k.co[0])) for k in fcurve.keyframe_points]
    return min(frames), max(frames)


def _frames(args, bpy, armature):
    """--frames, else the armature's solved frames, else the scene's range; and where they came from."""
    if args.frames:
        return args.frames, "--frames"
    solved = None if armature is None else solved_range(armature)
    if solved is not None:
        return solved, f"the frames {armature.name}'s solve keyed"
    return scene_range(bpy), "the scene's frame range"


def _footage(args, bpy, armature):
    """The clip to lay behind the render: the armature's (else the scene's active clip) when the
    scene camera is the one that filmed it; None with --no-footage, without a clip, or (said in a
    line) through another camera."""
    if args.no_footage:
        return None
    scene = bpy.context.scene
    clip = armature.vas.clip if armature is not None else scene.active_clip
    if clip is None:
        return None
    filmed_by = armature.vas.camera if armature is not None else None
    if filmed_by is not None and filmed_by != scene.camera:
        progress(f"render: the scene camera '{scene.camera.name}' is not the one that filmed '{clip.name}' ('{filmed_by.name}'): "
                 f"rendered without the footage (make '{filmed_by.name}' the scene camera to see it behind the rig)")
        return None
    return clip


def _footage_frames(clip):
    """A colour ``tracker.FrameSource`` over the clip; UserError naming the file and the way out."""
    from ..ops_track import frame_source

    try:
        # Read in order, once: one block of frames in memory is enough.
        return frame_source(clip, color=True, cached_blocks=1)
    except UserError as exc:
        raise UserError(f"{exc}: the footage behind the rig (clip '{clip.name}') cannot be read; fix the clip's file "
                        "path, or give --no-footage to render the scene alone") from None


def _footage_frame(footage, frame, covered, clip, missing):
    """The clip's frame behind scene ``frame``, None (black) outside the clip or past the end of its
    file (shorter than Blender counted it: said once)."""
    if not covered[0] <= frame <= covered[1] or missing:
        return None
    try:
        return footage.image(frame)
    except UserError:
        missing.append(frame)
        progress(f"render: the file of clip '{clip.name}' ends before frame {frame}: the frames from there on are rendered on black")
        return None


def run(args):
    bpy = open_checked(args.scene, [("--output", args.output)])
    scene = bpy.context.scene
    armature = choose_armature(bpy, args.armature, required=False)
    if armature is not None:
        only_armature_rendered(scene, armature)
    (first, last), chosen = _frames(args, bpy, armature)
    if scene.camera is None:
        raise UserError(f"Scene '{scene.name}' of {args.scene} has no camera to render through: set the scene camera "
                        "(Scene Properties > Camera) and save the scene")
    width, height = _size(args.size, scene)
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    engine = use_engine(scene, args.engine)
    clip = _footage(args, bpy, armature)
    # Over the footage the film is transparent, and the clip's frame shows where nothing was rendered.
    scene.render.film_transparent = clip is not None
    set_png_output(scene.render, alpha=clip is not None)
    fps = scene.render.fps / scene.render.fps_base
    progress(f"render: frames {first}-{last} ({chosen})" + (f", armature {armature.name}" if armature else "")
             + (f", over the footage of clip '{clip.name}'" if clip is not None else ""))
    footage = None if clip is None else _footage_frames(clip)
    covered = None if clip is None else clip_frame_range(clip)
    missing = []  # the frames the clip's file did not have
    if covered is not None and (first < covered[0] or last > covered[1]):
        progress(f"render: clip '{clip.name}' covers frames {covered[0]}-{covered[1]}: the frames outside it are rendered on black")
    # The frames go to a temporary folder, the video to a temporary file beside --output, renamed
    # over it only when it holds every frame: a render that fails or is stopped leaves a video that
    # was there before as it was.
    with tempfile.TemporaryDirectory(prefix="vas-render-") as tmp, \
            contextlib.closing(footage) if footage is not None else contextlib.nullcontext(), \
            files.replacing(args.output, "the video", files.check_video(last - first + 1)) as video:
        with mp4_writer(video, fps, (width, height), "Cannot start an MP4 video there: give it a .mp4 name, or free some space") as writer:
            # Ctrl-C is taken between frames: raised inside Blender's render (in the engine's
            # Python code) it was printed and swallowed, and the render went on.
            stop = []
            interrupt = signal.signal(signal.SIGINT, lambda *_: stop.append(True))
            try:
                for frame in range(first, last + 1):
                    if stop:
                        raise KeyboardInterrupt
                    image = render_frame(bpy, scene, frame, tmp)
                    if footage is not None:
                        image = over_footage(image, _footage_frame(footage, frame, covered, clip, missing))
                    if args.overlay:
                        draw_lines(image, overlay_lines(bpy, scene, frame, (width, height), armature))
                    writer.write(image)
                    progress(f"render: frame {frame} ({frame - first + 1}/{last - first + 1}, {engine})")
                if stop:
                    raise KeyboardInterrupt
            finally:
                signal.signal(signal.SIGINT, interrupt)
    say(f"render: wrote {args.output}: frames {first}-{last}, {width}x{height}, {writer.codec}, {engine}"
        + (f", over the footage of clip '{clip.name}'" if clip is not None else ""))
    return 0
