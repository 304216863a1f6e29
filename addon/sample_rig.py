"""Build the sample walker in Blender: the armature, its skinned body and the walk's keys.

Everything here copies arrays from the bpy-free modules of ``sample_rigs`` (``humanoid``, ``body``,
``walk``) into Blender data, so two builds are identical and the geometry is what the tests check without Blender.
"""
import math

import bpy
import numpy as np

from ..sample_rigs import body, humanoid
from ..sample_rigs.walk import walk_cycle
from .keying import key_pose, own_channelbag

__all__ = ["build_walker", "key_walk", "COLOUR_ATTRIBUTE"]

COLOUR_ATTRIBUTE = "Col"


def _armature_object(context, collection, name, location):
    """The armature object with the walker's bones, created through Edit Mode (the only way to
    make bones), leaving the previously active object and selection as they were."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    collection.objects.link(obj)
    view_layer = context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for spec in humanoid.BONES:
        bone = data.edit_bones.new(spec.name)
        bone.head, bone.tail, bone.roll = spec.head, spec.tail, spec.roll
        if spec.parent is not None:
            bone.parent = data.edit_bones[spec.parent]
            bone.use_connect = spec.connected
    bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = previous
    _set_joint_limits(obj)
    return obj


def _set_joint_limits(armature_obj):
    """``humanoid.JOINT_LIMITS_DEG`` as IK limits and locks on the pose bones (what Blender's IK
    respects and what the solver reads as joint limits)."""
    for pose_bone in armature_obj.pose.bones:
        limits = humanoid.joint_limits(pose_bone.name)
        if limits is None:
            continue
        for axis, a in enumerate("xyz"):
            low, high = limits[0][axis], limits[1][axis]
            if low == high == 0.0:
                setattr(pose_bone, f"lock_ik_{a}", True)
            else:
                setattr(pose_bone, f"use_ik_limit_{a}", True)
                setattr(pose_bone, f"ik_min_{a}", math.radians(low))
                setattr(pose_bone, f"ik_max_{a}", math.radians(high))


def _limb_materials(name):
    """One material per limb colour: Workbench's Material colour shows the limbs apart, and the
    node tree shows the checkered colour attribute in EEVEE and Cycles."""
    colours = sorted({part.colour for part in humanoid.BODY})
    materials = []
    for i, colour in enumerate(colours):
        material = bpy.data.materials.new(f"{name} Skin {i + 1}")
        material.diffuse_color = (*colour, 1.0)
        material.roughness = 0.8
        if material.node_tree is None:
            # Blender 4.5 creates materials without nodes; 5.x always has them.
            material.use_nodes = True
        nodes = material.node_tree.nodes
        shader = next(n for n in nodes if n.bl_idname == 'ShaderNodeBsdfPrincipled')
        attribute = nodes.new('ShaderNodeVertexColor')
        attribute.layer_name = COLOUR_ATTRIBUTE
        material.node_tree.links.new(attribute.outputs["Color"], shader.inputs["Base Color"])
        shader.inputs["Roughness"].default_value = 0.8
        materials.append(material)
    return materials, {colour: i for i, colour in enumerate(colours)}


def _body_object(collection, armature_obj, name):
    mesh_data = body.body_mesh()
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(mesh_data.vertices.tolist(), [], [list(face) for face in mesh_data.faces])
    sizes = np.array([len(face) for face in mesh_data.faces])

    attribute = mesh.color_attributes.new(COLOUR_ATTRIBUTE, 'FLOAT_COLOR', 'CORNER')
    corner_rgba = np.repeat(np.column_stack([mesh_data.face_colours, np.ones(len(sizes))]), sizes, axis=0)
    attribute.data.foreach_set("color", corner_rgba.astype(np.float32).ravel())
    mesh.color_attributes.active_color = attribute
    mesh.color_attributes.render_color_index = mesh.color_attributes.active_color_index

    materials, slot_of_colour = _limb_materials(name)
    for material in materials:
        mesh.materials.append(material)
    slots = np.array([slot_of_colour[humanoid.BODY[p].colour] for p in mesh_data.face_part], dtype=np.int32)
    mesh.polygons.foreach_set("material_index", slots)
    mesh.update()

    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    obj.parent = armature_obj
    for b, bone_name in enumerate(humanoid.NAMES):
        group = obj.vertex_groups.new(name=bone_name)
        group.add(np.flatnonzero(mesh_data.vertex_bone == b).tolist(), 1.0, 'REPLACE')
    modifier = obj.modifiers.new("Armature", 'ARMATURE')
    modifier.object = armature_obj
    return obj


def build_walker(context, name="Walker", location=(0.0, 0.0, 0.0), collection=None):
    """Add the sample walker: an armature object ``name`` at ``location`` (its feet on the
    armature's origin plane) with a child mesh ``"<name> Body"`` skinned to it.

    Links both into ``collection`` (default: the context's) and returns the armature object. Needs
    Object Mode; the active object and selection are left as they were.
    """
    collection = collection or context.collection
    armature_obj = _armature_object(context, collection, name, location)
    _body_object(collection, armature_obj, f"{name} Body")
    return armature_obj


def key_walk(armature_obj, walk=None, frame_start=1):
    """Key a walk (``walk.walk_cycle``; default: 72 frames at 24 fps) on a walker's armature from
    scene frame ``frame_start``; return the walk. Rotations key as quaternions (the pose bones'
    rotation mode) and the walk's forward travel as the root bone's location."""
    walk = walk if walk is not None else walk_cycle(72, 24.0)
    frames = frame_start + np.arange(len(walk.times_s))
    locations = np.zeros(walk.rotations.shape[:2] + (3,))
    locations[:, walk.names.index(humanoid.ROOT)] = walk.root_location
    # The walk is the walker's own animation, not a solve: it goes in its own action.
    key_pose(armature_obj, frames, walk.names, walk.rotations, locations, location_bones=(humanoid.ROOT,),
             bag=own_channelbag(armature_obj))
    return walk
