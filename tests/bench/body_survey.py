"""Body survey: how far the solve is from the truth on the CMU walk as a user's rig has it (Blender's
BVH importer's bones and rolls, no limits, no rest sigmas, started from its rest pose), against the
hand-tuned test rig (``skeleton_scenes.walk_rig``: textbook limits and rest sigmas per CMU bone,
knee and elbow rolls read from the capture) started from its true first pose.

Rows: (a) the hand-tuned rig from its true first pose (the reference), (b) the hand-tuned rig
from rest, (c) the user rig (``user_rigs.cmu_user_rig``) from rest, (d) the user rig from rest
with the body model (``solver.anatomy.body_model`` on ``sample_rigs.body_roles.recognise``'s
roles), when those exist, (e) that solved both ways (``solve_sequence(both_ways=True)``) and (f) the
body model started from the true first pose as row (a) is: the anatomy without the cold start.
"From rest" is ``solve_sequence(..., initial=None)``: the first frame starts cold. Every run: one joint line per bone (``walk_features(..., "joints")``), 1 px noise,
seeds 0..N-1, both test views, the smoothing pass on; every third capture frame (40 fps).
Errors are joint positions (``user_rigs.joint_errors``), never rotations: the main joints are the
Human3.6M-style fifteen (``user_rigs.MAIN_JOINTS``), "all" every bone's head and leaf's tail.

Not part of ``make bench`` (a survey, not a speed target; about 2 minutes with the defaults, the
300-frame runs taking about 3 s each).

    .venv/bin/python tests/bench/body_survey.py [--frames 1,60,300] [--draws 4] [--views three_quarter,side]

Columns: frame 1 alone (frame 1 solved by itself: the mean main-joint error, the worst main
joint over the draws, in how many draws a main joint is over 100 mm), 60 frames (mean main, the
share of frames with a main joint over 100 mm, mean of all joints), 300 frames (mean main), and
the mean CPU seconds of one run of each length, and the main joint worst on average over the
60-frame runs; then each row over row (a).

Needs the CMU walk in ``../shared/data`` (exits with a message when it is absent).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from video_animation_studio.solver.skeleton import SkeletonPose  # noqa: E402
from skeleton_scenes import WALK_BVH, load_walk, walk_camera, walk_features  # noqa: E402
from user_rigs import MAIN_JOINTS, cmu_user_rig, joint_errors  # noqa: E402

VIEWS = ("three_quarter", "side")
FRAME_COUNTS = (1, 60, 300)
OVER_MM = 100.0


def int_list(text):
    """"1,60,300" -> [1, 60, 300]."""
    return [int(part) for part in text.split(",") if part]


def view_list(text):
    views = [part for part in text.split(",") if part]
    unknown = sorted(set(views) - set(VIEWS))
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown views {unknown}; the views are {VIEWS}")
    return views


def body_model_of(user):
    """(``BodyModel`` of the user rig, None), or (None, why it is missing)."""
    try:
        from video_animation_studio.sample_rigs.body_roles import recognise
        from video_animation_studio.solver.anatomy import body_model
    except ImportError as error:
        return None, f"body model not built yet ({error})"
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    try:
        return body_model(sk, roles.role, roles.side), None
    except ValueError as error:
        return None, f"no body model for this rig: {error}"


def body_model_row(user):
    """(skeleton to solve with, None) for row (d), or (None, why it is missing)."""
    model, missing = body_model_of(user)
    return (None, missing) if model is None else (model.skeleton, None)


def stacked(results):
    """The solved poses of a SequenceResult as one SkeletonPose (F, N)."""
    return SkeletonPose(np.stack([r.pose.rotations for r in results]), np.stack([r.pose.locations for r in results]))


def run(truth, solve_with, initial, camera, cfa, fs, count, both_ways=False):
    """One solve of the first ``count`` frames: (main (F, 15) mm, all (F, J) mm, CPU s)."""
    frames = fs.frames[:count]
    started = time.process_time()
    result = solve_sequence(solve_with, camera, cfa, fs, frames, initial=initial, smooth=True, both_ways=both_ways)
    seconds = time.process_time() - started
    main, every = joint_errors(truth.skeleton, truth.poses[frames], solve_with, stacked(result.results))
    return main, every, seconds


def cell(value, width, digits=1, suffix=""):
    return f"{'-':>{width}s}" if value is None else f"{value:{width - len(suffix)}.{digits}f}{suffix}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int_list, default=list(FRAME_COUNTS),
                        help="which columns: runs of these many frames, from 1, 60, 300 (default all three)")
    parser.add_argument("--draws", type=int, default=4, help="noise draws, seeds 0..N-1 (default 4)")
    parser.add_argument("--views", type=view_list, default=list(VIEWS), help="three_quarter, side or both (default both)")
    parser.add_argument("--rows", default="abcdef", help="which rows, e.g. 'ade' (default all; row (a) is the reference of the ratios)")
    args = parser.parse_args(argv)
    if set(args.frames) - set(FRAME_COUNTS) or args.draws < 1:
        parser.error(f"--frames takes some of {FRAME_COUNTS}; --draws at least 1")
    if not os.path.exists(WALK_BVH):
        print(f"body_survey: the CMU walk is not at {os.path.normpath(WALK_BVH)}; put the shared data there", file=sys.stderr)
        return 1
    tuned, user = load_walk(step=3), cmu_user_rig(step=3)
    model, missing = body_model_of(user)
    # (key, label, truth rig, skeleton solved with, initial pose, solved both ways)
    rows = [("a", "hand-tuned, true first pose", tuned, tuned.skeleton, tuned.poses[0], False),
            ("b", "hand-tuned, from rest", tuned, tuned.skeleton, None, False),
            ("c", "user rig, from rest", user, user.skeleton, None, False)]
    if model is not None:
        rows.append(("d", "user rig + body model, rest", user, model.skeleton, None, False))
        rows.append(("e", "(d) solved both ways", user, model.skeleton, None, True))
        # The truth's first pose in the model's bone frames, as row (a) starts from its own.
        first = model.from_rig(SkeletonPose(user.poses.rotations[0], user.poses.locations[0]))
        rows.append(("f", "(d) from the true first pose", user, model.skeleton, first, False))
    rows = [row for row in rows if row[0] in args.rows or row[0] == "a"]
    counts = sorted(args.frames)
    seeds = list(range(args.draws))
    print(f"{len(user.skeleton)} bones, every third frame of the CMU walk ({user.fps:.0f} fps), one joint line per bone, "
          f"1 px noise, seeds {seeds[0]}..{seeds[-1]}, smoothing on; errors in mm")
    print(f"{'view':14s} {'row':3s} {'seed':>4s} {'frames':>6s} {'main mm':>8s} {'all mm':>7s} {'> 100 mm':>9s} {'CPU s':>6s}")
    # stats[(view, key)][count]: per draw, (main (F, 15), all (F, J), CPU s)
    stats = {}
    for view in args.views:
        camera, cfa = walk_camera(tuned, view)
        # The two rigs' features are the same lines: same joints, same lined bones, same draws.
        assert np.allclose(walk_camera(user, view)[1].t, cfa.t)
        for seed in seeds:
            features = {id(rig): walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=seed) for rig in (tuned, user)}
            assert np.abs(features[id(tuned)].image - features[id(user)].image).max() < 1e-6
            for key, _, truth, solve_with, initial, both_ways in rows:
                # Row (d) solves the user rig's lines on the model's skeleton: a joint line runs
                # along the bone's Y from head to tail in any rest frame, so the lines stand.
                fs = features[id(truth)]
                for count in counts:
                    main_mm, all_mm, seconds = run(truth, solve_with, initial, camera, cfa, fs, count, both_ways)
                    stats.setdefault((view, key), {}).setdefault(count, []).append((main_mm, all_mm, seconds))
                    print(f"{view:14s} ({key}) {seed:4d} {count:6d} {main_mm.mean():8.1f} {all_mm.mean():7.1f} "
                          f"{100.0 * np.mean(main_mm.max(axis=1) > OVER_MM):8.0f}% {seconds:6.2f}", flush=True)

    def figures(view, key):
        """The table's numbers for one row: name -> value (None for a column not run)."""
        got = stats[(view, key)]
        out = {}
        if 1 in got:
            first = np.stack([m[0] for m, _, _ in got[1]])  # (draws, 15): frame 1 of each draw
            out.update(f1_mean=first.mean(), f1_max=first.max(), f1_over=int(np.sum(first.max(axis=1) > OVER_MM)))
        if 60 in got:
            out.update(s60_mean=np.mean([m.mean() for m, _, _ in got[60]]),
                       s60_over=100.0 * np.mean([np.mean(m.max(axis=1) > OVER_MM) for m, _, _ in got[60]]),
                       s60_all=np.mean([a.mean() for _, a, _ in got[60]]))
            per_joint = np.mean([m.mean(axis=0) for m, _, _ in got[60]], axis=0)  # (15,) mean mm of each main joint
            out["worst"] = f"{MAIN_JOINTS[int(per_joint.argmax())][0]} {per_joint.max():.0f}"
        if 300 in got:
            out["s300_mean"] = np.mean([m.mean() for m, _, _ in got[300]])
        for count in counts:
            out[f"cpu{count}"] = np.mean([s for _, _, s in got[count]])
        return out

    print()
    print(f"{'':14s} {'':32s} {'frame 1 alone':^24s} {'60 frames':^26s} {'300 f':>7s}  {'CPU s per run':^20s}  {'worst main joint':s}")
    print(f"{'view':14s} {'row':32s} {'mean':>7s} {'max':>7s} {'>100':>8s} {'mean':>7s} {'>100':>8s} {'all':>9s} {'mean':>7s}  "
          + " ".join(f"{f'{c} f':>6s}" for c in FRAME_COUNTS) + "  (60 f, mean mm)")
    table = {}
    for view in args.views:
        for key, label, *_ in rows:
            f = table[(view, key)] = figures(view, key)
            over = f"{f['f1_over']}/{len(seeds)}" if "f1_over" in f else None
            print(f"{view:14s} ({key}) {label:28s} {cell(f.get('f1_mean'), 7)} {cell(f.get('f1_max'), 7)} "
                  f"{over if over else '-':>8s} {cell(f.get('s60_mean'), 7)} {cell(f.get('s60_over'), 8, 0, '%')} "
                  f"{cell(f.get('s60_all'), 9)} {cell(f.get('s300_mean'), 7)}  "
                  + " ".join(cell(f.get(f"cpu{c}"), 6, 3) for c in FRAME_COUNTS) + f"  {f.get('worst', '-')}")
        if missing:
            print(f"{view:14s} (d) {missing}")
    print()
    print("each row over row (a), same view and draws")
    names = (("f1_mean", "frame 1 mean"), ("f1_max", "frame 1 max"), ("s60_mean", "60 f mean"), ("s60_over", "60 f >100"),
             ("s60_all", "60 f all"), ("s300_mean", "300 f mean")) + tuple((f"cpu{c}", f"CPU {c} f") for c in counts)
    shown = [(k, n) for k, n in names if k in table[(args.views[0], "a")]]
    print(f"{'view':14s} {'row':32s} " + " ".join(f"{n:>12s}" for _, n in shown))
    for view in args.views:
        for key, label, *_ in rows[1:]:
            ratios = []
            for k, _ in shown:
                ref, value = table[(view, "a")][k], table[(view, key)][k]
                ratios.append(f"{'-':>12s}" if ref == 0 else f"{value / ref:12.2f}")
            print(f"{view:14s} ({key}) {label:28s} " + " ".join(ratios))
    return 0


if __name__ == "__main__":
    sys.exit(main())
