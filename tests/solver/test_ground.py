"""Feet on the floor (GroundContact): exact rows and what they buy on the sample walk."""
import numpy as np
import pytest

from video_animation_studio.sample_rigs import humanoid
from video_animation_studio.sample_rigs.walk import walk_cycle
from video_animation_studio.solver.frame import View
from video_animation_studio.solver.objective import GroundRows, Priors, Problem
from video_animation_studio.solver import FeatureSet, GroundContact, SolveSettings
from video_animation_studio.solver.geometry import Camera, Pose
from video_animation_studio.solver.sequence import solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose

# Measured 48.0 mm smoothed over FLOOR_SEEDS' draws (62.9 mm without the floor; per draw 39-66 mm with it):
# the margin covers the platforms (numpy 1.26 / 2.x).
MPJPE_WITH_GROUND_MM = 70.0
FLOOR_SEEDS = (131, 1, 2, 3)
FEET = ("Foot.L", "Foot.R", "Toe.L", "Toe.R")


def look_at(position, target):
    z = np.asarray(target, float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # rows: camera right, down, forward in armature space
    return Pose(R, -R @ position)


@pytest.fixture(scope="module")
def walker():
    """The sample walk (72 frames at 24 fps, feet on z = 0) seen from 7.5 m at 45 degrees with a
    50 mm lens on 640 x 360: the distance where the image barely sees depth."""
    sk = humanoid.skeleton()
    walk = walk_cycle(72, 24.0)
    locations = np.zeros(walk.rotations.shape[:2] + (3,))
    locations[:, walk.names.index("Hips")] = walk.root_location
    truth = SkeletonPose(walk.rotations, locations)
    heads, tails = sk.joints(truth)
    middle = (heads[0, 0] + heads[-1, 0]) / 2 * np.array([1.0, 1.0, 0.0]) + [0.0, 0.0, 0.9]
    a = np.radians(45.0)
    cfa = look_at(middle + 7.5 * np.array([np.sin(a), -np.cos(a), 0.0]) + [0.0, 0.0, 0.4], middle)
    camera = Camera(50.0 / 36.0 * 640.0, image_size=(640, 360))
    return sk, truth, camera, cfa


def joint_lines(sk, truth, camera, cfa, frames, noise_px, seed=131):
    """One line per bone whose endpoints are its joints, on ``frames`` (0-based), with noise."""
    rng = np.random.default_rng(seed)
    heads, tails = sk.joints(truth)
    ends = np.stack([heads[frames], tails[frames]], axis=2)  # (F, N, 2, 3)
    X = ends @ cfa.R.T + cfa.t
    uv = camera.focal_px * X[..., :2] / X[..., 2:] + camera.principal + rng.normal(0.0, noise_px, X.shape[:-1] + (2,))
    n = len(sk)
    return FeatureSet.from_arrays(sk, frame=np.repeat(np.asarray(frames) + 1, n), bone=list(sk.names) * len(frames),
                                  kind=["line"] * (n * len(frames)), image=uv.reshape(-1, 2, 2), endpoints_are_joints=True)


def mpjpe_mm(sk, result, truth):
    heads, tails = sk.joints(truth)
    return 1000.0 * np.mean(np.concatenate([np.linalg.norm(result.heads - heads, axis=-1),
                                            np.linalg.norm(result.tails - tails, axis=-1)], axis=1))


@pytest.mark.parametrize("solve_focal", [False, True])
def test_ground_rows_jacobian_matches_finite_differences(walker, solve_focal):
    from test_frame import finite_difference

    sk, truth, camera, cfa = walker
    view = View.of(camera, cfa, solve_focal)
    # A tilted floor and explicit sole points, so that some points are below it and others above.
    ground = GroundContact(FEET, points=([[0.0, 0.0, -0.07], [0.0, 0.13, -0.03]], [[0.0, 0.05, -0.05]], [[0.0, 0.05, 0.0]], None),
                           plane=((0.1, -0.2, 2.0), 0.05))
    rows = GroundRows(sk, view, ground)
    settings = SolveSettings(ground=ground)
    problem = Problem(sk, view, [rows], Priors(sk, settings, None, 1.0, view), settings)
    rng = np.random.default_rng(3)
    at = sk.apply_step(truth[10], rng.normal(0.0, 0.05, sk.parameter_count))
    r, J = rows.linearise(at, camera.focal_px)
    assert np.any(r[:-1] < 0.0) and np.any(r[:-1] == 0.0)
    Jn = finite_difference(lambda p, f: rows.residuals(p, f)[0], problem, at, camera.focal_px)
    err = np.abs(J - Jn).max()
    print(f"ground Jacobian {J.shape} vs finite differences max {err:.1e} of {np.abs(J).max():.2f}")
    assert err < 1e-6 * np.abs(J).max()
    assert np.allclose(r, rows.residuals(at, camera.focal_px)[0])


def test_ground_contact_refuses_bad_input(walker):
    sk, _, camera, cfa = walker
    with pytest.raises(ValueError, match="at least one bone"):
        GroundContact(())
    with pytest.raises(ValueError, match="one array per bone"):
        GroundContact(FEET, points=([[0.0, 0.0, 0.0]],))
    with pytest.raises(ValueError, match="non-zero normal"):
        GroundContact(FEET, plane=((0.0, 0.0, 0.0), 0.0))
    with pytest.raises(ValueError, match="sigma_m must be positive"):
        GroundContact(FEET, sigma_m=0.0)
    with pytest.raises(ValueError, match="plant_release_m must be positive"):
        GroundContact(FEET, plant_release_m=-0.1)
    for gap in (-1, 1.5, True):
        with pytest.raises(ValueError, match="plant_gap_frames must be a whole number"):
            GroundContact(FEET, plant_gap_frames=gap)
    with pytest.raises(ValueError, match="GroundContact"):
        SolveSettings(ground=FEET)
    with pytest.raises(ValueError, match="Knee"):
        GroundRows(sk, View.of(camera, cfa, False), GroundContact(("Knee",)))


def test_feet_on_the_floor_fix_the_depth_of_a_distant_walk(walker):
    """Lines every frame, 1 px noise, started at the true pose, smoothed (the add-on's default):
    without the floor the body drifts in depth (the image barely sees it); with it the lowest foot
    pins the depth along its ray. Frame by frame the floor alone gains little: the prior holds the
    depth a frame at a time, and the floor's rows pay when the smoothing pass weighs them over the
    whole walk. Which draw gains how much varies (one of six gained nothing), so four are averaged.
    The pull of the limbs towards the image plane (``plane_sigma``, on by default) settles much of
    the same depth by itself, so the floor's own share is measured with it off."""
    sk, truth, camera, cfa = walker
    F = len(truth.rotations)
    frames = np.arange(1, F + 1)
    arms = {(pull, floor): SolveSettings(ground=GroundContact(FEET) if floor else None, **({} if pull else {"plane_sigma": np.inf}))
            for pull in (False, True) for floor in (False, True)}
    errors = {arm: [] for arm in arms}
    for seed in FLOOR_SEEDS:
        fs = joint_lines(sk, truth, camera, cfa, np.arange(F), 1.0, seed=seed)
        for arm, settings in arms.items():
            result = solve_sequence(sk, camera, cfa, fs, frames, settings=settings, initial=truth[0], smooth=True)
            errors[arm].append(mpjpe_mm(sk, result, truth))
    mean = {arm: np.mean(values) for arm, values in errors.items()}
    for (pull, floor), values in errors.items():
        print(f"plane pull {'on' if pull else 'off'}, {'with' if floor else 'without'} ground: MPJPE {mean[pull, floor]:.1f} mm "
              f"over {len(values)} noise draws ({', '.join(f'{v:.0f}' for v in values)})")
    assert mean[True, True] < MPJPE_WITH_GROUND_MM and mean[False, True] < MPJPE_WITH_GROUND_MM
    # The knees' and elbows' hinges and the forward pass's free flips already keep much of the
    # depth; the floor still takes a seventh (measured 49.7 -> 40.3 mm on numpy 2, 50.7 -> 43.7 on
    # 1.26; before the free flips, 62.9 -> 47.5 on 1.26). The pull alone: 49.7 -> 41.9 mm on
    # numpy 2 but 50.7 -> 52.2 on 1.26 (one draw 81 mm); with the floor 41.2 and 39.1.
    assert mean[False, True] < 0.9 * mean[False, False]
    assert mean[True, True] < 0.9 * mean[False, False]


@pytest.mark.xfail(strict=True, reason="open defect: a bone passing through the plane parallel to the image (its depth "
                   "branch point) is carried onto its mirror branch, so even exact lines from the true pose end ~54 mm off")
def test_exact_lines_from_the_true_pose_keep_every_bone_on_its_branch(walker):
    """Noise-free joint lines on every frame with the floor, started at the true pose: only the
    discrete depth flips are left open, and continuity should keep every bone on its true branch.
    Measured 53.6 mm (80.8 mm under the earlier information-filter prior): the image of a 7.5 m
    walk barely sees depth, so even with exact lines the prior's lag holds the body 40-100 mm off
    in depth for frames, and limbs near their branch points come out on the side it leans to;
    strict, so a fix shows up here as XPASS: then tighten to the new figure. The lag is the
    online tracker's: the smoothing pass (``smooth=True``) over the same run gives 32.1 mm, 23.7 mm
    without the floor, whose contact points (the feet's joints) sit 6-15 mm above it in this walk;
    with 1 px noise 38.7 mm, 57.0 mm without the floor (48.1 / 49.1 mm unsmoothed)."""
    sk, truth, camera, cfa = walker
    F = len(truth.rotations)
    fs = joint_lines(sk, truth, camera, cfa, np.arange(F), 0.0)
    result = solve_sequence(sk, camera, cfa, fs, np.arange(1, F + 1), settings=SolveSettings(ground=GroundContact(FEET)), initial=truth[0])
    error = mpjpe_mm(sk, result, truth)
    print(f"noise-free from the true pose, with ground: MPJPE {error:.1f} mm")
    assert error < 15.0
