"""``calibrate SCENE.blend [--armature A] [--frames A-B] [--synchronise] [--from-camera] --output OUT.blend [--report R.json]``.

Every further view's camera (all but the first view's) from the person (``ops_solve.calibrate_views``);
keys nothing. A calibration that does not fit is reported and not applied, and the command fails."""
import json

from .. import files
from ..errors import UserError
from ._scene import choose_armature, open_checked, save_scene, say, scene_range


def report(calibrated):
    """The --report file: per view, whether it fits, its rms (and per view), the frames, the offset."""
    return {"views": [{"view": c.view, "status": c.result.status, "applied": c.applied, "rms_px": float(c.result.rms_px),
                       "view_rms_px": [float(v) for v in c.result.view_rms_px], "frames": len(c.result.frames),
                       "frame_offset": int(c.frame_offset), "message": c.result.message} for c in calibrated]}


def run(args):
    bpy = open_checked(args.scene, [("--output", args.output), ("--report", args.report)])
    from .. import ops_solve

    armature = choose_armature(bpy, args.armature)
    frames = args.frames or scene_range(bpy)
    say(f"calibrate: armature {armature.name}, frames {frames[0]}-{frames[1]}")
    calibrated = ops_solve.calibrate_views(bpy.context, armature, *frames, synchronise=args.synchronise,
                                          from_camera=args.from_camera)
    for c in calibrated:
        say(f"calibrate: view {c.view}: {c.result.message}" + (f"; frame offset {c.frame_offset}" if args.synchronise else ""))
    if args.report:
        files.write_text(args.report, json.dumps(report(calibrated), indent=1), "the report")
    failed = [c for c in calibrated if not c.applied]
    if failed:
        raise UserError("; ".join(f"view '{c.view}': {c.result.message}" for c in failed)
                        + ". Its camera was left as it was and no scene was saved")
    save_scene(bpy, args.output)
    return 0
