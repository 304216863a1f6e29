"""Benchmark: bulk keying against keyframe_insert, and vas.solve end to end.

Run with ``make bench`` or ``.venv/bin/python tests/bench/keying_bench.py``. Targets (issue 5):
keying 300 frames x 30 bones in at most 0.2 s; vas.solve over 300 frames in at most 5 s (wall
time; Solve Both Ways' second pass runs in a second process: the peer row is the same solve with
both passes here).
Prints a table and exits 1 when a target is missed.
"""
import os
import sys
import time

import bpy
import numpy as np

import video_animation_studio
from video_animation_studio.addon import keying
from video_animation_studio.solver.geometry import rotation_from_vector

FRAMES, BONES = 300, 30


def build_rig(bone_count):
    """A chain of ``bone_count`` bones, 0.1 m each, along +Z."""
    data = bpy.data.armatures.new("Bench")
    obj = bpy.data.objects.new("Bench", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    parent = None
    for i in range(bone_count):
        bone = data.edit_bones.new(f"Bone{i:02d}")
        bone.head, bone.tail = (0.0, 0.0, 0.1 * i), (0.0, 0.0, 0.1 * (i + 1))
        bone.parent, bone.use_connect = parent, parent is not None
        parent = bone
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def fresh_rig():
    bpy.ops.wm.read_homefile(app_template="")
    return build_rig(BONES)


def poses():
    rng = np.random.default_rng(0)
    R = rotation_from_vector(rng.normal(scale=0.5, size=(FRAMES, BONES, 3)))
    return np.arange(1, FRAMES + 1), R, rng.normal(size=(FRAMES, BONES, 3)), rng.uniform(0, 3, FRAMES)


def bench_bulk():
    rig = fresh_rig()
    frames, R, loc, residual = poses()
    names = [b.name for b in rig.pose.bones]
    start = time.perf_counter()
    keying.key_pose(rig, frames, names, R, loc, {names[0]}, residual)
    return time.perf_counter() - start


def bench_keyframe_insert():
    rig = fresh_rig()
    frames, R, loc, residual = poses()
    from mathutils import Matrix

    quats = [[Matrix(R[f, b].tolist()).to_quaternion() for b in range(BONES)] for f in range(FRAMES)]
    bones = list(rig.pose.bones)
    start = time.perf_counter()
    for f, frame in enumerate(frames):
        for b, bone in enumerate(bones):
            bone.rotation_quaternion = quats[f][b]
            bone.keyframe_insert("rotation_quaternion", frame=int(frame))
        bones[0].location = loc[f, 0]
        bones[0].keyframe_insert("location", frame=int(frame))
        rig["vas_residual_px"] = float(residual[f])
        rig.keyframe_insert('["vas_residual_px"]', frame=int(frame))
    return time.perf_counter() - start


def bench_solve_operator(movie, smooth):
    from video_animation_studio.addon import coords

    rig = fresh_rig()
    rig.vas.use_smoothing = smooth
    bpy.ops.vas.load_video(filepath=movie)
    rig.vas.clip, rig.vas.camera = bpy.context.scene.active_clip, bpy.context.scene.camera
    camera_obj = rig.vas.camera
    camera_obj.location, camera_obj.rotation_euler = (0.0, -9.0, 1.5), (1.5708, 0.0, 0.0)
    bpy.context.view_layer.update()
    size = tuple(rig.vas.clip.size)
    camera = coords.solver_camera(camera_obj.data, bpy.context.scene.render, size)
    pose, scale = coords.camera_from_armature(camera_obj, rig)
    for frame in range(1, FRAMES + 1):
        for i, bone in enumerate(rig.pose.bones):
            bone.rotation_mode = 'XYZ'
            bone.rotation_euler = (0.05 * np.sin(0.05 * frame + i), 0.0, 0.03 * np.cos(0.04 * frame))
        bpy.context.view_layer.update()
        for bone in rig.pose.bones:
            ends = coords.project(camera, pose, scale, np.array([tuple(bone.head), tuple(bone.tail)]))
            item = rig.vas.features.add()
            item.frame, item.bone, item.endpoints_are_joints = frame, bone.name, True
            item.image = tuple(coords.pixels_to_normalised(ends, size).ravel())
    for bone in rig.pose.bones:
        bone.rotation_euler = (0.0, 0.0, 0.0)
    bpy.context.scene.frame_end = FRAMES
    start = time.perf_counter()
    result = bpy.ops.vas.solve(frame_start=1, frame_end=FRAMES)
    seconds = time.perf_counter() - start
    assert result == {"FINISHED"}, result
    return seconds


def _movie(path, frames):
    import cv2

    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), 24.0, (320, 240))
    for _ in range(frames):
        writer.write(np.full((240, 320, 3), 40, np.uint8))
    writer.release()
    return path


def main():
    import tempfile

    video_animation_studio.register()
    rows = []
    bulk = bench_bulk()
    rows.append((f"key_pose, {FRAMES} frames x {BONES} bones", bulk, 0.2))
    insert = bench_keyframe_insert()
    rows.append(("keyframe_insert, same keys", insert, None))
    from video_animation_studio.solver import parallel

    with tempfile.TemporaryDirectory() as tmp:
        movie = _movie(f"{tmp}/bench.mp4", FRAMES)
        solve = bench_solve_operator(movie, smooth=False)
        smoothed = bench_solve_operator(movie, smooth=True)
        # The peer: the same solve with Solve Both Ways' second pass here, after the first.
        interpreter, parallel._interpreter = parallel._interpreter, lambda: None
        try:
            alone = bench_solve_operator(movie, smooth=False)
        finally:
            parallel._interpreter = interpreter
    rows.append((f"vas.solve, {FRAMES} frames x {BONES} bones", solve, 5.0))
    # Smooth Motion (the panel's default) adds a pass over the whole range; no target of its own.
    rows.append(("vas.solve with Smooth Motion", smoothed, None))
    rows.append(("vas.solve, both passes in this process", alone, None))
    print(f"{'benchmark':<44}{'seconds':>10}{'target':>10}")
    failed = False
    for name, seconds, target in rows:
        ok = target is None or seconds <= target
        failed |= not ok
        print(f"{name:<44}{seconds:>10.3f}{'' if target is None else f'<= {target:g}':>10}{'' if ok else '  MISSED'}")
    print(f"bulk keying is {insert / bulk:.0f}x faster than keyframe_insert; with the second pass in another process "
          f"vas.solve takes {solve / alone:.2f} of the time both passes take here ({os.cpu_count()} cores)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
