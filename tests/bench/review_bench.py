"""Depth review benchmark (issue 22): listing the decisions of a 300-frame solve (target <= 1 s) and a
Flip's re-solve of one decision's range (target <= 0.3 s), against the 300-frame solve itself as
the peer in the same run (ratios: the machine is shared). The CMU walk as the importer leaves it,
the body model, rest start, one joint line per bone, 1 px noise, the three-quarter view, seed 0.
CPU seconds, best of two rounds.

    .venv/bin/python tests/bench/review_bench.py
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))
sys.path.insert(0, os.path.dirname(__file__))

from video_animation_studio.sample_rigs.body_roles import recognise  # noqa: E402
from video_animation_studio.solver.anatomy import body_model  # noqa: E402
from video_animation_studio.solver.depth_hints import DepthHint  # noqa: E402
from video_animation_studio.solver.depth_review import depth_decisions  # noqa: E402
from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from depth_review_survey import LIMBS, stacked  # noqa: E402
from skeleton_scenes import WALK_BVH, walk_camera, walk_features  # noqa: E402
from user_rigs import cmu_user_rig  # noqa: E402

FRAMES = 300


def best_cpu(fn, rounds=2):
    best, out = np.inf, None
    for _ in range(rounds):
        started = time.process_time()
        out = fn()
        best = min(best, time.process_time() - started)
    return best, out


def main():
    if not os.path.exists(WALK_BVH):
        print(f"review_bench: the CMU walk is not at {os.path.normpath(WALK_BVH)}", file=sys.stderr)
        return 1
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    model = body_model(sk, roles.role, roles.side)
    m = model.skeleton
    limbs = [n for n, r in zip(sk.names, model.role) if r in LIMBS]
    camera, cfa = walk_camera(user, "three_quarter")
    fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=0)
    frames = fs.frames[:FRAMES]
    t_solve, result = best_cpu(lambda: solve_sequence(m, camera, cfa, fs, frames, smooth=True))
    poses = stacked(result.results)
    t_list, decisions = best_cpu(lambda: depth_decisions(m, camera, cfa, fs, frames, poses, bones=limbs))
    # The Flip of the most doubtful decision: its range re-solved from the frame before, with the hint.
    d = decisions[0]
    i0, i1 = (int(np.flatnonzero(frames == k)[0]) for k in (d.frame, d.frame_end))
    initial = result.results[i0 - 1].pose if i0 > 0 else None
    hint = [DepthHint(d.frame_clear, d.bone, d.taken != "nearer")]
    t_flip, _ = best_cpu(lambda: solve_sequence(m, camera, cfa, fs, frames[i0:i1 + 1], smooth=True, initial=initial, hints=hint))
    n = i1 - i0 + 1
    print(f"{len(sk)} bones, {FRAMES} frames, {len(decisions)} decisions over {len(limbs)} limb bones; CPU s")
    print(f"{'case':52s} {'CPU s':>7s} {'/ solve':>8s}  notes")
    print(f"{'solve_sequence, 300 frames, smoothing (the peer)':52s} {t_solve:7.2f} {1.0:8.2f}")
    print(f"{'depth_decisions of that solve':52s} {t_list:7.2f} {t_list / t_solve:8.2f}  target <= 1 s")
    print(f"{f'Flip: the first decision re-solved ({n} frames)':52s} {t_flip:7.2f} {t_flip / t_solve:8.2f}  "
          f"target <= 0.3 s; {1000 * t_flip / n:.1f} ms a frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
