"""Tracking accuracy over many noise draws: the CMU walk solved frame after frame, as the skeleton
bench does (every third capture frame, 40 fps; started at the true first pose, where the tests'
tracked runs start from a hand-posed one, so the figures differ from theirs), under several noise
seeds and both test views, with the mean joint error and time of each run and their mean and median.

Not part of ``make bench`` (a survey, not a speed target; about a minute per ten draws of 300
frames). Run it before and after a change to the tracker: over a long run which limb lands on its
mirror branch is chaotic, so one draw moves by +-20 mm between neighbouring settings and only an
average over many draws says whether a change helps.

    .venv/bin/python tests/bench/accuracy_survey.py [--frames 300] [--seeds 2-6] [--style joints|lines|two|rich]
        [--mode articulated|per_bone] [--smooth] [--restarts K] [--track-recover-factor S] [--oracle] [--flip-search]

--style two or rich (the joint line and one or two lines along the limb's surface) leaves no bone
a mirror pose: against the default it says how much of the error is the depth flips of a limb
seen along one line.

--oracle asks of each run whether the search or the objective falls short: it minimises the
smoothing pass's objective (every frame's image rows, rest pull and limits, plus the acceleration
prior) to convergence twice, started from the solve's poses and from the true ones, and prints both
minima's error and objective. A truth-started minimum with the lower objective is one the solver's
search missed; where the solve's minimum is lower, the objective itself prefers a pose off the
truth. It adds two long smoothing passes per run (about 10 s for 60 frames).

--flip-search tries the move the oracle says the solver's search lacks (``flip_search``): from the
converged minimum of the solve, one limb put on its other depth branch from one of its branch
points to the end of the run, re-minimised, and kept when the objective drops; greedily, one flip
a round. Slow, and no help over a long run, so it is a measurement, not a solver option: each
candidate is two iterations of the whole-run minimisation, 10-40 s of CPU per 60-frame run (one
BLAS thread) against 1.5 s for the solve; over 300 frames about 5 minutes a round, and on the
three-quarter view, seed 2, three rounds (22 minutes) lowered the objective from 34.8 k to 32.6 k
(the truth's minimum: 17.4 k) while the joints moved further off, 73.9 to 77.1 mm (side view:
one round, 69.6 to 65.0 mm).

Needs the CMU walk in ``../shared/data`` (exits with a message when it is absent).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from video_animation_studio.solver import SolveSettings  # noqa: E402
from video_animation_studio.solver.flips import hinge_axes, mirror_angles, mirror_poses  # noqa: E402
from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from video_animation_studio.solver.skeleton import SkeletonPose  # noqa: E402
from skeleton_scenes import WALK_BVH, evaluation_joints, load_walk, smoothing_objective, walk_camera, walk_features  # noqa: E402

VIEWS = ("three_quarter", "side")
# flip_search: a limb's branch points are the frames where its mirror is nearest (a local minimum
# of flips.mirror_angles) and within this angle; each candidate is screened by this many
# iterations of the whole-run minimisation (unminimised, a thigh flipped over the last 42 of 60
# frames cost 1606 units more than the run, 1416 of them its foot's acceleration as re-seated frame
# by frame; after one iteration +11 to -4, after two -39, as at convergence).
BRANCH_POINT_DEG = 25.0
SCREEN_ITERATIONS = 2
MAX_FLIP_ROUNDS = 8


def flip_search(sk, camera_from_armature, total, minimise, poses, limit_sigma_rad):
    """Greedy suffix flips from ``poses``, a converged minimum of ``total`` (``minimise``'s): each
    round, every limb bone (a hinge or a hinge's parent: knees, elbows, thighs, upper arms, feet) at
    each of its branch points k is put on its other depth branch from k to the end
    (``flips.mirror_poses`` with hinges: every joint's image kept), screened by SCREEN_ITERATIONS
    of the minimisation, and the best one run to convergence; it is kept when the objective drops
    by more than one unit. Returns (poses, objective, [(bone name, frame index, objective change)]
    of the kept flips)."""
    n = len(sk)
    hinge = hinge_axes(sk) >= 0
    limbs = np.flatnonzero(hinge | np.isin(np.arange(n), sk.parents[hinge]))
    objective = total(poses)
    kept = []
    for _ in range(MAX_FLIP_ROUNDS):
        mirrors = [mirror_poses(sk, p, camera_from_armature, np.eye(n, dtype=bool), limit_sigma_rad, hinges=True)[0] for p in poses]
        angles = np.degrees(np.stack([mirror_angles(sk, p, camera_from_armature) for p in poses]))
        best = None
        for b in limbs:
            a = angles[:, b]
            for k in np.flatnonzero((a[1:-1] < BRANCH_POINT_DEG) & (a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:])) + 1:
                trial = minimise(poses[:k] + [SkeletonPose(m.rotations[b], m.locations[b]) for m in mirrors[k:]], SCREEN_ITERATIONS)
                change = total(trial) - objective
                if best is None or change < best[0]:
                    best = (change, b, int(k), trial)
        if best is None or best[0] >= -1.0:
            break
        _, b, k, trial = best
        trial = minimise(trial)
        change = total(trial) - objective
        if change >= -1.0:
            break
        poses, objective = trial, objective + change
        kept.append((sk.names[b], k, change))
    return poses, objective, kept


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
    parser.add_argument("--style", choices=("joints", "lines", "two", "rich"), default="joints",
                        help="the features (skeleton_scenes.walk_features): one line per bone through its joints (the "
                        "issue's case, default), one line per bone on a stretch of it matched line to line, or the joint "
                        "line plus one (two) or two (rich) lines along the limb's surface")
    parser.add_argument("--mode", choices=("articulated", "per_bone"), default="articulated", help="solve_sequence's mode")
    parser.add_argument("--smooth", action="store_true", help="also run the smoothing pass")
    parser.add_argument("--restarts", type=int, default=1, help="solve_sequence's restarts (default 1)")
    parser.add_argument("--track-recover-factor", type=float, default=None,
                        help="solve_sequence's track_recover_factor (sigmas; default: none, recover from recover_factor)")
    parser.add_argument("--oracle", action="store_true",
                        help="also minimise the smoothing objective from the true poses: did the search or the objective fall short?")
    parser.add_argument("--flip-search", action="store_true",
                        help="also try greedy suffix flips of limbs on the converged minimum (slow; see flip_search)")
    args = parser.parse_args(argv)
    if args.mode == "per_bone" and (args.oracle or args.flip_search):
        parser.error("--oracle and --flip-search minimise the articulated mode's objective: use them without --mode per_bone")
    if not os.path.exists(WALK_BVH):
        print(f"accuracy_survey: the CMU walk is not at {os.path.normpath(WALK_BVH)}; put the shared data there", file=sys.stderr)
        return 1
    rig = load_walk(step=3)
    sk = rig.skeleton
    features = {"joints": "one line per bone through its joints", "lines": "one line per bone matched line to line",
                "two": "two lines per bone", "rich": "three lines per bone"}[args.style]
    print(f"{len(sk)} bones, {args.frames} frames, {features}, 1 px noise" + (", per-bone mode" if args.mode == "per_bone" else "")
          + (", with the smoothing pass" if args.smooth else "") + (f", {args.restarts} restarts" if args.restarts > 1 else "")
          + (f", tracked frames recovered from {args.track_recover_factor} sigmas" if args.track_recover_factor else ""))
    print(f"{'view':14s} {'seed':>4s} {'mean mm':>8s} {'> 100 mm':>9s} {'iterations':>11s} {'CPU s':>6s}"
          + (f" {'its min mm':>10s} {'objective':>10s} {'truth min mm':>12s} {'> 100 mm':>9s} {'objective':>10s}" if args.oracle else ""))
    errors, times, oracle, searched = [], [], [], []
    for view in VIEWS:
        camera, cfa = walk_camera(rig, view)
        for seed in args.seeds:
            fs = walk_features(rig, camera, cfa, args.style, noise_px=1.0, seed=seed)
            frames = fs.frames[: args.frames]
            started = time.process_time()
            result = solve_sequence(sk, camera, cfa, fs, frames, initial=rig.poses[0], mode=args.mode, smooth=args.smooth,
                                    restarts=args.restarts, track_recover_factor=args.track_recover_factor)
            seconds = time.process_time() - started

            def joint_errors(poses):
                """(F, J) metres."""
                return np.array([np.linalg.norm(evaluation_joints(sk, p) - rig.joints[int(k)], axis=-1) for p, k in zip(poses, frames)])

            error = joint_errors([r.pose for r in result.results])
            errors.append(1000.0 * error.mean())
            times.append(seconds)
            extra = ""
            if args.oracle or args.flip_search:
                # Both start from the solve's converged minimum: built once.
                total, minimise = smoothing_objective(sk, camera, cfa, fs, frames)
                started = time.process_time()
                mine = minimise([r.pose for r in result.results])
                converge_s = time.process_time() - started
            if args.oracle:
                best = minimise([rig.poses[int(k)] for k in frames])
                ours, theirs = total(mine), total(best)
                truth_error = joint_errors(best)
                oracle.append((1000.0 * joint_errors(mine).mean(), 1000.0 * truth_error.mean(),
                               100.0 * np.mean(truth_error.max(axis=1) > 0.1), theirs < ours))
                extra = f" {oracle[-1][0]:10.1f} {ours:10.1f} {oracle[-1][1]:12.1f} {oracle[-1][2]:8.1f}% {theirs:10.1f}"
            print(f"{view:14s} {seed:4d} {errors[-1]:8.1f} {100.0 * np.mean(error.max(axis=1) > 0.1):8.1f}% "
                  f"{np.mean([r.iterations for r in result.results]):11.2f} {seconds:6.2f}{extra}", flush=True)
            if args.flip_search:
                started = time.process_time()
                before, before_objective = 1000.0 * joint_errors(mine).mean(), total(mine)
                found, objective, kept = flip_search(sk, cfa, total, minimise, mine, SolveSettings().limit_sigma_rad)
                after = joint_errors(found)
                searched.append((before, 1000.0 * after.mean()))
                print(f"{'':14s} flip search: converged {before:.1f} mm (objective {before_objective:.0f}) -> {searched[-1][1]:.1f} mm, "
                      f"joint > 100 mm in {100.0 * np.mean(after.max(axis=1) > 0.1):.1f}% (objective {objective:.0f}); kept "
                      + (", ".join(f"{name} from frame {k} ({change:+.0f})" for name, k, change in kept) or "none")
                      + f"; {converge_s + time.process_time() - started:.0f} s CPU with the convergence", flush=True)
    print(f"{len(errors)} runs: mean {np.mean(errors):.1f} mm, median {np.median(errors):.1f} mm, worst {np.max(errors):.1f} mm; "
          f"CPU mean {np.mean(times):.2f} s, worst {np.max(times):.2f} s")
    if oracle:
        print(f"converged smoothing objective: from the solve {np.mean([o[0] for o in oracle]):.1f} mm, from the truth "
              f"{np.mean([o[1] for o in oracle]):.1f} mm (mean; a joint over 100 mm in {np.mean([o[2] for o in oracle]):.1f}% of "
              f"frames); the truth's minimum is the lower in {sum(o[3] for o in oracle)} "
              f"of {len(oracle)} runs (there the search fell short)")
    if searched:
        print(f"flip search over {len(searched)} runs: converged solve {np.mean([x[0] for x in searched]):.1f} mm -> "
              f"{np.mean([x[1] for x in searched]):.1f} mm (mean)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
