"""Solid limbs (``objective.BodyRows``, ``Skeleton.body_clearance`` from ``anatomy.body_model``): its
rows, which pairs a body model holds apart, and what it does to the CMU walk seen three-quarter."""
import os

import numpy as np
import pytest

from video_animation_studio.sample_rigs.body_roles import recognise
from video_animation_studio.solver import SolveSettings
from video_animation_studio.solver import frame as frame_module
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.frame import Frame, View, frame_rows
from video_animation_studio.solver.objective import BodyRows
from video_animation_studio.solver.sequence import solve_sequence
from video_animation_studio.solver.skeleton import Skeleton, SkeletonPose

from skeleton_scenes import WALK_BVH, walk_camera, walk_features
from user_rigs import cmu_user_rig, joint_errors

needs_walk = pytest.mark.skipif(not os.path.exists(WALK_BVH), reason="the CMU walk is not in ../shared/data")


def _model():
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    return user, body_model(sk, roles.role, roles.side)


def _rows(model, user, view_name="three_quarter", solve_focal=False):
    camera, cfa = walk_camera(user, view_name)
    fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=0)
    view = View.of(camera, cfa, solve_focal).with_features(fs.at_frame(int(fs.frames[0])))
    frame = Frame(model.skeleton, SolveSettings(solve_focal=solve_focal), "articulated", (view,), int(fs.frames[0]))
    return camera, next(r for r in frame_rows(frame) if isinstance(r, BodyRows))


@needs_walk
def test_body_model_holds_the_legs_apart_and_the_forearms_and_hands_off_the_torso():
    """The pairs are each leg's thigh and shin against the other's and each forearm and hand against
    the spine and chest; the captured walk keeps every pair outside its clearance on all its frames
    (a pose a body takes costs nothing), by at least 30 mm."""
    user, model = _model()
    sk = model.skeleton
    pairs, clearance = sk.body_clearance
    roles = {tuple(sorted((model.role[a], model.role[b]))) for a, b in pairs}
    assert roles == {("thigh", "thigh"), ("shin", "thigh"), ("shin", "shin"), ("forearm", "spine"), ("chest", "forearm"),
                     ("hand", "spine"), ("chest", "hand")}
    legs = [(a, b) for a, b in pairs if model.role[a] in ("thigh", "shin")]
    assert all(model.side[a] == "L" and model.side[b] == "R" for a, b in legs) and len(legs) == 4
    assert np.all((clearance > 0.03) & (clearance < 0.12))
    rows = _rows(model, user)[1]
    poses = model.from_rig(user.poses)
    W, H = sk.forward(poses)
    gaps = rows._gaps(W, H)[0]
    assert gaps.shape == (len(user.poses.rotations), len(pairs))
    assert np.all(gaps - clearance > 0.03)
    assert not np.any(rows.residuals(None, 1.0, (W, H))[0])


@needs_walk
@pytest.mark.parametrize("solve_focal", [False, True])
def test_body_rows_match_finite_differences(solve_focal):
    """At poses with limbs turned through each other: residuals, batched residuals and the Jacobian
    (every bone's rotation and the root's location, central differences); the root's location and
    a solved focal length move no row."""
    user, model = _model()
    sk = model.skeleton
    camera, rows = _rows(model, user, solve_focal=solve_focal)
    rng = np.random.default_rng(3)
    P = sk.parameter_count
    checked = 0
    for k in range(40):
        base = model.from_rig(SkeletonPose(user.poses.rotations[5 * k], user.poses.locations[5 * k]))
        step = rng.normal(0.0, 0.6, P)
        step[3 * len(sk):] = rng.normal(0.0, 0.1, P - 3 * len(sk))
        at = sk.apply_step(base, step)
        r, J = rows.linearise(at, camera.focal_px)
        assert J.shape == (len(r), P + int(solve_focal))
        inside = r > 1e-4
        if not inside.any():
            continue
        checked += int(inside.sum())
        numeric = np.zeros((len(r), P))
        for c in range(P):
            h = np.zeros(P)
            h[c] = 1e-7
            numeric[:, c] = (rows.residuals(sk.apply_step(at, h), camera.focal_px)[0]
                             - rows.residuals(sk.apply_step(at, -h), camera.focal_px)[0]) / 2e-7
        np.testing.assert_allclose(J[inside, :P], numeric[inside], rtol=0, atol=1e-7)
        assert np.all(J[:, 3 * len(sk):] == 0.0)
        assert np.all(J[~(r > 0.0)] == 0.0)
        batch = SkeletonPose(np.stack([base.rotations, at.rotations]), np.stack([base.locations, at.locations]))
        np.testing.assert_allclose(rows.residuals(batch, camera.focal_px)[0][1], r, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(rows.detached().residuals(at, camera.focal_px)[0], r)
    assert checked >= 10


def test_a_skeleton_refuses_a_clearance_it_cannot_hold():
    """Pairs must be two bones of one tree with a positive clearance each."""
    heads = np.array([[0.0, 0, 0], [0, 0, 1], [1, 0, 0]])
    tails = heads + [0, 1, 0]
    for pairs, clearance, words in (([[0, 0]], [0.1], "two different bones"), ([[0, 2]], [0.1], "one tree"),
                                    ([[0, 1]], [0.0], "positive"), ([[0, 5]], [0.1], "two different bones")):
        with pytest.raises(ValueError, match=words):
            Skeleton(["a", "b", "c"], [-1, 0, -1], heads, tails, body_clearance=(np.array(pairs), np.array(clearance)))
    held = Skeleton(["a", "b", "c"], [-1, 0, -1], heads, tails, body_clearance=(np.array([[0, 1]]), np.array([0.1])))
    assert held.body_clearance[0].tolist() == [[0, 1]]


@needs_walk
def test_solid_limbs_bring_the_three_quarter_walk_nearer(monkeypatch):
    """The CMU walk through the importer from rest, three-quarter, 60 frames, smoothing, seeds 0-3:
    held apart, the legs no longer cross on the solve's own minimum, and the main joints come
    nearer than with the rows off (the figures in docs/decisions/solver.md)."""
    user, model = _model()
    sk = model.skeleton
    camera, cfa = walk_camera(user, "three_quarter")
    means, held = {}, frame_module.BODY_SIGMA_M
    for sigma in (held, np.inf):
        monkeypatch.setattr(frame_module, "BODY_SIGMA_M", sigma)
        errors = []
        for seed in range(4):
            fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[:60]
            result = solve_sequence(sk, camera, cfa, fs, frames, smooth=True)
            solved = SkeletonPose(np.stack([r.pose.rotations for r in result.results]), np.stack([r.pose.locations for r in result.results]))
            errors.append(joint_errors(user.skeleton, user.poses[frames], sk, solved)[0].mean())
        means[sigma] = float(np.mean(errors))
        print(f"three-quarter, body sigma {sigma}: main joints {means[sigma]:.1f} mm ({', '.join(f'{e:.0f}' for e in errors)})")
    assert means[held] < 0.9 * means[np.inf]
