"""Skeleton model: Blender's rest frames, forward kinematics, quaternions and the chain Jacobian."""
import numpy as np
import pytest

from video_animation_studio.solver.geometry import rotation_from_vector
from video_animation_studio.solver.skeleton import (
    Skeleton,
    SkeletonPose,
    matrix_from_quaternion,
    quaternion_from_matrix,
    rest_matrices_from_bones,
)
from skeleton_scenes import BLENDER_FROM_BVH, WALK_BVH, bvh_world_joints, load_walk, read_bvh


def random_tree(rng, n=9):
    """A random armature: each bone's head on its parent's tail or somewhere off it."""
    parents = np.array([-1] + [int(rng.integers(0, i)) for i in range(1, n)])
    heads = np.zeros((n, 3))
    tails = np.zeros((n, 3))
    for i in range(n):
        if parents[i] >= 0:
            heads[i] = tails[parents[i]] if rng.random() < 0.6 else tails[parents[i]] + rng.normal(0, 0.1, 3)
        tails[i] = heads[i] + rng.normal(0, 0.3, 3)
    return Skeleton([f"b{i}" for i in range(n)], parents, heads, tails, rest_matrices_from_bones(heads, tails, rng.uniform(-3, 3, n)))


def random_pose(rng, skeleton, scale=0.6):
    n = len(skeleton)
    return SkeletonPose(rotation_from_vector(rng.normal(0, scale, (n, 3))), rng.normal(0, 0.2, (n, 3)))


def test_rest_matrix_of_a_bone_pointing_up_is_blenders():
    # Blender gives a new bone from (0, 0, 0) to (0, 0, 1) the axes X = +X, Y = +Z, Z = -Y.
    M = rest_matrices_from_bones([[0, 0, 0]], [[0, 0, 1]])[0]
    np.testing.assert_allclose(M[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_rest_matrices_are_frames_along_the_bone_and_roll_turns_about_it():
    rng = np.random.default_rng(1)
    heads = rng.normal(size=(50, 3))
    tails = heads + rng.normal(size=(50, 3))
    tails[0] = heads[0] + [0.0, -1.0, 0.0]  # Blender's singular direction
    rolls = rng.uniform(-3, 3, 50)
    M0 = rest_matrices_from_bones(heads, tails)
    M = rest_matrices_from_bones(heads, tails, rolls)
    R = M[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    d = (tails - heads) / np.linalg.norm(tails - heads, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 1], d, atol=1e-12)
    np.testing.assert_allclose(M[:, :3, 3], heads)
    # Roll: the zero-roll frame turned by the roll about its own Y.
    np.testing.assert_allclose(R, M0[:, :3, :3] @ rotation_from_vector(np.outer(rolls, [0.0, 1.0, 0.0])), atol=1e-12)


def reference_world(skeleton, pose):
    """Blender's formula, bone by bone with 4x4 matrices."""
    out = {}
    rest = skeleton.rest_matrices
    for i in np.argsort(skeleton.depth, kind="stable"):
        basis = np.eye(4)
        basis[:3, :3] = pose.rotations[i]
        basis[:3, 3] = pose.locations[i]
        p = skeleton.parents[i]
        out[i] = rest[i] @ basis if p < 0 else out[p] @ np.linalg.inv(rest[p]) @ rest[i] @ basis
    return np.stack([out[i] for i in range(len(skeleton))])


def test_forward_kinematics_is_blenders_pose_bone_matrix():
    rng = np.random.default_rng(2)
    sk = random_tree(rng)
    for _ in range(5):
        pose = random_pose(rng, sk)
        np.testing.assert_allclose(sk.matrices(pose), reference_world(sk, pose), atol=1e-12)


def test_forward_kinematics_batches_over_frames():
    rng = np.random.default_rng(3)
    sk = random_tree(rng)
    poses = [random_pose(rng, sk) for _ in range(4)]
    batch = SkeletonPose(np.stack([p.rotations for p in poses]), np.stack([p.locations for p in poses]))
    np.testing.assert_allclose(sk.matrices(batch), np.stack([sk.matrices(p) for p in poses]), atol=1e-14)


def test_rest_pose_puts_bones_at_their_rest_joints():
    sk = random_tree(np.random.default_rng(4))
    heads, tails = sk.joints(sk.rest_pose())
    np.testing.assert_allclose(heads, sk.heads, atol=1e-12)
    np.testing.assert_allclose(tails, sk.tails, atol=1e-12)


def test_walk_joints_match_textbook_bvh_kinematics():
    if not __import__("os").path.exists(WALK_BVH):
        pytest.skip(f"CMU walk not found at {WALK_BVH}")
    bvh = read_bvh(WALK_BVH)
    positions, _ = bvh_world_joints(bvh)
    rig = load_walk(step=4)
    heads, _ = rig.skeleton.joints(rig.poses)
    err = np.abs(heads - positions[::4] @ BLENDER_FROM_BVH.T).max()
    print(f"walk: {len(rig.skeleton)} bones, {len(heads)} frames, FK vs BVH max {err:.2e} m")
    assert err < 1e-9


def test_walk_hinges_turn_about_their_x_axis_only():
    rig = load_walk(step=4)
    rv = rig.poses.rotation_vectors
    for name in ("LeftKnee", "RightKnee", "LeftElbow", "RightElbow"):
        i = rig.skeleton.bone_index(name)
        assert np.abs(rv[:, i, 1:]).max() < 1e-4, name
        assert np.abs(rv[:, i, 0]).max() > np.radians(20.0), name


def test_quaternions_round_trip_in_blenders_order():
    rng = np.random.default_rng(5)
    R = rotation_from_vector(rng.normal(0, 1.5, (200, 3)))
    q = quaternion_from_matrix(R)
    assert np.all(q[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quaternion(q), R, atol=1e-12)
    # (w, x, y, z): a quarter turn about +Z.
    np.testing.assert_allclose(quaternion_from_matrix(rotation_from_vector([0, 0, np.pi / 2])), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def finite_difference_jacobian(sk, pose, bones, local, frame=np.eye(3), eps=1e-6):
    def points(p):
        W, H = sk.forward(p)
        return sk.bone_points(frame @ W, H @ frame.T, bones, local)

    J = np.zeros((len(bones), 3, sk.parameter_count))
    for k in range(sk.parameter_count):
        step = np.zeros(sk.parameter_count)
        step[k] = eps
        J[:, :, k] = (points(sk.apply_step(pose, step)) - points(sk.apply_step(pose, -step))) / (2 * eps)
    return J


@pytest.mark.parametrize("seed", [6, 7])
def test_chain_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    sk = random_tree(rng)
    pose = random_pose(rng, sk)
    bones = rng.integers(0, len(sk), 15)
    local = rng.normal(0, 0.2, (15, 3))
    frame = rotation_from_vector(rng.normal(size=3))
    W, H = sk.forward(pose)
    Wc, Hc = frame @ W, H @ frame.T
    J = sk.point_jacobian(Wc, Hc, bones, sk.bone_points(Wc, Hc, bones, local), frame=frame)
    Jn = finite_difference_jacobian(sk, pose, bones, local, frame)
    err = np.abs(J - Jn).max()
    print(f"chain Jacobian vs finite differences: max {err:.1e} (entries up to {np.abs(J).max():.2f})")
    assert err < 1e-7


def test_two_roots_each_carry_their_own_tree():
    heads = np.array([[0, 0, 0], [0, 0, 1], [2, 0, 0], [2, 0, 1]], float)
    tails = heads + [0, 0, 1]
    sk = Skeleton(["a", "a1", "b", "b1"], [-1, 0, -1, 2], heads, tails)
    assert list(sk.roots) == [0, 2] and sk.parameter_count == 3 * 4 + 6
    pose = sk.rest_pose()
    moved = sk.apply_step(pose, np.r_[np.zeros(12), 0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    h0, _ = sk.joints(pose)
    h1, _ = sk.joints(moved)
    np.testing.assert_allclose(h1[:2], h0[:2])
    assert np.abs(h1[2:] - h0[2:]).max() > 0.4


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(names=["a", "a"]), "unique"),
        (dict(parents=[-1, 5]), "invalid parent"),
        (dict(parents=[1, 0]), "own ancestor"),
        (dict(tails=[[0, 0, 1], [0, 0, 1]]), "zero length"),
        (dict(rest_matrices=np.array([np.eye(4), np.eye(4) + np.diag([0.0, 0.0, 0.0, 0.0]) + np.outer([0, 0, 1, 0], [0, 0, 0, 1])])), "Y axis"),
        (dict(limits=(np.zeros((2, 3)), -np.ones((2, 3)))), "lower <= upper"),
        (dict(rest_sigmas=np.zeros((2, 3))), "rest_sigmas"),
        (dict(heads=[[0, 0, np.nan], [0, 0, 1]]), "finite"),
    ],
)
def test_bad_skeletons_are_refused_with_a_reason(kwargs, message):
    args = dict(names=["a", "b"], parents=[-1, 0], heads=[[0, 0, 0], [0, 0, 1]], tails=[[0, 0, 1], [0, 0, 2]])
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        Skeleton(**args)


def test_unknown_bone_names_are_named_in_the_error():
    sk = Skeleton(["hip", "knee"], [-1, 0], [[0, 0, 1], [0, 0, 0.5]], [[0, 0, 0.5], [0, 0, 0]])
    assert sk.bone_index("knee") == 1
    with pytest.raises(ValueError, match="'elbow'"):
        sk.bone_index("elbow")
