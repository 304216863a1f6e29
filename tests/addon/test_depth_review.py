"""The Depth Review: the solve's depth decisions kept on the armature, Keep and Flip
(vas.settle_depth_decision), vas.go_to_depth_decision, the solve report and the review command."""
import json
import subprocess
import sys

import numpy as np
import pytest

from scene_helpers import add_video_rig, filmed_features, installed, projected_bones
from scene_helpers import swinging_walk as _walk
from test_depth_hints import _tail_nearer
from test_views import two_views  # noqa: F401  (the fixture)

FRAMES = list(range(1, 9))


@pytest.fixture
def solved(blender, movie_file):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    truth = filmed_features(bpy, rig, FRAMES, _walk)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    return bpy, rig, truth


def _decisions(rig):
    return installed("hint_store").decisions(rig)


def test_a_solve_keeps_its_decisions_most_frames_in_doubt_first_with_the_branch_it_keyed(solved):
    bpy, rig, _ = solved
    listed = _decisions(rig)
    assert listed, "a cold start decides every limb"
    stakes = [d.frames_in_doubt for d in listed]
    assert stakes == sorted(stakes, reverse=True)
    assert {d.bone for d in listed} <= set(rig.data.bones.keys())
    assert {d.bone for d in listed} >= {"Thigh.L", "Shin.L"}
    for d in listed:
        assert 1 <= d.frame <= d.frame_clear <= d.frame_end <= 8
        assert d.taken == ("nearer" if _tail_nearer(bpy, rig, d.bone, d.frame_clear) else "farther"), d
    # A solve of part of the range replaces the decisions it overlaps and keeps the others.
    rig.vas.depth_decisions = json.dumps([{**listed[0].as_dict(), "frame": 20, "frame_end": 30, "frame_clear": 25}])
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    assert sorted((d.frame, d.bone) for d in _decisions(rig)) == sorted([(20, listed[0].bone)] + [(d.frame, d.bone) for d in listed])


def test_go_to_a_decision_goes_to_its_clearest_frame_and_chooses_its_bone(solved):
    bpy, rig, _ = solved
    listed = _decisions(rig)
    index = next(i for i, d in enumerate(listed) if d.bone == "Shin.L")
    assert bpy.ops.vas.go_to_depth_decision(index=index) == {"FINISHED"}
    assert bpy.context.scene.frame_current == listed[index].frame_clear
    assert rig.data.bones.active.name == "Shin.L" and rig.vas.active_bone == "Shin.L"
    with pytest.raises(RuntimeError, match="no depth decision"):
        bpy.ops.vas.go_to_depth_decision(index=len(listed))


@pytest.mark.parametrize("keep", [True, False])
def test_keep_and_flip_store_the_hint_and_resolve_the_decisions_frames_in_one_undo_step(solved, keep):
    bpy, rig, truth = solved
    listed = _decisions(rig)
    index = next(i for i, d in enumerate(listed) if d.bone == "Shin.L")
    decision = listed[index]
    taken = decision.taken == "nearer"
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.vas.settle_depth_decision(index=index, keep=keep) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Keep or Flip Depth")
    rig = bpy.data.objects["Rig"]
    hint_store = installed("hint_store")
    assert [(h.frame, h.bone, h.tail_nearer) for h in hint_store.hints_of(rig)] == [(decision.frame_clear, "Shin.L", taken == keep)]
    assert _tail_nearer(bpy, rig, "Shin.L", decision.frame_clear) == (taken == keep), "the keyed shin is on the chosen branch"
    k = decision.frame_clear
    assert abs(projected_bones(bpy, rig, k)["Shin.L"] - truth[k]["Shin.L"]).max() < 2.0, "and lies on its line"
    settled = [d for d in _decisions(rig) if d.bone == "Shin.L" and d.frame == decision.frame]
    assert [d.taken for d in settled] == ["nearer" if taken == keep else "farther"] and hint_store.is_settled(rig, settled[0])
    assert len(_decisions(rig)) == len(listed), "the re-solve of one decision's frames lists nothing new"
    bpy.ops.ed.undo()
    rig = bpy.data.objects["Rig"]
    assert hint_store.hints_of(rig) == [] and _tail_nearer(bpy, rig, "Shin.L", k) == taken, "one undo takes both back"


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "video_animation_studio", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_the_solve_report_lists_the_decisions_and_review_prints_and_writes_them(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, FRAMES, _walk)
    path, out, report, listing = tmp_path / "scene.blend", tmp_path / "solved.blend", tmp_path / "report.json", tmp_path / "review.json"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    result = _cli("solve", str(path), "--frames", "1-8", "--output", str(out), "--report", str(report), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    decisions = json.loads(report.read_text())["decisions"]
    assert f"solve: {len(decisions)} depth decisions listed" in result.stdout
    assert decisions and set(decisions[0]) == {"bone", "frame", "frame_end", "frame_clear", "taken", "other_cost", "doubt"}
    result = _cli("review", str(out), "--armature", "Rig", "--json", str(listing), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert json.loads(listing.read_text()) == decisions, "the stored list, in the listed order"
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["bone", "frame", "frame_end", "frame_clear", "taken", "other_cost", "doubt"]
    first = decisions[0]
    assert lines[1].split() == [first["bone"], str(first["frame"]), str(first["frame_end"]), str(first["frame_clear"]), first["taken"],
                                f"{first['other_cost']:.2f}", f"{first['doubt']:.2f}"]
    assert f"review: {len(decisions)} depth decisions of armature Rig" in lines[-1]
    later = [d for d in decisions if d["frame_end"] >= 5]
    result = _cli("review", str(out), "--frames", "5-8", cwd=tmp_path)
    assert result.returncode == 0 and f"review: {len(later)} depth decisions" in result.stdout, result.stdout
    result = _cli("review", str(out), "--armature", "Nope", cwd=tmp_path)
    assert result.returncode == 1 and "no armature object 'Nope'" in result.stderr and "Traceback" not in result.stderr


def test_solve_takes_the_hints_from_its_feature_file(blender, movie_file, tmp_path):
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    filmed_features(bpy, rig, FRAMES, _walk)
    path, out, features = tmp_path / "scene.blend", tmp_path / "solved.blend", tmp_path / "features.json"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    taken = _tail_nearer(bpy, rig, "Shin.L", 3)
    bpy.context.scene.frame_set(3)
    bpy.ops.vas.set_depth_hint(bone="Shin.L", tail_nearer=not taken)
    assert bpy.ops.vas.export_features(filepath=str(features)) == {"FINISHED"}
    result = _cli("solve", str(path), "--features", str(features), "--frames", "1-8", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = bpy.data.objects["Rig"]
    assert [(h.frame, h.bone, h.tail_nearer) for h in installed("hint_store").hints_of(rig)] == [(3, "Shin.L", not taken)]
    assert _tail_nearer(bpy, rig, "Shin.L", 3) == (not taken)


def test_a_humanoid_lists_its_limbs_and_a_flip_holds_in_the_rigs_own_bone_frames(blender, movie_file):
    """The walker with other bone rolls: the body model solves in its own frames, the decisions and
    hints name the rig's bones, and a Flip puts the keyed limb on the other branch."""
    from test_body_model import _rolled_walker

    bpy = blender
    rig, truth = _rolled_walker(bpy, movie_file, np.random.default_rng(3).uniform(-np.pi, np.pi, 21))
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    roles = installed("body").rig_body(rig, installed("rig").skeleton(rig)).roles
    role = dict(zip(roles.names, roles.role))
    listed = _decisions(rig)
    assert listed and {role[d.bone] for d in listed} <= set(installed("ops_solve").LIMB_ROLES)
    index = max(range(len(listed)), key=lambda i: (role[listed[i].bone] == "shin", listed[i].frame_end - listed[i].frame))
    decision = listed[index]
    taken = decision.taken == "nearer"
    assert _tail_nearer(bpy, rig, decision.bone, decision.frame_clear) == taken
    assert bpy.ops.vas.settle_depth_decision(index=index, keep=False) == {"FINISHED"}
    assert _tail_nearer(bpy, rig, decision.bone, decision.frame_clear) == (not taken), decision


def test_two_views_list_decisions_and_keep_flip_and_flip_bone_solve_through_both(two_views):
    """A rig filmed by two cameras: its solve lists the limbs' decisions (through both views, the
    second seeing each limb's depth: little doubt); Keep keys nothing, Flip keys the decision's
    frames through both views, and Flip Bone re-solves its range through both."""
    from scene_helpers import swinging_walk

    bpy, rig, side = two_views
    filmed_features(bpy, rig, FRAMES, swinging_walk)
    filmed_features(bpy, rig, FRAMES, swinging_walk, view=1)
    ops_solve = installed("ops_solve")
    names = (bpy.context.scene.camera.name, side.name)
    summary = ops_solve.solve(bpy.context, rig, 1, 8)
    listed = _decisions(rig)
    assert listed and len(listed) == len(summary.decisions) and summary.view_names == names
    assert "Shin.L" in {d.bone for d in listed}
    index = next(i for i, d in enumerate(listed) if d.bone == "Shin.L")
    decision = listed[index]
    hint, kept = ops_solve.settle(bpy.context, rig, index, keep=True)
    assert kept.results == [] and hint.tail_nearer == (decision.taken == "nearer"), "the keys hold the branch already"
    rig = bpy.data.objects["Rig"]
    installed("hint_store").clear_hints(rig)
    hint, flipped = ops_solve.settle(bpy.context, rig, index, keep=False)
    span = list(range(decision.frame, decision.frame_end + 1))
    assert flipped.keyed == span and flipped.view_names == names
    assert set(flipped.view_rms()) == set(names) and max(flipped.view_rms().values()) < 2.0, flipped.view_rms()
    assert [(h.frame, h.bone, h.tail_nearer) for h in installed("hint_store").hints_of(rig)] == [(decision.frame_clear, "Shin.L",
                                                                                                 decision.taken != "nearer")]
    bpy.context.scene.frame_set(3)
    assert bpy.ops.vas.flip_bone(bone="Thigh.L", frame_start=3, frame_end=5) == {"FINISHED"}
    summary = ops_solve.flip(bpy.context, rig, "Thigh.L", 3, 5)
    assert summary.keyed == [3, 4, 5] and set(summary.view_rms()) == set(names) and max(summary.view_rms().values()) < 2.0


def test_a_moving_camera_lists_its_decisions_and_flips(blender, movie_file):
    """The camera moves and turns over the shot (read on every frame): the decisions are listed
    through it, and a Flip puts the keyed shin on the other branch there."""
    bpy = blender
    rig = add_video_rig(bpy, movie_file)
    camera = rig.vas.camera
    start, turn = tuple(camera.location), tuple(camera.rotation_euler)
    for frame, location, rotation in ((1, start, turn), (8, (start[0] - 0.6, start[1] + 0.8, start[2]), (turn[0], turn[1], turn[2] + 0.15))):
        camera.location, camera.rotation_euler = location, rotation
        camera.keyframe_insert("location", frame=frame)
        camera.keyframe_insert("rotation_euler", frame=frame)
    filmed_features(bpy, rig, FRAMES, _walk, moving=True)
    assert bpy.ops.vas.solve(frame_start=1, frame_end=8) == {"FINISHED"}
    listed = _decisions(rig)
    assert listed and "Shin.L" in {d.bone for d in listed}
    index = max((i for i, d in enumerate(listed) if d.bone == "Shin.L"), key=lambda i: listed[i].frame_end - listed[i].frame)
    decision = listed[index]
    taken = decision.taken == "nearer"
    assert _tail_nearer(bpy, rig, "Shin.L", decision.frame_clear) == taken
    assert bpy.ops.vas.settle_depth_decision(index=index, keep=False) == {"FINISHED"}
    assert _tail_nearer(bpy, rig, "Shin.L", decision.frame_clear) == (not taken), decision
