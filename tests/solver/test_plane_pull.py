"""The pull of a frame's lined limbs towards the plane facing the camera (``objective.PlaneRows``,
``SolveSettings.plane_sigma``): its rows, which bones it takes, and what it does to the CMU walk."""
import numpy as np
import pytest

from video_animation_studio.sample_rigs.body_roles import recognise
from video_animation_studio.solver import SolveSettings
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.frame import Frame, View, frame_rows, plane_bones
from video_animation_studio.solver.objective import PlaneRows
from video_animation_studio.solver.sequence import solve_sequence
from video_animation_studio.solver.skeleton import SkeletonPose

from skeleton_scenes import pose_features, stick_camera, stick_figure, stick_pose, walk_camera, walk_features
from user_rigs import cmu_user_rig, joint_errors


def _stick_frame(style="joints", settings=None, views=1):
    sk = stick_figure()
    camera, cfa = stick_camera()
    pose = stick_pose(sk, np.random.default_rng(0))
    fs = pose_features(sk, pose, camera, cfa, style)
    view = View.of(camera, cfa, False).with_features(fs)
    return sk, pose, camera, Frame(sk, settings or SolveSettings(), "articulated", (view,) * views, 0)


def test_plane_rows_match_finite_differences():
    """Residuals, batched residuals and the Jacobian (every bone's rotation and the root's
    location, central differences) at a pose off the truth; with the focal length solved the last
    column is zero. A row costs at most half a unit: the pull never outweighs one sigma of the image."""
    sk, pose, camera, frame = _stick_frame()
    rng = np.random.default_rng(3)
    at = sk.apply_step(pose, rng.normal(0.0, 0.1, sk.parameter_count))
    rows = next(r for r in frame_rows(frame) if isinstance(r, PlaneRows))
    r, J = rows.linearise(at, camera.focal_px)
    P = sk.parameter_count
    numeric = np.zeros((len(r), P))
    for c in range(P):
        h = np.zeros(P)
        h[c] = 1e-6
        numeric[:, c] = (rows.residuals(sk.apply_step(at, h), camera.focal_px)[0] - rows.residuals(sk.apply_step(at, -h), camera.focal_px)[0]) / 2e-6
    np.testing.assert_allclose(J, numeric, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(rows.residuals(at, camera.focal_px)[0], r)
    batch = SkeletonPose(np.stack([pose.rotations, at.rotations]), np.stack([pose.locations, at.locations]))
    np.testing.assert_allclose(rows.residuals(batch, camera.focal_px)[0][1], r, rtol=1e-12, atol=1e-15)
    wild = sk.apply_step(pose, rng.normal(0.0, 1.5, P))  # every limb turned far out of the plane
    costs = 0.5 * rows.weights * rows.residuals(wild, camera.focal_px)[0] ** 2
    assert np.all(costs < 0.5) and costs.max() > 0.2
    focal_frame = Frame(sk, SolveSettings(solve_focal=True), "articulated", (View.of(camera, frame.view.camera_from_armature, True)
                                                                             .with_features(frame.features),), 0)
    rows_f = next(r for r in frame_rows(focal_frame) if isinstance(r, PlaneRows))
    r_f, J_f = rows_f.linearise(at, camera.focal_px)
    assert J_f.shape == (len(r), P + 1) and np.all(J_f[:, -1] == 0.0)
    np.testing.assert_allclose(J_f[:, :P], J, rtol=0, atol=1e-12)


def test_the_pull_takes_one_line_bones_of_one_view_only():
    """A bone with one line is pulled (its lean is what one view cannot see); a bone with three
    lines is not (they see it), nor a root, nor any bone of a frame two cameras see, nor any with
    ``plane_sigma`` inf."""
    sk, _, _, frame = _stick_frame("joints")
    pulled = plane_bones(frame)
    assert len(pulled) and 0 not in pulled and np.all(sk.parents[pulled] >= 0)
    assert len(plane_bones(_stick_frame("rich")[3])) == 0
    assert len(plane_bones(_stick_frame("joints", views=2)[3])) == 0
    assert len(plane_bones(_stick_frame("joints", SolveSettings(plane_sigma=np.inf))[3])) == 0
    assert not any(isinstance(r, PlaneRows) for r in frame_rows(_stick_frame("joints", SolveSettings(plane_sigma=np.inf))[3]))
    with pytest.raises(ValueError, match="plane_sigma"):
        SolveSettings(plane_sigma=0.0)


@pytest.mark.parametrize("view", ["three_quarter", "side"])
def test_the_pull_settles_the_depth_of_a_rigs_first_frames(view):
    """The CMU walk as Blender's importer leaves it, the body model, from the rest pose, one joint
    line per bone, 1 px, smoothed, 60 frames, eight draws: with the pull the body stands nearer its
    true depth and the joints nearer the truth. Measured (main joints): three-quarter 53.3 -> 38.8
    mm, side 24.2 -> 17.7 mm (before the upper arm's side reach was held to 20 degrees 61.4 -> 47.8
    and 25.5 -> 18.0; with four cold-start headings 59.4 -> 47.5 and 25.2 -> 18.0; the eight
    headings moved seeds 0-3 alone to 58.4 -> 54.6, which four draws held to 10 % no more)."""
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    model = body_model(sk, roles.role, roles.side).skeleton
    camera, cfa = walk_camera(user, view)
    means = {}
    for sigma in (np.inf, SolveSettings().plane_sigma):
        errors = []
        for seed in range(8):
            fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[:60]
            result = solve_sequence(model, camera, cfa, fs, frames, smooth=True, settings=SolveSettings(plane_sigma=sigma))
            solved = SkeletonPose(np.stack([r.pose.rotations for r in result.results]), np.stack([r.pose.locations for r in result.results]))
            errors.append(joint_errors(sk, user.poses[frames], model, solved)[0].mean())
        means[sigma] = np.mean(errors)
        print(f"{view}, plane_sigma {sigma}: main joints {means[sigma]:.1f} mm ({', '.join(f'{e:.0f}' for e in errors)})")
    assert means[SolveSettings().plane_sigma] < 0.9 * means[np.inf]


def test_detached_rows_give_the_same_numbers_without_the_image_rows_cache():
    """``Problem.detached`` (what a FrameResult keeps for its information): the pull's rows then
    read bone frames of their own, the same numbers as through the image rows' cache."""
    sk, pose, camera, frame = _stick_frame()
    rows = next(r for r in frame_rows(frame) if isinstance(r, PlaneRows))
    alone = rows.detached()
    assert alone._frames is not rows._frames
    for got, want in zip(alone.linearise(pose, camera.focal_px), rows.linearise(pose, camera.focal_px)):
        np.testing.assert_array_equal(got, want)
