"""Depth hints (``solver.depth_hints``) and the depth decisions listed for review (``depth_review``)."""
import numpy as np
import pytest

from video_animation_studio.sample_rigs.body_roles import recognise
from video_animation_studio.solver import GroundContact, SolveSettings
from video_animation_studio.solver.foot_lock import FootLock
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.depth_hints import DepthHint, HintRows, broken, hint_depths
from video_animation_studio.solver import depth_review
from video_animation_studio.solver.depth_review import depth_decisions
from video_animation_studio.solver.flips import mirror_poses
from video_animation_studio.solver.frame import View
from video_animation_studio.solver.objective import Priors, Problem
from video_animation_studio.solver import sequence
from video_animation_studio.solver.sequence import flip_stretch, solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose
from video_animation_studio.solver.strategy import solve_frame

from skeleton_scenes import walk_camera, walk_features
from test_frame import finite_difference
from user_rigs import LIMB_ROLES, cmu_user_rig, visibly_wrong


@pytest.fixture(scope="module")
def rig():
    """The CMU walk as the importer leaves it, the body model's skeleton, the side view, one noise draw."""
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    model = body_model(sk, roles.role, roles.side)
    camera, cfa = walk_camera(user, "side")
    fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=0)
    truth = model.from_rig(SkeletonPose(user.poses.rotations, user.poses.locations))
    return model.skeleton, camera, cfa, fs, truth


def test_hint_rows_match_finite_differences(rig):
    sk, camera, cfa, _, truth = rig
    view = View.of(camera, cfa, False)
    pose = SkeletonPose(truth.rotations[10], truth.locations[10])
    hints = [DepthHint(10, bone, nearer) for bone in ("LeftKnee", "RightHip", "LeftElbow") for nearer in (True, False)]
    rows = HintRows(sk, view, hints)
    r, J = rows.linearise(pose, camera.focal_px)
    assert np.sum(r < 0.0) == 3, "each bone breaks one of its two hints"
    problem = Problem(sk, view, [rows], Priors(sk, SolveSettings(), None, 1.0, view), SolveSettings())
    Jn = finite_difference(lambda p, f: rows.residuals(p, f)[0], problem, pose, camera.focal_px)
    assert np.abs(J - Jn).max() < 1e-6 * np.abs(J).max()
    assert np.allclose(r, rows.residuals(pose, camera.focal_px)[0])


def test_a_hint_puts_a_frame_on_its_branch_from_a_prior_on_the_other(rig):
    """The prior holds the left shin on its mirror (every joint's image the same): solved from it
    the frame stays there; with the truth's hint it comes back, the image still fitted."""
    sk, camera, cfa, fs, truth = rig
    i = 20
    k = int(fs.frames[i])
    pose = SkeletonPose(truth.rotations[i], truth.locations[i])
    shin = sk.bone_index("LeftKnee")
    flips = np.zeros((1, len(sk)), dtype=bool)
    flips[0, shin] = True
    mirrored = mirror_poses(sk, pose, cfa, flips, hinges=True)[0]
    prior = SkeletonPose(mirrored.rotations[0], mirrored.locations[0])
    depth = hint_depths(sk, pose, cfa.R, cfa.t, np.array([shin]))[0]
    hint = DepthHint(k, "LeftKnee", bool(depth < 0.0))
    assert broken(sk, prior, cfa, [hint]).all()
    without = solve_frame(sk, camera, cfa, fs, prior, frame=k)
    hinted = solve_frame(sk, camera, cfa, fs, prior, frame=k, hints=[hint])
    assert broken(sk, without.pose, cfa, [hint]).all(), "the prior alone keeps the mirror"
    assert not broken(sk, hinted.pose, cfa, [hint]).any()
    assert hinted.rms_px < 1.5
    H, T = sk.joints(hinted.pose)
    Ht, Tt = sk.joints(pose)
    assert np.linalg.norm(T[shin] - Tt[shin]) < 0.05


def test_the_forward_pass_lets_go_of_a_branch_its_prior_carried(rig, monkeypatch):
    """From the rest pose over 120 frames the right shin is carried onto its mirror near frame 60
    (thigh and knee twisted past their limits, the ankle 0.3 m off). Judged without the temporal
    rows the other branch costs far less, and the forward pass takes it (``FrameResult.jumped``);
    with that check off (an infinite margin) the mirror stays. Measured 0.039 against 0.31 m on
    frames 60-119, 3 frames jumped, on numpy 2 and 1.26."""
    from video_animation_studio.solver import strategy

    sk, camera, cfa, fs, truth = rig
    frames = fs.frames[:120]
    shin = sk.bone_index("RightKnee")
    true_ankles = np.array([sk.joints(SkeletonPose(truth.rotations[k], truth.locations[k]))[1][shin] for k in range(len(frames))])
    errors, jumped = {}, {}
    for label, gain in (("on", strategy._FREE_FLIP_GAIN), ("off", np.inf)):
        monkeypatch.setattr(strategy, "_FREE_FLIP_GAIN", gain)
        result = solve_sequence(sk, camera, cfa, fs, frames)
        ankles = np.array([sk.joints(r.pose)[1][shin] for r in result.results])
        errors[label] = np.linalg.norm(ankles - true_ankles, axis=-1)[60:].mean()
        jumped[label] = [r.frame for r in result.results if r.jumped]
    print(f"right ankle on frames 60-119: {errors['on']:.3f} m with the free flips (jumped on {jumped['on']}), {errors['off']:.3f} m without")
    assert jumped["on"] and not jumped["off"]
    assert errors["off"] > 0.2 and errors["on"] < 0.3 * errors["off"]


def test_a_sequence_keeps_a_hint_and_no_hint_changes_nothing(rig):
    sk, camera, cfa, fs, truth = rig
    frames = fs.frames[:12]
    plain = solve_sequence(sk, camera, cfa, fs, frames)
    again = solve_sequence(sk, camera, cfa, fs, frames, hints=[])
    assert all(np.array_equal(a.pose.rotations, b.pose.rotations) for a, b in zip(plain.results, again.results))
    elbow = sk.bone_index("LeftElbow")
    k = int(frames[8])
    solved = plain.results[8].pose
    # Whatever the solve took there, the hint asks for the other branch, and gets it.
    nearer = bool(hint_depths(sk, solved, cfa.R, cfa.t, np.array([elbow]))[0] >= 0.0)
    for both_ways in (False, True):
        hinted = solve_sequence(sk, camera, cfa, fs, frames, hints=[DepthHint(k, "LeftElbow", nearer)], both_ways=both_ways)
        assert not broken(sk, hinted.results[8].pose, cfa, [DepthHint(k, "LeftElbow", nearer)]).any(), both_ways
        assert hinted.results[8].rms_px < 1.5


def test_each_hint_carries_its_stretch_though_another_hints_solve_set_its_frame():
    """Three-quarter view, seed 1: the solve takes the left forearm's far branch from frame 22 on.
    Hinted nearer on frame 57, with a hint on the left thigh at frame 35 beside it: re-solving the
    thigh's stretch holds every hint on its frames, frame 57's too, which so kept its hint alone
    while the forearm's stretch around it stayed on the far branch (measured: 0 frames of 40-59
    nearer, frame 57 held at the plane, 45.0 mm; carried, 20 of 20, 40.5 mm)."""
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    model = body_model(sk, roles.role, roles.side)
    sk = model.skeleton
    camera, cfa = walk_camera(user, "three_quarter")
    fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=1)
    frames = fs.frames[:60]
    elbow = sk.bone_index("LeftElbow")
    hints = [DepthHint(int(frames[57]), "LeftElbow", True), DepthHint(int(frames[35]), "LeftHip", True)]
    result = solve_sequence(sk, camera, cfa, fs, frames, smooth=True, hints=hints)
    depths = np.array([hint_depths(sk, r.pose, cfa.R, cfa.t, np.array([elbow]))[0] for r in result.results])
    truth = model.from_rig(SkeletonPose(user.poses.rotations[:60], user.poses.locations[:60]))
    true_depths = np.array([hint_depths(sk, SkeletonPose(truth.rotations[i], truth.locations[i]), cfa.R, cfa.t, np.array([elbow]))[0]
                            for i in range(60)])
    print(f"left forearm nearer on {np.sum(depths[40:] < 0)} of 20 frames (truth: {np.sum(true_depths[40:] < 0)})")
    assert np.all(true_depths[40:] < 0)
    assert np.sum(depths[40:] < 0) >= 18


def test_bad_hints_are_refused_naming_them(rig):
    sk, camera, cfa, fs, _ = rig
    with pytest.raises(ValueError, match="Shin.X"):
        solve_sequence(sk, camera, cfa, fs, fs.frames[:3], hints=[DepthHint(int(fs.frames[0]), "Shin.X", True)])
    with pytest.raises(ValueError, match="DepthHint"):
        solve_sequence(sk, camera, cfa, fs, fs.frames[:3], hints=[(0, "LeftKnee", True)])
    with pytest.raises(ValueError, match="True or False"):
        solve_frame(sk, camera, cfa, fs, frame=int(fs.frames[0]), hints=[DepthHint(int(fs.frames[0]), "LeftKnee", "nearer")])


def test_the_decisions_of_a_solve_are_listed_most_frames_in_doubt_first(rig):
    sk, camera, cfa, fs, _ = rig
    frames = fs.frames[:30]
    result = solve_sequence(sk, camera, cfa, fs, frames, smooth=True)
    poses = [r.pose for r in result.results]
    limbs = ["LeftHip", "LeftKnee", "RightHip", "RightKnee", "LeftShoulder", "LeftElbow", "RightShoulder", "RightElbow"]
    decisions = depth_decisions(sk, camera, cfa, fs, frames, poses, bones=limbs)
    assert {d.bone for d in decisions} == set(limbs), "a cold start decides every limb"
    stakes = [d.frames_in_doubt for d in decisions]
    assert stakes == sorted(stakes, reverse=True)
    assert all(d.frames_in_doubt == d.doubt * (d.frame_end - d.frame + 1) for d in decisions)
    index = {int(k): i for i, k in enumerate(frames)}
    for d in decisions:
        assert d.frame <= d.frame_clear <= d.frame_end and 0.0 <= d.doubt <= 1.0
        depth = hint_depths(sk, poses[index[d.frame_clear]], cfa.R, cfa.t, np.array([sk.bone_index(d.bone)]))[0]
        assert d.taken == ("nearer" if depth < 0.0 else "farther")
        assert set(d.as_dict()) == {"bone", "frame", "frame_end", "frame_clear", "taken", "other_cost", "doubt"}
    # The stretches of one bone tile the frames.
    for bone in limbs:
        mine = sorted((d.frame, d.frame_end) for d in decisions if d.bone == bone)
        assert mine[0][0] == frames[0] and mine[-1][1] == frames[-1]
        assert all(b[0] == a[1] + 1 for a, b in zip(mine, mine[1:]))


def test_the_list_leads_with_the_branches_a_person_sees_wrong(monkeypatch):
    """The CMU walk from rest, 60 frames, both views, 4 draws each: most decisions whose branch a
    person sees is wrong beside the video (the truth's bone on the other side on ``frame_clear``,
    its ends a sixth of its length or more apart in depth) sit in the list's first quarter, more
    of them than when the doubt weighs only the re-fitted costs and not what the other branch's
    raw mirror asks of the anatomy."""
    user = cmu_user_rig(step=3)
    roles = recognise(user.skeleton.names, user.skeleton.parents, user.skeleton.heads, user.skeleton.tails)
    model = body_model(user.skeleton, roles.role, roles.side)
    sk = model.skeleton
    limbs = [n for n, r in zip(sk.names, model.role) if r in LIMB_ROLES]
    truth = model.from_rig(SkeletonPose(user.poses.rotations, user.poses.locations))
    first = {True: 0, False: 0}
    wrong_count = 0
    scale = depth_review.ANATOMY_SCALE
    for view in ("three_quarter", "side"):
        camera, cfa = walk_camera(user, view)
        for seed in range(4):
            fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[:60]
            index = {int(k): i for i, k in enumerate(frames)}
            poses = [r.pose for r in solve_sequence(sk, camera, cfa, fs, frames, smooth=True).results]
            for anatomy in (True, False):
                monkeypatch.setattr(depth_review, "ANATOMY_SCALE", scale if anatomy else np.inf)
                decisions = depth_decisions(sk, camera, cfa, fs, frames, poses, bones=limbs)
                wrong = [rank for rank, d in enumerate(decisions) if visibly_wrong(
                    sk, d, SkeletonPose(truth.rotations[index[d.frame_clear]], truth.locations[index[d.frame_clear]]), cfa)]
                first[anatomy] += sum(rank < len(decisions) / 4 for rank in wrong)
            wrong_count += len(wrong)
    print(f"visibly wrong decisions in the first quarter: {first[True]} of {wrong_count} ({first[False]} without the anatomy)")
    assert first[True] >= 2 * wrong_count / 3 and first[True] > first[False]


def test_two_views_list_the_same_decisions_with_less_doubt(rig):
    """A second camera 90 degrees round sees every limb's depth: listed through both views, the
    same stretches of the same solve (the lead view's mirrors) cost far more on the other branch,
    so the doubt falls; a camera given per frame (as for one that moves) lists the same."""
    sk, camera, cfa, fs, _ = rig
    user = cmu_user_rig(step=3)
    camera2, cfa2 = walk_camera(user, "three_quarter")
    fs2 = walk_features(user, camera2, cfa2, "joints", noise_px=1.0, seed=1)
    frames = fs.frames[:30]
    both = ([camera, camera2], [cfa, cfa2], [fs, fs2])
    poses = [r.pose for r in solve_sequence(sk, *both, frames, smooth=True).results]
    limbs = ["LeftHip", "LeftKnee", "RightHip", "RightKnee", "LeftShoulder", "LeftElbow", "RightShoulder", "RightElbow"]
    one = depth_decisions(sk, camera, cfa, fs, frames, poses, bones=limbs)
    two = depth_decisions(sk, *both, frames, poses, bones=limbs)
    key = lambda d: (d.bone, d.frame, d.frame_end, d.frame_clear, d.taken)  # noqa: E731
    assert sorted(map(key, one)) == sorted(map(key, two))
    cost_one = {key(d): d.other_cost for d in one}
    assert np.mean([d.other_cost - cost_one[key(d)] for d in two]) > 50.0, "the second view makes every mirror cost more"
    assert np.mean([d.doubt for d in two]) < 0.5 * np.mean([d.doubt for d in one])
    assert sum(d.doubt > 0.5 for d in two) < sum(d.doubt > 0.5 for d in one)
    moving = depth_decisions(sk, [camera, {int(k): camera2 for k in frames}], [{int(k): cfa for k in frames}, cfa2], [fs, fs2],
                             frames, poses, bones=limbs)
    assert [d.as_dict() for d in moving] == [d.as_dict() for d in two]


@pytest.mark.parametrize("several", [False, True])
def test_a_flip_puts_a_decisions_stretch_on_the_other_branch(rig, several):
    """``flip_stretch`` (the Depth Review's Flip): the stretch's frames all take the hinted branch,
    the image still fits, the frames either side are joined (no jump at the stretch's ends); a
    Keep (the branch the solve took) changes nothing. With two views the second sees the elbow's
    depth (36 mm, the tail farther): a hint against both images moves it towards the hinted side
    only as far as they let it, every frame fitted in both."""
    sk, camera, cfa, fs, _ = rig
    args = (camera, cfa, fs)
    if several:
        user = cmu_user_rig(step=3)
        camera2, cfa2 = walk_camera(user, "three_quarter")
        args = ([camera, camera2], [cfa, cfa2], [fs, walk_features(user, camera2, cfa2, "joints", noise_px=1.0, seed=1)])
    frames = fs.frames[:30]
    poses = [r.pose for r in solve_sequence(sk, *args, frames, smooth=True).results]
    elbow = sk.bone_index("LeftElbow")
    span = slice(10, 20)
    depth = hint_depths(sk, poses[15], cfa.R, cfa.t, np.array([elbow]))[0]
    keep = DepthHint(int(frames[15]), "LeftElbow", bool(depth < 0.0))
    kept = flip_stretch(sk, *args, frames[span], poses[span], keep, before=poses[9], after=poses[20])
    assert len(kept.frames) == 0, "a hint the solve keeps changes nothing"
    flip = DepthHint(int(frames[15]), "LeftElbow", bool(depth >= 0.0))
    flipped = flip_stretch(sk, *args, frames[span], poses[span], flip, before=poses[9], after=poses[20])
    assert list(flipped.frames) == list(frames[span])
    after_depth = hint_depths(sk, flipped.results[5].pose, cfa.R, cfa.t, np.array([elbow]))[0]
    if several:
        assert after_depth < depth - 0.01 and all(set(r.view_rms_px) == {0, 1} for r in flipped.results)
    else:
        assert not broken(sk, flipped.results[5].pose, cfa, [flip]).any()
    assert np.all(flipped.rms_px < 1.8) and np.all(flipped.status == "solved")
    # The stretch joins its neighbours: its first and last frames move the root no more than a frame does.
    steps = np.linalg.norm(np.diff(np.stack([p.locations[sk.roots[0]] for p in poses]), axis=0), axis=-1)
    for inside, outside in ((flipped.results[0].pose, poses[9]), (flipped.results[-1].pose, poses[20])):
        assert np.linalg.norm(inside.locations[sk.roots[0]] - outside.locations[sk.roots[0]]) < 3.0 * steps.max() + 0.005
    if several:
        return
    with pytest.raises(ValueError, match="consecutive"):
        flip_stretch(sk, *args, frames[[10, 12]], [poses[10], poses[12]], flip)
    with pytest.raises(ValueError, match="DepthHint on one of frames"):
        flip_stretch(sk, *args, frames[0:5], poses[0:5], flip)


def _only_the_limb_moved(flipped, poses, limb):
    """Every bone outside ``limb`` (N,) bool keeps its solved rotation, and the root its location, bit for bit."""
    for result, pose in zip(flipped.results, poses):
        np.testing.assert_array_equal(result.pose.rotations[~limb], pose.rotations[~limb])
        np.testing.assert_array_equal(result.pose.locations, pose.locations)


def test_a_flip_moves_the_hinted_limb_and_leaves_the_rest_of_the_body_as_solved(rig):
    """The Flip smooths the hinted limb alone (the thigh and all it carries): every other bone keeps
    its solved rotation and the root its location bit for bit, so a Flip adds no jitter to the
    body, and the stretch takes the hinted branch."""
    sk, camera, cfa, fs, _ = rig
    frames = fs.frames[:30]
    poses = [r.pose for r in solve_sequence(sk, camera, cfa, fs, frames, smooth=True).results]
    thigh = sk.bone_index("LeftHip")
    depth = hint_depths(sk, poses[28], cfa.R, cfa.t, np.array([thigh]))[0]
    flip = DepthHint(int(frames[28]), "LeftHip", bool(depth >= 0.0))
    flipped = flip_stretch(sk, camera, cfa, fs, frames, poses, flip)
    limb = sk.ancestors[:, thigh]
    assert list(flipped.frames) == list(frames) and not broken(sk, flipped.results[28].pose, cfa, [flip]).any()
    _only_the_limb_moved(flipped, poses, limb)
    assert not np.allclose(flipped.results[28].pose.rotations[thigh], poses[28].rotations[thigh])
    # Each frame reports the rounds the limb's smoothing took, not the whole body's.
    assert all(1 <= r.iterations <= sequence._LIMB_ITERATIONS for r in flipped.results)


@pytest.mark.parametrize("bone, at", [("LeftShoulder", 5), ("LeftHip", 28)])
def test_a_flip_with_feet_planted_moves_the_limb_alone(rig, bone, at):
    """Feet on Floor with its foot lock (the floor where the solve without it puts the lowest foot
    point): an arm's Flip leaves the lock out (it holds feet the arm does not carry), a leg's holds
    its own foot by it; either way only the limb moves, and the hint holds."""
    sk, camera, cfa, fs, _ = rig
    frames = fs.frames[:30]
    feet = ("LeftAnkle", "LeftToe", "RightAnkle", "RightToe")
    free = [r.pose for r in solve_sequence(sk, camera, cfa, fs, frames, smooth=True).results]
    heads, tails = sk.joints(SkeletonPose(np.stack([p.rotations for p in free]), np.stack([p.locations for p in free])))
    index = [sk.bone_index(n) for n in feet]
    floor = float(min(heads[:, index, 2].min(), tails[:, index, 2].min()))
    settings = SolveSettings(ground=GroundContact(feet, plane=((0.0, 0.0, 1.0), floor)))
    poses = [r.pose for r in solve_sequence(sk, camera, cfa, fs, frames, smooth=True, settings=settings).results]
    lock = FootLock.of(sk, settings.ground, np.stack([p.rotations for p in poses]), np.stack([p.locations for p in poses]))
    limb = sk.ancestors[:, sk.bone_index(bone)]
    assert lock is not None and limb[lock.point_bone[lock.pairs[:, 1]]].any() == (bone == "LeftHip")
    depth = hint_depths(sk, poses[at], cfa.R, cfa.t, np.array([sk.bone_index(bone)]))[0]
    flip = DepthHint(int(frames[at]), bone, bool(depth >= 0.0))
    flipped = flip_stretch(sk, camera, cfa, fs, frames, poses, flip, settings=settings)
    assert not broken(sk, flipped.results[at].pose, cfa, [flip]).any()
    _only_the_limb_moved(flipped, poses, limb)


def test_a_flip_holds_where_a_second_view_sees_none_of_the_limb(rig):
    """A second camera that sees none of the flipped arm (out of its frame): the Flip smooths the
    whole body through both views, and the stretch takes the hinted branch with every frame fitted
    in both."""
    sk, camera, cfa, fs, _ = rig
    user = cmu_user_rig(step=3)
    camera2, cfa2 = walk_camera(user, "three_quarter")
    fs2 = walk_features(user, camera2, cfa2, "joints", noise_px=1.0, seed=1)
    arm = sk.ancestors[:, sk.bone_index("LeftShoulder")]
    args = ([camera, camera2], [cfa, cfa2], [fs, fs2.select(~arm[fs2.bone])])
    frames = fs.frames[:30]
    poses = [r.pose for r in solve_sequence(sk, *args, frames, smooth=True).results]
    elbow = sk.bone_index("LeftElbow")
    depth = hint_depths(sk, poses[15], cfa.R, cfa.t, np.array([elbow]))[0]
    flip = DepthHint(int(frames[15]), "LeftElbow", bool(depth >= 0.0))
    flipped = flip_stretch(sk, *args, frames[10:20], poses[10:20], flip, before=poses[9], after=poses[20])
    assert list(flipped.frames) == list(frames[10:20])
    assert not broken(sk, flipped.results[5].pose, cfa, [flip]).any()
    assert np.all(flipped.status == "solved") and all(set(r.view_rms_px) == {0, 1} for r in flipped.results)


def test_flip_bone_and_solve_frame_take_several_views(rig):
    """One frame through two cameras (the add-on's Flip Bone), one given per frame: solved and
    flipped through both views, each reported."""
    from video_animation_studio.solver.strategy import flip_bone

    sk, camera, cfa, fs, _ = rig
    user = cmu_user_rig(step=3)
    camera2, cfa2 = walk_camera(user, "three_quarter")
    fs2 = walk_features(user, camera2, cfa2, "joints", noise_px=1.0, seed=1)
    k = int(fs.frames[5])
    args = ([camera, {k: camera2}], [cfa, cfa2], [fs.select(fs.frame == k), fs2.select(fs2.frame == k)])
    solved = solve_frame(sk, *args, frame=k)
    assert solved.solved and set(solved.view_rms_px) == {0, 1} and solved.rms_px < 2.0
    flipped = flip_bone(sk, *args, solved, "LeftElbow")
    assert flipped.solved and set(flipped.view_rms_px) == {0, 1}
    assert not np.allclose(flipped.pose.rotations, solved.pose.rotations)
    with pytest.raises(ValueError, match="list of 2"):
        solve_frame(sk, camera, [cfa, cfa2], args[2], frame=k)
