"""Building blocks for the Blender tests: the installed modules, a small rig, a clip and camera."""
import importlib

MODULE = "bl_ext.user_default.video_animation_studio"

# A small chain with a branch: (name, head, tail, parent). Metres, armature space, +Z up.
CHAIN = (
    ("Hips", (0.0, 0.0, 1.0), (0.0, 0.0, 1.2), None),
    ("Spine", (0.0, 0.0, 1.2), (0.0, 0.05, 1.6), "Hips"),
    ("Head", (0.0, 0.05, 1.6), (0.0, 0.05, 1.85), "Spine"),
    ("Thigh.L", (0.1, 0.0, 1.0), (0.12, -0.05, 0.55), "Hips"),
    ("Shin.L", (0.12, -0.05, 0.55), (0.12, 0.0, 0.1), "Thigh.L"),
)


def swinging_walk(frame):
    """The CHAIN rig's walk: rotation vectors per bone at ``frame``, for ``filmed_features``. The
    hips turn on about their vertical, the thigh swings and the knee bends further."""
    import numpy as np

    s = 0.15 * frame
    return {"Hips": (0.0, 0.0, 0.2 + s), "Thigh.L": (0.3 * np.sin(s), 0.0, 0.0), "Shin.L": (-0.4 - 0.1 * s, 0.0, 0.0),
            "Spine": (0.05, 0.0, 0.0)}


def walk_with_a_cut(frame):
    """``swinging_walk`` with a cut before frame 5: from there the body turned 1.2 rad further about
    the vertical, which the motion so far cannot reach."""
    pose = swinging_walk(frame)
    if frame >= 5:
        pose["Hips"] = (0.0, 0.0, pose["Hips"][2] + 1.2)
    return pose


def installed(name):
    """A module of the installed extension, e.g. ``installed("coords")``."""
    return importlib.import_module(f"{MODULE}.addon.{name}")


def add_rig(bpy, bones=CHAIN, name="Rig"):
    """An armature object built in edit mode from ``bones``, made active, in object mode."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for bone_name, head, tail, parent in bones:
        bone = data.edit_bones.new(bone_name)
        bone.head, bone.tail = head, tail
        if parent is not None:
            bone.parent = data.edit_bones[parent]
            bone.use_connect = tuple(data.edit_bones[parent].tail) == tuple(head)
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def add_video_rig(bpy, movie_file, bones=CHAIN):
    """A rig with the movie loaded as its clip and the scene camera as its camera."""
    rig = add_rig(bpy, bones)
    assert bpy.ops.vas.load_video(filepath=str(movie_file)) == {"FINISHED"}
    assert rig.vas.clip is not None and rig.vas.camera is not None
    return rig


def add_feature(rig, frame, bone, image, kind="LINE"):
    """A drawn feature with normalised clip coordinates (x0, y0, x1, y1)."""
    item = rig.vas.features.add()
    item.frame, item.bone, item.kind, item.image = frame, bone, kind, image
    return item


def filmed_features(bpy, rig, frames, pose_at_frame, moving=False, view=0):
    """Film the rig: pose it with ``pose_at_frame(frame) -> {bone: (x, y, z) rotation vector}``, project
    every bone through the rig's camera into joint lines on each frame, and return the rig to rest.
    moving: go to each frame first (the scene's animation: a moving parent or camera, a lens);
    view: film through that view's camera and clip instead (1: the first of ``rig.vas.views``), the
    lines in that view.

    Returns {frame: {bone: (head_px, tail_px)}} for checking solves against.
    """
    import numpy as np
    from mathutils import Quaternion, Vector

    coords = installed("coords")
    scene = bpy.context.scene
    source = rig.vas if view == 0 else rig.vas.views[view - 1]
    camera_obj, size = source.camera, tuple(source.clip.size)
    truth = {}
    for frame in frames:
        if moving:
            scene.frame_set(frame)
        for bone in rig.pose.bones:
            bone.rotation_mode = "QUATERNION"
            w = Vector(pose_at_frame(frame).get(bone.name, (0.0, 0.0, 0.0)))
            bone.rotation_quaternion = (1.0, 0.0, 0.0, 0.0) if w.length == 0 else Quaternion(w.normalized(), w.length)
        bpy.context.view_layer.update()
        camera = coords.solver_camera(camera_obj.data, scene.render, size)
        pose, scale = coords.camera_from_armature(camera_obj, rig)
        truth[frame] = {}
        for bone in rig.pose.bones:
            ends = coords.project(camera, pose, scale, np.array([tuple(bone.head), tuple(bone.tail)]))
            truth[frame][bone.name] = ends
            item = add_feature(rig, frame, bone.name, tuple(coords.pixels_to_normalised(ends, size).ravel()))
            item.endpoints_are_joints = True
            item.view = view
    for bone in rig.pose.bones:
        bone.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    return truth


def projected_bones(bpy, rig, frame):
    """{bone: (2, 2) pixels} of each posed bone's head and tail on ``frame``, through the rig's camera."""
    import numpy as np

    coords = installed("coords")
    bpy.context.scene.frame_set(frame)
    camera = coords.solver_camera(rig.vas.camera.data, bpy.context.scene.render, tuple(rig.vas.clip.size))
    pose, scale = coords.camera_from_armature(rig.vas.camera, rig)
    return {b.name: coords.project(camera, pose, scale, np.array([tuple(b.head), tuple(b.tail)])) for b in rig.pose.bones}
