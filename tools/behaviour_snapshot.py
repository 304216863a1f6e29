"""Record, or compare against a record, what a fixed set of solves and a tracking run produce.

A guard for refactoring: ``python tools/behaviour_snapshot.py record OUT.npz`` before a change,
``python tools/behaviour_snapshot.py compare OUT.npz`` after it; compare prints every array that
differs with its largest difference and exits 1 when any does. Uses only the solver's public
names (and the tracker's), so the same script runs on both sides of a reorganisation. The CMU
cases need ``../shared/data``; without it they are left out of both record and compare.
"""
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "solver"))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "addon"))

from video_animation_studio.solver import Pose, SolveSettings, fit_pose, fit_pose_batch, flip_bone, solve_frame  # noqa: E402
from video_animation_studio.solver import GroundContact, solve_sequence  # noqa: E402


def _frame_record(out, key, r):
    out[f"{key}/rotations"] = r.pose.rotations
    out[f"{key}/locations"] = r.pose.locations
    out[f"{key}/status"] = np.array([r.status])
    out[f"{key}/message"] = np.array([r.message])
    out[f"{key}/bone_status"] = np.asarray(r.bone_status)
    out[f"{key}/bone_method"] = np.asarray(r.bone_method)
    out[f"{key}/residuals_px"] = r.residuals_px
    out[f"{key}/feature_index"] = r.feature_index
    out[f"{key}/scalars"] = np.array([r.rms_px, r.iterations, r.objective, r.camera.focal_px, float(r.recovered)])
    out[f"{key}/flip"] = np.stack([r.flip_angle_deg, r.flip_cost])
    out[f"{key}/alternatives"] = np.array(sorted(r.alternatives))
    if r.information is not None:
        out[f"{key}/information"] = r.information


def _sequence_record(out, key, seq):
    for name in ("frames", "status", "bone_status", "rms_px", "quaternions", "locations", "heads", "tails"):
        out[f"{key}/{name}"] = np.asarray(getattr(seq, name))
    out[f"{key}/iterations"] = np.array([r.iterations for r in seq.results])
    out[f"{key}/objective"] = np.array([r.objective for r in seq.results])
    out[f"{key}/recovered"] = np.array([r.recovered for r in seq.results])
    out[f"{key}/corrections"] = np.array([list(map(str, c)) for c in seq.corrections] or [["none"]])
    out[f"{key}/restarts"] = np.array([[d, np.nan if o is None else o] for d, o in seq.restarts] or [[np.nan, np.nan]])


def stick_cases(out):
    from skeleton_scenes import pose_features, stick_camera, stick_figure, stick_pose

    sk = stick_figure()
    camera, cfa = stick_camera()
    rng = np.random.default_rng(11)
    ground = GroundContact(bones=("shin.L", "shin.R"), plane=((0.0, 0.0, 1.0), 0.0))
    settings = {
        "plain": SolveSettings(),
        "huber": SolveSettings(robust="huber"),
        "tukey_focal": SolveSettings(robust="tukey", solve_focal=True, focal_sigma_px=50.0),
        "ground": SolveSettings(ground=ground),
    }
    for k in range(4):
        truth = stick_pose(sk, rng)
        for style in ("joints", "lines", "rich"):
            fs = pose_features(sk, truth, camera, cfa, style=style, noise_px=1.0, seed=k)
            for name, s in settings.items():
                for mode in ("articulated", "per_bone"):
                    if mode == "per_bone" and style == "lines":
                        continue
                    cold = solve_frame(sk, camera, cfa, fs, None, mode=mode, settings=s)
                    _frame_record(out, f"stick/{k}/{style}/{name}/{mode}/cold", cold)
                    warm = solve_frame(sk, camera, cfa, fs, truth, mode=mode, settings=s, prior_scale=2.0)
                    _frame_record(out, f"stick/{k}/{style}/{name}/{mode}/warm", warm)
                    if name == "plain":
                        for bone in ("shin.L", "fore.R"):
                            _frame_record(out, f"stick/{k}/{style}/{mode}/flip/{bone}", flip_bone(sk, camera, cfa, fs, warm, bone, mode=mode))


def walk_cases(out):
    from skeleton_scenes import WALK_BVH, load_walk, walk_camera, walk_features

    if not os.path.exists(WALK_BVH):
        print("CMU walk not found: its cases are left out")
        return
    rig = load_walk(step=3)
    sk = rig.skeleton
    for view in ("three_quarter", "side"):
        camera, cfa = walk_camera(rig, view)
        fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=2)
        frames = fs.frames[:60]
        _sequence_record(out, f"walk/{view}/plain", solve_sequence(sk, camera, cfa, fs, frames, initial=rig.poses[0]))
        _sequence_record(out, f"walk/{view}/smooth_restarts",
                         solve_sequence(sk, camera, cfa, fs, frames, smooth=True, restarts=3))
        lines = walk_features(rig, camera, cfa, "lines", noise_px=1.0, seed=3)
        _sequence_record(out, f"walk/{view}/lines", solve_sequence(sk, camera, cfa, lines, lines.frames[:40], smooth=True))
        rich = walk_features(rig, camera, cfa, "rich", noise_px=1.0, seed=5)
        _sequence_record(out, f"walk/{view}/per_bone",
                         solve_sequence(sk, camera, cfa, rich, rich.frames[:30], mode="per_bone", initial=rig.poses[0], smooth=True))
        # Sparse frames and noisier lines lose track: restarts, recoveries and backtracking run.
        for style, noise, gap in (("joints", 3.0, 3), ("lines", 2.0, 2), ("joints", 1.0, 5)):
            lost = walk_features(rig, camera, cfa, style, noise_px=noise, seed=7)
            _sequence_record(out, f"walk/{view}/lost/{style}/{gap}",
                             solve_sequence(sk, camera, cfa, lost, lost.frames[:120:gap], restarts=3, smooth=True))
        first = fs.at_frame(int(frames[0]))
        cold = solve_frame(sk, camera, cfa, first, None)
        _frame_record(out, f"walk/{view}/cold", cold)
        for bone in ("LeftKnee", "RightHip", "LeftElbow"):
            if bone in sk.names:
                _frame_record(out, f"walk/{view}/flip/{bone}", flip_bone(sk, camera, cfa, first, cold, bone))


def rigid_cases(out):
    from rigid_scenes import CAMERA, perturbed, project, random_part

    rng = np.random.default_rng(5)
    for k in range(6):
        R, t, X, L = random_part(rng, n_points=8, n_lines=4)
        uv = project(R, t, X) + rng.normal(0.0, 1.0, (8, 2))
        l = project(R, t, L.reshape(-1, 3)).reshape(4, 2, 2) + rng.normal(0.0, 1.0, (4, 2, 2))
        R0, t0 = perturbed(rng, R, t, 15.0)
        start = Pose(R0, t0)
        cases = {
            "points": dict(points=(X, uv)),
            "lines": dict(points=(X[:2], uv[:2]), lines=(L, l)),
            "paper": dict(points=(X, uv), projection="paper"),
            "focal": dict(points=(X, uv), lines=(L, l), solve_focal=True),
            "tukey": dict(points=(X, uv), robust="tukey"),
            "weights": dict(points=(X, uv), lines=(L, l), weights=(np.linspace(0.5, 1.5, 8), np.ones(4))),
        }
        for name, kwargs in cases.items():
            fit = fit_pose(CAMERA, start, **kwargs)
            out[f"rigid/{k}/{name}/pose"] = np.concatenate([fit.pose.R.ravel(), fit.pose.t])
            out[f"rigid/{k}/{name}/scalars"] = np.array([fit.iterations, fit.rms_px, fit.condition_number, fit.camera.focal_px])
            out[f"rigid/{k}/{name}/status"] = np.array([fit.status, fit.message])
            out[f"rigid/{k}/{name}/residuals"] = fit.residuals_px
            if fit.covariance is not None:
                out[f"rigid/{k}/{name}/covariance"] = fit.covariance
    B = 5
    parts = [random_part(rng, n_points=6) for _ in range(B)]
    X = np.stack([p[2] for p in parts])
    uv = np.stack([project(p[0], p[1], p[2]) for p in parts]) + rng.normal(0.0, 0.5, (B, 6, 2))
    starts = [perturbed(rng, p[0], p[1], 10.0) for p in parts]
    poses = Pose(np.stack([s[0] for s in starts]), np.stack([s[1] for s in starts]))
    for name, kwargs in {"plain": {}, "weights": dict(weights=(np.ones((B, 6)), None)), "huber": dict(robust="huber")}.items():
        batch = fit_pose_batch(CAMERA, poses, points=(X, uv), **kwargs)
        out[f"rigid/batch/{name}/R"] = batch.pose.R
        out[f"rigid/batch/{name}/t"] = batch.pose.t
        out[f"rigid/batch/{name}/scalars"] = np.stack([batch.iterations, batch.rms_px, batch.condition_number])
        out[f"rigid/batch/{name}/status"] = np.asarray(batch.status)


def tracking_cases(out, tmp):
    import cv2
    from tracking_video import render_frames

    try:
        from video_animation_studio.addon.tracker import FrameSource, LineTracker
    except ImportError:
        from video_animation_studio.addon.tracking import FrameSource, LineTracker
    path = os.path.join(tmp, "figure.mp4")
    frames = list(render_frames(37))
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), 24, (640, 360))
    for image, _ in frames:
        writer.write(image)
    writer.release()
    truth = np.stack([lines for _, lines in frames])
    drawn = np.full_like(truth, np.nan)
    drawn[::12] = truth[::12]
    result = LineTracker(FrameSource(path), 1, len(frames), drawn).run()
    out["track/endpoints"] = result.endpoints_px
    out["track/confidence"] = result.confidence


def run():
    import tempfile

    out = {}
    rigid_cases(out)
    stick_cases(out)
    walk_cases(out)
    with tempfile.TemporaryDirectory() as tmp:
        tracking_cases(out, tmp)
    # Statuses are object arrays of strings: stored as strings, so the record loads without pickle.
    return {k: v.astype(str) if v.dtype == object else v for k, v in out.items()}


def compare(path, tolerance=0.0):
    got = run()
    want = dict(np.load(path, allow_pickle=False))
    bad = 0
    for key in sorted(set(want) | set(got)):
        if key not in got or key not in want:
            print(f"{key}: only in {'the record' if key in want else 'this run'}")
            bad += 1
            continue
        a, b = want[key], got[key]
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            print(f"{key}: shape/dtype {a.shape} {a.dtype} -> {b.shape} {b.dtype}")
            bad += 1
        elif a.dtype.kind in "fc":
            same = (a == b) | (np.isnan(a) & np.isnan(b))
            if not same.all():
                diff = np.nanmax(np.abs(a - b)[~same]) if np.isfinite(a[~same]).all() else np.inf
                scale = np.nanmax(np.abs(a[np.isfinite(a)])) if np.isfinite(a).any() else 0.0
                print(f"{key}: {int((~same).sum())} of {a.size} differ, max {diff:.3g} (values up to {scale:.3g})")
                bad += diff > tolerance
        elif not np.array_equal(a, b):
            print(f"{key}: {a.ravel()[:4]} -> {b.ravel()[:4]}")
            bad += 1
    print(f"{len(want)} arrays recorded, {len(got)} now, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] not in ("record", "compare"):
        print(__doc__)
        sys.exit(2)
    if sys.argv[1] == "record":
        np.savez_compressed(sys.argv[2], **run())
        print(f"recorded {sys.argv[2]}")
    else:
        sys.exit(compare(sys.argv[2], float(sys.argv[3]) if len(sys.argv) > 3 else 0.0))
