"""vas.solve, vas.flip_bone, vas.clear_solve on a rig filmed through the scene camera."""
import dataclasses
import importlib

import numpy as np
import pytest

from scene_helpers import MODULE, add_feature, add_video_rig, filmed_features, installed, projected_bones, walk_with_a_cut
from scene_helpers import swinging_walk as _walk

FILMED = [1, 2, 3, 6, 7, 8]  # frames 4 and 5 have no features


@pytest.fixture
def filmed(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    truth = filmed_features(bpy, rig, FILMED, _walk)
    return bpy, rig, truth


def _residual_keys(rig):
    keying = installed("keying")
    fcurve = keying.channelbag(rig).fcurves.find(keying.RESIDUAL_PATH)
    return {int(k.co[0]): k.co[1] for k in fcurve.keyframe_points}


def test_solve_keys_filmed_frames_and_leaves_the_others_untouched(filmed):
    bpy, rig, truth = filmed
    result = bpy.ops.vas.solve(frame_start=1, frame_end=8)
    assert result == {"FINISHED"}
    residuals = _residual_keys(rig)
    assert sorted(residuals) == FILMED, "frames 4 and 5 have no features: no keys there"
    bag = installed("keying").channelbag(rig)
    for fcurve in bag.fcurves:
        assert not {4.0, 5.0} & {k.co[0] for k in fcurve.keyframe_points}, fcurve.data_path
    for frame in FILMED:
        projected = projected_bones(bpy, rig, frame)
        # The keyed pose reproduces the features within the solver's residual (plus float32 keys).
        worst = max(np.abs(projected[b] - truth[frame][b]).max() for b in truth[frame])
        assert worst <= max(3 * residuals[frame], 0.05), (frame, worst, residuals[frame])


def test_each_line_keeps_its_residual_for_the_overlay_and_a_disabled_line_none(filmed):
    """The solve carries every feature's number through to its result, so each line's own
    residual reaches the line (and the overlay's label) rather than only the frame's."""
    bpy, rig, truth = filmed
    feature_store, overlay = installed("feature_store"), installed("overlay")
    features = rig.vas.features
    shin = next(i for i, f in enumerate(features) if f.frame == 2 and f.bone == "Shin.L")
    features[shin].enabled = False
    # One line on frame 3 moved 4 px off its joints: its residual stands out from the others'.
    moved = next(i for i, f in enumerate(features) if f.frame == 3 and f.bone == "Thigh.L")
    size = tuple(rig.vas.clip.size)
    features[moved].image = tuple(np.asarray(features[moved].image) + 4.0 / size[0])
    summary = installed("ops_solve").solve(bpy.context, rig, 1, 8)
    assert summary.keyed == FILMED
    assert feature_store.residual(features[shin]) is None
    on_three = {i: feature_store.residual(features[i]) for i, f in enumerate(features) if f.frame == 3}
    assert all(r is not None for r in on_three.values()) and max(on_three, key=on_three.get) == moved, on_three
    label = next(x for x in overlay.feature_labels(rig, 3) if x.index == moved)
    assert label.text == f"Thigh.L {on_three[moved]:.1f} px"
    result = next(r for r in summary.results if r.frame == 2)
    assert shin not in result.feature_index and set(result.feature_index) == {i for i, f in enumerate(features) if f.frame == 2} - {shin}


def test_a_line_pushed_off_makes_its_bone_the_doubted_one_keyed_and_drawn(filmed):
    """A thigh line on frame 3 moved 12 px off its joints, as a lost track leaves it: the frame's doubt
    (keyed as vas_doubt_px beside the residual) stands above the frames away from it and is that
    thigh's, the overlay colours the thigh by it there and the bones with lines on frame 8 green (the
    others grey), and Clear Solve takes the doubt's keys and property with the solve's."""
    bpy, rig, _ = filmed
    keying, overlay = installed("keying"), installed("overlay")
    features = rig.vas.features
    moved = next(i for i, f in enumerate(features) if f.frame == 3 and f.bone == "Thigh.L")
    size = tuple(rig.vas.clip.size)
    features[moved].image = tuple(np.asarray(features[moved].image) + np.array([12.0, 0.0, 12.0, 0.0]) / size[0])
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    fcurve = keying.channelbag(rig).fcurves.find(keying.DOUBT_PATH)
    doubt = {int(k.co[0]): k.co[1] for k in fcurve.keyframe_points}
    assert sorted(doubt) == FILMED
    assert doubt[3] > 2.0 * max(doubt[7], doubt[8]) and doubt[3] > overlay.BAD_RESIDUAL_PX / 3, doubt
    names, doubts = installed("feature_store").bone_doubts(rig, [3])
    by_bone = dict(zip(names, doubts[0]))
    assert max(by_bone, key=by_bone.get) == "Thigh.L" and by_bone["Thigh.L"] == pytest.approx(doubt[3], rel=1e-5), by_bone
    colours = dict(zip([b.name for b in rig.pose.bones], overlay.bone_colours(rig, 3)))
    assert colours["Thigh.L"] == overlay.residual_colour(by_bone["Thigh.L"]) != overlay.residual_colour(0.0)
    seen = {f.bone for f in features if f.frame == 8}
    far = dict(zip([b.name for b in rig.pose.bones], overlay.bone_colours(rig, 8)))
    assert all(far[b] == overlay.residual_colour(0.0) for b in seen), far
    assert all(far[b.name] == overlay.UNSEEN_COLOUR for b in rig.pose.bones if b.name not in seen)
    assert bpy.ops.vas.clear_solve(frame_start=1, frame_end=8) == {"FINISHED"}
    assert keying.DOUBT_PROPERTY not in rig and keying.RESIDUAL_PROPERTY not in rig


def test_solve_reports_the_frames_without_features(filmed):
    bpy, rig, _ = filmed
    ops_solve = installed("ops_solve")
    summary = ops_solve.solve(bpy.context, rig, 1, 8)
    assert summary.no_features == [4, 5] and summary.failed == []
    assert "no features on frames 4-5 (left untouched)" in summary.message()


def test_a_frame_where_the_solve_lost_track_and_found_it_again_is_reported(blender, movie_file):
    """The motion so far no longer fits frame 5 (a cut): the solve finds the body again from the
    lines alone, keys it, and says so, for the animator to check that frame."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    truth = filmed_features(bpy, rig, range(1, 9), walk_with_a_cut)
    # Smooth Motion would smooth across the cut (README: solve either side of a cut on its own);
    # from the last frame the same cut is met between frames 5 and 4: solved from the first only.
    rig.vas.use_smoothing = False
    rig.vas.solve_both_ways = False
    # With the Depth Pull the solve follows this cut without losing track (frame 5 at 1.3 px):
    # the report of a frame found again is what is tested here.
    rig.vas.use_depth_pull = False
    summary = installed("ops_solve").solve(bpy.context, rig, 1, 8)
    assert summary.keyed == list(range(1, 9)) and summary.recovered == [5], [r.message for r in summary.results]
    assert "lost track and found it again on frames 5 (check the pose there)" in summary.message()
    projected = projected_bones(bpy, rig, 5)
    assert max(np.abs(projected[b] - truth[5][b]).max() for b in truth[5]) < 2.0


def test_undo_restores_the_previous_animation(filmed):
    bpy, rig, _ = filmed
    # In background mode Blender pushes no undo step after an operator called from Python; the UI
    # does, for operators with the UNDO flag: push the two steps it would.
    assert "UNDO" in bpy.types.VAS_OT_solve.bl_options
    bpy.ops.ed.undo_push(message="before solve")
    assert bpy.ops.vas.solve(frame_start=1, frame_end=3) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Solve")
    assert bpy.data.objects["Rig"].animation_data is not None
    bpy.ops.ed.undo()
    rig = bpy.data.objects["Rig"]
    assert rig.animation_data is None or rig.animation_data.action is None
    assert len(rig.vas.features) == 5 * len(FILMED), "undo keeps the features"


def test_clear_solve_removes_only_the_range(filmed):
    bpy, rig, _ = filmed
    bpy.ops.vas.solve(frame_start=1, frame_end=8)
    assert bpy.ops.vas.clear_solve(frame_start=1, frame_end=2) == {"FINISHED"}
    assert sorted(_residual_keys(rig)) == [3, 6, 7, 8]


def test_clear_solve_forgets_what_the_solve_left_on_its_frames_only_and_undo_brings_it_back(filmed):
    """Clear Solve on frames 1-3 also forgets the lines' residuals there (the line list and the
    overlay's colours showed the cleared solve's) and the depth decisions whose range reaches into
    them (the Depth Review listed a solve that was gone); frames 6-8 keep theirs, the user's depth
    hint stays, and one undo brings it all back."""
    bpy, rig, _ = filmed
    feature_store, hint_store = installed("feature_store"), installed("hint_store")
    DepthHint = importlib.import_module(f"{MODULE}.solver.depth_hints").DepthHint
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    hint_store.set_hint(rig, DepthHint(2, "Shin.L", True))

    def residual_frames(rig):
        return sorted({f.frame for f in rig.vas.features if feature_store.residual(f) is not None})

    def state(rig):
        return residual_frames(rig), [d.as_dict() for d in hint_store.decisions(rig)], hint_store.hints_of(rig)

    before = state(rig)
    assert before[0] == FILMED and before[1], "the solve left residuals on every filmed frame and listed decisions"
    assert any(d.frame <= 3 for d in hint_store.decisions(rig)), "a decision reaches into frames 1-3"
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.vas.clear_solve(frame_start=1, frame_end=3) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Clear Solve")
    rig = bpy.data.objects["Rig"]
    assert residual_frames(rig) == [6, 7, 8]
    left = hint_store.decisions(rig)
    assert all(d.frame > 3 for d in left)
    assert [d.as_dict() for d in left] == [d for d in before[1] if d["frame"] > 3], "the decisions after 3 are kept as they were"
    assert hint_store.hints_of(rig) == before[2], "the user's hint stays"
    names, doubts = feature_store.bone_doubts(rig, [1])
    assert not np.any(doubts), "no doubt is left on a cleared frame"
    bpy.ops.ed.undo()
    assert state(bpy.data.objects["Rig"]) == before


def test_solve_both_ways_runs_its_second_pass_in_another_process_and_keys_the_same(blender, movie_file, monkeypatch):
    """The installed extension (its package under Blender's ``bl_ext`` names) solves a long range's
    backward pass in a second Python process: the keys are those of both passes solved here."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    frames = range(1, 37)
    filmed_features(bpy, rig, frames, lambda frame: _walk(0.3 * frame))
    assert rig.vas.solve_both_ways and len(frames) >= importlib.import_module(f"{MODULE}.solver.sequence").SECOND_PROCESS_FRAMES
    parallel = importlib.import_module(f"{MODULE}.solver.parallel")
    monkeypatch.setattr(parallel, "_cores", lambda: 2)  # on one core it would not start
    answered = []
    result = parallel.Running.result
    monkeypatch.setattr(parallel.Running, "result", lambda self: answered.append(result(self)) or answered[-1])
    bpy.context.scene.frame_end = 36
    assert bpy.ops.vas.solve(frame_start=1, frame_end=36) == {"FINISHED"}
    assert len(answered) == 1 and len(answered[0].results) == 36, "the backward pass came from the other process, whole"
    elsewhere = _keys(installed("keying").solve_strip(rig).action)
    monkeypatch.setattr(parallel, "_interpreter", lambda: None)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=36) == {"FINISHED"}
    assert len(answered) == 1
    assert _keys(installed("keying").solve_strip(rig).action) == elsewhere


def _hand_key(bpy, rig):
    """The animator's keys on solved bones and frames: Thigh.L on frames 2 and 6, Hips' location on 3."""
    thigh, hips = rig.pose.bones["Thigh.L"], rig.pose.bones["Hips"]
    for frame, w in ((2, 0.7), (6, -0.5)):
        thigh.rotation_quaternion = (np.cos(w / 2), np.sin(w / 2), 0.0, 0.0)
        thigh.keyframe_insert("rotation_quaternion", frame=frame)
    hips.location = (0.0, 0.3, 0.0)
    hips.keyframe_insert("location", frame=3)
    thigh.rotation_quaternion, hips.location = (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    return rig.animation_data.action


def _keys(action, slot=None):
    """{(path, index): co and handles as bytes} of every F-curve of ``action``: equal means bit for bit."""
    out = {}
    for bag in action.layers[0].strips[0].channelbags:
        for fcurve in bag.fcurves:
            points = fcurve.keyframe_points
            values = np.empty(6 * len(points), dtype=np.float32)
            for i, attribute in enumerate(("co", "handle_left", "handle_right")):
                part = np.empty(2 * len(points), dtype=np.float32)
                points.foreach_get(attribute, part)
                values[2 * i * len(points):2 * (i + 1) * len(points)] = part
            out[fcurve.data_path, fcurve.array_index] = values.tobytes()
    return out


def _worst_px(bpy, rig, truth, frame):
    projected = projected_bones(bpy, rig, frame)
    return max(np.abs(projected[b] - truth[frame][b]).max() for b in truth[frame])


def test_a_hand_key_on_a_solved_frame_survives_solve_resolve_and_clear_solve(filmed):
    """The solve keys its own action ("Rig Solve", an NLA strip on top); the animator's action is
    pushed under it unchanged, the solved frames show the solve, and Clear Solve puts it all back."""
    bpy, rig, truth = filmed
    keying = installed("keying")
    mine = _hand_key(bpy, rig)
    before = _keys(mine)
    hand = {}
    for frame, bone, channel in ((2, "Thigh.L", "rotation_quaternion"), (3, "Hips", "location")):
        bpy.context.scene.frame_set(frame)
        hand[frame, bone] = tuple(getattr(rig.pose.bones[bone], channel))
    assert hand[2, "Thigh.L"] != (1.0, 0.0, 0.0, 0.0)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    assert _keys(mine) == before, "the animator's keys are untouched by the solve"
    residuals = _residual_keys(rig)
    for frame in FILMED:
        assert _worst_px(bpy, rig, truth, frame) <= max(3 * residuals[frame], 0.05), frame
    solve_action = keying.solve_strip(rig).action
    solved = _keys(solve_action)

    # Re-solving 1-3 replaces the solve's keys there only: 6-8 keep theirs, and the animator's stay.
    rig.vas.use_smoothing = False
    assert bpy.ops.vas.solve(frame_start=1, frame_end=3) == {"FINISHED"}
    assert _keys(mine) == before
    again = keying.channelbag(rig, create=False)
    for fcurve in again.fcurves:
        co = np.array([k.co for k in fcurve.keyframe_points])
        old = np.frombuffer(solved[fcurve.data_path, fcurve.array_index], dtype=np.float32)[:2 * len(co)].reshape(-1, 2)
        np.testing.assert_array_equal(co[co[:, 0] >= 6], old[old[:, 0] >= 6], err_msg=fcurve.data_path)
    assert _worst_px(bpy, rig, truth, 2) <= max(3 * _residual_keys(rig)[2], 0.05)

    assert bpy.ops.vas.clear_solve() == {"FINISHED"}
    assert rig.animation_data.action == mine and len(rig.animation_data.nla_tracks) == 0
    assert _keys(mine) == before
    # The channels the animator keyed evaluate to the hand keys again (the others keep their last pose, as in Blender).
    for frame, bone, channel in ((2, "Thigh.L", "rotation_quaternion"), (3, "Hips", "location")):
        bpy.context.scene.frame_set(frame)
        assert tuple(getattr(rig.pose.bones[bone], channel)) == hand[frame, bone], (frame, bone)


def test_a_solve_in_nla_tweak_mode_is_refused_before_any_work(filmed):
    """In tweak mode the active action is the strip being edited: the solve says so instead of pushing it down."""
    bpy, rig, _ = filmed
    keying = installed("keying")
    assert bpy.ops.vas.solve(frame_start=1, frame_end=3) == {"FINISHED"}
    anim = rig.animation_data
    strip = keying.solve_strip(rig)
    anim.nla_tracks.active = anim.nla_tracks[-1]
    strip.select = True
    anim.use_tweak_mode = True
    assert anim.use_tweak_mode and anim.action == strip.action
    before = [tuple(k.co) for fc in keying.channelbag(rig, create=False).fcurves for k in fc.keyframe_points]
    with pytest.raises(RuntimeError, match="is in NLA tweak mode: leave it"):
        bpy.ops.vas.solve(frame_start=1, frame_end=8)
    assert len(anim.nla_tracks) == 1 and anim.action == strip.action
    assert [tuple(k.co) for fc in keying.channelbag(rig, create=False).fcurves for k in fc.keyframe_points] == before


def test_clear_solve_on_a_rig_the_solve_never_keyed_touches_nothing(filmed):
    bpy, rig, _ = filmed
    mine = _hand_key(bpy, rig)
    before = _keys(mine)
    assert bpy.ops.vas.clear_solve() == {"CANCELLED"}
    assert _keys(mine) == before and rig.animation_data.action == mine


@pytest.mark.parametrize("fmt", ["bvh", "fbx"])
def test_the_solved_animation_exports_as_blender_evaluates_it(filmed, tmp_path, fmt):
    """BVH export and an FBX bake of the evaluated animation (NLA strips and all actions off) carry
    the solve on its frames and the animator's keys elsewhere: read back, the joints match."""
    bpy, rig, _ = filmed
    _hand_key(bpy, rig)
    # Frames 4 and 5 have no lines: the animator's Thigh.L key on 6 is under the solve, its 2 too.
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 10
    frames = (1, 2, 5, 7, 10)
    expected = {}
    for frame in frames:
        scene.frame_set(frame)
        expected[frame] = {b.name: np.array(rig.matrix_world @ b.head) for b in rig.pose.bones}
    bpy.ops.object.select_all(action='DESELECT')
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    path = tmp_path / f"solved.{fmt}"
    if fmt == "bvh":
        assert bpy.ops.export_anim.bvh(filepath=str(path), frame_start=1, frame_end=10) == {"FINISHED"}
    else:
        assert bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={'ARMATURE'},
                                        bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
                                        add_leaf_bones=False) == {"FINISHED"}
    rig.name = "Solved"
    bpy.ops.object.select_all(action='DESELECT')
    if fmt == "bvh":
        # The exporter writes Blender's axes as they are.
        assert bpy.ops.import_anim.bvh(filepath=str(path), axis_forward="Y", axis_up="Z", update_scene_fps=False,
                                       update_scene_duration=False) == {"FINISHED"}
    else:
        # The exporter starts its take at time 0 for frame 1; the importer adds anim_offset (1 by default).
        assert bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0) == {"FINISHED"}
    back = next(o for o in bpy.context.selected_objects if o.type == 'ARMATURE')
    worst = 0.0
    for frame in frames:
        scene.frame_set(frame)
        for name, head in expected[frame].items():
            worst = max(worst, float(np.abs(np.array(back.matrix_world @ back.pose.bones[name].head) - head).max()))
    assert worst < 1e-3, worst
    moved = max(float(np.abs(expected[2][n] - expected[10][n]).max()) for n in expected[2])
    assert moved > 0.05, "the frames compared differ, so the check can fail"


def test_solve_refuses_without_features_or_camera(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    with pytest.raises(RuntimeError, match="has no feature lines"):
        bpy.ops.vas.solve(frame_start=1, frame_end=3)
    # Lines that are all disabled or weightless are named as such (a file with every weight 0 was
    # "imported", then the solve said there were no lines).
    add_feature(rig, 1, "Hips", (0.4, 0.4, 0.5, 0.6)).weight = 0.0
    add_feature(rig, 2, "Hips", (0.4, 0.4, 0.5, 0.6)).enabled = False
    with pytest.raises(RuntimeError, match="has 2 feature lines, but none is enabled with a weight above 0"):
        bpy.ops.vas.solve(frame_start=1, frame_end=3)
    rig.vas.camera = None
    with pytest.raises(RuntimeError, match="has no camera"):
        bpy.ops.vas.solve(frame_start=1, frame_end=3)
    # Invoked on a long range (the background solve's invoke), the same error is reported.
    with pytest.raises(RuntimeError, match="has no camera"):
        bpy.ops.vas.solve('INVOKE_DEFAULT', frame_start=1, frame_end=20)
    assert rig.animation_data is None


def test_flip_bone_keys_the_mirrored_pose(filmed):
    bpy, rig, truth = filmed
    bpy.ops.vas.solve(frame_start=1, frame_end=3)
    bpy.context.scene.frame_set(2)
    before = np.array(rig.pose.bones["Shin.L"].matrix)
    assert bpy.ops.vas.flip_bone(bone="Shin.L", frame_start=2, frame_end=2) == {"FINISHED"}
    bpy.context.scene.frame_set(2)
    after = np.array(rig.pose.bones["Shin.L"].matrix)
    assert not np.allclose(before[:3, 1], after[:3, 1], atol=1e-3), "the shin points the other way in depth"
    projected = projected_bones(bpy, rig, 2)
    assert np.abs(projected["Shin.L"] - truth[2]["Shin.L"]).max() < 1.0, "and still projects onto its line"


def test_feet_on_floor_reach_the_solver_in_armature_space(filmed):
    bpy, rig, _ = filmed
    ops_solve = installed("ops_solve")
    skel = installed("rig").skeleton(rig)
    assert ops_solve.solve_settings(rig, skel, 1.0).ground is None
    rig.vas.use_ground = True
    # No bone of the chain is named like a foot: the solve says what to do.
    assert "Floor Bones" in _solve_error(bpy)
    rig.vas.ground_bones = "Shin.L, Thigh.L"
    rig.vas.ground_height = 0.3
    rig.location = (0.2, -1.0, 0.5)
    rig.rotation_euler = (0.3, 0.0, 0.7)
    bpy.context.view_layer.update()
    ground = ops_solve.solve_settings(rig, skel, 1.0).ground
    assert ground.bones == ("Shin.L", "Thigh.L")
    normal, offset = ground.plane
    M = np.array(rig.matrix_world)
    # Armature-space points the world puts on the floor (z = 0.3) are on the solver's plane, and up is up.
    for world in ((0.0, 0.0, 0.3), (3.0, -2.0, 0.3)):
        local = np.linalg.solve(M, np.append(world, 1.0))[:3]
        assert abs(np.dot(normal, local) - offset) < 1e-6
    assert np.dot(normal, np.linalg.solve(M[:3, :3], (0.0, 0.0, 1.0))) > 0.0
    rig.vas.ground_bones = "Shin.L, Foot"
    assert "'Foot'" in _solve_error(bpy)


def test_feet_on_floor_is_offered_where_the_camera_looks_down_onto_the_floor(filmed):
    """Off, with bones on the floor (Floor Bones here: the chain has no foot) and a camera above
    the floor looking down onto it, the panel offers Feet on Floor; not with it on, not with no
    bone on the floor, not from a camera looking up or standing under the floor."""
    import mathutils

    bpy, rig, _ = filmed
    ops_solve = installed("ops_solve")
    scene, camera = bpy.context.scene, rig.vas.camera

    def offer(location, pitch_deg):
        camera.location = location
        # Blender cameras look down their -Z: 90 degrees about X looks level along +Y.
        camera.rotation_euler = mathutils.Euler((np.radians(90.0 + pitch_deg), 0.0, 0.0))
        bpy.context.view_layer.update()
        return ops_solve.floor_offer(scene, rig)

    assert offer((0.0, -6.0, 1.5), -5.0) is None, "no bone on the floor"
    rig.vas.ground_bones = "Shin.L"
    assert "Feet on Floor" in offer((0.0, -6.0, 1.5), -5.0)
    assert "Feet on Floor" in offer((0.0, -6.0, 1.5), 0.0), "level: the bottom of the frame still sees the floor"
    assert offer((0.0, -6.0, 1.5), 60.0) is None, "looking up"
    rig.vas.ground_height = 2.0
    assert offer((0.0, -6.0, 1.5), -5.0) is None, "under the floor"
    rig.vas.ground_height = 0.0
    rig.vas.use_ground = True
    assert offer((0.0, -6.0, 1.5), -5.0) is None, "already on"


def _solve_error(bpy):
    ops_solve = installed("ops_solve")
    errors = installed("errors")
    with pytest.raises(errors.UserError) as info:
        ops_solve.prepare(bpy.context, bpy.context.active_object, 1, 2)
    return str(info.value)


def test_restarts_reach_the_solver_and_vas_solve_keys_the_kept_pass(filmed):
    """Restarts (default 1) reaches the solver. These lines fit on every frame, so the first pass
    never loses track and is kept as it is; held to a tracker that calls 0.01 px lost track, the
    same job runs three passes (damping 0.7, 0.6, 0.8) and keeps the one the objective scores
    lowest. vas.solve keys the kept pass."""
    bpy, rig, _ = filmed
    ops_solve = installed("ops_solve")
    assert rig.vas.solve_restarts == 1
    rig.vas.solve_both_ways = False  # the passes of one direction (Solve Both Ways: test_solve_both_ways_...)
    assert ops_solve.run(ops_solve.prepare(bpy.context, rig, 1, 8)).restarts == [(0.7, None)]
    rig.vas.solve_restarts = 3
    job = ops_solve.prepare(bpy.context, rig, 1, 8)
    assert job.restarts == 3
    result = ops_solve.run(job)
    assert result.restarts == [(0.7, None)]
    losing = dataclasses.replace(job, settings=dataclasses.replace(job.settings, recover_factor=0.01))
    passes = ops_solve.run(losing)
    assert [d for d, _ in passes.restarts] == [0.7, 0.6, 0.8]
    kept = min(passes.restarts, key=lambda r: r[1])[0]
    sequence = importlib.import_module(f"{MODULE}.solver.sequence")
    alone = sequence.solve_sequence(job.skeleton, job.camera, job.camera_from_armature, job.features, job.frames, mode=job.mode,
                                    settings=losing.settings, initial=job.initial, smooth=job.smooth, velocity_damping=kept)
    np.testing.assert_array_equal(passes.quaternions, alone.quaternions)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    keyed = _residual_keys(rig)
    assert sorted(keyed) == FILMED
    solved = {int(f): r for f, r in zip(result.frames, result.rms_px) if f in FILMED}
    for frame in FILMED:
        assert keyed[frame] == pytest.approx(solved[frame], rel=1e-6)


def test_smooth_motion_takes_the_jitter_out_of_noisy_lines(blender, movie_file):
    """Lines with 2 px of noise on 12 frames: solved frame by frame the keys jitter; Smooth Motion
    (the default) refines the range together and the keyed joints move far more steadily."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    frames = list(range(1, 13))
    filmed_features(bpy, rig, frames, _walk)
    rng = np.random.default_rng(7)
    size = np.array(tuple(rig.vas.clip.size) * 2, float)
    for item in rig.vas.features:
        item.image = tuple(np.array(tuple(item.image)) + rng.normal(0.0, 2.0, 4) / size)
    assert rig.vas.use_smoothing, "Smooth Motion should be on by default"

    def keyed_joints():
        scene = bpy.context.scene
        joints = []
        for frame in frames:
            scene.frame_set(frame)
            joints.append([tuple(b.tail) for b in rig.pose.bones])
        return np.array(joints)

    def jitter(joints):
        return np.linalg.norm(joints[2:] - 2 * joints[1:-1] + joints[:-2], axis=-1).mean()

    jitters = {}
    for smooth in (False, True):
        rig.vas.use_smoothing = smooth
        assert bpy.ops.vas.solve(frame_start=1, frame_end=12) == {"FINISHED"}
        jitters[smooth] = jitter(keyed_joints())
    print(f"jitter of the keyed joints: {jitters[False]:.4f} frame by frame, {jitters[True]:.4f} smoothed")
    assert jitters[True] < 0.5 * jitters[False], jitters


def test_solve_both_ways_reaches_the_solver_from_a_cold_start_only(filmed):
    """Solve Both Ways (on by default): a range with nothing solved before it is solved from its
    last frame too, and the solve keeps the better; a range after a solved frame runs forward."""
    bpy, rig, _ = filmed
    ops_solve = installed("ops_solve")
    assert rig.vas.solve_both_ways
    job = ops_solve.prepare(bpy.context, rig, 1, 8)
    assert job.both_ways and job.initial is None
    sequence = importlib.import_module(f"{MODULE}.solver.sequence")
    args = (job.skeleton, job.camera, job.camera_from_armature, job.features, job.frames)
    options = dict(mode=job.mode, settings=job.settings, smooth=job.smooth)
    both = ops_solve.run(job)
    np.testing.assert_array_equal(both.quaternions, sequence.solve_sequence(*args, **options, both_ways=True).quaternions)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    warm = ops_solve.prepare(bpy.context, rig, 2, 8)
    assert warm.initial is not None
    np.testing.assert_array_equal(ops_solve.run(warm).quaternions, ops_solve.run(dataclasses.replace(warm, both_ways=False)).quaternions)


def test_depth_pull_reaches_the_solver(filmed):
    """Depth Pull (on by default, the Solve panel's Advanced): the solve's settings carry the
    limbs' pull towards the image plane, and off they do not (``solve --depth-pull``:
    test_commands)."""
    bpy, rig, _ = filmed
    ops_solve = installed("ops_solve")
    settings_mod = importlib.import_module(f"{MODULE}.solver.settings")
    assert rig.vas.use_depth_pull
    on = ops_solve.prepare(bpy.context, rig, 1, 4)
    assert on.settings.plane_sigma == settings_mod.SolveSettings().plane_sigma and np.isfinite(on.settings.plane_sigma)
    rig.vas.use_depth_pull = False
    try:
        off = ops_solve.prepare(bpy.context, rig, 1, 4)
        assert off.settings.plane_sigma == np.inf
        assert not np.array_equal(ops_solve.run(on).quaternions, ops_solve.run(off).quaternions)
    finally:
        rig.vas.use_depth_pull = True
