"""Depth review benchmark (issue 22): listing the decisions of a 300-frame solve (target <= 1 s) and a
Flip of one decision's range (target <= 0.3 s), against the 300-frame solve itself as the peer in
the same run (ratios: the machine is shared). The CMU walk as the importer leaves it, the body
model, rest start, one joint line per bone, 1 px noise, the three-quarter view, seed 0; then the
same with the side view added (two views, issue 23). CPU seconds, best of two rounds.

The Flip is ``sequence.flip_stretch`` (the add-on's): the decision's stretch mirrored and smoothed
with the frames either side held. Beside it, the range solved again with the hint
(``solve_sequence(hints=...)``, the Flip before it), and each one's main-joint error over the range.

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
from video_animation_studio.solver.sequence import flip_stretch, solve_sequence  # noqa: E402
from video_animation_studio.solver.skeleton import SkeletonPose  # noqa: E402
from depth_review_survey import stacked  # noqa: E402
from skeleton_scenes import WALK_BVH, walk_camera, walk_features  # noqa: E402
from user_rigs import LIMB_ROLES, cmu_user_rig, joint_errors  # noqa: E402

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
    limbs = [n for n, r in zip(sk.names, model.role) if r in LIMB_ROLES]
    camera, cfa = walk_camera(user, "three_quarter")
    fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=0)
    frames = fs.frames[:FRAMES]
    truth = SkeletonPose(user.poses.rotations[:FRAMES], user.poses.locations[:FRAMES])
    t_solve, result = best_cpu(lambda: solve_sequence(m, camera, cfa, fs, frames, smooth=True))
    poses = stacked(result.results)
    t_list, decisions = best_cpu(lambda: depth_decisions(m, camera, cfa, fs, frames, poses, bones=limbs))
    # The Flip of the first decision listed: its range put on the other branch.
    d = decisions[0]
    i0, i1 = (int(np.flatnonzero(frames == k)[0]) for k in (d.frame, d.frame_end))
    n = i1 - i0 + 1
    pose = lambda i: SkeletonPose(poses.rotations[i], poses.locations[i]) if 0 <= i < FRAMES else None  # noqa: E731
    span = slice(i0, i1 + 1)
    hint = DepthHint(d.frame_clear, d.bone, d.taken != "nearer")
    t_flip, flipped = best_cpu(lambda: flip_stretch(m, camera, cfa, fs, frames[span], SkeletonPose(poses.rotations[span], poses.locations[span]),
                                                    hint, before=pose(i0 - 1), after=pose(i1 + 1)))
    t_again, again = best_cpu(lambda: solve_sequence(m, camera, cfa, fs, frames[span], smooth=True, initial=pose(i0 - 1), hints=[hint]))

    def error(results):
        return joint_errors(sk, SkeletonPose(truth.rotations[span], truth.locations[span]), m, stacked(results))[0].mean()

    # Two views: the side camera added, the same walk.
    camera2, cfa2 = walk_camera(user, "side")
    fs2 = walk_features(user, camera2, cfa2, "joints", noise_px=1.0, seed=1)
    both = ([camera, camera2], [cfa, cfa2], [fs, fs2])
    t_solve2, result2 = best_cpu(lambda: solve_sequence(m, *both, frames, smooth=True), rounds=1)
    poses2 = stacked(result2.results)
    t_list2, decisions2 = best_cpu(lambda: depth_decisions(m, *both, frames, poses2, bones=limbs))
    d2 = decisions2[0]
    j0, j1 = (int(np.flatnonzero(frames == k)[0]) for k in (d2.frame, d2.frame_end))
    span2 = slice(j0, j1 + 1)
    pose2 = lambda i: SkeletonPose(poses2.rotations[i], poses2.locations[i]) if 0 <= i < FRAMES else None  # noqa: E731
    t_flip2, _ = best_cpu(lambda: flip_stretch(m, *both, frames[span2], SkeletonPose(poses2.rotations[span2], poses2.locations[span2]),
                                               DepthHint(d2.frame_clear, d2.bone, d2.taken != "nearer"), before=pose2(j0 - 1),
                                               after=pose2(j1 + 1)))

    print(f"{len(sk)} bones, {FRAMES} frames, {len(limbs)} limb bones; CPU s")
    print(f"{'case':58s} {'CPU s':>7s} {'/ solve':>8s}  notes")
    print(f"{'one view: solve_sequence, 300 frames, smoothing (the peer)':58s} {t_solve:7.2f} {1.0:8.2f}")
    print(f"{f'depth_decisions of that solve ({len(decisions)})':58s} {t_list:7.2f} {t_list / t_solve:8.2f}  target <= 1 s")
    print(f"{f'Flip (flip_stretch) of the first decision ({n} frames)':58s} {t_flip:7.2f} {t_flip / t_solve:8.2f}  "
          f"target <= 0.3 s; {1000 * t_flip / n:.1f} ms a frame; range {error(flipped.results):.1f} mm")
    print(f"{'  the range solved again with the hint instead':58s} {t_again:7.2f} {t_again / t_solve:8.2f}  "
          f"{1000 * t_again / n:.1f} ms a frame; range {error(again.results):.1f} mm (before the Flip "
          f"{error([r for r in result.results[span]]):.1f} mm)")
    print(f"{'two views: solve_sequence, 300 frames, smoothing':58s} {t_solve2:7.2f} {t_solve2 / t_solve:8.2f}")
    print(f"{f'depth_decisions of that solve ({len(decisions2)})':58s} {t_list2:7.2f} {t_list2 / t_solve:8.2f}  "
          f"target <= 1 s; doubt over 0.5: {sum(x.doubt > 0.5 for x in decisions2)} (one view: {sum(x.doubt > 0.5 for x in decisions)})")
    print(f"{f'Flip of its first decision ({j1 - j0 + 1} frames)':58s} {t_flip2:7.2f} {t_flip2 / t_solve:8.2f}  "
          f"{1000 * t_flip2 / (j1 - j0 + 1):.1f} ms a frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
