"""A Blender scene of the CMU walk as a user makes one (real bpy, no mocks): the BVH imported with
Blender's own importer, a rest-pose copy of its armature as the actor, the tests' camera, a movie
clip, and the actor's joint lines on frames 1..F drawn from the imported motion with 1 px noise.

The lines are ``skeleton_scenes.walk_features(rig, camera, cfa, "joints", noise_px, seed)`` of
``user_rigs.cmu_user_rig(step)`` on a 1920x1080 clip: the same bones, camera and noise draws, so
a Blender solve of this scene compares with the numpy survey (tests/bench/body_survey.py).
"""
import importlib
import os
import sys
import types
from dataclasses import dataclass

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "solver"))

from scene_helpers import MODULE, installed  # noqa: E402
from skeleton_scenes import WALK_BVH, walk_camera  # noqa: E402

# The tests' cameras (skeleton_scenes.walk_camera) are 1800 px on a 1920 px wide image: a 33.75 mm
# lens on a 36 mm sensor fitted horizontally, whatever the clip's size.
SENSOR_MM = 36.0
LENS_MM = 1800.0 * SENSOR_MM / 1920.0
# A bone a user draws a line on: its tail is a joint (a child's head or an end site) this far from its head.
LINED_LENGTH = 0.02
_SAME_POINT = 1e-4
# Blender's camera looks down its -Z with +Y up; the solver's camera is x right, y down, z forward.
_CV_FROM_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])


@dataclass
class BvhScene:
    actor: object          # the rest-pose copy of the imported armature, with the clip, camera and lines
    truth: object          # the imported armature, animated by the BVH
    camera: object         # the scene camera (the clip behind it)
    frames: np.ndarray     # (F,) scene frames with lines: 1..F
    source_frames: np.ndarray  # (F,) the imported animation's frame each scene frame shows: 1 + step * (frame - 1)
    joints: np.ndarray     # (F, J, 3) truth joints in the actor's armature space: every bone's head, then every leaf's tail
    lined: tuple           # names of the bones with a line on every frame
    lines: dict            # {frame: {bone: (2, 2) pixels, noisy}} as added to the actor


def write_movie(path, frames, size=(1920, 1080), fps=40.0):
    """A plain MP4 of ``frames`` frames (OpenCV): the clip behind the camera; its content is not tracked."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, tuple(size))
    assert writer.isOpened(), "OpenCV could not open an MP4 writer"
    for i in range(frames):
        image = np.full((size[1], size[0], 3), 40, np.uint8)
        image[:, (8 * i) % size[0]] = 200  # a moving column, so frames differ
        writer.write(image)
    writer.release()
    return path


def import_walk(bpy, path=WALK_BVH):
    """The BVH through Blender's importer with its defaults (forward -Z, up Y, native rotation
    orders, frame 1 the file's first frame): the animated armature, active."""
    import addon_utils

    addon_utils.enable("io_anim_bvh", default_set=True)
    assert bpy.ops.import_anim.bvh(filepath=str(path)) == {"FINISHED"}
    return bpy.context.view_layer.objects.active


def rest_copy(bpy, armature, name="Actor"):
    """A copy of ``armature`` (object and armature data, as Shift+D makes it) with its action
    unlinked and its pose cleared to rest, as a user makes an actor to solve; active and selected."""
    actor = armature.copy()
    actor.data = armature.data.copy()
    actor.name = actor.data.name = name
    bpy.context.scene.collection.objects.link(actor)
    actor.animation_data_clear()
    # The channels keep the values last evaluated from the action: clear them (Alt+G, Alt+R, Alt+S).
    for bone in actor.pose.bones:
        bone.location = (0.0, 0.0, 0.0)
        bone.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
        bone.rotation_euler = (0.0, 0.0, 0.0)
        bone.rotation_axis_angle = (0.0, 0.0, 1.0, 0.0)
        bone.scale = (1.0, 1.0, 1.0)
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj == actor)
    bpy.context.view_layer.objects.active = actor
    bpy.context.view_layer.update()
    return actor


def lined_bones(armature):
    """Names of the bones whose tail is a joint (a child's head, or an end site for a leaf) at
    least LINED_LENGTH from the head: the bones a user can draw a joint line on."""
    names = []
    for bone in armature.data.bones:
        tail = np.array(bone.tail_local)
        at_child = any(np.linalg.norm(np.array(child.head_local) - tail) < _SAME_POINT for child in bone.children)
        if (at_child or not bone.children) and bone.length >= LINED_LENGTH:
            names.append(bone.name)
    return tuple(names)


def _joints(armature):
    """(J, 3) armature-space joints on the current frame: every bone's head, then every leaf's tail."""
    bones = armature.pose.bones
    heads = [tuple(b.head) for b in bones]
    tails = [tuple(b.tail) for b in bones if not b.children]
    return np.array(heads + tails)


def keyed_error_mm(bpy, scene):
    """Mean distance (mm) of the actor's keyed joints from the truth's over the scene's frames."""
    solved = []
    for frame in scene.frames:
        bpy.context.scene.frame_set(int(frame))
        solved.append(_joints(scene.actor))
    return 1000 * np.linalg.norm(np.array(solved) - scene.joints, axis=-1).mean()


def _place_camera(bpy, camera_from_armature, armature):
    """A camera object for the solver's camera_from_armature (OpenCV axes) of ``armature``, as scene camera."""
    from mathutils import Matrix

    data = bpy.data.cameras.new("Video Camera")
    data.lens, data.sensor_width, data.sensor_fit = LENS_MM, SENSOR_MM, 'HORIZONTAL'
    obj = bpy.data.objects.new("Video Camera", data)
    bpy.context.scene.collection.objects.link(obj)
    R, t = camera_from_armature.R, camera_from_armature.t
    world = np.array(armature.matrix_world)
    # X_cv = R X_arm + t = D Rc^T (world X_arm - c): so Rc = world_R R^T D and c = world (-R^T t).
    matrix = np.eye(4)
    matrix[:3, :3] = world[:3, :3] @ R.T @ _CV_FROM_BLENDER_CAMERA
    matrix[:3, 3] = world[:3, :3] @ (-R.T @ t) + world[:3, 3]
    obj.matrix_world = Matrix([list(row) for row in matrix])  # a Matrix: a plain list would be read column-major
    bpy.context.scene.camera = obj
    return obj


def bvh_scene(bpy, movie_file, frames=24, step=3, view="three_quarter", noise_px=1.0, seed=0):
    """The scene in a clean file: Truth (the imported walk), Actor (its rest-pose copy, active, with
    the clip and camera set by ``vas.load_video``), the ``walk_camera`` ``view`` of the walk taken
    every ``step`` imported frames, and on scene frames 1..``frames`` the actor's joint lines of
    the imported frames 1, 1 + step, ... projected through the camera, with Gaussian noise of
    ``noise_px`` (the draws of ``walk_features(..., seed=seed)``). The movie needs ``frames`` frames.
    Returns a BvhScene."""
    coords, feature_store = installed("coords"), installed("feature_store")
    Feature = importlib.import_module(f"{MODULE}.solver").Feature
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    truth = import_walk(bpy)
    truth.name = "Truth"
    last = int(truth.animation_data.action.frame_range[1])
    source = np.arange(1, last + 1, step)
    if frames > len(source):
        raise ValueError(f"the walk has {len(source)} frames at step {step}, not {frames}")
    # The tests' camera: from the root's path over the whole walk at this step (walk_camera).
    roots = []
    for frame in source:
        scene.frame_set(int(frame))
        roots.append(tuple(truth.pose.bones[0].head))
    _, cfa = walk_camera(types.SimpleNamespace(joints=np.array(roots)[:, None, :]), view)
    actor = rest_copy(bpy, truth)
    camera_obj = _place_camera(bpy, cfa, actor)
    assert bpy.ops.vas.load_video(filepath=str(movie_file)) == {"FINISHED"}
    clip = actor.vas.clip
    assert clip is not None and actor.vas.camera == camera_obj
    if clip.frame_duration < frames:
        raise ValueError(f"the movie has {clip.frame_duration} frames, the scene needs {frames}")
    size = tuple(clip.size)
    camera = coords.solver_camera(camera_obj.data, scene.render, size)
    pose, scale = coords.camera_from_armature(camera_obj, actor)
    lined = lined_bones(actor)
    # Noise drawn as walk_features draws it: frame by frame, bone by bone, endpoint by endpoint.
    noise = np.random.default_rng(seed).normal(0.0, noise_px, (frames, len(lined), 2, 2))
    # Truth's armature space into the actor's (both are the identity as imported; kept general).
    to_actor = np.linalg.solve(np.array(actor.matrix_world), np.array(truth.matrix_world))
    joints, lines = [], {}
    scene_frames = np.arange(1, frames + 1)
    for k, frame in enumerate(scene_frames):
        scene.frame_set(int(source[k]))
        J = _joints(truth) @ to_actor[:3, :3].T + to_actor[:3, 3]
        joints.append(J)
        lines[int(frame)] = {}
        for b, name in enumerate(lined):
            bone = truth.pose.bones[name]
            ends = np.array([tuple(bone.head), tuple(bone.tail)]) @ to_actor[:3, :3].T + to_actor[:3, 3]
            image = coords.project(camera, pose, scale, ends) + noise[k, b]
            lines[int(frame)][name] = image
            feature_store.add(actor.vas.features, Feature(int(frame), name, "line", image, endpoints_are_joints=True), size, 'DRAWN')
    scene.frame_set(1)
    return BvhScene(actor, truth, camera_obj, scene_frames, source[:frames], np.array(joints), lined, lines)

