"""Tracking accuracy over many noise draws: the CMU walk solved frame after frame, as the skeleton
bench does (every third capture frame, 40 fps; started at the true first pose, where the tests'
tracked runs start from a hand-posed one, so the figures differ from theirs), under several noise
seeds and both test views, with the mean joint error and time of each run and their mean and median.

Not part of ``make bench`` (a survey, not a speed target; about a minute per ten draws of 300
frames). Run it before and after a change to the tracker: over a long run which limb lands on its
mirror branch is chaotic, so one draw moves by +-20 mm between neighbouring settings and only an
average over many draws says whether a change helps.

    .venv/bin/python tests/bench/accuracy_survey.py [--frames 300] [--seeds 2-6] [--smooth] [--restarts K]
        [--track-recover-factor S] [--oracle]

--oracle asks of each run whether the search or the objective falls short: it minimises the
smoothing pass's objective (every frame's image rows, rest pull and limits, plus the acceleration
prior) to convergence twice, started from the solve's poses and from the true ones, and prints both
minima's error and objective. A truth-started minimum with the lower objective is one the solver's
search missed; where the solve's minimum is lower, the objective itself prefers a pose off the
truth. It adds two long smoothing passes per run (about 10 s for 60 frames).

Needs the CMU walk in ``../shared/data`` (exits with a message when it is absent).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from skeleton_scenes import WALK_BVH, evaluation_joints, load_walk, smoothing_objective, walk_camera, walk_features  # noqa: E402

VIEWS = ("three_quarter", "side")


def seeds(text):
    """"2-6" or "2,4,7" -> a list of ints."""
    if "-" in text:
        first, last = (int(part) for part in text.split("-"))
        return list(range(first, last + 1))
    return [int(part) for part in text.split(",")]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300, help="frames per run (the walk at 40 fps; default 300)")
    parser.add_argument("--seeds", type=seeds, default=seeds("2-6"), help="noise seeds, e.g. 2-6 or 2,4,7 (default 2-6)")
    parser.add_argument("--smooth", action="store_true", help="also run the smoothing pass")
    parser.add_argument("--restarts", type=int, default=1, help="solve_sequence's restarts (default 1)")
    parser.add_argument("--track-recover-factor", type=float, default=None,
                        help="solve_sequence's track_recover_factor (sigmas; default: none, recover from recover_factor)")
    parser.add_argument("--oracle", action="store_true",
                        help="also minimise the smoothing objective from the true poses: did the search or the objective fall short?")
    args = parser.parse_args(argv)
    if not os.path.exists(WALK_BVH):
        print(f"accuracy_survey: the CMU walk is not at {os.path.normpath(WALK_BVH)}; put the shared data there", file=sys.stderr)
        return 1
    rig = load_walk(step=3)
    sk = rig.skeleton
    print(f"{len(sk)} bones, {args.frames} frames, one line per bone through its joints, 1 px noise"
          + (", with the smoothing pass" if args.smooth else "") + (f", {args.restarts} restarts" if args.restarts > 1 else "")
          + (f", tracked frames recovered from {args.track_recover_factor} sigmas" if args.track_recover_factor else ""))
    print(f"{'view':14s} {'seed':>4s} {'mean mm':>8s} {'> 100 mm':>9s} {'iterations':>11s} {'CPU s':>6s}"
          + (f" {'its min mm':>10s} {'objective':>10s} {'truth min mm':>12s} {'> 100 mm':>9s} {'objective':>10s}" if args.oracle else ""))
    errors, times, oracle = [], [], []
    for view in VIEWS:
        camera, cfa = walk_camera(rig, view)
        for seed in args.seeds:
            fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[: args.frames]
            started = time.process_time()
            result = solve_sequence(sk, camera, cfa, fs, frames, initial=rig.poses[0], smooth=args.smooth, restarts=args.restarts,
                                    track_recover_factor=args.track_recover_factor)
            seconds = time.process_time() - started

            def joint_errors(poses):
                """(F, J) metres."""
                return np.array([np.linalg.norm(evaluation_joints(sk, p) - rig.joints[int(k)], axis=-1) for p, k in zip(poses, frames)])

            error = joint_errors([r.pose for r in result.results])
            errors.append(1000.0 * error.mean())
            times.append(seconds)
            extra = ""
            if args.oracle:
                total, minimise = smoothing_objective(sk, camera, cfa, fs, frames)
                mine = minimise([r.pose for r in result.results])
                best = minimise([rig.poses[int(k)] for k in frames])
                ours, theirs = total(mine), total(best)
                truth_error = joint_errors(best)
                oracle.append((1000.0 * joint_errors(mine).mean(), 1000.0 * truth_error.mean(),
                               100.0 * np.mean(truth_error.max(axis=1) > 0.1), theirs < ours))
                extra = f" {oracle[-1][0]:10.1f} {ours:10.1f} {oracle[-1][1]:12.1f} {oracle[-1][2]:8.1f}% {theirs:10.1f}"
            print(f"{view:14s} {seed:4d} {errors[-1]:8.1f} {100.0 * np.mean(error.max(axis=1) > 0.1):8.1f}% "
                  f"{np.mean([r.iterations for r in result.results]):11.2f} {seconds:6.2f}{extra}", flush=True)
    print(f"{len(errors)} runs: mean {np.mean(errors):.1f} mm, median {np.median(errors):.1f} mm, worst {np.max(errors):.1f} mm; "
          f"CPU mean {np.mean(times):.2f} s, worst {np.max(times):.2f} s")
    if oracle:
        print(f"converged smoothing objective: from the solve {np.mean([o[0] for o in oracle]):.1f} mm, from the truth "
              f"{np.mean([o[1] for o in oracle]):.1f} mm (mean; a joint over 100 mm in {np.mean([o[2] for o in oracle]):.1f}% of "
              f"frames); the truth's minimum is the lower in {sum(o[3] for o in oracle)} "
              f"of {len(oracle)} runs (there the search fell short)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
