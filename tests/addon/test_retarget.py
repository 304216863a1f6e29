"""Retarget to Character (``vas.retarget``, ``retarget`` on the command line) and the README's export
commands, through the installed extension: the sample walker's motion onto a second walker with
Mixamo's bone names, other proportions and other bone rolls."""
import importlib
import subprocess
import sys

import numpy as np
import pytest

from scene_helpers import MODULE, add_rig, installed

FRAMES = 24
# Bone length factors of the character, by the start of the walker's bone names.
PROPORTIONS = {"Thigh": 1.2, "Shin": 1.25, "UpperArm": 0.9, "LowerArm": 0.85, "Spine": 1.1, "Chest": 0.9, "Hips": 1.1}


def _factor(name):
    return next((k for start, k in PROPORTIONS.items() if name.startswith(start)), 1.0)


def _sample_rigs(name):
    return importlib.import_module(f"{MODULE}.sample_rigs.{name}")


def _walking_actor(bpy):
    sample_rig, walk_cycle = installed("sample_rig"), _sample_rigs("walk").walk_cycle
    actor = sample_rig.build_walker(bpy.context, "Actor")
    sample_rig.key_walk(actor, walk_cycle(FRAMES, 24.0))
    return actor


def _mixamo_character(bpy, location=(2.0, 0.5, 0.0), seed=3):
    """A sample walker at ``location`` with Mixamo's names, its bones scaled by ``PROPORTIONS`` (the
    joints moved to keep the chains joined) and each bone rolled by up to 1 rad."""
    maps = _sample_rigs("maps")
    character = installed("sample_rig").build_walker(bpy.context, "Character", location)
    bpy.context.view_layer.objects.active = character
    bpy.ops.object.mode_set(mode='EDIT')
    bones = character.data.edit_bones
    old = {b.name: (b.head.copy(), b.tail.copy()) for b in bones}
    new = {}
    for bone in bones:  # parents come first
        head, tail = old[bone.name]
        if bone.parent is None:
            moved = head * _factor(bone.name)
        else:
            parent = bone.parent.name
            moved = new[parent][0] + (head - old[parent][0]) * _factor(parent)
        new[bone.name] = (moved, moved + (tail - head) * _factor(bone.name))
    rng = np.random.default_rng(seed)
    for bone in bones:
        roll = bone.roll
        bone.head, bone.tail = new[bone.name]
        bone.roll = roll + float(rng.uniform(-1.0, 1.0))
    bpy.ops.object.mode_set(mode='OBJECT')
    mixamo = maps.load_map("mixamo")
    for bone in character.data.bones:
        bone.name = mixamo.translate(bone.name)
    return character


def _world(obj, matrix):
    return np.array(obj.matrix_world @ matrix)


def _axes(obj, name):
    """(3, 3) world axes (columns) of the pose bone ``name``."""
    m = _world(obj, obj.pose.bones[name].matrix)[:3, :3]
    return m / np.linalg.norm(m, axis=0)


def _rest_axes(obj, name):
    m = _world(obj, obj.data.bones[name].matrix_local)[:3, :3]
    return m / np.linalg.norm(m, axis=0)


def _angle(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _follow_errors(bpy, actor, character, pairs, frames):
    """(worst angle between paired bones' directions, worst angle between the character bone's X
    axis and the actor's turned by the rest difference), degrees, over ``frames``."""
    direction = roll = 0.0
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        for target, source in pairs:
            got, want = _axes(character, target), _axes(actor, source)
            direction = max(direction, _angle(got[:, 1], want[:, 1]))
            rest = _rest_axes(actor, source).T @ _rest_axes(character, target)
            roll = max(roll, _angle(got[:, 0], (want @ rest)[:, 0]))
    return direction, roll


def _select(bpy, active, *others):
    bpy.ops.object.select_all(action='DESELECT')
    for obj in (active, *others):
        obj.select_set(True)
    bpy.context.view_layer.objects.active = active


def _hip_height(obj, pelvis):
    lowest = min(float(_world(obj, end)[2]) for b in obj.data.bones for end in (b.head_local, b.tail_local))
    return float(_world(obj, obj.data.bones[pelvis].head_local)[2]) - lowest


@pytest.fixture
def rigs(blender):
    bpy = blender
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    actor, character = _walking_actor(bpy), _mixamo_character(bpy)
    _select(bpy, actor, character)
    return bpy, actor, character


def test_the_character_follows_every_joint_direction_of_the_actor_on_every_frame(rigs):
    bpy, actor, character = rigs
    frames = range(1, FRAMES + 1)
    pairs = installed("retarget").pair(actor, character).pairs
    assert len(pairs) == 21 and ("mixamorig:LeftUpLeg", "Thigh.L") in pairs and ("mixamorig:Spine2", "Chest") in pairs
    before, _ = _follow_errors(bpy, actor, character, pairs, frames)
    assert before > 20.0, "the walk moves the actor away from the character's rest: the check can fail"
    assert bpy.ops.vas.retarget() == {'FINISHED'}
    direction, roll = _follow_errors(bpy, actor, character, pairs, frames)
    # Measured 0.03 deg (both lines): single precision.
    assert direction < 0.5 and roll < 0.5, (direction, roll)
    anim = character.animation_data
    assert anim.action.name == "Character Retarget" and tuple(anim.action.frame_range) == (1.0, FRAMES)
    assert not any(pb.constraints for pb in character.pose.bones), "the retarget's constraints are removed"
    # The hips travel as far as the character's longer legs carry them: scaled by the hip heights.
    ratio = _hip_height(character, "mixamorig:Hips") / _hip_height(actor, "Hips")
    assert 1.15 < ratio < 1.3, ratio
    rest_actor = _world(actor, actor.data.bones["Hips"].head_local)
    rest_character = _world(character, character.data.bones["mixamorig:Hips"].head_local)
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        hips = _world(actor, actor.pose.bones["Hips"].head)
        got = _world(character, character.pose.bones["mixamorig:Hips"].head)
        assert np.abs(got - (rest_character + ratio * (hips - rest_actor))).max() < 1e-3, frame


def test_the_solve_on_top_of_the_actors_action_is_what_the_character_takes(rigs):
    """The solved actor: its solve strip over frames 5-16 (the walk from frame 9 on, so it differs
    from the action under it) is the default range and the motion followed."""
    bpy, actor, character = rigs
    keying = installed("keying")
    later = _sample_rigs("walk").walk_cycle(FRAMES, 24.0)
    solved = np.arange(5, 17)
    keying.key_pose(actor, solved, later.names, later.rotations[solved + 3], np.zeros(later.rotations.shape[:2] + (3,))[solved],
                    location_bones=())
    assert keying.solve_strip(actor) is not None
    assert installed("retarget").animated_range(actor, bpy.context.scene) == (5, 16)
    assert bpy.ops.vas.retarget() == {'FINISHED'}
    assert tuple(character.animation_data.action.frame_range) == (5.0, 16.0)
    pairs = installed("retarget").pair(actor, character).pairs
    direction, roll = _follow_errors(bpy, actor, character, pairs, solved)
    assert direction < 0.5 and roll < 0.5, (direction, roll)


def test_the_characters_own_action_goes_under_the_retarget_and_undo_takes_it_all_back(rigs):
    bpy, actor, character = rigs
    own = bpy.data.actions.new("Own")
    character.animation_data_create().action = own
    # In background mode Blender pushes no undo step after an operator called from Python; the UI does.
    bpy.ops.ed.undo_push(message="before retarget")
    assert bpy.ops.vas.retarget(target="Character", frame_start=3, frame_end=9) == {'FINISHED'}
    anim = character.animation_data
    assert anim.action.name == "Character Retarget" and tuple(anim.action.frame_range) == (3.0, 9.0)
    assert [(t.name, [s.action for s in t.strips]) for t in anim.nla_tracks] == [("Before Retarget", [own])]
    bpy.ops.ed.undo_push(message="Retarget to Character")
    bpy.ops.ed.undo()
    character = bpy.data.objects["Character"]
    assert character.animation_data.action.name == "Own" and not character.animation_data.nla_tracks
    assert "Character Retarget" not in bpy.data.actions
    assert not any(pb.constraints for pb in character.pose.bones)


def test_a_target_that_is_not_a_humanoid_is_refused_and_left_as_it_was(rigs):
    bpy, actor, _ = rigs
    rig = add_rig(bpy)
    _select(bpy, actor, rig)
    with pytest.raises(RuntimeError, match=r"Retarget needs a humanoid character: armature 'Rig' is not one \(.+\); choose its "
                       "Bone Map"):
        bpy.ops.vas.retarget(target="Rig")
    assert rig.animation_data is None and not any(pb.constraints for pb in rig.pose.bones)
    with pytest.raises(RuntimeError, match="Choose a character other than 'Actor'"):
        bpy.ops.vas.retarget(target="Actor")
    _select(bpy, actor)
    with pytest.raises(RuntimeError, match="Choose the character: select it with the solved armature active"):
        bpy.ops.vas.retarget()
    with pytest.raises(RuntimeError, match="No armature 'Nobody' to retarget onto"):
        bpy.ops.vas.retarget(target="Nobody")


def test_retarget_is_in_the_3d_views_menus(blender):
    menus = installed("menus")
    assert "vas.retarget" in [entry[0] for entry in menus.VIEW3D_ENTRIES if entry is not None]


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "video_animation_studio", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_the_retarget_command_keys_the_character_and_saves(rigs, tmp_path):
    bpy, _, _ = rigs
    scene = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene))
    out = tmp_path / "character.blend"
    result = _cli("retarget", str(scene), "--armature", "Actor", "--target", "Character", "--frames", "2-12", "--output", str(out),
                  cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("retarget: Retargeted 'Actor' onto 'Character': 21 bones paired by body part, frames 2-12"), result.stdout
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert tuple(bpy.data.objects["Character"].animation_data.action.frame_range) == (2.0, 12.0)
    result = _cli("retarget", str(scene), "--armature", "Actor", "--target", "Nobody", "--output", str(out), cwd=tmp_path)
    assert result.returncode == 1 and "no armature object 'Nobody' to retarget onto; other armatures in it: Character" in result.stderr


@pytest.fixture
def retargeted(rigs):
    bpy, actor, character = rigs
    assert bpy.ops.vas.retarget() == {'FINISHED'}
    _select(bpy, character)
    return bpy, character


def _joints(bpy, obj, frames, names=None, space="world"):
    """{frame: (B, 3)} heads of the pose bones ``names`` (default: all), in world or armature space."""
    names = names or [b.name for b in obj.pose.bones]
    joints = {}
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        heads = [obj.pose.bones[n].head for n in names]
        joints[frame] = np.array([_world(obj, h) if space == "world" else tuple(h) for h in heads])
    return joints


def test_the_readmes_bvh_export_reads_back_to_the_same_joints(retargeted, tmp_path):
    bpy, character = retargeted
    names = [b.name for b in character.pose.bones]
    # A BVH holds the armature's own space: the object's place in the scene is not in it.
    expected = _joints(bpy, character, range(1, FRAMES + 1), space="armature")
    path = tmp_path / "character.bvh"
    # The README's command (Retarget and export).
    assert bpy.ops.export_anim.bvh(filepath=str(path), frame_start=1, frame_end=FRAMES) == {'FINISHED'}
    character.name = "Retargeted"
    bpy.ops.object.select_all(action='DESELECT')
    assert bpy.ops.import_anim.bvh(filepath=str(path), axis_forward="Y", axis_up="Z", update_scene_fps=False,
                                   update_scene_duration=False) == {'FINISHED'}
    back = next(o for o in bpy.context.selected_objects if o.type == 'ARMATURE')
    got = _joints(bpy, back, range(1, FRAMES + 1), names)
    worst = max(float(np.abs(got[f] - expected[f]).max()) for f in expected)
    print(f"\nBVH read back: worst joint {worst * 1000:.3f} mm")
    assert worst < 1e-3, worst
    assert float(np.abs(expected[1] - expected[FRAMES]).max()) > 0.3, "the frames compared differ, so the check can fail"


def test_the_readmes_fbx_export_reads_back_with_every_frame(retargeted, tmp_path):
    bpy, character = retargeted
    path = tmp_path / "character.fbx"
    # The README's commands: the take covers the scene's frame range (here 1-250 before), one take of what Blender evaluates.
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, FRAMES
    assert bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={'ARMATURE'}, add_leaf_bones=False,
                                    bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False) == {'FINISHED'}
    assert path.stat().st_size > 0
    character.name = "Retargeted"
    bpy.ops.object.select_all(action='DESELECT')
    assert bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0) == {'FINISHED'}
    back = next(o for o in bpy.context.selected_objects if o.type == 'ARMATURE')
    assert back.animation_data is not None and back.animation_data.action is not None
    first, last = back.animation_data.action.frame_range
    assert round(last - first) + 1 == FRAMES, (first, last)


def test_the_readmes_push_down_keeps_the_motion(retargeted):
    bpy, character = retargeted
    expected = _joints(bpy, character, range(1, FRAMES + 1))
    # The README's push-down, as the NLA editor's Push Down does it.
    anim = character.animation_data
    track = anim.nla_tracks.new()
    track.name = "Retarget"
    strip = track.strips.new(anim.action.name, int(anim.action.frame_range[0]), anim.action)
    strip.action_slot = anim.action_slot
    anim.action = None
    got = _joints(bpy, character, range(1, FRAMES + 1))
    assert max(float(np.abs(got[f] - expected[f]).max()) for f in expected) < 1e-5
    assert [t.name for t in anim.nla_tracks] == ["Retarget"] and anim.action is None


def _readme_blocks(first, last):
    """The ```python blocks of the README between the lines starting with ``first`` and ``last``."""
    import pathlib
    import re

    text = (pathlib.Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = text[text.index(first):text.index(last, text.index(first))]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_readmes_export_and_nla_code_runs_as_written(retargeted, tmp_path, monkeypatch):
    """The README's own export and push-down blocks, read from the README and run as they stand
    (the tests above run copies of them, which could drift from the text): the files they name are
    written and read back, and the push-down leaves the motion on a 'Retarget' strip."""
    bpy, character = retargeted
    export, nla = _readme_blocks("**Export.**", "## Command line")
    monkeypatch.chdir(tmp_path)
    expected = _joints(bpy, character, range(1, FRAMES + 1))
    exec(export, {"bpy": bpy, "scene": bpy.context.scene})
    assert (tmp_path / "walk.bvh").stat().st_size > 0 and (tmp_path / "walk.fbx").stat().st_size > 0
    assert "MOTION" in (tmp_path / "walk.bvh").read_text()
    exec(nla, {"bpy": bpy, "character": character})
    anim = character.animation_data
    assert [t.name for t in anim.nla_tracks] == ["Retarget"] and anim.action is None
    got = _joints(bpy, character, range(1, FRAMES + 1))
    assert max(float(np.abs(got[f] - expected[f]).max()) for f in expected) < 1e-5
