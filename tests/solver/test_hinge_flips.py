"""Depth flips of hinges: a knee or an elbow (limits lock two of its axes) bends in one plane, which
its parent's twist about itself turns. A hinge's mirror that keeps that twist bends out of the
plane, so the solver's own flip of a hinge reached by the wrong twist was never taken, nor offered:
the hinge mirror turns the parent back (``flips.mirror_poses(hinges=...)``)."""
import numpy as np
import pytest

from video_animation_studio.solver import SolveSettings, flip_bone, solve_frame
from video_animation_studio.solver.flips import branch_signs, hinge_axes, mirror_frames, mirror_poses
from video_animation_studio.solver.geometry import rotation_from_vector
from video_animation_studio.solver.skeleton import Skeleton, SkeletonPose
from skeleton_scenes import load_walk, pose_features, project, stick_camera, stick_figure, stick_pose


@pytest.fixture
def knee():
    """The stick figure (hinge knees) with its right leg swung forward and the knee bent 57
    degrees, no twist (``truth``); and ``twisted``: the same image with the shin on its other
    branch, reached by twisting the thigh 108 degrees about itself so that the knee still bends in
    its plane. Both fit the image exactly; the rest pull prefers the untwisted thigh."""
    sk = stick_figure()
    camera, cfa = stick_camera()
    pose = stick_pose(sk, np.random.default_rng(0), spread=0.2)
    rv = pose.rotation_vectors
    rv[sk.bone_index("thigh.R")] = [-0.6, 0.0, 0.15]
    rv[sk.bone_index("shin.R")] = [1.0, 0.0, 0.0]
    truth = SkeletonPose(rotation_from_vector(rv), pose.locations)
    twisted = mirror_poses(sk, truth, cfa, _flip(sk, "shin.R"), hinges=True)[0][0]
    return sk, camera, cfa, truth, twisted


def _flip(sk, name):
    flip = np.zeros((1, len(sk)), dtype=bool)
    flip[0, sk.bone_index(name)] = True
    return flip


def _branches(cfa, sk, pose):
    heads, tails = sk.joints(pose)
    return branch_signs(cfa.apply(heads), cfa.apply(tails))


def test_hinge_axes_are_the_bones_bending_about_one_axis():
    sk = stick_figure()
    assert [sk.names[i] for i in np.flatnonzero(hinge_axes(sk) >= 0)] == ["shin.L", "shin.R"]
    assert np.all(hinge_axes(stick_figure(hinge_knees=False)) == -1)
    # A bone that only twists about itself (its Y free) has no bend plane.
    lower, upper = np.full((2, 3), -np.inf), np.full((2, 3), np.inf)
    lower[1], upper[1] = [0.0, -1.0, 0.0], [0.0, 1.0, 0.0]
    twister = Skeleton(["a", "b"], [-1, 0], [[0, 0, 0], [0, 0, 1]], [[0, 0, 1], [0, 0, 2]], limits=(lower, upper))
    assert np.all(hinge_axes(twister) == -1)
    # A body model's knee: bends about X, turns a little about itself and a few degrees sideways;
    # a bone free about both X and Z (a hip) is no hinge, nor is the root.
    knee, hip = np.radians([[-5.0, -15.0, -3.0], [135.0, 15.0, 3.0]]), np.radians([[-120.0, -45.0, -45.0], [30.0, 45.0, 30.0]])
    lower, upper = np.stack([hip[0], hip[0], knee[0]]), np.stack([hip[1], hip[1], knee[1]])
    leg = Skeleton(["hips", "thigh", "shin"], [-1, 0, 1], [[0, 0, 1], [0, 0, 1], [0, 0, 0.5]], [[0, 0, 1.1], [0, 0, 0.5], [0, 0, 0]],
                   limits=(lower, upper))
    assert hinge_axes(leg).tolist() == [-1, -1, 0]


def test_a_hinge_mirror_turns_the_parent_and_bends_the_hinge_in_its_plane(knee):
    sk, camera, cfa, truth, twisted = knee
    thigh, shin = sk.bone_index("thigh.R"), sk.bone_index("shin.R")
    plain = mirror_poses(sk, truth, cfa, _flip(sk, "shin.R"))[0][0]
    _, t0 = sk.joints(truth)
    for pose in (plain, twisted):
        _, t = sk.joints(pose)
        assert np.abs(project(camera, cfa, t) - project(camera, cfa, t0)).max() < 1e-6
        assert _branches(cfa, sk, pose)[shin] == -_branches(cfa, sk, truth)[shin]
    plain_rv, twisted_rv = np.degrees(plain.rotation_vectors[shin]), np.degrees(twisted.rotation_vectors[shin])
    print(f"mirrored shin: keeping the thigh's twist {plain_rv.round(1)} deg, the thigh turned "
          f"{np.degrees(twisted.rotation_vectors[thigh]).round(1)}: {twisted_rv.round(1)} deg")
    # Kept, the thigh's twist makes the knee bend sideways; turned, the knee bends in its plane.
    assert np.abs(plain_rv[1:]).max() > 30.0
    assert np.abs(twisted_rv[1:]).max() < 1e-6 and 0.0 < twisted_rv[0] < 150.0
    # Only the thigh turned, about itself: its line stays, and nothing outside the leg moved.
    np.testing.assert_allclose(twisted.rotations[thigh][:, 1], truth.rotations[thigh][:, 1], atol=1e-12)
    untouched = np.setdiff1d(np.arange(len(sk)), [thigh, shin])
    np.testing.assert_array_equal(twisted.rotations[untouched], truth.rotations[untouched])
    # The hinge mirror of the hinge mirror is where it started.
    back = mirror_poses(sk, twisted, cfa, _flip(sk, "shin.R"), hinges=True)[0][0]
    np.testing.assert_allclose(back.rotations, truth.rotations, atol=1e-9)


@pytest.mark.parametrize("hinges", [False, True])
def test_the_mirror_batch_hands_over_the_forward_kinematics_of_its_poses(knee, hinges):
    """The articulated fit evaluates the mirrors on the bone frames ``mirror_frames`` built them
    with instead of running the forward kinematics again: those must be the poses' own, every
    bone, for plain and hinge mirrors (a hinge's parent turns after its level is seated)."""
    sk, camera, cfa, truth, _ = knee
    flips = np.eye(len(sk), dtype=bool)[1:]  # every non-root bone flipped alone, and two at once
    flips = np.concatenate([flips, flips[:1] | flips[-1:]])
    poses, angles, (W, H) = mirror_frames(sk, truth, cfa, flips, hinges=hinges)
    W_fk, H_fk = sk.forward(poses, (cfa.R, cfa.t))
    np.testing.assert_allclose(W, W_fk, atol=1e-12)
    np.testing.assert_allclose(H, H_fk, atol=1e-12)
    same, _ = mirror_poses(sk, truth, cfa, flips, hinges=hinges)
    np.testing.assert_array_equal(same.rotations, poses.rotations)
    assert np.all(angles[flips] > 0.0)


def test_a_knee_hidden_behind_its_thighs_twist_is_flipped_back(knee):
    """Started on the twisted branch, the solver's plain mirror of the shin bends the knee
    sideways (its limits cost hundreds) and was never taken; the hinge mirror untwists the thigh
    and the frame comes out on the true branch, at a lower objective."""
    sk, camera, cfa, truth, twisted = knee
    shin = sk.bone_index("shin.R")
    fs = pose_features(sk, truth, camera, cfa, "joints", noise_px=0.5, seed=1)
    # Without flips the iteration stays on the twisted branch.
    stuck = solve_frame(sk, camera, cfa, fs, None, start=twisted, settings=SolveSettings(flip_min_angle_deg=180.0))
    r = solve_frame(sk, camera, cfa, fs, None, start=twisted)
    print(f"from the twisted thigh: {r.message}; objective {r.objective:.2f} (on the twisted branch {stuck.objective:.2f}); "
          f"shin {np.degrees(r.pose.rotation_vectors[shin]).round(1)} deg")
    assert _branches(cfa, sk, stuck.pose)[shin] == -_branches(cfa, sk, truth)[shin]
    assert r.status == "solved" and r.rms_px < 1.0 and r.objective < stuck.objective
    assert _branches(cfa, sk, r.pose)[shin] == _branches(cfa, sk, truth)[shin]
    assert np.abs(np.degrees(r.pose.rotation_vectors[shin][1:])).max() < 1.0


def test_a_hinge_whose_mirror_fits_as_well_is_reported_with_it_and_flips(knee):
    """Nothing but the image decides (no rest pull to speak of): both branches of the knee cost
    the same, so the shin is ambiguous, its alternative is the hinge mirror, and the add-on's flip
    (``flip_bone``) puts it there."""
    sk, camera, cfa, truth, _ = knee
    shin = sk.bone_index("shin.R")
    fs = pose_features(sk, truth, camera, cfa, "joints", noise_px=0.5, seed=1)
    settings = SolveSettings(rest_sigma_rad=50.0)
    r = solve_frame(sk, camera, cfa, fs, None, start=truth, settings=settings)
    print(f"shin.R flip cost {r.flip_cost[shin]:.2f} ({r.flip_angle_deg[shin]:.0f} deg), ambiguous {sorted(r.alternatives)}")
    assert r.bone_status[shin] == "ambiguous" and "shin.R" in r.alternatives
    alternative = r.alternatives["shin.R"]
    assert _branches(cfa, sk, alternative)[shin] == -_branches(cfa, sk, r.pose)[shin]
    assert np.abs(np.degrees(alternative.rotation_vectors[shin][1:])).max() < 1e-6
    flipped = flip_bone(sk, camera, cfa, fs, r, "shin.R", settings=settings)
    print(f"flipped: {flipped.message}; shin {np.degrees(flipped.pose.rotation_vectors[shin]).round(1)} deg")
    assert flipped.status == "solved" and flipped.rms_px < 1.0
    assert _branches(cfa, sk, flipped.pose)[shin] == -_branches(cfa, sk, r.pose)[shin]
    assert np.abs(np.degrees(flipped.pose.rotation_vectors[shin][1:])).max() < 1.0


def test_the_walk_rig_hinges_are_its_knees_elbows_and_toes():
    sk = load_walk(step=4).skeleton
    names = [sk.names[i] for i in np.flatnonzero(hinge_axes(sk) >= 0)]
    assert sorted(names) == sorted(side + joint for side in ("Left", "Right") for joint in ("Knee", "Elbow", "Toe"))


def _nearer_the_mirror(sk, cfa, truth, pose, min_angle_deg=15.0):
    """(N,) each bone of ``pose`` points nearer the mirror of its true direction (its tail on the
    other point of its true viewing ray) than the true direction, the two at least min_angle_deg
    apart: the bone is on its wrong branch."""
    W, H = sk.forward(truth)
    d = W[:, :, 1] @ cfa.R.T
    ray = cfa.apply(H + W[:, :, 1] * sk.lengths[:, None])
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    mirror = d - 2.0 * np.sum(d * ray, axis=-1, keepdims=True) * ray
    solved = sk.forward(pose)[0][:, :, 1] @ cfa.R.T
    apart = np.degrees(np.arccos(np.clip(np.sum(d * mirror, axis=-1), -1.0, 1.0))) >= min_angle_deg
    return apart & (np.sum(solved * mirror, axis=-1) > np.sum(solved * d, axis=-1))


def test_cold_frames_of_the_walk_offer_the_hinge_flips_they_did_not_take():
    """The CMU walk, every 8th frame solved without a prior (three-quarter view, 1 px): where a
    knee, elbow or toe comes out on its wrong branch, its true branch is now among the reported
    alternatives most of the time. Measured: 45 wrong hinge bone-frames, 28 offered, the
    alternative on the true branch in all of them, mean joint error 194 mm (before the hinge
    mirrors: 55 wrong, 1 offered, 237 mm; cold frames fit poorly, whole limbs on the wrong branch)."""
    from skeleton_scenes import evaluation_joints, walk_camera, walk_features

    rig = load_walk(step=4)
    sk = rig.skeleton
    camera, cfa = walk_camera(rig, "three_quarter")
    fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=1)
    hinges = np.flatnonzero((hinge_axes(sk) >= 0) & rig.lined)
    wrong = offered = righted = 0
    errors = []
    for k in range(0, len(rig.poses.rotations), 8):
        r = solve_frame(sk, camera, cfa, fs.at_frame(k), None)
        errors.append(np.linalg.norm(evaluation_joints(sk, r.pose) - rig.joints[k], axis=-1).mean())
        for h in hinges[_nearer_the_mirror(sk, cfa, rig.poses[k], r.pose)[hinges]]:
            wrong += 1
            if sk.names[h] in r.alternatives:
                offered += 1
                righted += not _nearer_the_mirror(sk, cfa, rig.poses[k], r.alternatives[sk.names[h]])[h]
    print(f"{len(errors)} cold frames: mean joint error {1000 * np.mean(errors):.0f} mm; {wrong} hinge bone-frames on the wrong "
          f"branch, {offered} with the flip offered, {righted} of those onto the true branch")
    assert offered >= 0.4 * wrong and righted >= 0.9 * offered
    assert 1000 * np.mean(errors) < 215.0
