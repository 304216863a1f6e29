"""Two cameras on the shared CMU walk (issue 23): accuracy and speed of the joint solve and of the
calibration from the person, each against the one-view solve in the same run (the peer).

The user rig with the body model (``body_survey.body_model_row``), started from rest, one joint
line per bone in each view, 1 px noise (seeds 0..N-1 in the first view, 1000+ in the second),
the smoothing pass on, every third capture frame (40 fps); main-joint errors
(``user_rigs.joint_errors``). Views: the three-quarter camera with the side camera (90 degrees
apart) or with one turned 30 degrees round from it (``test_views.turned_camera``). Calibration:
the side camera started 10 degrees (about a random axis) and 10 % of its distance off, over 60
frames; its error in degrees and in per cent of its distance. Times are process CPU seconds.

    .venv/bin/python tests/bench/views_bench.py [--draws 4]

Targets: 300 frames three-quarter + side <= 15 mm mean and no frame with a main joint over 100 mm;
30 degrees apart <= 25 mm; the 300-frame two-view solve <= 6 s; calibration <= 0.5 degrees and 1 %
in <= 20 s. Exits 1 when one is missed. Needs ../shared/data (exits 0 with a message without it).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))
sys.path.insert(0, os.path.dirname(__file__))

from video_animation_studio.solver.calibration import calibrate_camera  # noqa: E402
from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from body_survey import body_model_row, stacked  # noqa: E402
from skeleton_scenes import WALK_BVH, walk_camera, walk_features  # noqa: E402
from test_calibration import angle_deg, centre, moved_off  # noqa: E402
from test_views import turned_camera  # noqa: E402
from user_rigs import cmu_user_rig, joint_errors  # noqa: E402


def solve(user, model, cameras, cfas, sets, count):
    """(main mm (F, 15), CPU s) of one solve of the first ``count`` frames (one view or several)."""
    frames = (sets[0] if isinstance(sets, list) else sets).frames[:count]
    started = time.process_time()
    result = solve_sequence(model, cameras, cfas, sets, frames, smooth=True)
    seconds = time.process_time() - started
    main, _ = joint_errors(user.skeleton, user.poses[frames], model, stacked(result.results))
    return main, seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--draws", type=int, default=4, help="noise draws (default 4)")
    args = parser.parse_args(argv)
    if not os.path.exists(WALK_BVH):
        print(f"views_bench: the CMU walk is not at {os.path.normpath(WALK_BVH)}; nothing measured")
        return 0
    user = cmu_user_rig(step=3)
    model, missing = body_model_row(user)
    if model is None:
        print(f"views_bench: {missing}")
        return 1
    c1, p1 = walk_camera(user, "three_quarter")
    pairs = {"3/4 + side": walk_camera(user, "side"), "3/4 + 30 deg": turned_camera(user, 30.0)}
    target = user.joints[:, 0].mean(axis=0)
    seeds = range(args.draws)
    rows = {}  # (label, count) -> [(main, s)]
    calibrations = []
    for seed in seeds:
        f1 = walk_features(user, c1, p1, "joints", noise_px=1.0, seed=seed)
        for count in (60, 300):
            rows.setdefault(("3/4 alone", count), []).append(solve(user, model, c1, p1, f1, count))
        for label, (c2, p2) in pairs.items():
            f2 = walk_features(user, c2, p2, "joints", noise_px=1.0, seed=1000 + seed)
            for count in (60, 300):
                rows.setdefault((label, count), []).append(solve(user, model, [c1, c2], [p1, p2], [f1, f2], count))
            if label == "3/4 + side":
                start = moved_off(p2, target, 10.0, 0.1 if seed % 2 == 0 else -0.1, seed)
                started = time.process_time()
                cal = calibrate_camera(model, c1, p1, f1, c2, f2, f1.frames[:60], start=start)
                seconds = time.process_time() - started
                moved = np.linalg.norm(centre(cal.camera_from_armature) - centre(p2)) / np.linalg.norm(centre(p2) - target)
                calibrations.append((angle_deg(cal.camera_from_armature, p2), 100.0 * moved, cal.rms_px, cal.usable, seconds))
                print(f"seed {seed}: {cal.message}; {calibrations[-1][0]:.3f} deg, {calibrations[-1][1]:.2f} % off, {seconds:.1f} s",
                      flush=True)

    print(f"\nCMU walk, user rig + body model from rest, one joint line per bone per view, 1 px noise, {args.draws} draws, smoothing on")
    print(f"{'views':14s} {'frames':>6s} {'main mm':>8s} {'worst mm':>9s} {'frames>100':>10s} {'CPU s':>6s} {'CPU / 1 view':>12s}")
    figures = {}
    for (label, count), runs in rows.items():
        mean = float(np.mean([m.mean() for m, _ in runs]))
        worst = float(np.max([m.max() for m, _ in runs]))
        over = int(np.sum([np.sum(m.max(axis=1) > 100.0) for m, _ in runs]))
        seconds = float(np.mean([s for _, s in runs]))
        figures[(label, count)] = (mean, worst, over, seconds)
        peer = np.mean([s for _, s in rows[("3/4 alone", count)]])
        print(f"{label:14s} {count:6d} {mean:8.1f} {worst:9.0f} {over:10d} {seconds:6.2f} {seconds / peer:12.2f}")
    a, d, rms, usable, seconds = (np.array(c) for c in zip(*calibrations))
    peer = np.mean([s for _, s in rows[("3/4 alone", 60)]])
    print(f"\ncalibration of the side camera over 60 frames, started 10 deg and 10 % off ({args.draws} draws)")
    print(f"{'deg mean':>8s} {'deg max':>8s} {'% mean':>7s} {'% max':>6s} {'rms px':>7s} {'usable':>6s} {'CPU s':>6s} {'CPU / 60 f 1 view':>17s}")
    print(f"{a.mean():8.3f} {a.max():8.3f} {d.mean():7.2f} {d.max():6.2f} {rms.mean():7.2f} {int(usable.sum()):>3d}/{len(usable):<2d} "
          f"{seconds.mean():6.1f} {seconds.mean() / peer:17.1f}")

    missed = []
    side = figures[("3/4 + side", 300)]
    if not (side[0] <= 15.0 and side[2] == 0):
        missed.append(f"300 frames 3/4 + side: {side[0]:.1f} mm, {side[2]} frames over 100 mm (target 15 mm, none)")
    if figures[("3/4 + 30 deg", 300)][0] > 25.0:
        missed.append(f"300 frames 30 deg apart: {figures[('3/4 + 30 deg', 300)][0]:.1f} mm (target 25)")
    if side[3] > 6.0:
        missed.append(f"300-frame two-view solve {side[3]:.1f} s (target 6)")
    if a.max() > 0.5 or d.max() > 1.0 or not usable.all() or seconds.mean() > 20.0:
        missed.append(f"calibration: {a.max():.2f} deg, {d.max():.2f} %, {seconds.mean():.1f} s (targets 0.5 deg, 1 %, 20 s)")
    for line in missed:
        print(f"missed: {line}")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
