"""One command line, two doors.

``python -m video_animation_studio <command>`` (Blender as a Python module) and
``blender -b scene.blend -c video_animation_studio <command>`` (registered on ``register``) both
call ``main``. Exit status: 0 on success, 1 on a reported error (message on stderr), 2 on bad usage.
This module imports without ``bpy`` so ``--help`` is instant; commands import what they need.
"""
import argparse
import contextlib
import importlib
import os
import sys
import tempfile

from ..solver import RESTARTS
from . import files, terminal
from .errors import UserError, logged

PROG = "video_animation_studio"
COMMANDS = {
    "demo": "film the sample walker, solve it back and render the result (--footage: the real walk)",
    "solve": "solve the armature's pose from its feature lines and key it",
    "track": "track feature lines through the video between the frames you drew",
    "render": "render the scene (optionally with the feature overlay) to a video",
    "features": "import or export feature lines as a JSON file",
    "retarget": "key a character rig with an armature's motion, its bones paired by body part",
    "calibrate": "estimate the cameras of the armature's further views from the person itself (keys nothing)",
    "review": "list the depth decisions of the armature's last solve, most frames in doubt first",
}
# Blender's own messages (a "Saved: ...png" line per rendered frame, the software renderer's EGL
# warnings, "Read blend: ...") are written to this file instead of the terminal while a command runs
# (in errors.logged's folder, not one named like the package, which would shadow it in that folder).
BLENDER_LOG = os.path.join(tempfile.gettempdir(), "video-animation-studio-logs", "blender-output.log")
OUTPUT_NOTE = (f"Summaries go to stdout, progress and errors to stderr; Blender's own messages (a 'Saved:' line per "
               f"rendered frame, EGL warnings of the software renderer, its operators' reports) go to {BLENDER_LOG}.")


def frame_range(text):
    """'A-B' or 'A' -> (A, B)."""
    start, _, end = text.partition("-")
    try:
        first, last = int(start), int(end or start)
    except ValueError:
        raise argparse.ArgumentTypeError(f"frames must look like 1-72, got '{text}'") from None
    if last < first:
        raise argparse.ArgumentTypeError(f"frame range {text} ends before it starts")
    return first, last




def restart_count(text):
    """'3' -> 3, a whole number in the Restarts setting's range (RESTARTS)."""
    low, high = RESTARTS
    try:
        count = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"restarts must be a whole number from {low} to {high}, got '{text}'") from None
    if not low <= count <= high:
        raise argparse.ArgumentTypeError(f"restarts must be a whole number from {low} to {high}, got {count}")
    return count


# The solve modes as the command line spells them (the panel's words: Whole Body, Per Bone), with the
# solver's own spelling still accepted.
MODE_CHOICES = {"whole_body": "articulated", "per_bone": "per_bone"}
MODE_ALIASES = {"articulated": "articulated"}


def solve_mode(text):
    """'whole_body' -> 'articulated': a --mode choice as the solver names it, or 'scene'."""
    if text == "scene":
        return text
    mode = MODE_CHOICES.get(text) or MODE_ALIASES.get(text)
    if mode is None:
        raise argparse.ArgumentTypeError(f"invalid choice: '{text}' (choose from scene, {', '.join(MODE_CHOICES)})")
    return mode


def _add_scene_and_armature(parser, what):
    parser.add_argument("scene", help=f"the .blend file {what}")
    parser.add_argument("--armature", help="name of the armature object (default: the scene's active object when it is an "
                        "armature, else its only armature)")


def _add_commands(subparsers):
    parsers = {name: subparsers.add_parser(name, help=help_text, description=help_text, epilog=OUTPUT_NOTE)
               for name, help_text in COMMANDS.items()}

    demo = parsers["demo"]
    demo.add_argument("--output", help="folder for the demo's files (default: output/demo, with --footage output/demo-footage)")
    demo.add_argument("--frames", type=int, default=72, help="number of frames to film (default: 72)")
    demo.add_argument("--views", type=int, choices=(1, 2), default=1,
                      help="2: film the walker from a second camera too, placed 90 degrees round, solve both views "
                      "together and report the figures beside the first view's alone (default: 1)")
    demo.add_argument("--calibrate", action="store_true",
                      help="with --views 2: start the second camera 10 degrees and 10 %% off and calibrate it from the "
                      "person (as the calibrate command does) instead of giving it to the solve")
    demo.add_argument("--leave-doubted-out", action="store_true",
                      help="track with Leave Doubted Lines Out: the solve leaves out the tracked lines the tracker doubts")
    demo.add_argument("--footage", action="store_true",
                      help="the real-footage demo instead: the shipped Sports2D walk (tests/data/footage/), solved from "
                      "its key-frame lines, drawn over the clip beside a side view, scored against the labels")
    demo.add_argument("--range", type=frame_range, metavar="A-B",
                      help="with --footage: scene frames to solve and render, e.g. 1-31 (default: the key frames' "
                      "stretch, 1-151); at least two key frames (every 10th from 1)")
    demo.add_argument("--height", type=float, default=1.65,
                      help="with --footage: her height in metres, the walker is scaled to it (default: 1.65)")
    demo.add_argument("--focal-px", type=float,
                      help="with --footage: the camera's focal length in pixels of the clip (default: the feature "
                      "file's, Sports2D's guess 1260 px)")

    solve = parsers["solve"]
    _add_scene_and_armature(solve, "holding the armature, camera and clip")
    solve.add_argument("--camera", help="name of the camera object that filmed the video (default: the armature's Camera "
                       "setting, else the scene camera)")
    solve.add_argument("--features", help="feature file (JSON) to import first; default: the features in the scene")
    solve.add_argument("--frames", type=frame_range, help="scene frames to solve, e.g. 1-72 (default: the scene's frame range); "
                       "cut to the frames with lines")
    solve.add_argument("--mode", type=solve_mode, default="scene", metavar="{scene,whole_body,per_bone}",
                       help="Whole Body fits every bone at once, Per Bone fits each bone alone and joins them; default: the "
                       "armature's Solve Mode ('articulated' is accepted for whole_body)")
    solve.add_argument("--smooth", choices=("scene", "on", "off"), default="scene",
                       help="Smooth Motion after the frame-by-frame solve: the armature's setting in the scene (default), "
                       "on or off; the choice is saved with --output")
    solve.add_argument("--restarts", type=restart_count,
                       help="when the solve loses track, solve the range again at other motion damping, up to this many "
                       "times in all, and keep the solve that fits and moves best (default: the armature's Restarts "
                       "setting; the choice is saved with --output)")
    solve.add_argument("--both-ways", choices=("scene", "on", "off"), default="scene",
                       help="from a cold start, also solve from the last frame and keep the better solve (on), or not (off); "
                            "default: the armature's Solve Both Ways setting")
    solve.add_argument("--depth-pull", choices=("scene", "on", "off"), default="scene",
                       help="where one camera cannot tell the body's depth, prefer the limbs lying across the view (on) "
                            "or not (off); default: the armature's Depth Pull setting")
    solve.add_argument("--body-model", choices=("scene", "auto", "off"), default="scene",
                       help="solve with the anatomy recognised from the rig (auto) or with its own limits only (off); "
                            "default: the armature's Body Model setting")
    solve.add_argument("--output", required=True, help="the .blend file to save the keyed result to")
    solve.add_argument("--report", help="write per-frame residuals and statuses to this JSON file")

    track = parsers["track"]
    _add_scene_and_armature(track, "holding the armature and its clip")
    track.add_argument("--frames", type=frame_range, help="scene frames to track, e.g. 1-72 (default: the scene's preview "
                       "range when it is on, else its frame range, as the Track button does)")
    track.add_argument("--output", required=True, help="the .blend file to save the tracked lines to")
    track.add_argument("--view", metavar="CAMERA", help="track only the view filmed by this camera object "
                       "(default: every view of the armature with lines drawn, each on its own clip)")
    track.add_argument("--method", choices=("flow", "pose-model"),
                       help="flow: follow the drawn lines through the video (optical flow); pose-model: find the person's "
                       "joints on every frame with the bundled pose model, placed by the drawn lines (default: the "
                       "armature's Track With)")
    track.add_argument("--leave-doubted-out", action="store_true",
                       help="write the lines the tracker doubts (confidence below 0.5) disabled, so the solve leaves them "
                       "out (the armature's Leave Doubted Lines Out; default: its setting in the scene; saved with --output)")

    render = parsers["render"]
    _add_scene_and_armature(render, "to render")
    render.add_argument("--frames", type=frame_range, help="scene frames to render, e.g. 1-72 (default: the frames the "
                        "armature's solve keyed, else the scene's frame range)")
    render.add_argument("--output", required=True, help="the video file to write (.mp4, H.264)")
    render.add_argument("--engine", choices=("workbench", "cycles"), default="workbench",
                        help="Workbench (fast; Cycles on the CPU takes over where it cannot start) or Cycles (default: workbench)")
    render.add_argument("--size", help="resolution as WxH (default: the scene's)")
    render.add_argument("--overlay", action="store_true", help="draw the armature's feature lines and solved bones over the frames")
    render.add_argument("--no-footage", action="store_true",
                        help="render the scene alone; by default the armature's video (its clip) is behind what is rendered")

    retarget = parsers["retarget"]
    _add_scene_and_armature(retarget, "holding the solved armature and the character")
    retarget.add_argument("--target", required=True, help="name of the character's armature object to key")
    retarget.add_argument("--frames", type=frame_range, help="scene frames to retarget, e.g. 1-72 (default: the armature's "
                          "solved frames, else its action's, else the scene's frame range)")
    retarget.add_argument("--output", required=True, help="the .blend file to save the keyed character to")

    calibrate = parsers["calibrate"]
    _add_scene_and_armature(calibrate, "holding the armature and its views (the first view's camera stays as it is)")
    calibrate.add_argument("--frames", type=frame_range, help="scene frames to calibrate over, e.g. 1-60 (default: the scene's "
                           "frame range); 30 to 60 frames of varied motion with lines in every view do")
    calibrate.add_argument("--synchronise", action="store_true",
                           help="also estimate each further view's frame offset (whole frames) and set it")
    calibrate.add_argument("--from-camera", action="store_true",
                           help="start from each further view's camera as it stands (placed by hand, roughly) instead of "
                           "from the views' single-view solves")
    calibrate.add_argument("--output", required=True, help="the .blend file to save the calibrated cameras to")
    calibrate.add_argument("--report", help="write each view's calibration (status, rms, frame offset) to this JSON file")

    review = parsers["review"]
    _add_scene_and_armature(review, "holding the solved armature")
    review.add_argument("--frames", type=frame_range, help="only the decisions whose frames overlap these, e.g. 1-72 "
                        "(default: all)")
    review.add_argument("--json", help="also write the decisions to this JSON file, as a list of objects")

    features = parsers["features"]
    actions = features.add_subparsers(dest="action", required=True, metavar="{export,import,import-keypoints}",
                                      help="export writes the armature's lines to --file, import reads them from it, "
                                      "import-keypoints reads a pose detector's keypoints")
    for action in ("export", "import"):
        sub = actions.add_parser(action, help=f"{action} the armature's feature lines", epilog=OUTPUT_NOTE)
        _add_scene_and_armature(sub, "holding the armature")
        sub.add_argument("--file", required=True, help="the feature file (JSON)")
        if action == "import":
            sub.add_argument("--output", required=True, help="the .blend file to save the imported features to")
            sub.add_argument("--append", action="store_true",
                             help="add the file's lines to the armature's (default: replace the armature's lines on the "
                             "frames and bones the file has lines for)")
    keys = actions.add_parser("import-keypoints", help="import a pose detector's 2D keypoints as joint lines", epilog=OUTPUT_NOTE)
    _add_scene_and_armature(keys, "holding the armature (a humanoid rig)")
    keys.add_argument("--file", required=True, help="COCO-17 or OpenPose .json, a folder of OpenPose *_keypoints.json, or a "
                      "Sports2D/Pose2Sim pixel .trc")
    keys.add_argument("--first-frame", type=int, help="scene frame of the file's first frame (default: the clip's first)")
    keys.add_argument("--append", action="store_true", help="keep lines imported before on the same frames and bones")
    keys.add_argument("--output", required=True, help="the .blend file to save the imported lines to")


def build_parser():
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Video & Animation Studio: turn a video of a person into a keyframed armature animation.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="<command>", title="commands",
                                       help="what to do; '<command> --help' tells more")
    _add_commands(subparsers)
    return parser


def main(argv=None):
    """Run one command; return the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as exc:  # argparse exits 0 on --help and 2 on bad usage
        return int(exc.code or 0)
    try:
        command = importlib.import_module(f".commands.{args.command}", __package__)
    except ModuleNotFoundError as exc:
        if exc.name != f"{__package__}.commands.{args.command}":
            raise
        print(f"{PROG}: the '{args.command}' command is not available in this version yet", file=sys.stderr)
        return 1
    try:
        with blender_output_to(BLENDER_LOG):
            return int(command.run(args) or 0)
    except UserError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Ctrl-C. Every output is written whole or not at all (``files.replacing``): the ones not
        # yet written are as they were, and those already written are named.
        done = f"; already written: {', '.join(files.written)}" if files.written else "; no output was written"
        print(f"{PROG} {args.command}: interrupted before it finished{done}", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - a bug: one line here, the traceback in a log file
        print(f"{PROG} {args.command}: {logged(args.command)}", file=sys.stderr)
        return 1


def _flush_c_streams():
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def blender_output_to(path):
    """Send what Blender writes to the process's stdout and stderr (file descriptors 1 and 2) and
    to Python's ``sys.stdout`` (its operators' reports) to ``path`` while the block runs; the
    command's summaries (``terminal.say``) and Python's ``sys.stderr`` keep the terminal. Without a
    writable ``path`` nothing is redirected."""
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        log = open(path, "wb")
    except OSError:
        yield
        return
    streams = {1: "stdout", 2: "stderr"}
    replaced = {}
    summaries = None
    with log:
        for name in streams.values():
            getattr(sys, name).flush()
        _flush_c_streams()
        saved = {fd: os.dup(fd) for fd in streams}
        try:  # from here on the descriptors and streams are put back whatever happens
            for fd, name in streams.items():
                stream = getattr(sys, name)
                # Only a stream that writes to the descriptor itself (not pytest's capture) needs a new home.
                with contextlib.suppress(AttributeError, OSError, ValueError):
                    if stream.fileno() == fd:
                        replaced[name] = stream
                        setattr(sys, name, open(os.dup(saved[fd]), "w", buffering=1, encoding=stream.encoding,
                                                errors=stream.errors))
                os.dup2(log.fileno(), fd)
            if "stdout" in replaced:
                # The terminal's stdout is the summaries'; Python's sys.stdout, where Blender prints
                # its operators' reports, writes to the log like the descriptor.
                summaries = sys.stdout
                sys.stdout = open(os.dup(log.fileno()), "w", buffering=1, encoding=summaries.encoding, errors=summaries.errors)
            # Nested inside another (whose summaries already have the terminal), nothing changes hands.
            with terminal.summaries_to(summaries) if summaries is not None else contextlib.nullcontext():
                yield
        finally:
            _flush_c_streams()
            if summaries is not None:
                sys.stdout.close()
                sys.stdout = summaries
            for name, original in replaced.items():
                getattr(sys, name).close()
                setattr(sys, name, original)
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)


_cli_handle = None


def register():
    import bpy

    global _cli_handle
    _cli_handle = bpy.utils.register_cli_command(PROG, main)


def unregister():
    import bpy

    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
