"""Objective survey: does the sequence objective put its lowest minimum at the truth? (issues 20, 22)

The CMU walk as the importer leaves it (``user_rigs.cmu_user_rig``) with the body model, one joint
line per bone, 1 px noise, both test views. For each draw, several minima of the smoothing pass's
objective (``smoothing.run_objective``: every frame's image rows, rest pull, limits and Depth Pull,
plus the acceleration prior) are reached and each smoothed to convergence:

- ``solve``: the add-on's default solve (from rest, both ways, smoothed);
- ``sK``: frame K solved cold (no prior, as a first frame is), the frames after it solved forward
  from it and the frames before it backward, then smoothed: the same search started elsewhere;
- ``truth``: every frame solved from the truth's own pose (prior and start), then smoothed: the
  minimum nearest the truth.

A wrong minimum that costs less than the truth's tells that no search over this objective, however
wide, lands on the truth there: what one view leaves open is the objective's, not the search's.

    .venv/bin/python tests/bench/objective_survey.py [--frames 60] [--draws 8] [--starts 15,30,45] [--iterations 40]

Not part of ``make bench`` (a survey: about 3 minutes with the defaults, 35 with ``--frames 300 --draws 4``
and starts at 75, 150, 225). Needs the CMU walk in
``../shared/data``.
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from video_animation_studio.sample_rigs.body_roles import recognise  # noqa: E402
from video_animation_studio.solver import smoothing  # noqa: E402
from video_animation_studio.solver.anatomy import body_model  # noqa: E402
from video_animation_studio.solver.frame import Frame  # noqa: E402
from video_animation_studio.solver.sequence import _backward, frame_views, solve_sequence  # noqa: E402
from video_animation_studio.solver.settings import SolveSettings  # noqa: E402
from video_animation_studio.solver.skeleton import SkeletonPose  # noqa: E402
from video_animation_studio.solver.strategy import solve_frame  # noqa: E402
from skeleton_scenes import WALK_BVH, walk_camera, walk_features  # noqa: E402
from user_rigs import cmu_user_rig, joint_errors  # noqa: E402


def stacked(results):
    return SkeletonPose(np.stack([r.pose.rotations for r in results]), np.stack([r.pose.locations for r in results]))


def from_cold_frame(sk, camera, cfa, fs, frames, s):
    """Frame ``s`` (an index) solved cold, the frames after it forward from it, those before backward."""
    forward = solve_sequence(sk, camera, cfa, fs, frames[s:])
    if s == 0:
        return list(forward.results)
    # Solve Both Ways' backward pass, here from frame s's pose held as solved just after them.
    back = _backward(sk, [camera], [cfa], [fs], False, frames[:s], {"initial": forward.results[0].pose})
    return list(back.results) + list(forward.results)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--draws", type=int, default=8)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--starts", default="15,30,45", help="the frame indices solved cold for the other searches")
    parser.add_argument("--iterations", type=int, default=40, help="smoothing iterations to convergence (the solve's pass runs 4)")
    parser.add_argument("--views", default="three_quarter,side")
    args = parser.parse_args(argv)
    if not os.path.exists(WALK_BVH):
        print(f"objective_survey: the CMU walk is not at {os.path.normpath(WALK_BVH)}", file=sys.stderr)
        return 1
    user = cmu_user_rig(step=3)
    sk0 = user.skeleton
    roles = recognise(sk0.names, sk0.parents, sk0.heads, sk0.tails)
    model = body_model(sk0, roles.role, roles.side)
    sk = model.skeleton
    settings = SolveSettings()
    acceleration = smoothing.Acceleration(sk, 0.05, 0.01)  # solve_sequence's default smoothing sigmas
    starts = [int(s) for s in args.starts.split(",") if s and 0 < int(s) < args.frames - 1]
    print(f"{args.frames} frames, seeds {args.first_seed}..{args.first_seed + args.draws - 1}, {args.iterations} smoothing "
          f"iterations; per minimum: main-joint error mm / objective")
    tally = {}
    for view in args.views.split(","):
        camera, cfa = walk_camera(user, view)
        for seed in range(args.first_seed, args.first_seed + args.draws):
            fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[: args.frames]
            truth = SkeletonPose(user.poses.rotations[frames], user.poses.locations[frames])
            views_at, _ = frame_views(sk, settings, camera, cfa, fs, frames)
            still = [Frame(sk, settings, "articulated", views_at(int(k), True), int(k)) for k in frames]
            found = []

            def minimum(name, results):
                old, smoothing.SMOOTH_ITERATIONS = smoothing.SMOOTH_ITERATIONS, args.iterations
                try:
                    smooth = smoothing.smoothed(still, results, acceleration)
                finally:
                    smoothing.SMOOTH_ITERATIONS = old
                found.append((name, joint_errors(sk0, truth, sk, stacked(smooth))[0].mean(),
                              smoothing.run_objective(still, smooth, acceleration)))

            minimum("solve", list(solve_sequence(sk, camera, cfa, fs, frames, smooth=True, both_ways=True).results))
            for s in starts:
                minimum(f"s{s}", from_cold_frame(sk, camera, cfa, fs, frames, s))
            poses = model.from_rig(truth)
            at = [SkeletonPose(poses.rotations[i], poses.locations[i]) for i in range(len(frames))]
            minimum("truth", [solve_frame(sk, camera, cfa, fs.at_frame(int(k)), at[i], start=at[i], frame=int(k))
                              for i, k in enumerate(frames)])
            _, truth_mm, truth_cost = found[-1]
            below = [(n, mm) for n, mm, cost in found[:-1] if cost < truth_cost]
            tally.setdefault(view, []).append((bool(below), found))
            print(f"{view:14s} {seed:3d} " + " ".join(f"{n}:{mm:.0f}/{cost:.0f}" for n, mm, cost in found)
                  + f"  below the truth's: {', '.join(f'{n} ({mm:.0f} mm)' for n, mm in below) or 'none'}", flush=True)
    print()
    for view, rows in tally.items():
        errors = {n: np.mean([dict((m[0], m[1]) for m in f)[n] for _, f in rows]) for n, _, _ in rows[0][1]}
        print(f"{view:14s} a wrong minimum below the truth's on {sum(b for b, _ in rows)} of {len(rows)} draws; mean mm: "
              + ", ".join(f"{n} {mm:.1f}" for n, mm in errors.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
