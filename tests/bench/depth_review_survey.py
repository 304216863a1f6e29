"""Depth review survey: a simulated user settles the solve's depth decisions with hints (issue 22).

The CMU walk as the importer leaves it (``user_rigs.cmu_user_rig``) with the body model, started
from rest, one joint line per bone, 1 px noise, smoothing on, both test views. After each solve the
user takes the first decision not yet settled in the list's order (``depth_decisions``), compares its
branch with the truth on ``frame_clear`` (as a person compares the ghost with the video), and
adds a hint there (Keep when the solve was right, Flip when not); it re-solves and goes on until
every remaining decision matches the truth or the hint budget is spent. Prints, per view and
draw: hints used, main-joint error before and after, frames with a main joint over 100 mm, and
how many of the decisions that were wrong (in the first listing) sat in its first quarter.
With ``--order oracle`` the user takes the wrong decisions first, whatever the list's order: what
the hints could give were the order perfect.

    .venv/bin/python tests/bench/depth_review_survey.py [--frames 60] [--draws 4] [--first-seed 0] [--budget 6] [--views three_quarter,side] [--order listed|oracle]

Needs the CMU walk in ``../shared/data``.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from video_animation_studio.sample_rigs.body_roles import recognise  # noqa: E402
from video_animation_studio.solver.anatomy import body_model  # noqa: E402
from video_animation_studio.solver.depth_hints import DepthHint  # noqa: E402
from video_animation_studio.solver.depth_review import depth_decisions  # noqa: E402
from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from video_animation_studio.solver.skeleton import SkeletonPose  # noqa: E402
from skeleton_scenes import WALK_BVH, walk_camera, walk_features  # noqa: E402
from user_rigs import LIMB_ROLES, cmu_user_rig, joint_errors, truth_of, visibly_wrong  # noqa: E402


def stacked(results):
    return SkeletonPose(np.stack([r.pose.rotations for r in results]), np.stack([r.pose.locations for r in results]))


def simulated_user(user, model, limbs, camera, cfa, fs, frames, budget, oracle=False):
    """(hints, per round (main (F, 15) mm, decisions), first listing's wrong decisions' ranks)."""
    truth = SkeletonPose(user.poses.rotations[: len(frames)], user.poses.locations[: len(frames)])
    truth_model = model.from_rig(truth) if hasattr(model, "from_rig") else truth
    sk = model.skeleton
    hints, rounds, wrong_ranks, unclear = [], [], None, set()
    while True:
        result = solve_sequence(sk, camera, cfa, fs, frames, smooth=True, hints=hints)
        solved = stacked(result.results)
        main, _ = joint_errors(user.skeleton, truth, sk, solved)
        decisions = depth_decisions(sk, camera, cfa, fs, frames, solved, bones=limbs)
        index = {int(k): i for i, k in enumerate(frames)}

        def at_clear(d):
            i = index[d.frame_clear]
            return SkeletonPose(truth_model.rotations[i], truth_model.locations[i])

        def truly(d):
            return truth_of(sk, d, at_clear(d), cfa)[0]

        def wrong_here(d):
            return visibly_wrong(sk, d, at_clear(d), cfa)

        wrong = [d for d in decisions if wrong_here(d)]
        if wrong_ranks is None:
            wrong_ranks = ([decisions.index(d) for d in wrong], len(decisions))
        rounds.append((main, len(decisions), len(wrong)))
        settled = {(h.bone, h.frame) for h in hints} | unclear
        undecided = [d for d in decisions if not any(b == d.bone and d.frame <= f <= d.frame_end for b, f in settled)]
        # Where the truth's bone lies near the plane facing the camera the user cannot tell the
        # ghost from the video: such a decision is passed over, without a hint.
        for d in undecided:
            if not truth_of(sk, d, at_clear(d), cfa)[1]:
                unclear.add((d.bone, d.frame_clear))
        undecided = [d for d in undecided if (d.bone, d.frame_clear) not in unclear]
        if len(hints) >= budget or not any(wrong_here(d) for d in undecided):
            return hints, rounds, wrong_ranks
        if oracle:  # the wrong decisions first, in the list's order
            undecided = sorted(undecided, key=lambda d: not wrong_here(d))
        d = undecided[0]
        hints.append(DepthHint(d.frame_clear, d.bone, truly(d) == "nearer"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--draws", type=int, default=4)
    parser.add_argument("--first-seed", type=int, default=0, help="the first noise draw's seed (the draws are consecutive seeds)")
    parser.add_argument("--budget", type=int, default=6)
    parser.add_argument("--views", default="three_quarter,side")
    parser.add_argument("--order", choices=("listed", "oracle"), default="listed",
                        help="the order the user takes decisions in: the list's, or the wrong ones first")
    args = parser.parse_args(argv)
    if not os.path.exists(WALK_BVH):
        print(f"depth_review_survey: the CMU walk is not at {os.path.normpath(WALK_BVH)}", file=sys.stderr)
        return 1
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    model = body_model(sk, roles.role, roles.side)
    limbs = [n for n, r in zip(sk.names, model.role) if r in LIMB_ROLES]
    print(f"{args.frames} frames, {args.draws} draws, hint budget {args.budget}, order {args.order}, limbs: {len(limbs)} bones")
    print(f"{'view':14s} {'seed':>4s} {'hints':>5s} {'before mm':>9s} {'after mm':>8s} {'>100 before':>11s} {'>100 after':>10s} "
          f"{'wrong':>5s} {'in 1st quarter':>14s} {'CPU s':>6s}")
    table = []
    for view in args.views.split(","):
        camera, cfa = walk_camera(user, view)
        for seed in range(args.first_seed, args.first_seed + args.draws):
            fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[: args.frames]
            started = time.process_time()
            hints, rounds, (ranks, listed) = simulated_user(user, model, limbs, camera, cfa, fs, frames, args.budget,
                                                              args.order == "oracle")
            seconds = time.process_time() - started
            first, last = rounds[0][0], rounds[-1][0]
            quarter = sum(r < max(listed / 4, 1) for r in ranks)
            table.append((view, len(hints), first.mean(), last.mean(), np.mean(first.max(axis=1) > 100), np.mean(last.max(axis=1) > 100),
                          len(ranks), quarter))
            print(f"{view:14s} {seed:4d} {len(hints):5d} {first.mean():9.1f} {last.mean():8.1f} {100 * np.mean(first.max(axis=1) > 100):10.0f}% "
                  f"{100 * np.mean(last.max(axis=1) > 100):9.0f}% {len(ranks):5d} {quarter:7d} of {len(ranks):<4d} {seconds:6.1f}", flush=True)
    print()
    for view in args.views.split(","):
        rows = [t for t in table if t[0] == view]
        wrong, quarter = sum(t[6] for t in rows), sum(t[7] for t in rows)
        print(f"{view:14s} mean hints {np.mean([t[1] for t in rows]):.1f}, main joints {np.mean([t[2] for t in rows]):.1f} -> "
              f"{np.mean([t[3] for t in rows]):.1f} mm, frames over 100 mm {100 * np.mean([t[4] for t in rows]):.0f} -> "
              f"{100 * np.mean([t[5] for t in rows]):.0f} %, wrong decisions in the first quarter {quarter} of {wrong}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
