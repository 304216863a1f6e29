"""The walking demo: film the sample walker, solve it back from the video, render the result.

Stages (each prints a progress line):

1. ``Truth``: the sample walker keyed with the procedural walk.
2. ``input.mp4``: Truth rendered headless from a three-quarter camera (Workbench, Cycles when
   Workbench cannot start), on a transparent film so the same render gives Truth's silhouette.
3. Feature lines as a careful user draws them with the draw tool's defaults: bone head and tail
   from Truth's projection with 1 px noise, on every 12th frame and the last, and tracked through
   the video in between (``vas.track_features``, the Track button's range).
4. The video loaded as the clip (``vas.load_video``), the lines put on ``Actor``, a Sample Walker
   added as the Add menu adds it (``vas.add_sample_rig``), the solve of the scene's range with the
   Actor's settings (``vas.solve``, Solve Scene Range).
5. ``result.mp4``: the input with the solved Actor and the feature lines drawn over it;
   ``side.mp4``: Truth and Actor seen from the side (orthographic, at 90 degrees to the video
   camera), bodies and bones in their colours; ``contact_sheet.png``: six frames, input above
   result; ``curves.png``: the per-frame errors and the residual over time.
6. ``report.json`` (summary, settings, the outputs and per-frame figures) and ``walk.blend``.

With two views (``demo --views 2``) a second camera, placed ``SECOND_AZIMUTH_DEG`` round from the
first and known to the solve, films Truth too (``input_view2.mp4``); its video is the Actor's second
view (``vas.load_video`` with its camera), its key-frame lines are drawn the same way and every view
is tracked (the Track operator's Every View). The first view alone is solved first (the second
view's lines set aside), then both together; the report gives both solves' figures side by side.
With ``--calibrate`` the second camera is moved off first (``CALIBRATION_START_DEG``) and
calibrated from the person (``ops_solve.calibrate_views``, the ``calibrate`` command's) before the
two-view solve; the report says how far from the placed camera the calibration ended.

Everything goes through the extension's public operators with the settings a Sample Walker has
when added from the Add menu, so the demo's figures are what a user gets; the report's
``settings`` block lists the settings the solve and the tracker used.
"""
import json
import os
import sys
import tempfile
import time

import numpy as np

from . import coords, draw_tool, feature_store, files, ops_features
from .errors import UserError
from .terminal import say
from .ops_track import tracking_frame_range
from .rendering import (aim_side_camera, camera_view_pixels, draw_lines, mark_side_view, mp4_writer, overlay_lines,
                        render_frame, set_png_output, side_camera, use_engine)

FPS = 24
IMAGE_SIZE = (640, 360)
KEY_EVERY = 12
NOISE_PX = 1.0
BACKGROUND_BGR = (64, 60, 58)
SEED = 131
# Three-quarter view: ahead of the walker and to its left, at chest height, 50 mm lens.
CAMERA_AZIMUTH_DEG = 45.0
CAMERA_DISTANCE_M = 7.5
CAMERA_HEIGHT_M = 1.3
LENS_MM = 50.0
# The side view: an orthographic camera at 90 degrees to the video camera's, following Truth's hips,
# this many metres top to bottom; Truth and Actor in these colours (RGB; Workbench object colours).
SIDE_VIEW_SIZE = (360, 360)
SIDE_VIEW_SPAN_M = 2.4
TRUTH_RGB = (0.35, 0.6, 0.95)
ACTOR_RGB = (1.0, 0.55, 0.15)
CURVES_SIZE = (960, 600)
# What the demo writes into its folder, and what each is (the report lists them).
OUTPUTS = ("input.mp4", "result.mp4", "side.mp4", "contact_sheet.png", "curves.png", "walk.blend", "report.json")
# The second view (``--views 2``): a camera like the first, this far round the walk (ahead and to the walker's right).
SECOND_AZIMUTH_DEG = CAMERA_AZIMUTH_DEG - 90.0
SECOND_INPUT = "input_view2.mp4"
# With --calibrate the solve is not given the second camera: it starts turned this many degrees
# where it stands and this much further from the walk's middle, and is calibrated from the person.
CALIBRATION_START_DEG, CALIBRATION_START_FARTHER = 10.0, 0.10
OUTPUT_NOTES = {
    "input.mp4": "Truth filmed by the video camera: the footage the Actor is solved from",
    "result.mp4": "the input with the solved Actor and its feature lines drawn over it",
    "side.mp4": f"Truth (blue) and Actor (orange) seen from the side, at 90 degrees to the video camera, "
                f"{SIDE_VIEW_SIZE[0]}x{SIDE_VIEW_SIZE[1]} px, orthographic, following Truth: the depth error runs left-right",
    "contact_sheet.png": "six frames, input above result",
    "curves.png": "per frame: mean and worst joint error (mm), foot slide (mm a frame) and reprojection rms (px)",
    "walk.blend": "the scene: Truth, Actor with its feature lines and solve, the video and side cameras",
    "report.json": "summary, settings and per-frame figures",
}


def _log(message):
    print(f"demo: {message}", file=sys.stderr, flush=True)


def _look_at(obj, target):
    from mathutils import Vector

    direction = Vector(target) - obj.location
    obj.rotation_mode = 'QUATERNION'
    obj.rotation_quaternion = direction.to_track_quat('-Z', 'Y')


def _camera(bpy, scene, path_start, path_end, azimuth_deg=CAMERA_AZIMUTH_DEG, name="Video Camera"):
    """The three-quarter camera (or another at ``azimuth_deg``) aimed at the middle of the walk, made the scene's."""
    middle = (np.asarray(path_start) + np.asarray(path_end)) / 2.0 + np.array([0.0, 0.0, 0.9])
    azimuth = np.radians(azimuth_deg)
    # The walker faces -Y; its left is +X. The camera stands ahead-left, looking back at it.
    offset = CAMERA_DISTANCE_M * np.array([np.sin(azimuth), -np.cos(azimuth), 0.0])
    data = bpy.data.cameras.new(name)
    data.lens, data.sensor_width, data.sensor_fit = LENS_MM, 36.0, 'HORIZONTAL'
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    obj.location = tuple(middle + offset + np.array([0.0, 0.0, CAMERA_HEIGHT_M - 0.9]))
    _look_at(obj, tuple(middle))
    scene.camera = obj
    return obj


def check_folder(output_dir, outputs=OUTPUTS, inputs=()):
    """Refuse a folder that holds files other than an earlier demo's (a ``report.json`` with a
    summary): the demo would overwrite them; and any of ``outputs`` that is one of ``inputs``."""
    files.check_outputs([(f"demo output {name}", os.path.join(output_dir, name)) for name in outputs], inputs)
    held = sorted(os.listdir(output_dir))
    if not held:
        return
    try:
        with open(os.path.join(output_dir, "report.json"), encoding="utf-8") as f:
            earlier = "summary" in json.load(f)
    except (OSError, ValueError, TypeError):
        earlier = False
    if not earlier:
        shown = ", ".join(held[:5]) + (f" and {len(held) - 5} more" if len(held) > 5 else "")
        raise UserError(f"The demo's folder '{output_dir}' holds files that are not an earlier demo's ({shown}), which the demo "
                        "would overwrite: give an empty or new folder with --output")


def _clean_scene(bpy, frames):
    bpy.ops.wm.read_homefile(app_template="")
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, frames
    scene.render.resolution_x, scene.render.resolution_y = IMAGE_SIZE
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    set_png_output(scene.render, alpha=True)
    shading = scene.display.shading
    shading.light, shading.color_type = 'STUDIO', 'VERTEX'
    shading.show_cavity = True
    return scene


def _joints(armature):
    """(J, 3) world positions of every bone's head and tail on the current frame."""
    world = np.array(armature.matrix_world)
    ends = np.array([[tuple(b.head), tuple(b.tail)] for b in armature.pose.bones]).reshape(-1, 3)
    return ends @ world[:3, :3].T + world[:3, 3]


def _foot_slides(armature, truth_joints, solved_joints):
    """Per frame from the second, the mean mm the solved rig's foot and toe ends moved since the
    frame before, over the ends the truth holds planted (within 2 cm of the floor, z = 0, and
    moving under 5 mm a frame); None on frames with none planted."""
    feet = [i for i, bone in enumerate(armature.pose.bones) if any(word in bone.name.lower() for word in ("foot", "toe"))]
    ends = np.array([[2 * i, 2 * i + 1] for i in feet]).ravel()
    truth, solved = np.asarray(truth_joints)[:, ends], np.asarray(solved_joints)[:, ends]
    planted = (truth[1:, :, 2] < 0.02) & (truth[:-1, :, 2] < 0.02) & (np.linalg.norm(truth[1:] - truth[:-1], axis=-1) < 0.005)
    moved = np.linalg.norm(solved[1:] - solved[:-1], axis=-1) * 1000.0
    return [float(m[p].mean()) if p.any() else None for m, p in zip(moved, planted)]


def _truth_lines(bpy, scene, truth, camera_obj, frames):
    """{frame: (B, 2, 2) normalised endpoints}: Truth's bones (head, tail) projected exactly."""
    camera = coords.solver_camera(camera_obj.data, scene.render, IMAGE_SIZE)
    lines = {}
    for frame in frames:
        scene.frame_set(frame)
        pose, scale = coords.camera_from_armature(camera_obj, truth)
        ends = np.array([[tuple(b.head), tuple(b.tail)] for b in truth.pose.bones])
        lines[frame] = coords.pixels_to_normalised(coords.project(camera, pose, scale, ends), IMAGE_SIZE)
    return lines


ERROR_PARTS = ("root_error_mm", "root_relative_mpjpe_mm", "depth_error_mm")


def _error_parts(error, view_axis):
    """Where a frame's joint errors (J, 3) lie, in mm: the root's (the first joint, Hips' head),
    the mean error of the joints relative to the root (the pose itself), and the mean error along
    the camera's viewing direction (what a single view barely sees)."""
    return {
        "root_error_mm": float(np.linalg.norm(error[0]) * 1000.0),
        "root_relative_mpjpe_mm": float(np.linalg.norm(error - error[0], axis=1).mean() * 1000.0),
        "depth_error_mm": float(np.abs(error @ view_axis).mean() * 1000.0),
    }


def _tracking_errors(actor, exact, view=None):
    """Pixel distances of every tracked endpoint (of ``view``, when given) from Truth's exact
    projection, and whether its line is doubted (below the confidence the Feature Tracking panel
    lists), per endpoint."""
    bones = {b.name: i for i, b in enumerate(actor.data.bones)}
    tracked = feature_store.tracked_lines(actor, view)
    if not tracked:
        return np.zeros(0), np.zeros(0, bool)
    got = np.stack([f.image for f in tracked])
    want = np.stack([exact[f.frame][bones[f.bone]] for f in tracked])
    doubted = np.repeat([f.confidence < feature_store.LOW_CONFIDENCE for f in tracked], 2)
    return np.linalg.norm((got - want) * IMAGE_SIZE, axis=-1).ravel(), doubted


def _add_lines(actor, lines, view=0):
    """The user's lines, one per bone dragged from its head to its tail, on each frame of ``lines`` in
    ``view``: made as the draw tool makes a drag (``ops_features.apply_edit``) with its Lines End at
    Joints setting."""
    bones = [b.name for b in actor.data.bones]
    features = feature_store.features_of(actor)
    for frame, ends in lines.items():
        for bone, (head, tail) in zip(bones, ends):
            state = draw_tool.begin(draw_tool.DRAG_LINES, bone, frame, actor.vas.draw_joint_lines)
            ops_features.apply_edit(features, frame, draw_tool.AddLine(bone, tuple(head), tuple(tail), state.joints, True), view)


# The settings the report always names, whether or not they are the defaults.
NAMED_SETTINGS = ("use_ground", "use_smoothing", "solve_both_ways", "use_depth_pull", "body_model", "solve_mode")
# The actor's properties that are not solve or track settings: data, and where the panels are.
_NOT_SETTINGS = {"clip", "camera", "features", "active_bone", "active_bone_index", "active_feature_index", "depth_hints", "depth_decisions",
                 "foot_ends", "views", "shown_view"}


def settings_of(armature):
    """{name: value} of the armature's solve, track and draw settings that differ from their
    defaults, and of ``NAMED_SETTINGS`` always: what the report says the demo used."""
    settings = armature.vas
    used = {}
    for prop in settings.bl_rna.properties:
        name = prop.identifier
        if name == "rna_type" or name in _NOT_SETTINGS or prop.type not in {'BOOLEAN', 'INT', 'FLOAT', 'ENUM', 'STRING'}:
            continue
        value = getattr(settings, name)
        if name in NAMED_SETTINGS or value != prop.default:
            used[name] = round(value, 6) if isinstance(value, float) else value
    return used


def add_walker(bpy, scene, name):
    """A Sample Walker added as the Add menu adds it (at the 3D cursor, its settings the menu's), made
    active and named ``name``."""
    scene.cursor.location = (0.0, 0.0, 0.0)
    if bpy.ops.vas.add_sample_rig() != {'FINISHED'}:
        raise UserError("Adding the Sample Walker did not finish")
    walker = bpy.context.active_object
    walker.name = walker.data.name = name
    for child in walker.children:
        child.name = f"{name} Body"
    return walker


def _only_visible(scene, visible):
    """Hide every mesh but those of ``visible`` (an armature) from the render."""
    for obj in scene.objects:
        if obj.type == 'MESH':
            obj.hide_render = obj.parent is not visible


def _composite(rgba, background_bgr):
    alpha = rgba[..., 3:4].astype(np.float32) / 255.0
    return (rgba[..., :3] * alpha + np.array(background_bgr, np.float32) * (1.0 - alpha)).astype(np.uint8)


def _mask(rgba):
    return rgba[..., 3] > 127


def _correlation(a, b):
    """Pearson r of two per-frame series over the frames where both are finite (None if undefined)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    both = np.isfinite(a) & np.isfinite(b)
    if both.sum() < 3 or np.std(a[both]) == 0.0 or np.std(b[both]) == 0.0:
        return None
    return float(np.corrcoef(a[both], b[both])[0, 1])


def _r_text(r):
    return "undefined" if r is None else f"{r:.2f}"


def _iou(a, b):
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def _crop_around(mask, shape, size):
    """(rows, cols) slices of a ``size`` (w, h) window centred on the mask, kept inside the image."""
    w, h = size
    ys, xs = np.nonzero(mask)
    cy, cx = (int(ys.mean()), int(xs.mean())) if len(ys) else (shape[0] // 2, shape[1] // 2)
    top = min(max(cy - h // 2, 0), shape[0] - h)
    left = min(max(cx - w // 2, 0), shape[1] - w)
    return slice(top, top + h), slice(left, left + w)


def _contact_sheet(inputs, results, masks, path, crop=(200, 320)):
    """Six frames, input above result, each cropped around the walker."""
    import cv2

    picks = np.linspace(0, len(inputs) - 1, 6).round().astype(int)
    columns = []
    for i in picks:
        rows, cols = _crop_around(masks[i], inputs[i].shape, crop)
        columns.append(np.vstack([inputs[i][rows, cols], results[i][rows, cols]]))
    with files.replacing(path, "the contact sheet") as temporary:
        if not cv2.imwrite(temporary, np.hstack(columns)):
            raise OSError("OpenCV could not write it")


def _write_video(path, images, size=IMAGE_SIZE):
    with files.replacing(path, "the video", files.check_video(len(images))) as temporary:
        with mp4_writer(temporary, FPS, size, "OpenCV cannot start an MP4 video there") as writer:
            for image in images:
                writer.write(image)


def _bgr(rgb):
    return tuple(int(round(255 * c)) for c in reversed(rgb))


def _side_view(bpy, scene, video_camera, truth, actor, frame_numbers, directory):
    """[BGR frame] of Truth and Actor seen from the side (``SIDE_VIEW_SIZE``): their bodies in their
    colours (Workbench object colours; grey under Cycles), each rig's bones drawn over them as lines
    in the same colours, the floor's line and which way the video camera is. Leaves the scene's
    camera, resolution and shading as it found them; the side camera stays in the scene."""
    shading = scene.display.shading
    saved = (scene.camera, scene.render.resolution_x, scene.render.resolution_y, shading.color_type,
             shading.show_cavity, scene.display.render_aa)
    camera = side_camera(bpy, scene, SIDE_VIEW_SPAN_M, np.radians(CAMERA_AZIMUTH_DEG + 90.0))
    rigs = ((truth, TRUTH_RGB, "Truth"), (actor, ACTOR_RGB, "Actor"))
    for obj in scene.objects:
        if obj.type == 'MESH':
            obj.hide_render = obj.parent not in (truth, actor)
            for rig, rgb, _ in rigs:
                if obj.parent is rig:
                    obj.color = (*rgb, 1.0)
    # Flat colours and one sample: the side view is for where the rigs are, and stays cheap.
    shading.color_type, shading.show_cavity, scene.display.render_aa = 'OBJECT', False, 'FXAA'
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y = SIDE_VIEW_SIZE
    frames = []
    try:
        for frame in frame_numbers:
            scene.frame_set(frame)
            aim_side_camera(camera, np.array(truth.matrix_world @ truth.pose.bones[0].head))
            rgba = render_frame(bpy, scene, frame, directory)
            image = _composite(rgba, BACKGROUND_BGR)
            camera_x = camera_view_pixels(scene, camera, [tuple(video_camera.location)], SIDE_VIEW_SIZE)[0, 0]
            mark_side_view(image, camera, scene, "<- to the camera" if camera_x < SIDE_VIEW_SIZE[0] / 2 else "to the camera ->")
            for row, (rig, rgb, name) in enumerate(rigs):
                ends = camera_view_pixels(scene, camera, _joints(rig), SIDE_VIEW_SIZE).reshape(-1, 2, 2)
                draw_lines(image, [(a, b, _bgr(rgb)) for a, b in ends])
                _text(image, name, (SIDE_VIEW_SIZE[0] - 60, 18 + 18 * row), _bgr(rgb))
            frames.append(image)
    finally:
        (scene.camera, scene.render.resolution_x, scene.render.resolution_y, shading.color_type,
         shading.show_cavity, scene.display.render_aa) = saved
    return frames


def _text(image, text, origin, colour=(220, 220, 220), scale=0.45):
    import cv2

    cv2.putText(image, text, tuple(int(v) for v in origin), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _ticks(top):
    """Round tick values from 0 to at least ``top`` (at most 7 of them)."""
    top = max(float(top), 1e-6)
    step = 10.0 ** np.floor(np.log10(top / 5.0))
    step *= next(m for m in (1, 2, 5, 10) if top / (step * m) <= 6)
    return np.arange(0.0, top + step * 0.999, step)


# (report key, legend, BGR) of each panel of curves.png, top to bottom, with its axis label.
CURVE_PANELS = (
    ("millimetres", (("mpjpe_mm", "mean joint error (mm)", (80, 180, 255)),
                     ("max_joint_error_mm", "worst joint error (mm)", (60, 60, 230)),
                     ("foot_slide_mm", "foot slide (mm a frame, planted feet)", (90, 200, 90)))),
    ("pixels", (("reprojection_rms_px", "reprojection rms (px)", (230, 160, 60)),
                ("doubt_px", "doubt (px)", (200, 80, 200)))),
)


def _plot_panel(image, rect, frames, series, y_label):
    """Draw a panel of curves over ``frames`` into ``rect`` (left, top, right, bottom) of ``image``:
    axes with ticks and labels, a line per (values, legend, BGR) of ``series`` (None: no point), a legend."""
    import cv2

    left, top, right, bottom = rect
    values = [v for vs, _, _ in series for v in vs if v is not None and np.isfinite(v)]
    ticks = _ticks(max(values) if values else 1.0)
    first, last = frames[0], max(frames[-1], frames[0] + 1)

    def at(frame, value):
        return (int(round(left + (frame - first) / (last - first) * (right - left))),
                int(round(bottom - value / ticks[-1] * (bottom - top))))

    grid, axis = (78, 74, 72), (200, 200, 200)
    for tick in ticks:
        y = at(first, tick)[1]
        cv2.line(image, (left, y), (right, y), grid, 1)
        _text(image, f"{tick:g}", (left - 8 - 8 * len(f"{tick:g}"), y + 4))
    for frame in _ticks(last)[::1]:
        if first <= frame <= last:
            x = at(frame, 0)[0]
            cv2.line(image, (x, bottom), (x, bottom + 5), axis, 1)
            _text(image, f"{frame:g}", (x - 4 * len(f"{frame:g}"), bottom + 20))
    cv2.line(image, (left, top), (left, bottom), axis, 1)
    cv2.line(image, (left, bottom), (right, bottom), axis, 1)
    _text(image, y_label, (left - 55, top - 10))
    for k, (vs, legend, colour) in enumerate(series):
        points = [at(f, v) if v is not None and np.isfinite(v) else None for f, v in zip(frames, vs)]
        for a, b in zip(points, points[1:]):
            if a is not None and b is not None:
                cv2.line(image, a, b, colour, 2, cv2.LINE_AA)
        for p in points:
            if p is not None:
                cv2.circle(image, p, 2, colour, -1, cv2.LINE_AA)
        y = top + 16 + 20 * k
        cv2.line(image, (right - 300, y - 4), (right - 270, y - 4), colour, 2, cv2.LINE_AA)
        _text(image, legend, (right - 262, y))


def _curves(per_frame, path, size=CURVES_SIZE):
    """curves.png: ``CURVE_PANELS`` over the frames of ``per_frame``, drawn with OpenCV."""
    import cv2

    w, h = size
    image = np.full((h, w, 3), BACKGROUND_BGR, np.uint8)
    _text(image, "The demo's errors per frame (Actor against Truth)", (20, 24), scale=0.6)
    frames = [p["frame"] for p in per_frame]
    panel_h = (h - 70 - 50 * len(CURVE_PANELS)) // len(CURVE_PANELS)
    top = 60
    for label, series in CURVE_PANELS:
        _plot_panel(image, (90, top, w - 30, top + panel_h), frames,
                    [([p.get(key) for p in per_frame], legend, colour) for key, legend, colour in series], label)
        top += panel_h + 50
    _text(image, "frame", (w // 2 - 20, h - 8))
    with files.replacing(path, "the curves") as temporary:
        if not cv2.imwrite(temporary, image):
            raise OSError("OpenCV could not write it")


def _view_reprojection(actor, view, frames):
    """Per frame, the rms (px) of the last solve's residuals of the lines in ``view`` it used, None
    on frames where it used none (every line counted alike: the tracked lines the robust loss
    discounts too, so above the frame's residual)."""
    by_frame = {}
    for item in feature_store.features_of(actor):
        if item.view == view and item.enabled and item.weight > 0.0 and feature_store.residual(item) is not None:
            by_frame.setdefault(item.frame, []).append(item.residual_px)
    return [float(np.sqrt(np.mean(np.square(by_frame[f])))) if f in by_frame else None for f in frames]


def _mm(value):
    return "n/a" if value is None else f"{value:.1f} mm"


def _rms(values):
    kept = [v for v in values if v is not None]
    return float(np.sqrt(np.mean(np.square(kept)))) if kept else None


def _set_aside(actor, view, size):
    """Take the lines of ``view`` off the Actor: [(Feature, source, confidence)] to put back (``_put_back``)."""
    features = feature_store.features_of(actor)
    held = [(feature_store.read(item, size), item.source, feature_store.confidence(item)) for item in features if item.view == view]
    feature_store.remove(features, [i for i, item in enumerate(features) if item.view == view])
    return held


def _put_back(actor, held, size, view):
    features = feature_store.features_of(actor)
    for feature, source, confidence in held:
        feature_store.add(features, feature, size, source, confidence, view)


def _one_view_solve(bpy, scene, actor, frame_numbers, truth_joints, view_axis, size):
    """Solve the first view alone (the second view's lines set aside, then put back, the solve
    cleared): its figures, as ``run_demo``'s summary names them."""
    held = _set_aside(actor, 1, size)
    started = time.perf_counter()
    try:
        if bpy.ops.vas.solve(frame_start=scene.frame_start, frame_end=scene.frame_end) != {'FINISHED'}:
            raise UserError("Solving the demo's first view alone did not finish")
        solve_s = time.perf_counter() - started
        joints, residuals, depth = [], [], []
        for f, frame in enumerate(frame_numbers):
            scene.frame_set(frame)
            joints.append(_joints(actor))
            residuals.append(float(actor.get("vas_residual_px", float("nan"))))
            depth.append(_error_parts(joints[-1] - truth_joints[f], view_axis)["depth_error_mm"])
        lines_rms = _rms(_view_reprojection(actor, 0, frame_numbers))
        bpy.ops.vas.clear_solve(frame_start=scene.frame_start, frame_end=scene.frame_end)
    finally:
        _put_back(actor, held, size, 1)
    slides = [s for s in _foot_slides(actor, truth_joints, joints) if s is not None]
    return {
        "mpjpe_mm": float(np.mean([np.linalg.norm(j - t, axis=1).mean() * 1000.0 for j, t in zip(joints, truth_joints)])),
        "depth_error_mm": float(np.mean(depth)),
        "reprojection_rms_px": float(np.sqrt(np.nanmean(np.square(residuals)))),
        "first_view_lines_rms_px": lines_rms,
        "foot_slide_mm": float(np.mean(slides)) if slides else None,
        "solve_s": round(solve_s, 3),
    }


def _move_off(camera_obj, middle, degrees, farther):
    """Turn the camera ``degrees`` about the vertical where it stands and take it ``farther`` (a
    fraction of its distance) back from ``middle``: the guess a calibration starts from, as the
    solver's benchmark moves it (``tests/bench/views_bench.py``)."""
    from mathutils import Matrix

    turn = np.array(Matrix.Rotation(np.radians(degrees), 4, 'Z'))
    world = np.array(camera_obj.matrix_world)
    world[:3, :3] = turn[:3, :3] @ world[:3, :3]
    world[:3, 3] = middle + (world[:3, 3] - middle) * (1.0 + farther)
    camera_obj.matrix_world = Matrix(world.tolist())


def _camera_error(placed, camera_obj, middle):
    """(degrees, fraction of the distance to ``middle``) the camera is from the ``placed`` world matrix."""
    got = np.array(camera_obj.matrix_world)
    turn = np.degrees(np.arccos(np.clip((np.trace(got[:3, :3].T @ placed[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    return float(turn), float(np.linalg.norm(got[:3, 3] - placed[:3, 3]) / np.linalg.norm(placed[:3, 3] - middle))


def _calibrate_second(bpy, scene, actor, second, middle):
    """Move the second camera off, calibrate it from the person over the scene's range; the report's entry."""
    from . import ops_solve

    placed = np.array(second.matrix_world)
    _move_off(second, middle, CALIBRATION_START_DEG, CALIBRATION_START_FARTHER)
    bpy.context.view_layer.update()
    start_error = _camera_error(placed, second, middle)
    started = time.perf_counter()
    calibrated = ops_solve.calibrate_views(bpy.context, actor, scene.frame_start, scene.frame_end, from_camera=True)[0]
    seconds = time.perf_counter() - started
    degrees, distance = _camera_error(placed, second, middle)
    return {
        "pose": f"calibrated from the person over frames {scene.frame_start}-{scene.frame_end}, started "
                f"{start_error[0]:.1f} degrees and {100 * start_error[1]:.1f} % of its distance off",
        "status": "calibrated" if calibrated.applied else "did not fit: the solve used the camera moved off",
        "rms_px": float(calibrated.result.rms_px),
        "error_deg": degrees,
        "error_distance_share": distance,
        "calibrate_s": round(seconds, 3),
    }


def run_demo(output_dir, frames=72, engine="workbench", leave_doubted_out=False, views=1, calibrate=False):
    """Run the whole demo into ``output_dir``; return the report's summary dict. leave_doubted_out:
    track with the Actor's Leave Doubted Lines Out (``ops_track``), so the solve leaves out the
    tracked lines the tracker doubts. views: 1, or 2 for a second camera (the module's docstring);
    calibrate: with two views, calibrate the second camera from a guess instead of giving it."""
    import bpy

    from ..sample_rigs.walk import walk_cycle
    from . import sample_rig

    if frames < KEY_EVERY + 1:
        raise UserError(f"The demo needs at least {KEY_EVERY + 1} frames (lines are drawn every {KEY_EVERY}), got {frames}")
    if views not in (1, 2):
        raise UserError(f"The demo films one or two views, not {views}: give --views 1 or 2")
    if calibrate and views != 2:
        raise UserError("--calibrate calibrates the second camera: give --views 2 with it")
    try:
        os.makedirs(output_dir, exist_ok=True)
    except OSError as exc:
        raise UserError(f"Cannot make the demo's folder '{output_dir}' ({exc}): choose another --output") from None
    if not os.access(output_dir, os.W_OK):
        raise UserError(f"The demo's folder '{output_dir}' cannot be written to: choose another --output")
    check_folder(output_dir, OUTPUTS + ((SECOND_INPUT,) if views == 2 else ()))
    started = time.perf_counter()
    rng = np.random.default_rng(SEED)
    frame_numbers = list(range(1, frames + 1))

    scene = _clean_scene(bpy, frames)
    truth = sample_rig.build_walker(bpy.context, "Truth")
    sample_rig.key_walk(truth, walk_cycle(frames, float(FPS)))
    scene.frame_set(frames)
    path_end = np.array(truth.matrix_world @ truth.pose.bones[0].head) * np.array([1.0, 1.0, 0.0])
    camera_obj = _camera(bpy, scene, (0.0, 0.0, 0.0), path_end)
    used_engine = use_engine(scene, engine)
    _log(f"1/6 Truth: the sample walker walks {frames} frames at {FPS} fps")

    input_path = os.path.join(output_dir, "input.mp4")
    truth_masks, inputs = [], []
    with tempfile.TemporaryDirectory(prefix="vas-demo-") as tmp:
        _only_visible(scene, truth)
        for frame in frame_numbers:
            rgba = render_frame(bpy, scene, frame, tmp)
            truth_masks.append(_mask(rgba))
            inputs.append(_composite(rgba, BACKGROUND_BGR))
        _write_video(input_path, inputs)
        second, second_path = None, os.path.join(output_dir, SECOND_INPUT)
        if views == 2:
            second = _camera(bpy, scene, (0.0, 0.0, 0.0), path_end, SECOND_AZIMUTH_DEG, "Second Camera")
            _write_video(second_path, [_composite(render_frame(bpy, scene, frame, tmp), BACKGROUND_BGR) for frame in frame_numbers])
            scene.camera = camera_obj
        _log(f"2/6 input.mp4{' and ' + SECOND_INPUT if views == 2 else ''}: {frames} frames rendered with {used_engine}")

        # Every 12th frame and the last: every tracked frame then lies between two drawn ones.
        key_frames = sorted(set(frame_numbers[::KEY_EVERY]) | {frame_numbers[-1]})
        exact = _truth_lines(bpy, scene, truth, camera_obj, frame_numbers)
        drawn = {frame: exact[frame] + rng.normal(0.0, NOISE_PX, exact[frame].shape) / IMAGE_SIZE for frame in key_frames}
        if views == 2:
            exact_second = _truth_lines(bpy, scene, truth, second, frame_numbers)
            drawn_second = {frame: exact_second[frame] + rng.normal(0.0, NOISE_PX, exact_second[frame].shape) / IMAGE_SIZE
                            for frame in key_frames}
        truth_joints = []
        for frame in frame_numbers:
            scene.frame_set(frame)
            truth_joints.append(_joints(truth))

        actor = add_walker(bpy, scene, "Actor")
        if bpy.ops.vas.load_video(filepath=input_path) != {'FINISHED'}:
            raise UserError("Loading the rendered video failed")
        actor.vas.camera = camera_obj
        # The Feature Tracking panel's switch (off unless asked); Feet on Floor is on for a Sample Walker.
        actor.vas.track_leave_doubted_out = leave_doubted_out
        scene.camera = camera_obj
        _add_lines(actor, drawn)
        if views == 2:
            if bpy.ops.vas.load_video(filepath=second_path, camera=second.name) != {'FINISHED'}:
                raise UserError("Loading the second view's video did not finish")
            _add_lines(actor, drawn_second, view=1)
        tracked_started = time.perf_counter()
        first, last = tracking_frame_range(bpy.context)
        if bpy.ops.vas.track_features(frame_start=first, frame_end=last, all_views=views == 2) != {'FINISHED'}:
            raise UserError("Tracking the demo's feature lines did not finish")
        track_s = time.perf_counter() - tracked_started
        tracking_error_px, doubted = _tracking_errors(actor, exact, view=0 if views == 2 else None)
        if views == 2:
            second_error_px, _ = _tracking_errors(actor, exact_second, view=1)
        trusted_p95 = float(np.percentile(tracking_error_px[~doubted], 95)) if (~doubted).any() else None
        _log(f"3/6 feature lines: drawn on frames {key_frames}, tracked in between in {track_s:.1f} s "
             f"({len(actor.vas.features)} lines; tracked endpoints off the truth by {np.median(tracking_error_px):.2f} px "
             f"median, {np.percentile(tracking_error_px, 95):.2f} px p95; {100 * doubted.mean():.0f} % doubted and listed for "
             f"redrawing" + (")" if trusted_p95 is None else f", the others {trusted_p95:.2f} px p95)"))

        # The camera's viewing direction in world space (Blender cameras look down their -Z).
        view_axis = -np.array(camera_obj.matrix_world)[:3, 2]
        view_axis /= np.linalg.norm(view_axis)
        one_view = second_camera = None
        if views == 2:
            one_view = _one_view_solve(bpy, scene, actor, frame_numbers, truth_joints, view_axis, IMAGE_SIZE)
            _log(f"4/6 the first view alone: MPJPE {one_view['mpjpe_mm']:.1f} mm in {one_view['solve_s']:.1f} s")
            second_camera = {"name": second.name, "degrees_round": abs(CAMERA_AZIMUTH_DEG - SECOND_AZIMUTH_DEG),
                             "pose": "placed: the solve is given the camera that filmed the view"}
            if calibrate:
                middle = path_end / 2.0 + np.array([0.0, 0.0, 0.9])  # where _camera aims
                second_camera.update(_calibrate_second(bpy, scene, actor, second, middle))
                _log(f"4/6 second camera {second_camera['status']}: {second_camera['error_deg']:.2f} degrees and "
                     f"{100 * second_camera['error_distance_share']:.2f} % off, {second_camera['rms_px']:.2f} px, "
                     f"in {second_camera['calibrate_s']:.1f} s")
        solve_started = time.perf_counter()
        if bpy.ops.vas.solve(frame_start=scene.frame_start, frame_end=scene.frame_end) != {'FINISHED'}:
            raise UserError("Solving the demo's walk did not finish")
        solve_s = time.perf_counter() - solve_started
        _log(f"4/6 solved frames 1-{frames} on Actor{' from both views' if views == 2 else ''} in {solve_s:.1f} s")

        _only_visible(scene, actor)
        results, per_frame, solved_joints = [], [], []
        for f, frame in enumerate(frame_numbers):
            rgba = render_frame(bpy, scene, frame, tmp)
            alpha = rgba[..., 3:4].astype(np.float32) / 255.0 * 0.75
            result = (rgba[..., :3] * alpha + inputs[f] * (1.0 - alpha)).astype(np.uint8)
            draw_lines(result, overlay_lines(bpy, scene, frame, IMAGE_SIZE))
            results.append(result)
            solved_joints.append(_joints(actor))
            error = solved_joints[-1] - truth_joints[f]
            joint_error_mm = np.linalg.norm(error, axis=1) * 1000.0
            per_frame.append({
                "frame": frame,
                "mpjpe_mm": float(joint_error_mm.mean()),
                "max_joint_error_mm": float(joint_error_mm.max()),
                **_error_parts(error, view_axis),
                "reprojection_rms_px": float(actor.get("vas_residual_px", float("nan"))),
                "doubt_px": float(actor.get("vas_doubt_px", float("nan"))),
                "silhouette_iou": _iou(truth_masks[f], _mask(rgba)),
            })
        side_started = time.perf_counter()
        sides = _side_view(bpy, scene, camera_obj, truth, actor, frame_numbers, tmp)
        side_s = time.perf_counter() - side_started
    slides = [None] + _foot_slides(actor, truth_joints, solved_joints)
    for entry, slide in zip(per_frame, slides):
        entry["foot_slide_mm"] = slide
    _write_video(os.path.join(output_dir, "result.mp4"), results)
    _write_video(os.path.join(output_dir, "side.mp4"), sides, SIDE_VIEW_SIZE)
    _contact_sheet(inputs, results, truth_masks, os.path.join(output_dir, "contact_sheet.png"))
    _curves(per_frame, os.path.join(output_dir, "curves.png"))
    _log(f"5/6 result.mp4, side.mp4 (side view rendered in {side_s:.1f} s), contact_sheet.png and curves.png written")

    for obj in scene.objects:
        obj.hide_render = False
    scene.frame_set(1)
    files.save_blend(bpy, os.path.join(output_dir, "walk.blend"), "the demo's scene")
    summary = {
        "mpjpe_mm": float(np.mean([p["mpjpe_mm"] for p in per_frame])),
        # Where the joint error lies (see _error_parts): a single view loses depth first.
        **{key: float(np.mean([p[key] for p in per_frame])) for key in ERROR_PARTS},
        "reprojection_rms_px": float(np.sqrt(np.nanmean([p["reprojection_rms_px"] ** 2 for p in per_frame]))),
        "silhouette_iou": float(np.mean([p["silhouette_iou"] for p in per_frame])),
        # How far a planted foot slides a frame (``_foot_slides``), over the frames with one planted.
        "foot_slide_mm": float(np.mean([s for s in slides if s is not None])) if any(s is not None for s in slides) else None,
        # How well each per-frame signal follows the frame's worst joint error (Pearson r).
        **{f"{key}_worst_joint_r": _correlation([p[key] for p in per_frame], [p["max_joint_error_mm"] for p in per_frame])
           for key in ("doubt_px", "reprojection_rms_px")},
        "frames": frames,
        "tracked_lines": int(tracking_error_px.size // 2),
        "tracking_median_px": float(np.median(tracking_error_px)) if tracking_error_px.size else None,
        "tracking_p95_px": float(np.percentile(tracking_error_px, 95)) if tracking_error_px.size else None,
        # The lines the panel lists for redrawing, and how good the others are.
        "tracking_doubted_share": float(doubted.mean()) if doubted.size else None,
        "tracking_p95_trusted_px": trusted_p95,
        "leave_doubted_out": bool(leave_doubted_out),
        # The tracked lines the solve used (all of them unless leave_doubted_out).
        "tracked_lines_used": sum(1 for f in feature_store.tracked_lines(actor) if f.enabled),
        "engine": used_engine,
        "track_s": round(track_s, 3),
        "solve_s": round(solve_s, 3),
        "side_view_s": round(side_s, 3),
        "total_s": round(time.perf_counter() - started, 3),
    }
    outputs = dict(OUTPUT_NOTES)
    if views == 2:
        names = (camera_obj.name, second.name)
        by_view = {name: _view_reprojection(actor, v, frame_numbers) for v, name in enumerate(names)}
        for f, entry in enumerate(per_frame):
            entry["lines_rms_px_by_view"] = {name: values[f] for name, values in by_view.items()}
        summary.update({
            "views": 2,
            "second_camera": second_camera,
            # Each view's lines' residuals, rms per frame then over the frames (``_view_reprojection``).
            "lines_rms_px_by_view": {name: _rms(values) for name, values in by_view.items()},
            "second_view_tracking_median_px": float(np.median(second_error_px)) if second_error_px.size else None,
            "one_view": one_view,
        })
        outputs[SECOND_INPUT] = f"Truth filmed by the second camera, {summary['second_camera']['degrees_round']:g} degrees round: the second view"
    report = {"summary": summary, "settings": settings_of(actor), "outputs": outputs, "frames": per_frame}
    files.write_text(os.path.join(output_dir, "report.json"), json.dumps(report, indent=2),
                     "the demo's report")
    # The last step is the run's summary: on stdout, where every command's summary goes.
    say(f"demo: 6/6 report.json and walk.blend written: MPJPE {summary['mpjpe_mm']:.1f} mm "
         f"(along the line of sight {summary['depth_error_mm']:.1f} mm, root {summary['root_error_mm']:.1f} mm), "
         f"reprojection {summary['reprojection_rms_px']:.2f} px, silhouette IoU {summary['silhouette_iou']:.3f}, "
         f"{summary['total_s']:.0f} s in all; r with the worst joint: doubt {_r_text(summary['doubt_px_worst_joint_r'])}, "
         f"residual {_r_text(summary['reprojection_rms_px_worst_joint_r'])}")
    if views == 2:
        per_view = ", ".join(f"{name} {value:.2f} px" for name, value in summary["lines_rms_px_by_view"].items())
        say(f"demo --views 2: mean joint error {summary['mpjpe_mm']:.1f} mm (first view alone {one_view['mpjpe_mm']:.1f} mm), "
              f"along its line of sight {summary['depth_error_mm']:.1f} mm (alone {one_view['depth_error_mm']:.1f} mm); "
              f"reprojection {summary['reprojection_rms_px']:.2f} px (alone {one_view['reprojection_rms_px']:.2f} px), its lines "
              f"{per_view} (alone {camera_obj.name} {one_view['first_view_lines_rms_px']:.2f} px); foot slide "
              f"{_mm(summary['foot_slide_mm'])} a frame (alone {_mm(one_view['foot_slide_mm'])}); second camera "
              f"{summary['second_camera']['degrees_round']:g} degrees round, {summary['second_camera']['pose']}"
              + ("" if not calibrate else f" ({second_camera['status']}, {second_camera['error_deg']:.2f} degrees and "
                 f"{100 * second_camera['error_distance_share']:.2f} % off)") + f"; {summary['total_s']:.0f} s")
    return summary
