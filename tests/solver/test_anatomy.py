"""The body model: anatomical frames from the rest geometry alone, whatever the rolls, and limits
in anatomical terms (a knee bends one way, the arms of a T-pose start abducted)."""
import numpy as np
import pytest

from video_animation_studio.sample_rigs import humanoid
from video_animation_studio.solver import Skeleton, SkeletonPose
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.geometry import rotation_from_vector
from video_animation_studio.solver.skeleton import rest_matrices_from_bones

ROLE = {"Hips": "pelvis", "Spine": "spine", "Chest": "chest", "Neck": "neck", "Head": "head", "Shoulder": "clavicle",
        "UpperArm": "upper_arm", "LowerArm": "forearm", "Hand": "hand", "Thigh": "thigh", "Shin": "shin", "Foot": "foot", "Toe": "toe"}


def walker_roles(names):
    role = tuple(ROLE[name.split(".")[0]] for name in names)
    side = tuple(name.split(".")[1] if "." in name else None for name in names)
    return role, side


def walker(rolls=None, arms_deg=0.0):
    """The sample walker with its own bone rolls replaced (``rolls``, radians) and its arms raised
    ``arms_deg`` sideways from hanging (90: a T-pose) about the shoulder joints."""
    names, parents, heads, tails, _ = humanoid.rest_arrays()
    heads, tails = heads.copy(), tails.copy()
    for side, sign in (("L", 1.0), ("R", -1.0)):
        pivot = heads[names.index(f"UpperArm.{side}")]
        turn = rotation_from_vector(np.array([0.0, -sign * np.radians(arms_deg), 0.0]))  # the left arm out to +X
        for part in ("UpperArm", "LowerArm", "Hand"):
            i = names.index(f"{part}.{side}")
            heads[i], tails[i] = pivot + turn @ (heads[i] - pivot), pivot + turn @ (tails[i] - pivot)
    rest = rest_matrices_from_bones(heads, tails, rolls)
    return Skeleton(names, parents, heads, tails, rest_matrices=rest)


def test_the_body_model_does_not_depend_on_the_rigs_rolls():
    rng = np.random.default_rng(3)
    plain = walker()
    rolled = walker(rng.uniform(-np.pi, np.pi, len(plain)))
    a = body_model(plain, *walker_roles(plain.names))
    b = body_model(rolled, *walker_roles(rolled.names))
    np.testing.assert_allclose(a.skeleton.rest_matrices, b.skeleton.rest_matrices, atol=1e-9)
    for x, y in zip(a.skeleton.limits, b.skeleton.limits):
        np.testing.assert_allclose(x, y, atol=1e-9)
    # A pose keyed on the rolled rig and the same pose on the plain rig are one solver pose.
    pose = SkeletonPose(rotation_from_vector(rng.normal(0.0, 0.4, (len(plain), 3))), np.zeros((len(plain), 3)))
    in_rolled = b.to_rig(a.from_rig(pose))
    np.testing.assert_allclose(np.concatenate(rolled.joints(in_rolled)), np.concatenate(plain.joints(pose)), atol=1e-9)
    np.testing.assert_allclose(b.from_rig(b.to_rig(pose)).rotations, pose.rotations, atol=1e-12)


def test_a_poses_joints_are_the_rigs_in_the_models_frames():
    rng = np.random.default_rng(4)
    rig = walker(rng.uniform(-np.pi, np.pi, 21))
    model = body_model(rig, *walker_roles(rig.names))
    pose = SkeletonPose(rotation_from_vector(rng.normal(0.0, 0.5, (21, 3))), rng.normal(0.0, 0.1, (21, 3)))
    np.testing.assert_allclose(np.concatenate(model.skeleton.joints(model.from_rig(pose))), np.concatenate(rig.joints(pose)), atol=1e-9)


def _bend(model, name, axis, degrees):
    i = model.skeleton.index[name]
    lower, upper = model.skeleton.limits
    return lower[i, axis] <= np.radians(degrees) <= upper[i, axis]


@pytest.mark.parametrize("arms_deg", [0.0, 45.0, 90.0], ids=["arms down", "A-pose", "T-pose"])
def test_knees_and_elbows_bend_one_way_and_the_arms_range_starts_from_hanging(arms_deg):
    rng = np.random.default_rng(5)
    rig = walker(rng.uniform(-np.pi, np.pi, 21), arms_deg)
    model = body_model(rig, *walker_roles(rig.names))
    sk = model.skeleton
    for side in "LR":
        # The knee bends backwards (its tail goes back: positive about the flexion axis), the elbow forwards.
        assert _bend(model, f"Shin.{side}", 0, 90.0) and not _bend(model, f"Shin.{side}", 0, -30.0)
        assert _bend(model, f"LowerArm.{side}", 0, -90.0) and not _bend(model, f"LowerArm.{side}", 0, 30.0)
        # Bending the knee 90 degrees moves the ankle backwards, whatever the rig's roll.
        pose = sk.rest_pose()
        i = sk.index[f"Shin.{side}"]
        rotations = pose.rotations.copy()
        rotations[i] = rotation_from_vector(np.array([np.radians(90.0), 0.0, 0.0]))
        _, tails = sk.joints(SkeletonPose(rotations, pose.locations))
        assert tails[i, 1] - sk.tails[i, 1] > 0.3, "the walker faces -Y: backwards is +Y"
        # The arm may come down by its rest abduction (90 degrees from a T-pose), then 30 degrees across.
        up = sk.index[f"UpperArm.{side}"]
        lower, upper = sk.limits
        towards_body = upper[up, 2] if side == "L" else -lower[up, 2]
        direction = (sk.tails[up] - sk.heads[up]) / sk.lengths[up]
        assert np.sign(direction[0]) == (1.0 if side == "L" else -1.0) or arms_deg == 0.0, "the arm is raised outwards"
        abducted = np.arccos(-direction[2])
        assert abducted == pytest.approx(np.radians(arms_deg), abs=np.radians(5.0))
        assert towards_body == pytest.approx(abducted + np.radians(30.0), abs=np.radians(0.5))


@pytest.mark.parametrize("arms_deg", [45.0, 90.0], ids=["A-pose", "T-pose"])
def test_the_rest_pull_holds_the_upper_arms_about_hanging_with_a_matching_gradient(arms_deg):
    """An A-pose or T-pose rig's upper arms are pulled towards hanging (the neutral stance), not up
    towards their rest: their turn from the neutral is what the rest rows measure. The priors'
    gradient matches central differences of their cost, at a pose off both."""
    from video_animation_studio.solver.frame import View
    from video_animation_studio.solver.geometry import Camera, Pose
    from video_animation_studio.solver.objective import Priors
    from video_animation_studio.solver.settings import SolveSettings

    rig = walker(np.random.default_rng(6).uniform(-np.pi, np.pi, 21), arms_deg)
    sk = body_model(rig, *walker_roles(rig.names)).skeleton
    arms = [sk.index[f"UpperArm.{side}"] for side in "LR"]
    assert sk.rest_centres is not None and np.all(np.degrees(np.linalg.norm(sk.rest_centres[arms], axis=1)) > arms_deg - 5.0)
    view = View.of(Camera(1000.0, image_size=(640, 480)), Pose(np.eye(3), np.array([0.0, 0.0, 5.0])), False)
    priors = Priors(sk, SolveSettings(), None, 1.0, view)
    rest = sk.rest_pose()
    hanging = rest.rotations.copy()
    hanging[arms] = rotation_from_vector(sk.rest_centres[arms])
    at_rest, at_hanging = priors.bone_costs(rest.rotations), priors.bone_costs(hanging)
    # Hanging the arms costs them nothing; their rest (raised) is what the pull holds them from.
    assert np.all(at_hanging[arms] < 1e-12) and np.all(at_rest[arms] > 1.0)
    # Gradient and Gauss-Newton matrix: g = d cost, A symmetric, at a random pose.
    rng = np.random.default_rng(7)
    pose = sk.apply_step(SkeletonPose(hanging, rest.locations), rng.normal(0.0, 0.3, sk.parameter_count))
    P = sk.parameter_count
    A, g = np.zeros((P, P)), np.zeros(P)
    priors.add(A, g, pose, 1000.0)
    numeric = np.zeros(P)
    for c in range(P):
        h = np.zeros(P)
        h[c] = 1e-6
        numeric[c] = (priors.cost(sk.apply_step(pose, h), 1000.0) - priors.cost(sk.apply_step(pose, -h), 1000.0)) / 2e-6
    np.testing.assert_allclose(g, numeric, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(A, A.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(A) > -1e-9)


def test_the_walker_with_an_a_pose_or_t_pose_rest_solves_as_with_its_arms_down():
    """Issue 20: the same walk, filmed, solved from rest through the body model on the walker built
    with its arms down, in an A-pose and in a T-pose: the mean joint errors within 10 % of the
    arms-down rig's (pulled towards their raised rest, the A-pose and T-pose arms were 50 % off).
    Eight draws: one draw's mean ranges 18-58 mm, so four left the three rests' means 10 % apart by noise."""
    from skeleton_scenes import pose_features, stick_camera
    from video_animation_studio.sample_rigs.walk import walk_cycle
    from video_animation_studio.solver import solve_sequence
    from video_animation_studio.solver.features import FeatureSet

    walk = walk_cycle(12)
    camera, cfa = stick_camera(5.0)
    own = walker()
    truth = SkeletonPose(walk.rotations, np.zeros(walk.rotations.shape[:2] + (3,)))
    true_joints = np.concatenate(own.joints(truth), axis=-2)
    error = {}
    for arms_deg in (0.0, 45.0, 90.0):
        rig = walker(arms_deg=arms_deg)
        model = body_model(rig, *walker_roles(rig.names))
        draws = []
        for seed in range(8):
            features = [pose_features(own, truth[k], camera, cfa, "joints", noise_px=1.0, seed=k + 1000 * seed, frame=k) for k in range(12)]
            fs = FeatureSet(*(np.concatenate([getattr(f, name) for f in features]) for name in FeatureSet.__dataclass_fields__))
            result = solve_sequence(model.skeleton, camera, cfa, fs, smooth=True)
            assert result.solved.all()
            joints = np.concatenate(model.skeleton.joints(SkeletonPose(
                np.stack([r.pose.rotations for r in result.results]), np.stack([r.pose.locations for r in result.results]))), axis=-2)
            draws.append(1000 * np.linalg.norm(joints - true_joints, axis=-1).mean())
        error[arms_deg] = float(np.mean(draws))
    print(f"\nwalker, 12 frames from rest, 8 draws, mean joint error (mm) by rest arm angle: {error}")
    for arms_deg in (45.0, 90.0):
        assert abs(error[arms_deg] - error[0.0]) <= 0.1 * error[0.0], error


def test_bones_with_the_users_limits_keep_them_and_their_frame():
    rig = walker(np.full(21, 0.7))
    n = len(rig)
    lower, upper = np.full((n, 3), -np.inf), np.full((n, 3), np.inf)
    knee = rig.index["Shin.L"]
    lower[knee], upper[knee] = [-0.1, 0.0, 0.0], [2.0, 0.0, 0.0]
    model = body_model(rig, *walker_roles(rig.names), user_limits=(lower, upper))
    np.testing.assert_array_equal(model.skeleton.rest_matrices[knee], rig.rest_matrices[knee])
    np.testing.assert_array_equal(model.skeleton.limits[0][knee], lower[knee])
    np.testing.assert_allclose(model.rolls[knee], np.eye(3), atol=1e-12)
    assert not np.allclose(model.skeleton.rest_matrices[rig.index["Shin.R"]], rig.rest_matrices[rig.index["Shin.R"]])


def test_a_rig_without_hips_or_a_head_is_refused_with_the_reason():
    rig = walker()
    role, side = walker_roles(rig.names)
    with pytest.raises(ValueError, match="pelvis, a head"):
        body_model(rig, tuple(None if r == "head" else r for r in role), side)
    with pytest.raises(ValueError, match="unknown body roles"):
        body_model(rig, ("tail",) + role[1:], side)


def test_the_walker_renamed_and_rerolled_solves_as_in_its_own_names_and_rolls():
    """The sample walker's walk, filmed, solved from rest through recognition and the body model:
    in Mixamo's names with random rolls, as a Rigify metarig and as itself, the same joints within
    a fraction of a millimetre (the body model sees the rig, not its names' source or rolls)."""
    from skeleton_scenes import pose_features, stick_camera
    from video_animation_studio.sample_rigs import maps
    from video_animation_studio.sample_rigs.body_roles import recognise
    from video_animation_studio.sample_rigs.walk import walk_cycle
    from video_animation_studio.solver import solve_sequence
    from video_animation_studio.solver.features import FeatureSet

    walk = walk_cycle(12)
    camera, cfa = stick_camera(5.0)
    rng = np.random.default_rng(11)
    own = walker()
    truth = SkeletonPose(walk.rotations, np.zeros(walk.rotations.shape[:2] + (3,)))
    features = [pose_features(own, truth[k], camera, cfa, "joints", noise_px=1.0, seed=k, frame=k) for k in range(12)]
    fs = FeatureSet(*(np.concatenate([getattr(f, name) for f in features]) for name in FeatureSet.__dataclass_fields__))
    joints = {}
    for label, bone_map, rolls in (("own", None, None), ("mixamo", "mixamo", rng.uniform(-np.pi, np.pi, 21)),
                                    ("rigify", "rigify_metarig", rng.uniform(-np.pi, np.pi, 21))):
        names = own.names if bone_map is None else tuple(maps.load_map(bone_map).bones[n] for n in own.names)
        rig = Skeleton(names, own.parents, own.heads, own.tails, rest_matrices=rest_matrices_from_bones(own.heads, own.tails, rolls))
        roles = recognise(rig.names, rig.parents, rig.heads, rig.tails)
        assert roles.humanoid and roles.source.startswith({"own": "sample walker", "mixamo": "Mixamo", "rigify": "Rigify"}[label]), roles.source
        model = body_model(rig, roles.role, roles.side)
        result = solve_sequence(model.skeleton, camera, cfa, fs, smooth=True)
        assert result.solved.all()
        joints[label] = np.concatenate(model.skeleton.joints(SkeletonPose(
            np.stack([r.pose.rotations for r in result.results]), np.stack([r.pose.locations for r in result.results]))), axis=-2)
    true_joints = np.concatenate(own.joints(truth), axis=-2)
    error = {k: 1000 * np.linalg.norm(v - true_joints, axis=-1).mean() for k, v in joints.items()}
    print(f"\nwalker, 12 frames from rest, mean joint error (mm): {error}")
    for label in ("mixamo", "rigify"):
        assert abs(error[label] - error["own"]) <= 0.1 * error["own"], error
        assert 1000 * np.abs(joints[label] - joints["own"]).max() < 1.0, label
