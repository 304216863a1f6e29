"""The real-footage demo: the Sports2D walk, solved from key-frame lines, drawn over the clip.

``demo --footage`` runs, from the files a clone ships in ``tests/data/footage/`` (the clip, its
licence, and the feature lines made from the walker's labels on every 10th frame):

1. a Sample Walker (Add > Armature > Sample Walker: Feet on Floor on, Body Model Automatic) scaled
   to the height asked (typed: one view cannot tell a tall person far away from a short one near);
2. the clip loaded (``vas.load_video``), the feature file imported (``vas`` import, Replace), the
   camera's focal length Sports2D's guess scaled to the clip (the file's camera) unless asked;
3. the camera placed from the shot: level (an assumption: the footprints lie on one line at one
   depth, which leaves the tilt free), at the distance where the walker's height spans her height
   in the lines, and at the height where the floor under the lines' toes lies (the key frames'
   median);
4. Solve Scene Range over the key frames only (the tracker carries almost no line on this footage:
   docs/decisions/addon.md), Blender's interpolation of the keys between them;
5. the same solve from every other key frame's lines on a second walker, scored on the key frames
   it did not see (the labels are both the lines' source and the score: this is the fair figure);
   and on a third walker from the same lines, Track With: Pose Model over the whole range and
   every frame solved, scored on the same held-out frames (what the pose model adds there);
6. ``result.mp4``: the clip with the solved rig drawn over it beside a side view of the rig
   rendered headless; ``contact_sheet.png``; ``report.json``.
"""
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

from . import coords, feature_store, files, ops_features
from .demo import add_walker, check_folder, settings_of
from .errors import UserError
from .terminal import say
from .rendering import (aim_side_camera, draw_lines, mark_side_view, mp4_writer, overlay_lines, render_frame, set_png_output,
                        use_engine)
from .rendering import side_camera as ortho_side_camera

PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FOOTAGE_DIR = os.path.join(PACKAGE_ROOT, "tests", "data", "footage")
CLIP_NAME = "sports2d_walk.mp4"
FEATURES_NAME = "sports2d_walk_features.json"
LICENCE_NAME = "sports2d_LICENSE.txt"
LABELS_PATH = os.path.join(PACKAGE_ROOT, "tests", "data", "sports2d_labels.json")
WHERE_TO_GET = ("https://github.com/video-animation-studio/video_animation_studio (tests/data/footage/ and "
                "tests/data/sports2d_labels.json; they are not in the extension's zip)")
# The clip is the labelled video's frames 40-209 scaled by 1/2 (tests/data/README.md).
CLIP_FIRST_INDEX, CLIP_SCALE = 40, 0.5
KEY_EVERY = 10
HEIGHT_M = 1.65
# Sports2D's own focal-length guess for its demo, 2520 px at 1768 px wide, scaled to the clip.
SPORTS2D_FOCAL_PX = 2520.0 * CLIP_SCALE
SIDE_VIEW_SIZE = (372, 496)
# The side view shows this many metres top to bottom (and 3/4 of it across: her depth).
SIDE_VIEW_SPAN_M = 2.4
CONTACT_M = 0.03
# Solves that refit the camera's height to the planted feet before the last.
FLOOR_ROUNDS = 2
OUTPUTS = ("result.mp4", "contact_sheet.png", "report.json", "footage.blend")

# Which end of which body part each labelled joint is (label joint -> (body role, end)); sides come
# from the label's .L/.R, the character's own.
JOINT_ENDS = {
    "head": ("head", "tail"), "neck": ("neck", "head"),
    "shoulder": ("upper_arm", "head"), "elbow": ("forearm", "head"), "wrist": ("hand", "head"),
    "hip": ("thigh", "head"), "knee": ("shin", "head"), "ankle": ("foot", "head"), "toe": ("toe", "tail"),
}
# Joint lines a user draws on a limb, from the joint at the bone's head to the one at its tail.
LIMB_LINES = (("thigh", "hip", "knee"), ("shin", "knee", "ankle"), ("upper_arm", "shoulder", "elbow"),
              ("forearm", "elbow", "wrist"))
# Single joints with no bone between two labelled ones: a point at that end of the bone (the top of
# the head, the base of the neck, the tip of the big toe, which is the Toe bone's tail).
POINT_JOINTS = ("head", "neck", "toe")


def _log(message):
    print(f"demo --footage: {message}", file=sys.stderr, flush=True)


def _split(joint):
    """'knee.L' -> ('knee', 'L'); 'head' -> ('head', None)."""
    name, _, side = joint.partition(".")
    return name, side or None


def body_bones(names, roles, sides):
    """{(role, side): bone name} of a rig's bones (the first bone of a role several share, as the
    neck's base is the lowest neck bone)."""
    found = {}
    for name, role, side in zip(names, roles, sides):
        if role is not None:
            found.setdefault((role, side), name)
    return found


def joint_end(joint, bones):
    """(bone name, 'head' or 'tail') a labelled joint sits at, or None when the rig has no such bone."""
    kind, side = _split(joint)
    role, end = JOINT_ENDS[kind]
    bone = bones.get((role, side))
    return None if bone is None else (bone, end)


def read_labels(path=LABELS_PATH):
    """{scene frame: {joint: (x, y) clip pixels or None}}: the walker's labels moved onto the clip
    (its frame 0 on scene frame 1), None for an occluded or outside joint."""
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    labels = {}
    for entry in data["frames"]:
        frame = entry["index"] - CLIP_FIRST_INDEX + 1
        labels[frame] = {name: (j["x"] * CLIP_SCALE, j["y"] * CLIP_SCALE) if "x" in j else None
                         for name, j in entry["joints"].items()}
    return labels


def feature_lines(labels, bones, bone_lengths):
    """The lines and points a user draws from the labels, visible joints only: a ``Feature`` per
    limb bone with both joints placed (a joint line), and a point for the head's top, the neck's base
    and each toe's tip. bones: {(role, side): name}; bone_lengths: {name: metres} (a tail's
    bone-local place is (0, length, 0))."""
    from ..solver import Feature

    features = []
    for frame, joints in sorted(labels.items()):
        for role, head, tail in LIMB_LINES:
            for side in ("L", "R"):
                a, b = joints.get(f"{head}.{side}"), joints.get(f"{tail}.{side}")
                if a is not None and b is not None and (role, side) in bones:
                    features.append(Feature(frame, bones[role, side], "line", np.array([a, b]), endpoints_are_joints=True))
        for kind in POINT_JOINTS:
            for joint in ([kind] if kind in joints else [f"{kind}.L", f"{kind}.R"]):
                where = joint_end(joint, bones)
                if joints.get(joint) is None or where is None:
                    continue
                bone, end = where
                model = np.array([0.0, bone_lengths[bone] if end == "tail" else 0.0, 0.0])
                features.append(Feature(frame, bone, "point", np.array(joints[joint]), model=model))
    return features


def footage_paths():
    """(clip, feature file, labels) of a clone; UserError saying where to get them when absent
    (the installed extension has no tests/ folder)."""
    paths = (os.path.join(FOOTAGE_DIR, CLIP_NAME), os.path.join(FOOTAGE_DIR, FEATURES_NAME), LABELS_PATH)
    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        raise UserError(f"The footage demo needs the shipped clip, its feature lines and labels ({', '.join(missing)} "
                        f"missing): run it from a clone of the project, {WHERE_TO_GET}")
    return paths


def _joint_pixels(context, armature, ends):
    """{joint: (x, y) clip pixels} of the posed rig on the current frame; ends: {joint: (bone, end)}."""
    from .overlay import model_bones

    heads, tails = model_bones(context, armature)
    size = armature.vas.clip.size
    index = {b.name: i for i, b in enumerate(armature.pose.bones)}
    return {joint: coords.normalised_to_pixels((heads if end == "head" else tails)[index[bone]], size)
            for joint, (bone, end) in ends.items()}


def _errors(predicted, joints):
    """{joint: px} between the rig's joints and the labelled ones that are placed."""
    return {j: float(math.dist(predicted[j], p)) for j, p in joints.items() if p is not None and j in predicted}


def _stats(values):
    values = np.asarray(list(values), float)
    if not values.size:
        return {"n": 0, "median_px": None, "p90_px": None, "max_px": None}
    return {"n": int(values.size), "median_px": round(float(np.median(values)), 3),
            "p90_px": round(float(np.percentile(values, 90)), 3), "max_px": round(float(values.max()), 3)}


def _world_ends(armature, bones):
    """{bone: (head, tail)} world positions of the posed bones."""
    world = np.array(armature.matrix_world)
    out = {}
    for name in bones:
        b = armature.pose.bones[name]
        ends = np.array([tuple(b.head), tuple(b.tail)])
        out[name] = ends @ world[:3, :3].T + world[:3, 3]
    return out


def _contact(armature, bones, floor_z):
    """{side: lowest height (m) of that foot's ankle, ball and toe tip above the floor}."""
    heights = {}
    for side in ("L", "R"):
        names = [bones[r, side] for r in ("foot", "toe") if (r, side) in bones]
        ends = _world_ends(armature, names)
        heights[side] = float(min(e[:, 2].min() for e in ends.values()) - floor_z)
    return heights


def _floor_offset(scene, armature, frames):
    """Median over ``frames`` of the solved rig's lowest foot point's height above its floor (m)."""
    from . import body, rig

    roles = body.recognised(armature, rig.skeleton(armature))
    bones = body_bones(roles.names, roles.role, roles.side)
    lowest = []
    for frame in frames:
        scene.frame_set(frame)
        lowest.append(min(_contact(armature, bones, armature.vas.ground_height).values()))
    return float(np.median(lowest))


def _camera_from_shot(labels, frames, focal_px, size, height_m):
    """Where a level camera stands so the walker of ``height_m`` spans her height in the lines:
    (distance m, camera height m over the floor, her x on the first key frame m, her pixel height,
    the floor's row). Height: head top to the lowest toe tip per key frame (median); floor: that toe
    row (median). Level, because footprints on one line at one depth leave the tilt free."""
    spans, floors, first_x = [], [], None
    for frame in frames:
        joints = labels[frame]
        toes = [joints[t][1] for t in ("toe.L", "toe.R") if joints.get(t) is not None]
        if joints.get("head") is None or not toes:
            continue
        spans.append(max(toes) - joints["head"][1])
        floors.append(max(toes))
        if first_x is None:
            first_x = float(np.mean([p[0] for p in joints.values() if p is not None]))
    if not spans:
        raise UserError("No key frame in the range has both the head and a toe labelled: choose a longer --frames range")
    span_px, floor_px = float(np.median(spans)), float(np.median(floors))
    cx, cy = size[0] / 2.0, size[1] / 2.0
    distance = focal_px * height_m / span_px
    return distance, (floor_px - cy) * distance / focal_px, (first_x - cx) * distance / focal_px, span_px, floor_px


def _look_along_y(bpy, scene, name, location):
    data = bpy.data.cameras.new(name)
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
    return obj


def _side_camera(bpy, scene, depth_y, middle_x):
    """An orthographic camera looking along -X at the walk (her depth runs left-right in it)."""
    obj = ortho_side_camera(bpy, scene, SIDE_VIEW_SPAN_M, math.pi / 2.0)
    aim_side_camera(obj, (middle_x, depth_y, 0.0))
    return obj


def _floor(bpy, scene, centre, size):
    """A floor plane under the walk, for the side view."""
    mesh = bpy.data.meshes.new("Floor")
    x, y = centre
    w, d = size
    mesh.from_pydata([(x - w, y - d, 0.0), (x + w, y - d, 0.0), (x + w, y + d, 0.0), (x - w, y + d, 0.0)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new("Floor", mesh)
    scene.collection.objects.link(obj)
    return obj


def _add_walker(bpy, scene, name, height_m, x0):
    """A Sample Walker from the Add menu, scaled to ``height_m``, turned to face -X (her walk, right
    to left, with her left side towards a camera looking along +Y) and standing at ``x0``."""
    from ..sample_rigs import humanoid

    walker = add_walker(bpy, scene, name)
    rest_height = max(b.tail[2] for b in humanoid.BONES)
    walker.scale = (height_m / rest_height,) * 3
    walker.rotation_euler = (0.0, 0.0, -math.pi / 2.0)
    walker.location = (x0, 0.0, 0.0)
    return walker


def _import(context, armature, features, size, camera=None):
    from . import features_io

    text = features_io.dump(features_io.FeatureFile(size, camera, tuple(features)))
    context.view_layer.objects.active = armature
    return ops_features.import_features(context, armature, text)


def _solve(bpy, scene, armature, first, last):
    bpy.context.view_layer.objects.active = armature
    started = time.perf_counter()
    if bpy.ops.vas.solve(frame_start=first, frame_end=last) != {'FINISHED'}:
        raise UserError(f"Solving '{armature.name}' did not finish")
    return time.perf_counter() - started


def _crop(image, centre_x, width):
    left = int(min(max(centre_x - width // 2, 0), image.shape[1] - width))
    return image[:, left:left + width]


def _contact_sheet(overlays, sides, centres, picks, path, width=240, rows=(150, 490)):
    """A column per picked frame: the clip with the overlay, cropped around her, above the side view."""
    import cv2

    columns = []
    for i in picks:
        top = _crop(overlays[i], centres[i], width)[rows[0]:rows[1]]
        side = cv2.resize(sides[i], (width, int(round(sides[i].shape[0] * width / sides[i].shape[1]))))
        side = side[side.shape[0] - (rows[1] - rows[0]) - 20: side.shape[0] - 20] if side.shape[0] > rows[1] - rows[0] + 20 else side
        columns.append(np.vstack([top, cv2.resize(side, (width, rows[1] - rows[0]))]))
    with files.replacing(path, "the contact sheet") as temporary:
        if not cv2.imwrite(temporary, np.hstack(columns), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            raise OSError("OpenCV could not write it")


def _read_clip(path, first, last):
    """BGR frames of the scene frames first..last (the clip starts on scene frame 1)."""
    import cv2

    capture = cv2.VideoCapture(path)
    frames = []
    try:
        capture.set(cv2.CAP_PROP_POS_FRAMES, first - 1)
        for _ in range(first, last + 1):
            ok, image = capture.read()
            if not ok:
                raise UserError(f"The clip {path} ended before frame {len(frames) + first}: it is not the shipped clip")
            frames.append(image)
    finally:
        capture.release()
    return frames


def run_footage_demo(output_dir, frames=None, height_m=HEIGHT_M, focal_px=None, engine="workbench"):
    """Run the footage demo into ``output_dir`` over scene ``frames`` (first, last; default the
    labelled stretch); return the report's summary."""
    import bpy

    from . import body, rig

    clip_path, features_path, labels_path = footage_paths()
    if not 0.5 <= height_m <= 2.5:
        raise UserError(f"--height must be a person's height in metres (0.5-2.5), got {height_m:g}")
    try:
        os.makedirs(output_dir, exist_ok=True)
    except OSError as exc:
        raise UserError(f"Cannot make the demo's folder '{output_dir}' ({exc}): choose another --output") from None
    check_folder(output_dir, OUTPUTS, inputs=[("clip", clip_path), ("feature file", features_path), ("labels", labels_path)])
    started = time.perf_counter()
    labels = read_labels(labels_path)

    bpy.ops.wm.read_homefile(app_template="")
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    walker = _add_walker(bpy, scene, "Walker", height_m, 0.0)
    if bpy.ops.vas.load_video(filepath=clip_path) != {'FINISHED'}:
        raise UserError(f"Loading the clip {clip_path} failed")
    clip = walker.vas.clip
    size = tuple(clip.size)
    with open(features_path, encoding="utf-8") as f:
        text = f.read()
    count, note = ops_features.import_features(bpy.context, walker, text)
    camera_obj = walker.vas.camera
    file_focal = coords.solver_camera(camera_obj.data, scene.render, size).focal_px
    focal_px = float(focal_px or file_focal)
    camera_obj.data.sensor_fit, camera_obj.data.sensor_width = 'HORIZONTAL', 36.0
    camera_obj.data.lens = focal_px / size[0] * 36.0
    camera_obj.data.shift_x = camera_obj.data.shift_y = 0.0

    key_frames = [int(f) for f in np.unique(feature_store.solved_frames(walker))]
    first, last = frames if frames is not None else (key_frames[0], key_frames[-1])
    keys = [f for f in key_frames if first <= f <= last]
    if len(keys) < 2:
        raise UserError(f"Frames {first}-{last} hold {len(keys)} key frame(s) of the feature lines (every {KEY_EVERY}th "
                        f"from {key_frames[0]}): choose a range with at least two")
    first, last = keys[0], keys[-1]
    scene.frame_start, scene.frame_end = first, last
    distance, camera_height, x0, span_px, floor_px = _camera_from_shot(labels, keys, focal_px, size, height_m)
    camera_obj.location = (0.0, -distance, camera_height)
    camera_obj.rotation_mode = 'XYZ'
    camera_obj.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
    walker.location = (x0, 0.0, 0.0)
    _log(f"1/5 {os.path.basename(clip_path)} loaded, {count} feature lines from {os.path.basename(features_path)} on key "
         f"frames {keys[0]}-{keys[-1]} (every {KEY_EVERY}th); focal {focal_px:.0f} px, the walker scaled to {height_m:.2f} m; "
         f"camera level, {distance:.2f} m from her, {camera_height:.2f} m over the floor")

    # The fair figure: a walker solved from every other key frame's lines, scored on the others.
    held = _add_walker(bpy, scene, "Held Out", height_m, x0)
    held.vas.clip, held.vas.camera = clip, camera_obj
    seen = set(keys[::2]) | {keys[-1]}
    kept = [feature_store.read(item, size) for item in walker.vas.features if item.frame in seen]
    _import(bpy.context, held, kept, size)
    floor_offsets, solve_s = [], 0.0
    for _ in range(FLOOR_ROUNDS):
        # The camera's height from the planted feet: the solve's lowest foot point over the key frames
        # (median) is where the floor really lies; the camera moves by that and the walk is solved again.
        solve_s += _solve(bpy, scene, walker, first, last)
        offset = _floor_offset(scene, walker, keys)
        floor_offsets.append(round(offset, 4))
        camera_obj.location.z -= offset
        camera_height -= offset
    solve_s += _solve(bpy, scene, walker, first, last)
    floor_offsets.append(round(_floor_offset(scene, walker, keys), 4))
    holdout_s = _solve(bpy, scene, held, first, last)
    # The pose model between the same key frames, every frame solved.
    detected = _add_walker(bpy, scene, "Pose Model", height_m, x0)
    detected.vas.clip, detected.vas.camera, detected.vas.track_method = clip, camera_obj, 'POSE_MODEL'
    _import(bpy.context, detected, kept, size)
    bpy.context.view_layer.objects.active = detected
    track_started = time.perf_counter()
    if bpy.ops.vas.track_features(frame_start=first, frame_end=last) != {'FINISHED'}:
        raise UserError("Tracking the pose model's walker did not finish")
    pose_model_track_s = time.perf_counter() - track_started
    pose_model_solve_s = _solve(bpy, scene, detected, first, last)
    summary_line = body.rig_body(walker, rig.skeleton(walker)).summary
    _log(f"2/5 solved the key frames {FLOOR_ROUNDS + 1} times in {solve_s:.1f} s, the camera moved to the planted feet "
         f"between ({summary_line}); camera {camera_height:.2f} m over the floor; the hold-out solve from "
         f"{len(seen)} of them in {holdout_s:.1f} s; the pose model over frames {first}-{last} in {pose_model_track_s:.1f} s, "
         f"every frame solved in {pose_model_solve_s:.1f} s")

    roles = body.recognised(walker, rig.skeleton(walker))
    bones = body_bones(roles.names, roles.role, roles.side)
    ends = {j: joint_end(j, bones) for j in next(iter(labels.values())) if joint_end(j, bones) is not None}
    rest_lengths = {b.name: b.length * walker.scale[0] for b in walker.data.bones}
    clip_frames = _read_clip(clip_path, first, last)
    overlays, per_frame, centres = [], [], []
    floor_z = walker.vas.ground_height
    scene.camera = camera_obj
    for i, frame in enumerate(range(first, last + 1)):
        scene.frame_set(frame)
        image = clip_frames[i].copy()
        draw_lines(image, overlay_lines(bpy, scene, frame, size, walker))
        overlays.append(image)
        predicted = _joint_pixels(bpy.context, walker, ends)
        centres.append(float(np.mean([p[0] for p in predicted.values()])))
        lengths = {n: float(np.linalg.norm(e[1] - e[0])) for n, e in _world_ends(walker, rest_lengths).items()}
        entry = {"frame": frame, "key_frame": frame in keys,
                 "hips_y_m": round(float((walker.matrix_world @ walker.pose.bones[0].head)[1]), 4),
                 "bone_length_change_mm": round(1000.0 * max(abs(lengths[n] - rest_lengths[n]) for n in lengths), 4),
                 "foot_height_m": {s: round(h, 4) for s, h in _contact(walker, bones, floor_z).items()}}
        entry["contact"] = sorted(s for s, h in entry["foot_height_m"].items() if h < CONTACT_M)
        if frame in labels:
            entry["reprojection_px"] = {j: round(e, 3) for j, e in _errors(predicted, labels[frame]).items()}
            entry["held_out_reprojection_px"] = {j: round(e, 3) for j, e in
                                                 _errors(_joint_pixels(bpy.context, held, ends), labels[frame]).items()}
            entry["pose_model_reprojection_px"] = {j: round(e, 3) for j, e in
                                                   _errors(_joint_pixels(bpy.context, detected, ends), labels[frame]).items()}
            entry["held_out_frame"] = frame not in seen
        per_frame.append(entry)
    _log(f"3/5 the rig drawn over {len(overlays)} frames of the clip")

    for obj in scene.objects:
        obj.hide_render = obj.type == 'MESH' and obj.parent is not walker
    depth_y = float(np.mean([e["hips_y_m"] for e in per_frame]))
    floor = _floor(bpy, scene, (x0, depth_y), (8.0, 3.0))
    side_camera = _side_camera(bpy, scene, depth_y, 0.0)
    scene.camera = side_camera
    scene.render.resolution_x, scene.render.resolution_y = SIDE_VIEW_SIZE
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    set_png_output(scene.render)
    used_engine = use_engine(scene, engine)
    render_started = time.perf_counter()
    sides = []
    with tempfile.TemporaryDirectory(prefix="vas-footage-") as tmp:
        for frame in range(first, last + 1):
            # The side camera follows her along the walk, so only her depth moves her left or right.
            scene.frame_set(frame)
            aim_side_camera(side_camera, (np.array(walker.matrix_world @ walker.pose.bones[0].head)[0], depth_y, 0.0))
            sides.append(mark_side_view(render_frame(bpy, scene, frame, tmp)[..., :3], side_camera, scene))
    render_s = time.perf_counter() - render_started
    _log(f"4/5 side view rendered with {used_engine} in {render_s:.1f} s")

    import cv2

    result_size = (size[0] + SIDE_VIEW_SIZE[0], size[1])
    combined = [np.hstack([o, cv2.resize(s, (SIDE_VIEW_SIZE[0], size[1]))]) for o, s in zip(overlays, sides)]
    result_path = os.path.join(output_dir, "result.mp4")
    with files.replacing(result_path, "the video", files.check_video(len(combined))) as temporary:
        with mp4_writer(temporary, clip.fps or 30.0, result_size, "OpenCV cannot start an MP4 video there") as writer:
            for image in combined:
                writer.write(image)
    labelled = [i for i, e in enumerate(per_frame) if "reprojection_px" in e]
    picks = [labelled[k] for k in np.linspace(0, len(labelled) - 1, min(5, len(labelled))).round().astype(int)]
    _contact_sheet(overlays, sides, centres, picks, os.path.join(output_dir, "contact_sheet.png"))

    scene.camera = camera_obj
    scene.render.resolution_x, scene.render.resolution_y = size
    floor.hide_render = False
    files.save_blend(bpy, os.path.join(output_dir, "footage.blend"), "the demo's scene")

    on_keys = [e for e in per_frame if "reprojection_px" in e]
    all_errors = [v for e in on_keys for v in e["reprojection_px"].values()]
    held_errors = [v for e in on_keys if e["held_out_frame"] for v in e["held_out_reprojection_px"].values()]
    detected_errors = [v for e in on_keys if e["held_out_frame"] for v in e["pose_model_reprojection_px"].values()]
    by_joint = {j: _stats(e["reprojection_px"][j] for e in on_keys if j in e["reprojection_px"]) for j in ends}
    summary = {
        "frames": [first, last],
        "key_frames": keys,
        "reprojection_vs_labels": _stats(all_errors),
        "held_out_frames": sorted(set(keys) - seen),
        "held_out_reprojection_vs_labels": _stats(held_errors),
        "pose_model_held_out_reprojection_vs_labels": _stats(detected_errors),
        "focal_px": round(focal_px, 3),
        "focal_source": "the feature file's camera: Sports2D's guess for its demo, 2520 px at 1768 px wide, scaled to the clip"
                        if abs(focal_px - file_focal) < 1e-3 else "asked (--focal-px)",
        "height_m": height_m,
        "height_source": "typed (--height; one view cannot tell size from distance: the height only scales the depth)",
        "camera": {"distance_m": round(distance, 3), "height_m": round(camera_height, 3), "tilt_deg": 0.0,
                   "floor_offsets_m": floor_offsets,
                   "how": "placed from the shot: level (assumed), at the distance where the walker's height spans her "
                          f"{span_px:.1f} px (head top to the lower toe tip, median of the key frames) and at the height "
                          f"where the floor lies under the toes' row {floor_px:.1f} px (median), then lowered or raised by "
                          "the solved rig's lowest foot point over the key frames (median; floor_offsets_m, the last "
                          "after the final solve)"},
        "bone_length_change_max_mm": max(e["bone_length_change_mm"] for e in per_frame),
        "frames_with_a_foot_on_the_floor": sum(bool(e["contact"]) for e in per_frame),
        "engine": used_engine,
        "solve_s": round(solve_s, 3),
        "holdout_solve_s": round(holdout_s, 3),
        "pose_model_track_s": round(pose_model_track_s, 3),
        "pose_model_solve_s": round(pose_model_solve_s, 3),
        "side_view_render_s": round(render_s, 3),
        "total_s": round(time.perf_counter() - started, 3),
    }
    report = {
        "summary": summary,
        "scoring": "The feature lines were made from these labels (their visible joints, on every 10th frame), so "
                   "reprojection_vs_labels on those frames measures the fit, not an independent check; "
                   "held_out_reprojection_vs_labels is a second walker solved from every other key frame's lines only, "
                   "scored on the key frames it never saw (Blender's interpolation of its keys there); "
                   "pose_model_held_out_reprojection_vs_labels is a third walker given the same lines, tracked with the "
                   "pose model over the range and solved on every frame, scored on the same frames. Pixels of the "
                   "884x496 clip (double them for the 1768x994 video the labels were made on).",
        "per_joint": by_joint,
        # Every file the demo read: all shipped with a clone (nothing from ../shared).
        "inputs": [os.path.relpath(p, PACKAGE_ROOT) for p in (clip_path, features_path, labels_path)],
        "settings": settings_of(walker),
        "body_model": summary_line,
        "frames": per_frame,
    }
    files.write_text(os.path.join(output_dir, "report.json"), json.dumps(report, indent=2), "the demo's report")
    fit, fair = summary["reprojection_vs_labels"], summary["held_out_reprojection_vs_labels"]
    # The last step is the run's summary: on stdout, where every command's summary goes.
    say(f"demo --footage: 5/5 result.mp4, contact_sheet.png, report.json and footage.blend written: the solved joints "
         f"{fit['median_px']} px from the labels (median, key frames; p90 {fit['p90_px']}), {fair['median_px']} px on "
         f"the held-out key frames ({summary['pose_model_held_out_reprojection_vs_labels']['median_px']} px with the pose "
         f"model between); {summary['total_s']:.0f} s in all")
    return summary
