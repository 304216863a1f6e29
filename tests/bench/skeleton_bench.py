"""Skeleton-solve benchmark: a 300-frame sequence of a 31-bone armature, and one frame re-solved after
a feature moved (the add-on's live drag), against scipy.optimize.least_squares on the same problem.

Run as a script: ``python tests/bench/skeleton_bench.py``. Uses the CMU walk (31 bones, 120 fps
taken every third frame, one line per bone through its joints, 1 px noise, the three-quarter view
of the tests) when ``../shared/data`` has it; the sequence also under four other noise draws, once
each, since its time depends on how often the track is lost. Times are process CPU time, best of
three rounds (the machine is shared). scipy is only the peer here: the solver never imports it.
"""
import sys
import time

import numpy as np

sys.path.insert(0, __import__("os").path.join(__import__("os").path.dirname(__file__), "..", "solver"))

from video_animation_studio.solver import FeatureSet, SolveSettings, solve_frame  # noqa: E402
from video_animation_studio.solver.frame import View  # noqa: E402
from video_animation_studio.solver.objective import ImageRows, Priors, Problem  # noqa: E402
from video_animation_studio.solver.sequence import solve_sequence  # noqa: E402
from skeleton_scenes import load_walk, walk_camera, walk_features  # noqa: E402
from user_rigs import cmu_user_rig  # noqa: E402

FRAMES = 300
ROUNDS = 3
OTHER_SEEDS = (2, 3, 5, 6)


def best_cpu(fn, rounds=ROUNDS):
    best, out = np.inf, None
    for _ in range(rounds):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


def scipy_peer(sk, camera, cfa, fs, prior, start):
    """The same objective as residuals for scipy's least_squares (trust region, its own finite-
    difference Jacobian, or ours): image rows / sigma, then the stabilisation rows."""
    from scipy.optimize import least_squares

    view = View.of(camera, cfa, False)
    settings = SolveSettings()
    rows = ImageRows(sk, view, fs, settings.feature_sigma_px)
    priors = Priors(sk, settings, prior, 1.0, view)
    sqrt_info = np.linalg.cholesky(priors.information).T
    sqrt_rest = np.sqrt(priors.rest_precision)

    def residuals(h):
        pose = sk.apply_step(start, h)
        r, _ = rows.residuals(pose, camera.focal_px)
        rt, _ = priors._temporal_residual(pose)
        rv, excess = priors._rotation_terms(pose.rotations)
        limit = np.sqrt(priors.limit_precision) * excess if excess is not None else np.zeros_like(rv)
        return np.concatenate([r * np.sqrt(rows.weights), sqrt_info @ rt, (sqrt_rest * rv).ravel(), limit.ravel()])

    return least_squares(residuals, np.zeros(sk.parameter_count), method="trf", x_scale="jac")


def main():
    rig = load_walk(step=3)
    sk = rig.skeleton
    camera, cfa = walk_camera(rig, "three_quarter")
    fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=4)
    frames = fs.frames[:FRAMES]
    initial = rig.poses[0]

    t_seq, seq = best_cpu(lambda: solve_sequence(sk, camera, cfa, fs, frames, initial=initial), rounds=3)
    t_smooth, _ = best_cpu(lambda: solve_sequence(sk, camera, cfa, fs, frames, initial=initial, smooth=True), rounds=1)
    iterations = np.mean([r.iterations for r in seq.results])
    # The time depends on how often the track is lost (a lost frame re-solves from cold starts,
    # 10-20 times a tracked frame's work): the same sequence under other noise draws, once each.
    draws = []
    for seed in OTHER_SEEDS:
        other = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=seed)
        t_draw, result = best_cpu(lambda: solve_sequence(sk, camera, cfa, other, frames, initial=initial), rounds=1)
        draws.append((t_draw, np.mean([r.iterations for r in result.results])))

    # Live drag: frame k re-solved from its own last solution after one endpoint moved 3 px.
    k = 150
    prior = seq.results[k - 1].pose
    one = fs.at_frame(int(frames[k]))
    dragged = FeatureSet(one.frame, one.bone, one.is_line, one.image + np.where(np.arange(len(one))[:, None, None] == 5, 3.0, 0.0),
                             one.model, one.endpoints_are_joints, one.weight, one.index)
    last = seq.results[k].pose
    t_drag, drag = best_cpu(lambda: [solve_frame(sk, camera, cfa, dragged, prior, start=last) for _ in range(20)])
    t_cold, cold = best_cpu(lambda: [solve_frame(sk, camera, cfa, dragged, prior) for _ in range(5)])
    try:
        t_peer, peer = best_cpu(lambda: [scipy_peer(sk, camera, cfa, dragged, prior, prior) for _ in range(2)], rounds=2)
    except ImportError:  # an interpreter without scipy (Blender's) still times the solver
        peer = None
    else:
        view = View.of(camera, cfa, False)
        ours = Problem(sk, view, [ImageRows(sk, view, dragged, 1.0)], Priors(sk, SolveSettings(), prior, 1.0, view), SolveSettings())
        peer_cost = float(ours.objective(sk.apply_step(prior, peer[0].x), camera.focal_px))

    # A user's rig (the importer's bones, the body model's anatomy) from its rest pose: a cold
    # frame (no prior: four headings and the flip search) and the sequence from a cold start.
    from video_animation_studio.sample_rigs.body_roles import recognise
    from video_animation_studio.solver.anatomy import body_model
    user = cmu_user_rig(step=3)
    roles = recognise(user.skeleton.names, user.skeleton.parents, user.skeleton.heads, user.skeleton.tails)
    model = body_model(user.skeleton, roles.role, roles.side).skeleton
    user_fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=4)
    first = user_fs.at_frame(int(frames[0]))
    t_body_cold, body_cold = best_cpu(lambda: [solve_frame(model, camera, cfa, first) for _ in range(5)])
    t_body_seq, _ = best_cpu(lambda: solve_sequence(model, camera, cfa, user_fs, frames), rounds=1)
    t_body_both, _ = best_cpu(lambda: solve_sequence(model, camera, cfa, user_fs, frames, both_ways=True, smooth=True), rounds=1)

    print(f"{len(sk)} bones, {len(frames)} frames ({rig.fps:.0f} fps), one line per bone through its joints, 1 px noise")
    print(f"{'case':52s} {'CPU s':>8s} {'per frame ms':>13s}  notes")
    print(f"{'solve_sequence (articulated, velocity prior)':52s} {t_seq:8.2f} {1000 * t_seq / len(frames):13.1f}  "
          f"{iterations:.1f} iterations/frame, target <= 3 s")
    times = np.array([d[0] for d in draws])
    print(f"{f'same, {len(draws)} other noise draws: mean':52s} {times.mean():8.2f} {1000 * times.mean() / len(frames):13.1f}  "
          f"worst {times.max():.2f} s; {np.mean([d[1] for d in draws]):.1f} iterations/frame")
    print(f"{'solve_sequence + smoothing pass':52s} {t_smooth:8.2f} {1000 * t_smooth / len(frames):13.1f}")
    print(f"{'one frame after a 3 px drag, warm (start = last)':52s} {t_drag / 20:8.4f} {1000 * t_drag / 20:13.1f}  "
          f"{drag[0].iterations} iterations, objective {drag[0].objective:.2f}, target <= 16 ms")
    print(f"{'same frame from the prior only':52s} {t_cold / 5:8.4f} {1000 * t_cold / 5:13.1f}  {cold[0].iterations} iterations")
    print(f"{'user rig + body model: frame 1 cold (no prior)':52s} {t_body_cold / 5:8.4f} {1000 * t_body_cold / 5:13.1f}  "
          f"{body_cold[0].iterations} iterations, target <= 150 ms")
    print(f"{'user rig + body model: sequence from rest':52s} {t_body_seq:8.2f} {1000 * t_body_seq / len(frames):13.1f}  target <= 3 s")
    print(f"{'same, both ways + smoothing (the add-on default)':52s} {t_body_both:8.2f} {1000 * t_body_both / len(frames):13.1f}")
    if peer is None:
        print(f"{'scipy least_squares trf, same objective, 2-point jac':52s} {'-':>8s} {'-':>13s}  scipy not installed")
    else:
        print(f"{'scipy least_squares trf, same objective, 2-point jac':52s} {t_peer / 2:8.4f} {1000 * t_peer / 2:13.1f}  "
              f"{peer[0].nfev} evaluations, objective {peer_cost:.2f}")


if __name__ == "__main__":
    main()
