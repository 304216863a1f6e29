"""The body model in Blender: recognised from the rig alone, solved in its anatomical frames, keyed
back in the rig's own bone frames, shown in the Solve panel and switchable (Body Model, --body-model)."""
import json

import numpy as np
import pytest

from scene_helpers import MODULE, add_rig, add_video_rig, filmed_features, installed, projected_bones

FRAMES = range(1, 9)


def _walker_bones(rolls):
    """The sample walker's bones for ``add_rig``, with each bone's roll (radians)."""
    import importlib

    humanoid = importlib.import_module(f"{MODULE}.sample_rigs.humanoid")
    names, parents, heads, tails, _ = humanoid.rest_arrays()
    return [(n, tuple(h), tuple(t), names[p] if p >= 0 else None, r) for n, p, h, t, r in zip(names, parents, heads, tails, rolls)]


def _rolled_walker(bpy, movie_file, rolls):
    """The walker as a rig whose maker chose other bone rolls, filmed walking: returns (rig, truth lines)."""
    import importlib

    walk = importlib.import_module(f"{MODULE}.sample_rigs.walk").walk_cycle(len(FRAMES) + 1)
    geometry = importlib.import_module(f"{MODULE}.solver.geometry")
    bones = _walker_bones(rolls)
    rig = add_video_rig(bpy, movie_file, [b[:4] for b in bones])
    bpy.ops.object.mode_set(mode='EDIT')
    for name, *_, roll in bones:
        rig.data.edit_bones[name].roll = roll
    bpy.ops.object.mode_set(mode='OBJECT')
    # The walk's rotations are in the walker's own frames: the same motion in this rig's (rig = walker @ Q).
    own = installed("rig").skeleton(rig).rest_matrices[:, :3, :3]
    walker_frames = importlib.import_module(f"{MODULE}.sample_rigs.humanoid").rest_matrices()[:, :3, :3]
    Q = np.swapaxes(walker_frames, -1, -2) @ own
    local = np.swapaxes(Q, -1, -2)[None] @ walk.rotations @ Q[None]
    motion = {f: {n: tuple(geometry.vector_from_rotation(local[k, i])) for i, n in enumerate(walk.names)}
              for k, f in enumerate(FRAMES)}
    truth = filmed_features(bpy, rig, FRAMES, lambda frame: motion[frame])
    return rig, truth


def test_a_rolled_humanoid_is_recognised_solved_in_its_anatomy_and_keyed_in_its_own_frames(blender, movie_file):
    bpy = blender
    rolls = np.random.default_rng(7).uniform(-np.pi, np.pi, 21)
    rig, truth = _rolled_walker(bpy, movie_file, rolls)
    body = installed("body")
    summary = body.summary_of(rig)
    assert summary.startswith("Humanoid") and "21 of 21" in summary, summary
    job = installed("ops_solve").prepare(bpy.context, rig, 1, 8)
    assert job.body.model is not None and job.skeleton is job.body.model.skeleton
    # The solver's frames are the body model's, not the rig's rolls.
    assert not np.allclose(job.skeleton.rest_matrices, installed("rig").skeleton(rig).rest_matrices)
    result = installed("ops_solve").solve(bpy.context, rig, 1, 8)
    assert result.keyed == list(FRAMES) and result.body == summary, result.message()
    # The keys, read back by Blender in the rig's own bone frames, put every joint on its line.
    for frame in FRAMES:
        projected = projected_bones(bpy, rig, frame)
        worst = max(np.abs(projected[b] - truth[frame][b]).max() for b in truth[frame])
        assert worst < 3.0, (frame, worst)


def test_a_rig_that_is_not_a_humanoid_solves_as_with_the_body_model_off(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)  # a five-bone chain with one leg
    filmed_features(bpy, rig, FRAMES, lambda frame: {"Hips": (0.0, 0.0, 0.2 + 0.1 * frame), "Shin.L": (-0.3, 0.0, 0.0)})
    summary = installed("body").summary_of(rig)
    assert summary.startswith("Not a humanoid") and "body model is off" in summary, summary
    ops_solve = installed("ops_solve")
    auto = ops_solve.solve(bpy.context, rig, 1, 8)
    rig.vas.body_model = 'OFF'
    assert installed("body").summary_of(rig).startswith("Body model: off")
    off = ops_solve.solve(bpy.context, rig, 1, 8)
    for a, b in zip(auto.results, off.results):
        np.testing.assert_array_equal(a.pose.rotations, b.pose.rotations)


def test_the_users_limits_win_over_the_body_models(blender, movie_file):
    bpy = blender
    rig = add_rig(bpy, [b[:4] for b in _walker_bones(np.zeros(21))])
    knee = rig.pose.bones["Shin.L"]
    knee.use_ik_limit_x, knee.ik_min_x, knee.ik_max_x = True, -0.1, 1.5
    knee.lock_ik_y = knee.lock_ik_z = True
    skeleton = installed("rig").skeleton(rig)
    model = installed("body").rig_body(rig, skeleton).model
    i = skeleton.index["Shin.L"]
    np.testing.assert_allclose([model.skeleton.limits[0][i], model.skeleton.limits[1][i]], [[-0.1, 0.0, 0.0], [1.5, 0.0, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(model.skeleton.rest_matrices[i], skeleton.rest_matrices[i])


def test_the_command_line_switches_the_body_model_and_reports_it(blender, movie_file, tmp_path):
    import subprocess
    import sys

    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, [1, 2, 3], lambda frame: {"Hips": (0.0, 0.0, 0.1 * frame)})
    path, out, report = tmp_path / "scene.blend", tmp_path / "out.blend", tmp_path / "report.json"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    run = subprocess.run([sys.executable, "-m", "video_animation_studio", "solve", str(path), "--armature", "Rig", "--camera", "Camera",
                          "--frames", "1-3", "--body-model", "off", "--output", str(out), "--report", str(report)],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "solve: Body model: off" in run.stdout
    assert json.loads(report.read_text())["body_model"].startswith("Body model: off")
    bad = subprocess.run([sys.executable, "-m", "video_animation_studio", "solve", str(path), "--armature", "Rig", "--camera", "Camera",
                          "--frames", "1-3", "--body-model", "maybe", "--output", str(out)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--body-model" in bad.stderr


@pytest.fixture(scope="module")
def hd_movie(tmp_path_factory):
    from bvh_scenes import write_movie

    return write_movie(tmp_path_factory.mktemp("bvh_video") / "walk_1080p.mp4", 24)


def test_the_cmu_walk_through_blenders_importer_solves_from_rest_with_its_anatomy(blender, hd_movie):
    """A user's rig: the BVH through Blender's own importer, a rest-pose copy as the actor, joint
    lines on 24 frames: recognised by its names, and solved from rest with the body model closer
    to the capture than with the rig's own (no) limits; nothing taken from the capture."""
    import os

    from bvh_scenes import bvh_scene, keyed_error_mm
    from skeleton_scenes import WALK_BVH

    if not os.path.exists(WALK_BVH):
        pytest.skip("the CMU walk is not in ../shared/data")
    bpy = blender
    scene = bvh_scene(bpy, hd_movie, frames=24, noise_px=1.0, seed=2)
    actor = scene.actor
    summary = installed("body").summary_of(actor)
    assert summary.startswith("Humanoid (CMU BVH names): 27 of 31 bones mapped"), summary
    ops_solve = installed("ops_solve")
    errors = {}
    for setting in ('OFF', 'AUTO'):
        actor.animation_data_clear()
        actor.vas.body_model = setting
        summary = ops_solve.solve(bpy.context, actor, 1, 24)
        assert summary.keyed == list(range(1, 25)), summary.message()
        errors[setting] = keyed_error_mm(bpy, scene)
    print(f"\nCMU walk, 24 frames from rest, mean joint error: body model off {errors['OFF']:.1f} mm, on {errors['AUTO']:.1f} mm")
    # Measured 54.5 mm off, 40.6 mm on (Blender 5.2 and 4.5 alike, seed 2); before the Depth Pull
    # 661.3 and 72.7 mm: the pull alone keeps the rig without its anatomy near the body's depth.
    assert errors['AUTO'] < 0.85 * errors['OFF'] and errors['AUTO'] < 60.0, errors


def _keyed_slides(bpy, rig, frames, window):
    """The stiller foot's slide (mm a frame) on each of ``frames``, from the feet's bone ends Blender
    puts in the world on each keyed frame: the check on what the solve stores."""
    ends = {}
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        world = np.array(rig.matrix_world)
        ends[frame] = {side: np.array([(world @ np.array([*getattr(rig.pose.bones[f"{part}.{side}"], end), 1.0]))[:3]
                                       for part in ("Foot", "Toe") for end in ("head", "tail")]) for side in "LR"}
    moves = [min(np.linalg.norm(ends[k][s] - ends[j][s], axis=-1).mean() for s in "LR") * 1000.0 / (k - j)
             for j, k in zip(frames[:-1], frames[1:])]
    moves = [moves[0]] + moves
    return [float(np.mean([m for f, m in zip(frames, moves) if abs(f - k) <= window])) for k in frames]


def test_the_solve_weighs_the_legs_doubt_by_the_stiller_foots_slide(blender, movie_file, tmp_path):
    """A humanoid whose legs swing faster and faster (both feet move, 2-20 mm a frame): the solve
    stores each frame's feet, and the slide read back is the one measured here again from the keyed
    pose as Blender evaluates it, after the whole range, a re-solve of part of it and a lone frame's
    solve; the legs' doubt (overlay and keyed curve) is their residual's times 1 + slide / 5 mm (the
    slide up to 20 mm), the other bones' the residual's; a solve with the body model off leaves its
    frames unweighed and the leg list as it was; one undo takes a re-solve's feet back, and the
    .blend keeps them."""
    import importlib

    bpy = blender
    rig = add_video_rig(bpy, movie_file, [b[:4] for b in _walker_bones(np.zeros(21))])
    swing = {f: {"Thigh.L": (0.0015 * f * f, 0.0, 0.0), "Thigh.R": (-0.0015 * f * f, 0.0, 0.0), "Shin.L": (-0.2, 0.0, 0.0),
                 "Shin.R": (-0.2, 0.0, 0.0)} for f in FRAMES}
    filmed_features(bpy, rig, FRAMES, lambda frame: swing[frame])
    feature_store, keying, ops_solve = installed("feature_store"), installed("keying"), installed("ops_solve")
    window = importlib.import_module(f"{MODULE}.solver.doubt").WINDOW
    doubt = importlib.import_module(f"{MODULE}.solver.doubt")
    frames = list(FRAMES)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    slides, legs = feature_store.stance_slides(rig)
    assert sorted(slides) == frames
    assert sorted(legs) == sorted(f"{part}.{side}" for part in ("Thigh", "Shin", "Foot", "Toe") for side in "LR")
    expected = _keyed_slides(bpy, rig, frames, window)
    print("slides (mm a frame):", np.round([slides[k] for k in frames], 2))
    np.testing.assert_allclose([slides[k] for k in frames], expected, rtol=1e-3, atol=0.02)
    factor = 1.0 + np.minimum(expected, doubt.SLIDE_CAP_MM)[:, None] / doubt.SLIDE_MM
    assert np.ptp(factor) > 1.0, "the slides differ from frame to frame, under the cap"
    names, weighed = feature_store.bone_doubts(rig, frames)
    stored = rig.vas.foot_ends
    rig.vas.foot_ends = "{}"
    _, plain = feature_store.bone_doubts(rig, frames)
    rig.vas.foot_ends = "not json"
    assert feature_store.stance_slides(rig) == ({}, []), "a value edited by hand weighs nothing"
    rig.vas.foot_ends = stored
    leg = np.isin(names, legs)
    np.testing.assert_allclose(weighed[:, leg], plain[:, leg] * factor, rtol=1e-3)
    np.testing.assert_array_equal(weighed[:, ~leg], plain[:, ~leg])
    fcurve = keying.channelbag(rig).fcurves.find(keying.DOUBT_PATH)
    np.testing.assert_allclose([fcurve.evaluate(k) for k in frames], weighed.max(axis=1), rtol=1e-5)
    # Part of the range re-solved, then one frame alone: the neighbours' slides follow the keys.
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.vas.solve(frame_start=5, frame_end=8) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Solve 5-8")
    rig = bpy.data.objects["Rig"]
    again, _ = feature_store.stance_slides(rig)
    assert [again[k] for k in (1, 2)] == [slides[k] for k in (1, 2)], "frames the re-solve cannot reach keep their slides"
    np.testing.assert_allclose([again[k] for k in frames], _keyed_slides(bpy, rig, frames, window), rtol=1e-3, atol=0.02)
    bpy.ops.ed.undo()
    rig = bpy.data.objects["Rig"]
    assert feature_store.stance_slides(rig) == (slides, legs), "undo takes the re-solve's feet back"
    assert ops_solve.solve(bpy.context, rig, 6, 6).keyed == [6]
    np.testing.assert_allclose([feature_store.stance_slides(rig)[0][k] for k in frames], _keyed_slides(bpy, rig, frames, window),
                               rtol=1e-3, atol=0.02)
    rig.vas.body_model = 'OFF'
    assert ops_solve.solve(bpy.context, rig, 7, 8).keyed == [7, 8]
    off, off_legs = feature_store.stance_slides(rig)
    assert sorted(off) == frames[:6] and off_legs == legs, "frames solved without the body model hold no feet"
    names, weighed = feature_store.bone_doubts(rig, [7, 8])
    rig.vas.foot_ends = "{}"
    np.testing.assert_array_equal(weighed, feature_store.bone_doubts(rig, [7, 8])[1])
    path = tmp_path / "feet.blend"
    rig.vas.foot_ends = stored
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert installed("feature_store").stance_slides(bpy.data.objects["Rig"]) == (slides, legs), "saved with the .blend"


def test_clear_solve_forgets_the_feet_on_its_frames(blender, movie_file):
    """The feet a solve stored weigh the legs' doubt; Clear Solve on frames 1-3 forgets them there
    (the slides of the cleared frames came from a pose that is gone), the other frames keep theirs."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file, [b[:4] for b in _walker_bones(np.zeros(21))])
    filmed_features(bpy, rig, FRAMES, lambda frame: {"Thigh.L": (0.02 * frame, 0.0, 0.0), "Thigh.R": (-0.02 * frame, 0.0, 0.0)})
    feature_store = installed("feature_store")
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    assert feature_store.stored_feet_frames(rig) == list(FRAMES)
    _, legs = feature_store.stance_slides(rig)
    assert bpy.ops.vas.clear_solve(frame_start=1, frame_end=3) == {"FINISHED"}
    assert feature_store.stored_feet_frames(rig) == [f for f in FRAMES if f > 3]
    slides, kept_legs = feature_store.stance_slides(rig)
    assert sorted(slides) == [f for f in FRAMES if f > 3] and kept_legs == legs


def test_the_feet_of_an_armature_that_travels_are_measured_in_the_world(blender, movie_file):
    """The same swinging legs on an armature object keyed to travel 30 mm a frame: the slides the
    solve stores are the world's (the feet move with the object), as Blender evaluates the keys."""
    import importlib

    bpy = blender
    rig = add_video_rig(bpy, movie_file, [b[:4] for b in _walker_bones(np.zeros(21))])
    for frame in FRAMES:
        rig.location = (0.03 * frame, 0.0, 0.0)
        rig.keyframe_insert("location", frame=frame)
    swing = {f: {"Thigh.L": (0.0015 * f * f, 0.0, 0.0), "Thigh.R": (-0.0015 * f * f, 0.0, 0.0)} for f in FRAMES}
    filmed_features(bpy, rig, FRAMES, lambda frame: swing[frame], moving=True)
    window = importlib.import_module(f"{MODULE}.solver.doubt").WINDOW
    assert installed("ops_solve").solve(bpy.context, rig, 1, 8).keyed == list(FRAMES)
    slides, _ = installed("feature_store").stance_slides(rig)
    expected = _keyed_slides(bpy, rig, list(FRAMES), window)
    print("slides (mm a frame):", np.round([slides[k] for k in FRAMES], 2))
    assert min(expected) > 20.0, "the travel shows in the world's slides"
    np.testing.assert_allclose([slides[k] for k in FRAMES], expected, rtol=1e-3, atol=0.02)
