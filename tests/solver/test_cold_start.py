"""Cold starts (``strategy``'s headings): a frame with no prior, on the CMU walk as the importer leaves it."""
import numpy as np

from video_animation_studio.sample_rigs.body_roles import recognise
from video_animation_studio.solver import strategy
from video_animation_studio.solver.anatomy import body_model
from video_animation_studio.solver.frame import Frame, frame_problem
from video_animation_studio.solver.sequence import frame_views, solve_sequence
from video_animation_studio.solver.settings import SolveSettings
from video_animation_studio.solver.skeleton import SkeletonPose

from skeleton_scenes import walk_camera, walk_features
from user_rigs import cmu_user_rig, joint_errors


def test_a_cold_frame_also_tries_the_headings_between_and_takes_one_only_when_clearly_better(monkeypatch):
    """Frame 1 of the three-quarter view from rest, 8 noise draws: with the four headings between
    the four the frame's objective comes out lower on 4 draws by more than a unit (0.9 lower on
    one, the same on 2, 0.2 higher on one: the flip search after the headings goes elsewhere), and the
    mean main-joint error falls (measured 54.1 -> 35.4 mm; before the upper arm's side reach was
    held to 20 degrees, lower on 6 draws and 69.5 -> 50.6 mm)."""
    user = cmu_user_rig(step=3)
    sk = user.skeleton
    roles = recognise(sk.names, sk.parents, sk.heads, sk.tails)
    model = body_model(sk, roles.role, roles.side)
    camera, cfa = walk_camera(user, "three_quarter")
    truth = SkeletonPose(user.poses.rotations[:1], user.poses.locations[:1])
    settings = SolveSettings()
    errors, objectives = {}, {}
    for label, more in (("eight", strategy._MORE_HEADINGS_DEG), ("four", ())):
        monkeypatch.setattr(strategy, "_MORE_HEADINGS_DEG", more)
        for seed in range(8):
            fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=seed)
            frames = fs.frames[:1]
            pose = solve_sequence(model.skeleton, camera, cfa, fs, frames).results[0].pose
            main, _ = joint_errors(sk, truth, model.skeleton, SkeletonPose(pose.rotations[None], pose.locations[None]))
            frame = Frame(model.skeleton, settings, "articulated", frame_views(model.skeleton, settings, camera, cfa, fs, frames)[0](
                int(frames[0]), True), int(frames[0]))
            errors.setdefault(label, []).append(main.mean())
            objectives.setdefault(label, []).append(float(frame_problem(frame, pose).objective(pose, camera.focal_px)))
    print(f"frame 1, three-quarter, 8 draws: {np.mean(errors['four']):.1f} mm with four headings, {np.mean(errors['eight']):.1f} "
          f"with eight; objectives {np.round(objectives['four'], 1)} -> {np.round(objectives['eight'], 1)}")
    assert sum(e < f - 1.0 for e, f in zip(objectives["eight"], objectives["four"])) >= 4
    assert np.mean(objectives["eight"]) < np.mean(objectives["four"]) - 3.0
    assert np.mean(errors["eight"]) < 0.85 * np.mean(errors["four"])
