"""Depth hints on the armature (vas.set_depth_hint, vas.remove_depth_hint, vas.clear_depth_hints),
kept by the solve, drawn in the overlay; the Depth Review's decisions, Keep and Flip."""
import numpy as np
import pytest

from scene_helpers import add_video_rig, filmed_features, installed, projected_bones
from scene_helpers import swinging_walk as _walk

FRAMES = [1, 2, 3, 4, 5, 6]


@pytest.fixture
def filmed(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    truth = filmed_features(bpy, rig, FRAMES, _walk)
    return bpy, rig, truth


def _stored(rig):
    return [(h.frame, h.bone, h.tail_nearer) for h in installed("hint_store").hints_of(rig)]


def _tail_nearer(bpy, rig, bone, frame):
    """True when the posed bone's tail is nearer the rig's camera than its head on ``frame``."""
    bpy.context.scene.frame_set(frame)
    to_camera = np.linalg.inv(np.array(rig.vas.camera.matrix_world))
    world = np.array(rig.matrix_world)
    pb = rig.pose.bones[bone]
    depth = [-(to_camera @ world @ np.array([*p, 1.0]))[2] for p in (pb.head, pb.tail)]
    return bool(depth[1] < depth[0])


def test_hints_are_set_replaced_removed_cleared_and_undone(filmed):
    bpy, rig, _ = filmed
    bpy.context.scene.frame_set(3)
    assert bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=True) == {"FINISHED"}
    assert bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=False) == {"FINISHED"}
    rig.vas.active_bone = "Thigh.L"
    assert bpy.ops.vas.set_depth_hint(tail_nearer=True) == {"FINISHED"}
    assert _stored(rig) == [(3, "Shin.L", False), (3, "Thigh.L", True)], "one hint per frame and bone, the chosen bone by default"
    with pytest.raises(RuntimeError, match="has no bone 'Nope'"):
        bpy.ops.vas.set_depth_hint(bone="Nope")
    assert bpy.ops.vas.remove_depth_hint(bone="Shin.L", frame=3) == {"FINISHED"}
    assert bpy.ops.vas.remove_depth_hint(bone="Shin.L", frame=3) == {"CANCELLED"}
    assert _stored(rig) == [(3, "Thigh.L", True)]
    for name in ("VAS_OT_set_depth_hint", "VAS_OT_remove_depth_hint", "VAS_OT_clear_depth_hints", "VAS_OT_settle_depth_decision"):
        assert "UNDO" in getattr(bpy.types, name).bl_options, name
    bpy.ops.ed.undo_push(message="before clear")
    assert bpy.ops.vas.clear_depth_hints() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Clear Depth Hints")
    assert _stored(bpy.data.objects["Rig"]) == []
    bpy.ops.ed.undo()
    assert _stored(bpy.data.objects["Rig"]) == [(3, "Thigh.L", True)], "undo brings the hint back"


def test_hints_survive_save_and_reload(filmed, tmp_path):
    bpy, rig, _ = filmed
    bpy.context.scene.frame_set(2)
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=False)
    bpy.context.scene.frame_set(5)
    bpy.ops.vas.set_depth_hint(bone="Thigh.L", tail_nearer=True)
    path = tmp_path / "hinted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(app_template="")
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert _stored(bpy.data.objects["Rig"]) == [(2, "Shin.L", False), (5, "Thigh.L", True)]


def test_the_overlay_marks_each_hint_at_its_bones_tail(filmed):
    bpy, rig, _ = filmed
    overlay, coords = installed("overlay"), installed("coords")
    bpy.context.scene.frame_set(4)
    assert overlay.hint_markers(bpy.context, rig) == []
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=False)
    markers = overlay.hint_markers(bpy.context, rig)
    tail = coords.pixels_to_normalised(projected_bones(bpy, rig, 4)["Shin.L"][1], rig.vas.clip.size)
    assert [m.text for m in markers] == ["F"]
    np.testing.assert_allclose(markers[0].image, tail, atol=1e-6)
    bpy.context.scene.frame_set(5)
    assert overlay.hint_markers(bpy.context, rig) == [], "a hint shows on its own frame only"


def test_the_ghost_is_the_limb_on_its_other_branch_over_the_same_image(filmed):
    bpy, rig, _ = filmed
    overlay, coords = installed("overlay"), installed("coords")
    assert bpy.ops.vas.solve(frame_start=1, frame_end=3) == {"FINISHED"}
    bpy.context.scene.frame_set(2)
    heads, tails = overlay.ghost_limb(bpy.context, rig, "Thigh.L")
    assert heads.shape == tails.shape == (2, 3), "the thigh and the shin below it"
    thigh, shin = rig.pose.bones["Thigh.L"], rig.pose.bones["Shin.L"]
    np.testing.assert_allclose(heads[0], thigh.head, atol=1e-5)
    camera = coords.solver_camera(rig.vas.camera.data, bpy.context.scene.render, tuple(rig.vas.clip.size))
    pose, scale = coords.camera_from_armature(rig.vas.camera, rig)
    # The other branch: the knee's second place on its viewing ray at the thigh's length from the hip.
    # 1.8 cm on this frame (the Depth Pull leaves the thigh leaning little; 2-3 cm without it).
    assert np.linalg.norm(tails[0] - np.array(thigh.tail)) > 0.01, "the knee moves in depth"
    assert abs(np.linalg.norm(tails[0] - heads[0]) - thigh.length) < 1e-4
    for ghost, bone in ((tails[0], thigh), (tails[1], shin)):
        seen = coords.project(camera, pose, scale, np.array([ghost, tuple(bone.tail)]))
        assert np.abs(seen[0] - seen[1]).max() < 0.5, "on the same image point"


def test_the_solve_keeps_a_hint_against_the_branch_it_took_and_a_resolve_keeps_it(filmed):
    bpy, rig, truth = filmed
    assert bpy.ops.vas.solve(frame_start=1, frame_end=6) == {"FINISHED"}
    taken = _tail_nearer(bpy, rig, "Shin.L", 3)
    bpy.context.scene.frame_set(3)
    assert bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=not taken) == {"FINISHED"}
    for _ in range(2):  # the hinted solve, and a re-solve
        assert bpy.ops.vas.solve(frame_start=1, frame_end=6) == {"FINISHED"}
        assert _tail_nearer(bpy, rig, "Shin.L", 3) == (not taken), "the keyed shin is on the hinted side"
        projected = projected_bones(bpy, rig, 3)
        assert np.abs(projected["Shin.L"] - truth[3]["Shin.L"]).max() < 2.0, "and still lies on its line"


def test_a_flip_keeps_the_hints_of_the_frames_it_resolves(filmed):
    bpy, rig, _ = filmed
    assert bpy.ops.vas.solve(frame_start=1, frame_end=6) == {"FINISHED"}
    taken = _tail_nearer(bpy, rig, "Shin.L", 4)
    bpy.context.scene.frame_set(4)
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=taken)
    bpy.context.scene.frame_set(2)
    assert bpy.ops.vas.flip_bone(bone="Thigh.L", frame_start=2, frame_end=6) == {"FINISHED"}
    assert _tail_nearer(bpy, rig, "Shin.L", 4) == taken
