"""Tracking accuracy over many noise draws: the CMU walk solved frame after frame, as the skeleton
bench does (every third capture frame, 40 fps; started at the true first pose, where the tests'
tracked runs start from a hand-posed one, so the figures differ from theirs), under several noise
seeds and both test views, with the mean joint error and time of each run and their mean and median.

Not part of ``make bench`` (a survey, not a speed target; about a minute per ten draws of 300
frames). Run it before and after a change to the tracker: over a long run which limb lands on its
mirror branch is chaotic, so one draw moves by +-20 mm between neighbouring settings and only an
average over many draws says whether a change helps.

    .venv/bin/python tests/bench/accuracy_survey.py [--frames 300] [--seeds 2-6] [--smooth]

Needs the CMU walk in ``../shared/data`` (exits with a message when it is absent).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from skeleton_scenes import WALK_BVH, evaluation_joints, load_walk, walk_camera, walk_features  # noqa: E402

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
    args = parser.parse_args(argv)
    if not os.path.exists(WALK_BVH):
        print(f"accuracy_survey: the CMU walk is not at {os.path.normpath(WALK_BVH)}; put the shared data there", file=sys.stderr)
        return 1
    rig = load_walk(step=3)
    sk = rig.skeleton
    print(f"{len(sk)} bones, {args.frames} frames, one line per bone through its joints, 1 px noise"
          + (", with the smoothing pass" if args.smooth else ""))
    print(f"{'view':14s} {'seed':>4s} {'mean mm':>8s} {'> 100 mm':>9s} {'iterations':>11s} {'CPU s':>6s}")
    errors, times = [], []
    for view in VIEWS:
        camera, cfa = walk_camera(rig, view)
        for seed in args.seeds:
            fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[: args.frames]
            started = time.process_time()
            result = solve_sequence(sk, camera, cfa, fs, frames, initial=rig.poses[0], smooth=args.smooth)
            seconds = time.process_time() - started
            error = np.array([np.linalg.norm(evaluation_joints(sk, r.pose) - rig.joints[int(k)], axis=-1)
                              for r, k in zip(result.results, frames)])
            errors.append(1000.0 * error.mean())
            times.append(seconds)
            print(f"{view:14s} {seed:4d} {errors[-1]:8.1f} {100.0 * np.mean(error.max(axis=1) > 0.1):8.1f}% "
                  f"{np.mean([r.iterations for r in result.results]):11.2f} {seconds:6.2f}", flush=True)
    print(f"{len(errors)} runs: mean {np.mean(errors):.1f} mm, median {np.median(errors):.1f} mm, worst {np.max(errors):.1f} mm; "
          f"CPU mean {np.mean(times):.2f} s, worst {np.max(times):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
