"""Add > Armature > Sample Walker through the installed extension: the rig, its body, the walk, a render."""
import importlib
import re
import subprocess
import sys

import numpy as np
import pytest

MODULE = "bl_ext.user_default.video_animation_studio"


def _installed(name):
    return importlib.import_module(f"{MODULE}.sample_rigs.{name}")


def _add_walker(bpy, **props):
    assert bpy.ops.vas.add_sample_rig(**props) == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    assert rig.type == "ARMATURE"
    return rig


def _body(rig):
    (body,) = rig.children
    return body


def _snapshot(rig):
    """Everything a build makes, as plain values, to compare two builds."""
    body = _body(rig)
    mesh = body.data
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    colours = np.empty(4 * len(mesh.loops), np.float32)
    mesh.color_attributes["Col"].data.foreach_get("color", colours)
    bones = [(b.name, b.parent and b.parent.name, tuple(b.head_local), tuple(b.tail_local), b.use_connect, b.use_deform) for b in rig.data.bones]
    groups = [(g.name, [(v.index, v.groups[0].weight) for v in mesh.vertices if v.groups[0].group == g.index]) for g in body.vertex_groups]
    materials = [tuple(m.diffuse_color) for m in mesh.materials]
    return bones, co.tobytes(), colours.tobytes(), groups, materials


def test_menu_entry_and_poll(blender):
    bpy = blender
    draw_funcs = bpy.types.VIEW3D_MT_armature_add.draw._draw_funcs
    assert any(f.__module__ == f"{MODULE}.addon.ops_sample_rig" for f in draw_funcs)
    assert bpy.ops.vas.add_sample_rig.poll()
    rig = _add_walker(bpy)
    bpy.ops.object.mode_set(mode="EDIT")
    assert not bpy.ops.vas.add_sample_rig.poll(), "bones are built from Object Mode only"
    bpy.ops.object.mode_set(mode="OBJECT")
    assert rig.mode == "OBJECT"


def test_adds_the_walker_at_the_cursor_with_the_documented_bones(blender):
    bpy = blender
    humanoid = _installed("humanoid")
    bpy.context.scene.cursor.location = (1.5, -2.0, 0.25)
    rig = _add_walker(bpy)
    assert tuple(rig.location) == pytest.approx((1.5, -2.0, 0.25))
    # The walker walks on a floor: Feet on Floor is on (the property's default is off), the floor at its feet.
    assert rig.vas.use_ground and not type(rig.vas).bl_rna.properties["use_ground"].default
    assert rig.vas.ground_height == pytest.approx(0.25)
    assert rig.select_get() and rig.name == "Walker"
    bones = rig.data.bones
    assert len(bones) == 21 and {b.name for b in bones} == set(humanoid.NAMES)
    for spec in humanoid.BONES:
        bone = bones[spec.name]
        assert (bone.parent.name if bone.parent else None) == spec.parent
        assert bone.use_connect == spec.connected and bone.use_deform
        assert tuple(bone.head_local) == pytest.approx(spec.head, abs=1e-6)
        assert tuple(bone.tail_local) == pytest.approx(spec.tail, abs=1e-6)
    # The bpy-free rest frames (what the walk and the solver use) are Blender's own.
    blender_rest = np.array([np.array(bones[name].matrix_local) for name in humanoid.NAMES])
    np.testing.assert_allclose(humanoid.rest_matrices(), blender_rest, atol=1e-6)


def test_body_is_skinned_rigidly_to_every_deforming_bone(blender):
    bpy = blender
    rig = _add_walker(bpy)
    body = _body(rig)
    assert body.type == "MESH" and body.parent == rig and body.name == "Walker Body"
    (modifier,) = body.modifiers
    assert modifier.type == "ARMATURE" and modifier.object == rig and modifier.use_vertex_groups
    deforming = {b.name for b in rig.data.bones if b.use_deform}
    assert {g.name for g in body.vertex_groups} == deforming
    counts = dict.fromkeys(deforming, 0)
    for v in body.data.vertices:
        assert len(v.groups) == 1 and v.groups[0].weight == 1.0
        counts[body.vertex_groups[v.groups[0].group].name] += 1
    assert min(counts.values()) >= 2 * 16, counts
    # One material per limb colour, each showing the checkered colour attribute in render engines.
    mesh = body.data
    assert len(mesh.materials) >= 6 and mesh.color_attributes.active_color.name == "Col"
    for material in mesh.materials:
        attribute = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeVertexColor")
        assert attribute.layer_name == "Col" and attribute.outputs["Color"].is_linked


def test_two_builds_are_identical(blender):
    bpy = blender
    first = _snapshot(_add_walker(bpy))
    second = _snapshot(_add_walker(bpy))
    assert second == first
    assert {o.name for o in bpy.data.objects if o.type == "ARMATURE"} == {"Walker", "Walker.001"}


@pytest.fixture
def walking(blender):
    """A walker keyed over 72 frames at 24 fps, and the walk it was keyed from."""
    bpy = blender
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 72
    scene.render.fps, scene.render.fps_base = 24, 1.0
    rig = _add_walker(bpy, walk=True)
    return bpy, rig


def _pose(bpy, rig, frame):
    """Armature-space heads and tails (N, 3) of every pose bone at ``frame``, by Blender."""
    bpy.context.scene.frame_set(frame)
    return (np.array([tuple(b.head) for b in rig.pose.bones]), np.array([tuple(b.tail) for b in rig.pose.bones]))


def test_walk_is_keyed_in_bulk_on_every_bone(walking):
    bpy, rig = walking
    action = rig.animation_data.action
    assert action is not None and rig.animation_data.action_slot is not None
    bag = action.layers[0].strips[0].channelbag(rig.animation_data.action_slot)
    paths = {(fc.data_path, fc.array_index) for fc in bag.fcurves}
    for bone in rig.pose.bones:
        assert bone.rotation_mode == "QUATERNION"
        for c in range(4):
            assert (f'pose.bones["{bone.name}"].rotation_quaternion', c) in paths
    assert {(p, c) for p, c in paths if p.endswith(".location")} == {('pose.bones["Hips"].location', c) for c in range(3)}
    for fc in bag.fcurves:
        assert len(fc.keyframe_points) == 72 and fc.range()[:] == pytest.approx((1.0, 72.0))


def test_walk_advances_at_walking_speed_without_changing_bone_lengths(walking):
    bpy, rig = walking
    rest_lengths = np.array([b.length for b in rig.data.bones])
    hips = rig.pose.bones.find("Hips")
    heads = {}
    for frame in (1, 25, 49, 72):
        head, tail = _pose(bpy, rig, frame)
        np.testing.assert_allclose(np.linalg.norm(tail - head, axis=1), rest_lengths, atol=1e-5)
        heads[frame] = head
    # 48 frames at 24 fps: 2 s at 1.3 m/s towards -Y.
    travel = heads[49][hips] - heads[1][hips]
    # Sideways, only the pelvis's sway of a few centimetres.
    assert travel[1] == pytest.approx(-2.6, abs=0.01) and abs(travel[0]) < 0.05


def test_blender_poses_the_walker_as_the_walk_says(walking):
    bpy, rig = walking
    humanoid = _installed("humanoid")
    walk = _installed("walk").walk_cycle(72, 24.0)
    skeleton = humanoid.skeleton()
    pose_type = importlib.import_module(f"{MODULE}.solver.skeleton").SkeletonPose
    locations = np.zeros(walk.rotations.shape[:2] + (3,))
    locations[:, 0] = walk.root_location
    heads, tails = skeleton.joints(pose_type(walk.rotations, locations))
    order = [humanoid.NAMES.index(b.name) for b in rig.pose.bones]
    for frame in (1, 14, 30, 61):
        head, tail = _pose(bpy, rig, frame)
        np.testing.assert_allclose(head, heads[frame - 1, order], atol=1e-5)
        np.testing.assert_allclose(tail, tails[frame - 1, order], atol=1e-5)


def test_joints_have_a_riggers_limits_that_the_solver_reads_and_the_walk_keeps(walking):
    """Knees, elbows and toes are one-way hinges: as IK limits and locks on
    the pose bones, read back by the add-on as the solver's joint limits, and the sample walk
    stays inside them (the truth is a pose its own rig allows)."""
    bpy, rig = walking
    humanoid = _installed("humanoid")
    shin = rig.pose.bones["Shin.L"]
    assert shin.use_ik_limit_x and shin.lock_ik_y and shin.lock_ik_z
    assert (np.degrees(shin.ik_min_x), np.degrees(shin.ik_max_x)) == pytest.approx((0.0, 150.0))
    assert not any(getattr(rig.pose.bones["Hips"], f"use_ik_limit_{a}") for a in "xyz")
    skeleton = importlib.import_module(f"{MODULE}.addon.rig").skeleton(rig)
    lower, upper = humanoid.limits()
    order = [humanoid.NAMES.index(name) for name in skeleton.names]
    np.testing.assert_allclose(skeleton.limits[0], lower[order], atol=1e-6)
    np.testing.assert_allclose(skeleton.limits[1], upper[order], atol=1e-6)
    walk = _installed("walk").walk_cycle(72, 24.0)
    rotation_vectors = importlib.import_module(f"{MODULE}.solver.geometry").vector_from_rotation(walk.rotations)
    # Exactly inside, the hinges' locked axes too: the elbows bend about the forearm's own X (they
    # used to bend about the armature's X and left the hinge by 1.3 degrees, a pose the solver's
    # soft limits, sigma about 1.1 degrees, pushed back).
    slack = 1e-9
    assert np.all(rotation_vectors >= lower - slack) and np.all(rotation_vectors <= upper + slack)
    elbows = [humanoid.NAMES.index(f"LowerArm.{side}") for side in "LR"]
    np.testing.assert_allclose(rotation_vectors[:, elbows, 1:], 0.0, atol=1e-9)
    assert np.all(rotation_vectors[:, elbows, 0] < -np.radians(10.0))


def test_feet_alternate_on_the_ground_and_the_body_follows(walking):
    bpy, rig = walking
    names = [b.name for b in rig.pose.bones]
    toe = {side: names.index(f"Toe.{side}") for side in "LR"}
    lowest = {"L": [], "R": []}
    for frame in range(1, 73, 3):
        head, tail = _pose(bpy, rig, frame)
        for side in "LR":
            lowest[side].append(min(head[toe[side], 2], tail[toe[side], 2]))
    left, right = np.array(lowest["L"]), np.array(lowest["R"])
    grounded = 0.03
    assert np.all((left < grounded) | (right < grounded)), "both feet off the ground"
    assert np.any(left > 0.08) and np.any(right > 0.08), "a foot never lifts"
    assert np.any((left < grounded) & (right > 0.08)) and np.any((right < grounded) & (left > 0.08))
    # The skinned body moves with the bones and keeps its soles on the ground.
    body = _body(rig)
    bpy.context.scene.frame_set(30)
    evaluated = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    co = co.reshape(-1, 3)
    assert co[:, 2].min() == pytest.approx(0.0, abs=0.01)
    assert co[:, 1].mean() < -1.3 * 29 / 24 + 0.2, "the body stayed behind the bones"


def _rigify_metarig_hierarchy(bpy):
    """Bone -> parent of Rigify's human metarig, read from the metarig script inside Blender.

    Read rather than run: enabling Rigify in the test process leaves a thread that keeps
    Blender 4.5 from exiting.
    """
    import os

    path = os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "rigify", "metarigs", "human.py")
    with open(path, encoding="utf-8") as f:
        text = f.read()
    parents, current = {}, None
    for line in text.splitlines():
        created = re.search(r"arm\.edit_bones\.new\('([^']+)'\)", line)
        parent = re.search(r"bone\.parent = arm\.edit_bones\[bones\['([^']+)'\]\]", line)
        if created:
            current = created.group(1)
            parents[current] = None
        elif parent and current is not None:
            parents[current] = parent.group(1)
    return parents


def test_rigify_map_fits_blenders_own_metarig(blender):
    bpy = blender
    maps = _installed("maps")
    hierarchy = _rigify_metarig_hierarchy(bpy)
    assert hierarchy["shin.L"] == "thigh.L" and hierarchy["spine.006"] == "spine.005"
    assert maps.hierarchy_errors(maps.load_map("rigify_metarig"), hierarchy) == []


_RENDER_SCRIPT = """
import sys
import bpy
from mathutils import Vector
from video_animation_studio.addon.sample_rig import build_walker, key_walk

bpy.ops.wm.read_homefile(app_template="")
scene = bpy.context.scene
for obj in [o for o in scene.objects if o.type != 'CAMERA']:
    bpy.data.objects.remove(obj)
rig = build_walker(bpy.context, "Walker")
key_walk(rig)
camera = scene.camera
camera.location = (3.2, -3.0, 1.4)
camera.rotation_euler = (Vector((0.0, -0.2, 0.9)) - camera.location).to_track_quat('-Z', 'Y').to_euler()
scene.render.engine = 'BLENDER_WORKBENCH'
scene.display.shading.color_type = 'VERTEX'
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 160, 90, 100
scene.frame_set(5)
scene.render.filepath = sys.argv[-1]
bpy.ops.render.render(write_still=True)
"""


def test_workbench_renders_the_walker(tmp_path):
    import cv2

    image_path = tmp_path / "walker.png"
    # A subprocess: without a working EGL, Workbench aborts the whole process instead of raising.
    result = subprocess.run(
        [sys.executable, "-c", _RENDER_SCRIPT, str(image_path)], capture_output=True, text=True, timeout=120
    )
    if result.returncode == 134 and "EGL" in result.stdout + result.stderr:
        pytest.skip("Workbench cannot start here: no EGL (install Mesa's EGL for headless Workbench renders)")
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    image = cv2.imread(str(image_path)).astype(int)
    assert image.shape == (90, 160, 3)
    background = image[0, 0]
    figure = np.abs(image - background).sum(axis=2) > 30
    # A 1.8 m figure seen from about 4.5 m fills a good part of the frame's height, not all of it.
    rows = np.flatnonzero(figure.any(axis=1))
    assert 0.02 < figure.mean() < 0.4 and 30 < np.ptp(rows) < 90
    b, g, r = image[figure].T
    assert np.any(r > b + 60), "no warm (left-limb) colours rendered"
    assert np.any(b > r + 60), "no cool (right-limb) colours rendered"
