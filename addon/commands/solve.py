"""``solve SCENE.blend [--armature A] [--camera C] [--features F.json] [--frames A-B] [--mode] [--smooth scene|on|off] --output OUT.blend [--report R.json]``.

The armature, camera, frames and settings default to what the scene holds (``cli`` says which)."""
import json
import sys
import time

from .. import files
from ..errors import UserError
from ._scene import choose_armature, choose_camera, open_checked, read_feature_file, save_scene, say, scene_range

# Progress lines on stderr at most once in this many seconds, besides the end of each pass.
PROGRESS_EVERY_S = 1.0


def _progress(frames, restarts=1, smooth=False, directions=1, clock=time.monotonic):
    """A progress callback for ``frames`` frames: a line at the end of each pass (up to
    ``restarts`` of them, each reported by the solver as a stretch as long as the frames; the
    solver's total shrinks when no restart is needed) and of the smoothing pass, and between them
    the frames or the smoothing's quarter reached, at most once per PROGRESS_EVERY_S of ``clock``;
    with two ``directions`` (Solve Both Ways from a cold start) all of that once from the first
    frame and once from the last, the solver reporting them as the two halves."""
    said = set()
    last = {}  # per direction, the last step reported
    printed = [clock()]

    def say(line, end):
        now = clock()
        if end or now - printed[0] >= PROGRESS_EVERY_S:
            printed[0] = now
            print(line, file=sys.stderr, flush=True)
            return True
        return False

    def progress(done, total):
        half = max(total // directions, 1)
        direction = min((done - 1) // half, directions - 1)
        done, total = done - direction * half, half
        # The smoothing pass ticks per iteration; a tick that has not moved on says nothing new.
        if done <= last.get(direction, 0):
            return False
        if direction and direction not in last:
            print("solve: again from the last frame", file=sys.stderr, flush=True)
        last[direction] = done
        passes = frames * (total // max(frames, 1) - (1 if smooth else 0))
        if done <= passes:
            step = (done - 1) % frames + 1
            which = f" (pass {(done - 1) // frames + 1} of up to {restarts})" if restarts > 1 else ""
            say(f"solve: {step}/{frames} frames{which}", step == frames)
        else:
            quarter = 4 * (done - passes) // max(total - passes, 1)
            if quarter >= 1 and (direction, quarter) not in said and say(f"solve: smoothing {25 * quarter}%", quarter >= 4):
                said.add((direction, quarter))
        return False

    return progress


def report(summary):
    """The --report file: per-frame status, RMS in pixels, whether the frame was recovered after
    losing track, per-bone statuses, and each feature's residual in pixels by its number (its place
    in the armature's feature list, as ``features export`` writes them), and the depth decisions
    of the solve, most frames in doubt first (``solver.depth_review.Decision.as_dict``); with several views,
    each view's median rms ("views") and each frame's rms per view (its "views")."""
    return {
        "keyed": summary.keyed,
        "no_features": summary.no_features,
        "failed": summary.failed,
        "recovered": summary.recovered,
        "body_model": summary.body,
        "decisions": [d.as_dict() for d in summary.decisions or ()],
        **({"views": summary.view_rms()} if len(summary.view_names) > 1 else {}),
        "frames": [
            {
                "frame": r.frame,
                "status": r.status,
                "rms_px": float(r.rms_px) if r.status == "solved" else None,
                "recovered": bool(r.solved and r.recovered),
                "message": r.message,
                "bones": dict(zip(summary.bone_names, r.bone_status.tolist())),
                "features": {str(int(i)): float(res) for i, res in zip(r.feature_index, r.residuals_px)} if r.solved else {},
                **({"views": {name: float(r.view_rms_px[k]) for k, name in enumerate(summary.view_names)
                              if r.solved and r.view_rms_px and k in r.view_rms_px}} if len(summary.view_names) > 1 else {}),
            }
            for r in summary.results
        ],
    }


def _write_report(path, summary):
    """Write the --report file; the reason it could not be written, or None."""
    try:
        files.write_text(path, json.dumps(report(summary), indent=1), "the report")
    except UserError as exc:
        return str(exc)
    return None


def run(args):
    bpy = open_checked(args.scene, [("--output", args.output), ("--report", args.report)], [("--features file", args.features)])
    from .. import ops_features, ops_solve
    from ..properties import mode_identifier

    armature = choose_armature(bpy, args.armature)
    armature.vas.camera = choose_camera(bpy, armature, args.camera)
    frames = args.frames or scene_range(bpy)
    if args.features:
        count, _ = ops_features.import_features(bpy.context, armature, read_feature_file(args.features), ops_features.REPLACE_ALL)
        say(f"solve: imported {count} features from {args.features}")
    if args.smooth != "scene":
        armature.vas.use_smoothing = args.smooth == "on"
    if args.restarts is not None:
        armature.vas.solve_restarts = args.restarts
    if args.body_model != "scene":
        armature.vas.body_model = args.body_model.upper()
    if args.both_ways != "scene":
        armature.vas.solve_both_ways = args.both_ways == "on"
    if args.depth_pull != "scene":
        armature.vas.use_depth_pull = args.depth_pull == "on"
    mode = None if args.mode == "scene" else mode_identifier(args.mode)
    say(f"solve: armature {armature.name}, camera {armature.vas.camera.name}, frames {frames[0]}-{frames[1]}")
    job = ops_solve.prepare(bpy.context, armature, *frames, mode)
    if job.warning:
        print(f"solve: {job.warning}", file=sys.stderr, flush=True)
    progress = _progress(len(job.frames), job.restarts, job.smooth, 2 if job.both_ways and job.initial is None else 1)
    summary = ops_solve.run_and_apply(armature, job, progress)
    say(f"solve: {summary.body}")
    say(f"solve: {summary.message()}")
    say(f"solve: {len(summary.decisions or ())} depth decisions listed ('review' shows them)")
    if not summary.keyed:
        # The report still says why each frame failed.
        where = ""
        if args.report:
            problem = _write_report(args.report, summary)
            where = f" (the per-frame report is in {args.report})" if problem is None else f" (the report could not be written: {problem})"
        raise UserError(f"No frame in {frames[0]}-{frames[1]} solved, so no scene was saved{where}: add features on those frames")
    # The scene first: a report that cannot be written does not lose the solve.
    save_scene(bpy, args.output)
    if args.report:
        problem = _write_report(args.report, summary)
        if problem is not None:
            raise UserError(f"The solved scene was saved to {args.output}, but the report could not be written to {args.report} "
                            f"({problem}): choose another --report")
    return 0
