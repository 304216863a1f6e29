"""Rigid-fit benchmark: cv2.solvePnP (SQPNP, ITERATIVE) against fit_pose and fit_pose_batch.

Run as a script: ``python tests/bench/solver_bench.py [problems]``. Every method sees the same
8-point problems (1 px noise); ITERATIVE and fit_pose start from the same perturbed pose (15 deg,
5 % depth), SQPNP needs no start. Times are process CPU time (all threads), the best of seven
interleaved rounds: the machine is shared, and wall time would count other people's work.
"""
import sys
import time

import cv2
import numpy as np

from video_animation_studio.solver import Camera, Pose, fit_pose, fit_pose_batch
from video_animation_studio.solver.geometry import rotation_from_vector, vector_from_rotation

N_POINTS = 8
ROUNDS = 7


def make_problems(count, seed=0):
    rng = np.random.default_rng(seed)
    camera = Camera(1400.0, image_size=(1280, 720))
    X = rng.uniform(-0.5, 0.5, (count, N_POINTS, 3))
    R = rotation_from_vector(rng.normal(size=(count, 3)))
    t = np.stack([rng.uniform(-0.6, 0.6, count), rng.uniform(-0.3, 0.3, count), rng.uniform(4.0, 6.0, count)], axis=-1)
    Xc = np.einsum("bij,bnj->bni", R, X) + t[:, None]
    uv = camera.focal_px * Xc[..., :2] / Xc[..., 2:] + camera.principal + rng.normal(0.0, 1.0, (count, N_POINTS, 2))
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    R0 = rotation_from_vector(axis * np.radians(15.0)) @ R
    t0 = t * np.array([1.0, 1.0, 1.05])
    return camera, X, uv, R, t, R0, t0


def rotation_error_deg(R_est, R_true):
    return np.degrees(np.linalg.norm(vector_from_rotation(R_est @ np.swapaxes(R_true, -1, -2)), axis=-1))


def best_times(runs):
    """Best wall time of each run over ROUNDS interleaved rounds, and each run's last result."""
    best, results = {name: np.inf for name in runs}, {}
    for _ in range(ROUNDS):
        for name, run in runs.items():
            start = time.process_time()
            results[name] = run()
            best[name] = min(best[name], time.process_time() - start)
    return best, results


def main(count=2000):
    camera, X, uv, R, t, R0, t0 = make_problems(count)
    K = camera.matrix
    rvec0 = [cv2.Rodrigues(R0[i])[0] for i in range(count)]

    def sqpnp():
        return np.stack([cv2.Rodrigues(cv2.solvePnP(X[i], uv[i], K, None, flags=cv2.SOLVEPNP_SQPNP)[1])[0] for i in range(count)])

    def iterative():
        out = []
        for i in range(count):
            _, rvec, _ = cv2.solvePnP(X[i], uv[i], K, None, rvec0[i].copy(), t0[i].copy(), True, cv2.SOLVEPNP_ITERATIVE)
            out.append(cv2.Rodrigues(rvec)[0])
        return np.stack(out)

    def single():
        return np.stack([fit_pose(camera, Pose(R0[i], t0[i]), points=(X[i], uv[i])).pose.R for i in range(count)])

    def batch():
        return fit_pose_batch(camera, Pose(R0, t0), points=(X, uv)).pose.R

    runs = {"cv2 SQPNP": sqpnp, "cv2 ITERATIVE": iterative, "fit_pose": single, "fit_pose_batch": batch}
    seconds, results = best_times(runs)
    rows = [(name, float(np.median(rotation_error_deg(results[name], R))), seconds[name] / count * 1e6) for name in runs]
    us = {name: value for name, _, value in rows}
    print(f"{count} problems, {N_POINTS} points, 1 px noise, start 15 deg / 5 % depth off (CPU time, best of {ROUNDS} interleaved rounds)")
    print(f"{'method':<16} {'median rot err (deg)':>21} {'us/problem':>11} {'vs SQPNP':>9} {'vs ITERATIVE':>13}")
    for name, error, value in rows:
        print(
            f"{name:<16} {error:>21.4f} {value:>11.1f} {us['cv2 SQPNP'] / value:>8.2f}x {us['cv2 ITERATIVE'] / value:>12.2f}x"
        )
    print(
        f"fit_pose_batch throughput = {us['cv2 SQPNP'] / us['fit_pose_batch']:.1f}x SQPNP (target >= 5x); "
        f"fit_pose time = {us['fit_pose'] / us['cv2 ITERATIVE']:.2f}x ITERATIVE (target <= 3x)"
    )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
