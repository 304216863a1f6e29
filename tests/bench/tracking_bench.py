"""Benchmark: track 30 feature lines over 300 frames of 1280x720 video (target: at most 10 s).

Three synthetic textured figures (10 limbs each) in an MP4; lines drawn on frame 1 and every 12th
frame. The peer in the same run is the obvious first version: one Lucas-Kanade call per line per
frame, forwards only, with a plain line fit, no forward-backward check and no blending. Both read
the same file, so decoding is timed for both.

    .venv/bin/python tests/bench/tracking_bench.py
"""
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "addon"))
import tracking_video  # noqa: E402

from video_animation_studio.addon import tracker  # noqa: E402

FRAMES, SIZE, COPIES, EVERY = 300, (1280, 720), 3, 12
TARGET_S = 10.0


def naive_per_line(path, drawn, settings):
    """Forwards from each drawn line, one LK call per line per frame; returns (F, L, 2, 2)."""
    params = tracker.line_params(settings)
    capture = cv2.VideoCapture(str(path))
    out = np.full_like(drawn, np.nan)
    previous = None
    for i in range(len(drawn)):
        ok, image = capture.read()
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        for line in range(drawn.shape[1]):
            if np.isfinite(drawn[i, line]).all():
                out[i, line] = drawn[i, line]
                continue
            if previous is None or not np.isfinite(out[i - 1, line]).all():
                continue
            points = tracker.points_on_lines(out[i - 1, line], params).astype(np.float32).reshape(-1, 1, 2)
            moved, status, _ = cv2.calcOpticalFlowPyrLK(previous, gray, points, None, winSize=(settings.window_px,) * 2, maxLevel=settings.pyramid_levels)
            good = status.ravel() == 1
            if good.sum() >= 2:
                basis = np.stack([1 - params[good], params[good]], axis=1)
                out[i, line] = np.linalg.lstsq(basis, moved[good, 0].astype(float), rcond=None)[0]
        previous = gray
    return out


def _errors(lines, truth, drawn):
    tracked = ~np.isfinite(drawn).all(axis=(2, 3))
    errors = np.linalg.norm(np.nan_to_num(lines - truth, nan=1e3), axis=3)[tracked]
    return np.median(errors), np.percentile(errors, 95)


def main():
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.mp4"
        print(f"writing {FRAMES} frames of {SIZE[0]}x{SIZE[1]} video with {COPIES * len(tracking_video.LIMBS)} lines ...")
        truth = tracking_video.write_movie(path, FRAMES, SIZE, copies=COPIES)
        drawn = np.full_like(truth, np.nan)
        drawn[::EVERY] = truth[::EVERY]
        settings = tracker.TrackSettings()

        start = time.perf_counter()
        result = tracker.LineTracker(tracker.FrameSource(path), 1, FRAMES, drawn, settings=settings).run()
        ours_s = time.perf_counter() - start
        start = time.perf_counter()
        peer = naive_per_line(path, drawn, settings)
        peer_s = time.perf_counter() - start

    rows = [
        ("LineTracker (vectorised, fwd+bwd, FB check, blend)", ours_s, *_errors(result.endpoints_px, truth, drawn)),
        ("naive per-line LK loop (forwards only)", peer_s, *_errors(peer, truth, drawn)),
    ]
    lk_calls_ours, lk_calls_peer = 4 * (FRAMES - 1), (FRAMES - 1) * truth.shape[1]
    print(f"\n{'tracker':52s} {'time s':>7s} {'median px':>10s} {'p95 px':>8s}")
    for name, seconds, median, p95 in rows:
        print(f"{name:52s} {seconds:7.2f} {median:10.2f} {p95:8.2f}")
    print(f"\nours / peer time: {ours_s / peer_s:.2f} (LK calls: {lk_calls_ours} vs {lk_calls_peer}); target <= {TARGET_S:.0f} s")
    return 0 if ours_s <= TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
