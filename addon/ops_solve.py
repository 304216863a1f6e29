"""Solving: vas.solve, vas.flip_bone, vas.settle_depth_decision (the Depth Review's Keep and Flip), vas.clear_solve.

A solve has three steps so the long middle one can run off the main thread: ``prepare`` reads
Blender data into plain arrays (main thread), ``run`` is the pure solver (any thread),
``apply`` keys the result (main thread). Scripts and the command line run the three in a row
(``solve``); the interactive operator runs ``run`` in a worker thread while a modal timer shows
progress and Esc cancels, and keys nothing unless the whole range finished.
"""
import threading
from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from . import body, coords, feature_store, hint_store, keying, rig, status
from ..solver.depth_hints import DepthHint
from ..solver.doubt import foot_ends, frame_doubts, stance_bones
from ..solver.resample import on_scene_frames
from .errors import UserError, reports_user_errors
from .properties import (SOLVE_MODE_ITEMS, ArmatureOperator, active_armature, actor_clip, actor_views, check_view, solver_mode,
                         view_clock, view_name)

# Ranges at least this long solve in the background with a progress bar when run interactively.
MODAL_MIN_FRAMES = 8
_KEYED_BONE_STATUSES = ("solved", "ambiguous")
# Bones named with one of these (any case) stand on the floor when Floor Bones is empty.
_GROUND_WORDS = ("foot", "toe", "ankle")
# The body model's roles whose depth the Depth Review lists (the limbs that swing through the plane facing the camera).
LIMB_ROLES = ("thigh", "shin", "foot", "upper_arm", "forearm")


@dataclass
class SolveJob:
    """Everything the solver needs, as plain values: safe to hand to another thread."""

    armature_name: str
    skeleton: object
    # One Camera and one Pose, or {frame: ...} of each when the camera or the armature moves (``transforms``).
    camera: object
    camera_from_armature: object
    scale: float
    features: object
    frames: np.ndarray
    mode: str
    settings: object
    initial: object
    smooth: bool = False
    restarts: int = 1
    both_ways: bool = False
    # The range asked for, when it was cut to the frames with lines (first, last), else None.
    asked: tuple = None
    # The body model the skeleton comes from (``body.RigBody``): poses convert through it to the rig's bone frames.
    body: object = None
    # Said before solving: the bone constraints that override the solve's keys (``overriding_constraints``).
    warning: str = ""
    # The armature's depth hints on the frames to solve (``solver.depth_hints.DepthHint``, bones by name).
    hints: tuple = ()
    # {frame: (4, 4)} the armature's world matrix on each frame with lines (``transforms``' worlds).
    worlds: dict = None
    # With several views: camera, camera_from_armature and features are lists, one entry per view with
    # features, named here (``properties.view_name``); () for one view.
    view_names: tuple = ()

    @property
    def several(self):
        return len(self.view_names) > 1

    def view_at(self, frame):
        """(Camera, camera_from_armature) on ``frame``; with several views a list of each, one per view
        (a view that does not see the frame: its first entry, as the solver takes it)."""
        def at(value):
            return value.get(frame, next(iter(value.values()))) if isinstance(value, dict) else value
        if self.several:
            return [at(c) for c in self.camera], [at(p) for p in self.camera_from_armature]
        return at(self.camera), at(self.camera_from_armature)

    def features_at(self, frame):
        """The features on ``frame``: a FeatureSet, or with several views a list of them, one per view."""
        return [fs.at_frame(frame) for fs in self.features] if self.several else self.features.at_frame(frame)

    def to_solver(self, pose):
        """A pose in the rig's own bone frames -> the solver's (the body model's frames)."""
        return pose if self.body is None or self.body.model is None else self.body.model.from_rig(pose)

    def to_rig(self, pose):
        """A solved pose -> the rig's own bone frames, to key."""
        return pose if self.body is None or self.body.model is None else self.body.model.to_rig(pose)


@dataclass
class SolveSummary:
    """What a solve did: the per-frame results (``FrameResult``), and which frames were keyed, had no features or failed."""

    results: list
    keyed: list
    no_features: list
    failed: list
    bone_names: tuple
    body: str = ""  # the body model's one line (``body.RigBody.summary``)
    asked: tuple = None  # the range asked for, when it was cut to the frames with lines (``SolveJob.asked``)
    warning: str = ""  # ``SolveJob.warning``
    decisions: list = None  # the depth decisions of the solve (``solver.depth_review.Decision``), None when not reviewed
    view_names: tuple = ()  # ``SolveJob.view_names``

    def view_rms(self):
        """{view name: median rms (px) of its features over the solved frames that view sees}, with several views."""
        out = {}
        for index, name in enumerate(self.view_names):
            rms = [r.view_rms_px[index] for r in self.results if r.solved and r.view_rms_px and index in r.view_rms_px]
            if rms:
                out[name] = float(np.median(rms))
        return out

    @property
    def recovered(self):
        """Keyed frames where the solve lost track (the motion so far no longer fitted the video: a
        cut, a bad line, a limb on its mirror) and found the body again from the lines alone."""
        return [r.frame for r in self.results if r.solved and r.recovered]

    def message(self):
        parts = [f"Solved and keyed {len(self.keyed)} of {len(self.results)} frames"]
        if self.asked is not None and self.results:
            parts[0] += (f" (frames {self.asked[0]}-{self.asked[1]} cut to {self.results[0].frame}-{self.results[-1].frame}, "
                         "the frames with lines)")
        if self.keyed:
            rms = [r.rms_px for r in self.results if r.solved]
            parts[0] += f" (median residual {np.median(rms):.2f} px"
            if len(self.view_names) > 1:
                parts[0] += "; " + ", ".join(f"{name} {value:.2f} px" for name, value in self.view_rms().items())
            parts[0] += ")"
        if self.no_features:
            parts.append(f"no features on frames {frame_ranges(self.no_features)} (left untouched)")
        if self.failed:
            parts.append(f"failed on frames {frame_ranges(self.failed)} (left untouched)")
        if self.recovered:
            parts.append(f"lost track and found it again on frames {frame_ranges(self.recovered)} (check the pose there)")
        if self.warning:
            parts.append(self.warning)
        return "; ".join(parts)


def frame_ranges(frames):
    """[1, 2, 3, 7, 9, 10] -> '1-3, 7, 9-10'."""
    frames = sorted(int(f) for f in frames)
    runs = []
    for frame in frames:
        if runs and frame == runs[-1][1] + 1:
            runs[-1][1] = frame
        else:
            runs.append([frame, frame])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def solve_settings(armature, skel, scale, worlds=None):
    """SolveSettings from the armature's panel settings; prior strength 0 switches the prior off.
    skel, scale: the solver's skeleton of the armature and its metres per armature unit; worlds:
    the armature's world matrices on the frames to solve (default: the current one)."""
    from ..solver import SolveSettings

    settings = armature.vas
    strength = settings.prior_strength
    robust = None if settings.robust_loss == 'NONE' else (settings.robust_loss.lower(), settings.robust_scale_px)
    base = SolveSettings()  # Prior Strength 1 is the solver's own default stabilisation
    return SolveSettings(
        rotation_sigma_rad=base.rotation_sigma_rad / strength if strength > 0 else np.inf,
        location_sigma_m=base.location_sigma_m / strength if strength > 0 else np.inf,
        robust=robust,
        plane_sigma=base.plane_sigma if settings.use_depth_pull else np.inf,
        ground=ground_contact(armature, skel, scale, worlds) if settings.use_ground else None,
    )


def floor_bones(armature, names):
    """The bones on the floor: Floor Bones as listed, else those of ``names`` named like a foot, toe or ankle."""
    listed = [name.strip() for name in armature.vas.ground_bones.split(",") if name.strip()]
    return listed or [name for name in names if any(word in name.lower() for word in _GROUND_WORDS)]


def ground_contact(armature, skel, scale, worlds=None):
    """The panel's floor (world Z = ground_height) as a GroundContact in the solver's armature space;
    ``worlds``: the armature's world matrices on the frames to solve (default: the current one),
    over which the floor must stay put in armature space (UserError when it does not)."""
    from ..solver import GroundContact

    settings = armature.vas
    bones = floor_bones(armature, skel.names)
    if not bones:
        raise UserError(f"Armature '{armature.name}' has no bone named like a foot, toe or ankle: list the bones on the floor in Floor Bones")
    unknown = [name for name in bones if name not in skel.names]
    if unknown:
        raise UserError(f"Floor Bones names {', '.join(repr(n) for n in unknown)}, not bones of armature '{armature.name}'")
    # World z = h with X_world = L X_armature + T and solver points X = scale X_armature:
    # (L^T e_z / scale) . X = h - T_z, and L / scale is a rotation, so that normal is a unit vector.
    planes = [np.array([*(M[2, :3] / scale), settings.ground_height - M[2, 3]]) for M in worlds or [np.array(armature.matrix_world)]]
    if np.abs(np.array(planes) - planes[0]).max() > 1e-4:
        raise UserError(f"Armature '{armature.name}' tilts or rises against the floor over the frames (its parent or animation "
                        "moves it): the floor would move under the feet; turn Feet on Floor off to solve it")
    return GroundContact(tuple(bones), plane=(planes[0][:3], planes[0][3]))


def floor_offer(scene, armature):
    """Why to turn Feet on Floor on, or None: it is off, the rig has bones on the floor (Floor Bones,
    or named like a foot, toe or ankle) and its camera, above the floor, sees it (a bottom corner
    of the frame looks down onto it in front of the camera)."""
    settings = armature.vas
    camera = settings.camera or scene.camera
    if settings.use_ground or camera is None or camera.type != 'CAMERA':
        return None
    if not floor_bones(armature, [b.name for b in armature.data.bones]):
        return None
    M = np.array(camera.matrix_world)
    height = M[2, 3] - settings.ground_height
    corners = np.array([tuple(c) for c in camera.data.view_frame(scene=scene)])  # camera space, -Z ahead
    bottom = corners[corners[:, 1] <= corners[:, 1].min() + 1e-9]
    down = (M[:3, :3] @ bottom.T)[2]  # the rays' world Z
    if height <= 0.0 or not np.any(down < 0.0):
        return None
    return f"Camera '{camera.name}' looks down onto the floor: Feet on Floor keeps the feet of '{armature.name}' on it"


def solved_frames(armature):
    """The frames a solve keyed (those its residual curve has a key on)."""
    bag = keying.channelbag(armature, create=False)
    fcurve = bag.fcurves.find(keying.RESIDUAL_PATH) if bag else None
    return set() if fcurve is None else {k.co[0] for k in fcurve.keyframe_points}


def was_solved(armature, frame):
    """True when a solve keyed ``frame`` (its residual has a key there)."""
    return frame in solved_frames(armature)


def pose_at(scene, armature, frame, skel, scale):
    """The armature's evaluated pose on ``frame``, leaving the scene on its current frame."""
    return poses_at(scene, armature, [frame], skel, scale)[0]


def poses_at(scene, armature, frames, skel, scale):
    """The armature's evaluated pose on each of ``frames``, leaving the scene on its current frame."""
    current = scene.frame_current
    try:
        out = []
        for frame in frames:
            scene.frame_set(frame)
            out.append(rig.current_pose(armature, skel, scale))
        return out
    finally:
        scene.frame_set(current)


def _fcurves(action, slot):
    """The F-curves ``action`` holds for ``slot``: its layered keys (4.4 and later), or a 4.5
    legacy action's own list; None when they cannot be read (then taken as moving)."""
    if action.layers:
        strip = action.layers[0].strips[0] if action.layers[0].strips else None
        bag = None if strip is None or slot is None else strip.channelbag(slot)
        return () if bag is None else bag.fcurves
    return getattr(action, "fcurves", None)


def _animated(id_data, transform_only=False):
    """True when ``id_data`` has drivers or an action (active or in an NLA strip) other than the
    solve's own; with ``transform_only``, one moving the object itself (not only its bones or the
    solve's residual)."""
    anim = id_data.animation_data
    if anim is None:
        return False
    if len(anim.drivers):
        return True
    played = [(anim.action, anim.action_slot)] + [(strip.action, strip.action_slot) for track in anim.nla_tracks for strip in track.strips]
    played = [(action, slot) for action, slot in played if action is not None and not action.get(keying.SOLVE_MARK)]
    if not transform_only:
        return bool(played)
    for action, slot in played:
        curves = _fcurves(action, slot)
        if curves is None or any(not (c.data_path.startswith("pose.bones[") or c.data_path in keying.FRAME_PATHS) for c in curves):
            return True
    return False


def _moves(obj, own_transform_only=False):
    """True when ``obj``'s world matrix may change from frame to frame: it, or a parent, is
    animated or constrained."""
    first = True
    while obj is not None:
        if _animated(obj, own_transform_only and first) or any(c.enabled and c.influence > 0.0 for c in obj.constraints):
            return True
        obj, first = obj.parent, False
    return False


def transforms(scene, camera_obj, armature, size, frames):
    """(camera, camera_from_armature, scale, worlds) for the solver: one Camera and one Pose when neither
    the camera (its object or its lens) nor the armature moves, else {frame: ...} of each on
    ``frames`` (the frames with lines), evaluated frame by frame (the scene's frame restored);
    worlds: the armature's world matrices on those frames ((4, 4) each; one when it is still).
    UserError when the armature's scale changes over the frames."""
    camera_moves = _moves(camera_obj) or _animated(camera_obj.data)
    if not (camera_moves or _moves(armature, own_transform_only=True)):
        pose, scale = coords.camera_from_armature(camera_obj, armature)
        return coords.solver_camera(camera_obj.data, scene.render, size), pose, scale, [np.array(armature.matrix_world)]
    cameras, poses, scales, worlds = {}, {}, {}, []
    current = scene.frame_current
    try:
        for frame in (int(f) for f in frames):
            scene.frame_set(frame)
            cameras[frame] = coords.solver_camera(camera_obj.data, scene.render, size)
            poses[frame], scales[frame] = coords.camera_from_armature(camera_obj, armature)
            worlds.append(np.array(armature.matrix_world))
    finally:
        scene.frame_set(current)
    values = np.array(list(scales.values()))
    if np.ptp(values) > 1e-6 * values.max():
        low, high = min(scales, key=scales.get), max(scales, key=scales.get)
        raise UserError(f"Armature '{armature.name}' changes scale over the frames ({scales[low]:g} on frame {low}, "
                        f"{scales[high]:g} on frame {high}; a parent or a constraint scales it): keep its scale constant to solve")
    return cameras, poses, float(values[0]), worlds


# Bone constraints that leave a bone's keyed rotation in place (they only limit or add a little) are warned of too:
# any constraint with an influence changes the pose the keys give.
def _moved_by(pose_bone, constraint):
    """The bones a constraint on ``pose_bone`` moves: the bone, and an IK's chain above it (its
    chain_count bones, the bone itself counted; 0: up to the root)."""
    moved = [pose_bone.name]
    if constraint.type in {'IK', 'SPLINE_IK'}:
        count, parent = constraint.chain_count, pose_bone.parent
        while parent is not None and (count == 0 or len(moved) < count):
            moved.append(parent.name)
            parent = parent.parent
    return moved


def overriding_constraints(armature, bones):
    """A warning naming the enabled bone constraints (influence above 0) that move any of
    ``bones`` (on them, or an IK below them whose chain reaches them), which make the evaluated
    pose differ from the solve's keys; "" when there are none."""
    found = []
    for b in armature.pose.bones:
        for c in b.constraints:
            if not (c.enabled and c.influence > 0.0):
                continue
            hit = [name for name in _moved_by(b, c) if name in bones]
            if hit:
                chain = "" if hit == [b.name] else f" moving {', '.join(repr(n) for n in hit if n != b.name)}"
                found.append(f"'{c.name}' ({c.type.replace('_', ' ').title()}) on '{b.name}'{chain}")
    if not found:
        return ""
    shown = ", ".join(found[:5]) + (f" and {len(found) - 5} more" if len(found) > 5 else "")
    return (f"warning: bone constraints override the solve's keys ({shown}): the rig will not follow the lines where they act; "
            "mute them or set their influence to 0 to see the solve")


def lined_range(armature, frame_start, frame_end, frames=None):
    """(first, last): frame_start..frame_end cut to the frames with lines the solve uses (``frames``,
    their frame numbers, when known): only those frames get any work, so a range far past them costs
    nothing. UserError when none lies in the range."""
    frames = feature_store.solved_frames(armature) if frames is None else np.unique(frames)
    if not len(frames):
        raise UserError(f"Armature '{armature.name}' has no feature lines enabled with a weight above 0: draw, track or import "
                        "some (or enable them) before solving")
    inside = frames[(frames >= frame_start) & (frames <= frame_end)]
    if not len(inside):
        raise UserError(f"No feature lines on frames {frame_start}-{frame_end}: armature '{armature.name}' has lines on frames "
                        f"{int(frames[0])}-{int(frames[-1])}; solve within them or add lines")
    return int(inside[0]), int(inside[-1])


def prepare(context, armature, frame_start, frame_end, mode=None):
    """Read the armature, camera and features into a SolveJob. Raises UserError on anything unusable."""
    if frame_end < frame_start:
        raise UserError(f"Frame range {frame_start}-{frame_end} ends before it starts: swap the frames")
    settings = armature.vas
    if armature.library is not None:
        raise UserError(f"Armature '{armature.name}' is linked from {armature.library.filepath}: its keys could not be saved. "
                        "Make a library override (Object > Library Override > Make) and solve that")
    keying.check_keyable(armature)
    clip = actor_clip(armature)
    if settings.camera is None:
        raise UserError(f"Armature '{armature.name}' has no camera: choose the camera that filmed the video in the Video panel")
    check_view(armature, actor_views(armature)[0])
    context.view_layer.update()
    size = tuple(clip.size)
    # The scale before the lines (they are read in the armature's units); checked per frame below.
    scale = coords.camera_from_armature(settings.camera, armature)[1]
    rig_skeleton = rig.skeleton(armature, scale)
    views = _views_with_features(armature)
    if len(views) > 1 or (views and views[0].index > 0):
        return _prepare_views(context, armature, frame_start, frame_end, mode, views, scale, rig_skeleton)
    features = feature_store.solver_features(armature, rig_skeleton, size, scale)
    if features is None:
        if len(settings.features):
            raise UserError(f"Armature '{armature.name}' has {len(settings.features)} feature lines, but none is enabled with a "
                            "weight above 0: enable some or raise their weight before solving")
        raise UserError(f"Armature '{armature.name}' has no feature lines: draw, track or import some before solving")
    asked = (frame_start, frame_end)
    frame_start, frame_end = lined_range(armature, frame_start, frame_end, features.frame)
    asked = None if asked == (frame_start, frame_end) else asked
    lined = np.unique(features.frame[(features.frame >= frame_start) & (features.frame <= frame_end)])
    camera, cam_pose, moved_scale, worlds = transforms(context.scene, settings.camera, armature, size, lined)
    if abs(moved_scale - scale) > 1e-6 * scale:
        raise UserError(f"Armature '{armature.name}' has scale {moved_scale:g} on the frames with lines and {scale:g} on the "
                        "current frame (a parent or a constraint scales it): keep its scale constant to solve")
    mode = solver_mode(mode or settings.solve_mode)
    rig_body = body.rig_body(armature, rig_skeleton)
    skel = rig_skeleton if rig_body.model is None else rig_body.model.skeleton
    job = SolveJob(
        armature.name, skel, camera, cam_pose, scale, features,
        np.arange(frame_start, frame_end + 1), mode, solve_settings(armature, skel, scale, worlds), None,
        smooth=settings.use_smoothing, restarts=settings.solve_restarts, both_ways=settings.solve_both_ways, body=rig_body,
        asked=asked, warning=overriding_constraints(armature, set(rig_skeleton.names[b] for b in np.unique(features.bone))),
        hints=tuple(hint_store.hints_on(armature, lined)), worlds=_by_frame(lined, worlds),
    )
    # A solved frame just before the range carries its pose (and the choice of depth flips) on.
    before = frame_start - 1
    if was_solved(armature, before):
        job.initial = job.to_solver(pose_at(context.scene, armature, before, skel, scale))
    return job


def _by_frame(frames, worlds):
    """{frame: (4, 4)} from ``transforms``' worlds on ``frames`` (one matrix when the armature is still)."""
    return {int(k): worlds[i if len(worlds) == len(frames) else 0] for i, k in enumerate(frames)}


def _views_with_features(armature):
    """The armature's views (``properties.actor_views``) its features are drawn in, in order; UserError
    naming a feature's view the armature does not have, or a view without its clip or camera."""
    views = actor_views(armature)
    used = sorted(feature_store.views_used(armature))
    if used and used[-1] >= len(views):
        raise UserError(f"Armature '{armature.name}' has features in view {used[-1] + 1}, but only {len(views)} views: "
                        "load that view's video again (Load Video with its camera) or delete those features")
    chosen = [views[i] for i in used]
    for view in chosen:
        check_view(armature, view)
    return chosen


def _check_common_frames(armature, views, sets):
    """UserError when a view's lines (their frames moved by its frame offset) share no frame with the
    other views' lines: its offset is off, and solved together the views would not meet."""
    if len(sets) < 2:
        return
    for k, (view, fs) in enumerate(zip(views, sets)):
        if view.index == 0:
            continue  # the first view's frames are the scene's: a further view's offset moves onto them
        others = np.concatenate([other.frame for j, other in enumerate(sets) if j != k])
        if not np.isin(fs.frame, others).any():
            raise UserError(
                f"View '{view_name(view)}' of armature '{armature.name}' has lines on frames {int(fs.frame.min())}-"
                f"{int(fs.frame.max())} (after its frame offset {view.frame_offset}), none of them a frame the other views "
                f"have lines on ({int(others.min())}-{int(others.max())}): set its Frame Offset in the Video panel so the "
                "views' frames meet. Nothing was solved")


def _prepare_views(context, armature, frame_start, frame_end, mode, views, scale, rig_skeleton):
    """``prepare`` for features in several views: lists of cameras, transforms and FeatureSets, one per view."""
    settings = armature.vas
    sets = []
    for view in views:
        fs = feature_store.solver_features(armature, rig_skeleton, tuple(view.clip.size), scale, view=view.index)
        if fs is None:
            raise UserError(f"View '{view_name(view)}' of armature '{armature.name}' has no feature lines enabled with a weight "
                            "above 0: enable some or delete them")
        sets.append(on_scene_frames(fs, *view_clock(armature, view)))
    _check_common_frames(armature, views, sets)
    every = np.concatenate([fs.frame for fs in sets])
    asked = (frame_start, frame_end)
    frame_start, frame_end = lined_range(armature, frame_start, frame_end, every)
    asked = None if asked == (frame_start, frame_end) else asked
    lined = np.unique(every[(every >= frame_start) & (every <= frame_end)])
    if not len(lined):
        raise UserError(f"The views' frame offsets leave no frame with lines in {frame_start}-{frame_end}")
    cameras, poses, worlds, by_frame = [], [], [], {}
    for view, fs in zip(views, sets):
        mine = np.unique(fs.frame[(fs.frame >= frame_start) & (fs.frame <= frame_end)])
        mine = mine if len(mine) else lined[:1]
        camera, pose, moved_scale, view_worlds = transforms(context.scene, view.camera, armature, tuple(view.clip.size), mine)
        if abs(moved_scale - scale) > 1e-6 * scale:
            raise UserError(f"Armature '{armature.name}' changes scale over the frames with lines: keep its scale constant to solve")
        cameras.append(camera)
        poses.append(pose)
        worlds += view_worlds
        by_frame.update(_by_frame(mine, view_worlds))
    mode = solver_mode(mode or settings.solve_mode)
    rig_body = body.rig_body(armature, rig_skeleton)
    skel = rig_skeleton if rig_body.model is None else rig_body.model.skeleton
    bones = set(rig_skeleton.names[b] for fs in sets for b in np.unique(fs.bone))
    if len(views) == 1:  # one further view alone: solved as one view through its camera
        cameras, poses, sets = cameras[0], poses[0], sets[0]
    return SolveJob(
        armature.name, skel, cameras, poses, scale, sets,
        np.arange(frame_start, frame_end + 1), mode, solve_settings(armature, skel, scale, worlds), None,
        smooth=settings.use_smoothing, restarts=settings.solve_restarts, both_ways=settings.solve_both_ways, body=rig_body,
        asked=asked, warning=overriding_constraints(armature, bones), hints=tuple(hint_store.hints_on(armature, lined)),
        view_names=tuple(view_name(v) for v in views), worlds=by_frame,
    )


def run(job, progress=None):
    """The solve itself: pure NumPy, no bpy. Returns a SequenceResult."""
    from ..solver.sequence import solve_sequence

    return solve_sequence(
        job.skeleton, job.camera, job.camera_from_armature, job.features, job.frames,
        mode=job.mode, settings=job.settings, initial=job.initial, smooth=job.smooth, restarts=job.restarts,
        both_ways=job.both_ways, hints=job.hints, progress=progress,
        # Solve Both Ways' second pass on the machine's second core (the same solve, about half the wait).
        second_process=True,
    )


def limb_bones(job):
    """The bones the Depth Review lists: the body model's limbs, or None (the solver's default: every long bone with lines)."""
    roles = None if job.body is None or job.body.model is None else job.body.roles
    if roles is None:
        return None
    return [name for name, role in zip(job.skeleton.names, roles.role) if role in LIMB_ROLES]


def review(job, results):
    """The depth decisions of ``results`` (FrameResults of ``job``) through every view, a camera or
    armature that moves too: pure NumPy, no bpy."""
    from ..solver.depth_review import depth_decisions

    solved = [r for r in results if r.solved]
    if not solved:
        return []
    return depth_decisions(job.skeleton, job.camera, job.camera_from_armature, job.features, [r.frame for r in solved],
                           [r.pose for r in solved], bones=limb_bones(job), settings=job.settings)


def _store_stance(armature, job, solved):
    """Store the feet of the ``solved`` frames, whose slide weighs the legs' doubt (``solver.doubt``),
    in world axes (a planted foot stands still there, also on an armature that travels); a solve
    without a body model stores none there."""
    if not solved:
        return
    frames = [r.frame for r in solved]
    model = None if job.body is None else job.body.model
    if model is None:
        feature_store.store_foot_ends(armature, frames, None, None)
        return
    feet, legs = stance_bones(model.role, model.side)
    ends = foot_ends(np.stack([r.heads for r in solved]), np.stack([r.tails for r in solved]), feet)
    # Solver points are metres along the armature's axes: turned and shifted into the world's, in metres.
    worlds = np.stack([job.worlds[k] for k in frames])
    size = np.linalg.norm(worlds[:, :3, 0], axis=-1)
    spin, shift = worlds[:, :3, :3] / size[:, None, None], worlds[:, :3, 3] * (job.scale / size)[:, None]
    ends = [np.einsum("fij,fkj->fki", spin, e) + shift[:, None] for e in ends]
    feature_store.store_foot_ends(armature, frames, ends, [job.skeleton.names[b] for b in legs])


def apply(armature, job, results, decisions=None):
    """Key the solved frames of ``results`` (FrameResults) and note each of their features' residual;
    frames without features or that failed get no keys. ``decisions`` (``review``), when given,
    take the place of the stored ones on the solved frames."""
    solved = [r for r in results if r.solved]
    skel = job.skeleton
    feature_store.set_residuals(armature, solved)
    _store_stance(armature, job, solved)
    if solved:
        _, doubts = feature_store.bone_doubts(armature, [r.frame for r in solved])
        keyed = [job.to_rig(r.pose) for r in solved]
        keying.key_pose(
            armature, [r.frame for r in solved], skel.names, np.stack([p.rotations for p in keyed]),
            rig.unscaled_locations(np.stack([p.locations for p in keyed]), job.scale),
            {skel.names[r] for r in skel.roots}, np.array([r.rms_px for r in solved]),
            # A bone no feature sees keeps its own animation rather than the prior's guess.
            np.isin(np.stack([r.bone_status for r in solved]), _KEYED_BONE_STATUSES), doubt_px=frame_doubts(doubts),
        )
    if decisions is not None and solved:
        hint_store.store_decisions(armature, decisions, [r.frame for r in solved])
    by_status = {status: [r.frame for r in results if r.status == status] for status in ("solved", "no_features", "failed")}
    return SolveSummary(list(results), by_status["solved"], by_status["no_features"], by_status["failed"], skel.names,
                        "" if job.body is None else job.body.summary, job.asked, job.warning, decisions, job.view_names)


def solve(context, armature, frame_start, frame_end, mode=None, progress=None, reviewed=True):
    """Prepare, run and key in one go (scripts, the command line, short ranges); with ``reviewed``
    the solve's depth decisions are listed and stored."""
    job = prepare(context, armature, frame_start, frame_end, mode)
    return run_and_apply(armature, job, progress, reviewed)


def run_and_apply(armature, job, progress=None, reviewed=True):
    """Run ``job``, review its depth decisions (with ``reviewed``) and key it."""
    results = run(job, progress).results
    return apply(armature, job, results, review(job, results) if reviewed else None)


@dataclass
class Calibrated:
    """One further view's calibration (``calibrate_views``): the view's name, the solver's
    ``CalibrationResult``, the frame offset it holds at (found when synchronising) and whether its
    camera was set."""

    view: str
    result: object
    frame_offset: int
    applied: bool


def camera_matrix(camera_obj, armature, camera_from_armature, scale):
    """The camera object's world matrix that gives ``camera_from_armature`` (the solver's Pose, the
    inverse of ``coords.camera_from_armature``) for ``armature``, keeping the camera's own scale."""
    D = coords.R_CV_FROM_BLENDER_CAMERA
    relative = np.eye(4)
    relative[:3, :3] = D @ (scale * np.asarray(camera_from_armature.R))
    relative[:3, 3] = D @ np.asarray(camera_from_armature.t)
    world = np.array(armature.matrix_world) @ np.linalg.inv(relative)
    world[:3, :3] /= np.linalg.norm(world[:3, :3], axis=0)
    world[:3, :3] *= np.linalg.norm(np.array(camera_obj.matrix_world)[:3, :3], axis=0)
    return world


def calibrate_views(context, armature, frame_start, frame_end, synchronise=False, from_camera=False):
    """Estimate every further view's camera pose (and, with ``synchronise``, its frame offset) from the
    person over the frames (``solver.calibration``), the first view's camera fixed; set the cameras
    (and offsets) whose calibration fits, keying nothing. The calibration starts from the two views'
    single-view solves aligned, or with ``from_camera`` from each camera as it stands (placed by
    hand, roughly). Returns [Calibrated]; UserError when the armature has no further view with
    features, or a camera moves."""
    from mathutils import Matrix

    from ..solver.calibration import calibrate_and_synchronise, calibrate_camera

    job = prepare(context, armature, frame_start, frame_end)
    if not job.several or job.view_names[0] != view_name(actor_views(armature)[0]):
        raise UserError(f"Armature '{armature.name}' has no further view with feature lines besides its first: load the "
                        "second camera's video (Load Video with that camera) and draw, track or import its lines")
    if any(isinstance(v, dict) for v in list(job.camera) + list(job.camera_from_armature)):
        raise UserError("Calibration needs cameras and an armature that stay still over the frames: remove their animation first")
    views = {view_name(v): v for v in actor_views(armature)}
    frames = job.frames
    out = []
    for k in range(1, len(job.view_names)):
        name = job.view_names[k]
        view = views[name]
        start = job.camera_from_armature[k] if from_camera else None
        try:
            if synchronise:
                result, offset, _ = calibrate_and_synchronise(job.skeleton, job.camera[0], job.camera_from_armature[0], job.features[0],
                                                              job.camera[k], job.features[k], frames, start=start, settings=job.settings)
            else:
                result, offset = calibrate_camera(job.skeleton, job.camera[0], job.camera_from_armature[0], job.features[0],
                                                  job.camera[k], job.features[k], frames, start=start, settings=job.settings), 0
        except ValueError as exc:
            raise UserError(f"View '{name}' cannot be calibrated over frames {frame_start}-{frame_end} ({exc})") from None
        if result.usable:
            view.camera.matrix_world = Matrix(camera_matrix(view.camera, armature, result.camera_from_armature, job.scale).tolist())
            if offset:
                armature.vas.views[view.index - 1].frame_offset += offset
        out.append(Calibrated(name, result, view.frame_offset + offset, result.usable))
    context.view_layer.update()
    return out


class _RangeOperator:
    frame_start: IntProperty(name="Start", description="First frame to solve (default: the current frame)")
    frame_end: IntProperty(name="End", description="Last frame to solve (default: the start)")

    @classmethod
    def poll(cls, context):
        armature = active_armature(context)
        if armature is None:
            cls.poll_message_set("Select the armature to solve (make it the active object)")
        elif armature.vas.clip is None:
            cls.poll_message_set(f"Armature '{armature.name}' has no clip: load the video or choose its Clip in the Video panel")
        return armature is not None and armature.vas.clip is not None

    def frame_range(self, context):
        start = self.frame_start if self.properties.is_property_set("frame_start") else context.scene.frame_current
        end = self.frame_end if self.properties.is_property_set("frame_end") else start
        return start, end


class VAS_OT_solve(_RangeOperator, bpy.types.Operator):
    """Solve the active armature's pose from its feature lines and key it; Esc cancels a long solve"""

    bl_idname = "vas.solve"
    bl_label = "Solve"
    bl_options = {'REGISTER', 'UNDO'}

    mode: EnumProperty(
        name="Mode",
        items=(('SETTINGS', "From Settings", "Use the armature's solve mode"), *SOLVE_MODE_ITEMS),
        default='SETTINGS',
    )

    def _mode(self):
        return None if self.mode == 'SETTINGS' else self.mode

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        summary = solve(context, armature, *self.frame_range(context), self._mode())
        return self._finished(summary)

    def _finished(self, summary):
        self.report({'WARNING'} if summary.no_features or summary.failed else {'INFO'}, summary.message())
        return {'FINISHED'} if summary.keyed else {'CANCELLED'}

    @reports_user_errors
    def invoke(self, context, _event):
        start, end = self.frame_range(context)
        if end - start + 1 < MODAL_MIN_FRAMES:
            return self.execute(context)
        armature = active_armature(context)
        self._job = prepare(context, armature, start, end, self._mode())
        self._done, self._cancelled, self._outcome = 0, False, None
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()
        wm = context.window_manager
        # Per mille of the solver's steps: the frames, then Smooth Motion's pass when it is on.
        wm.progress_begin(0, 1000)
        self._text = f"Solving frames {self._job.frames[0]}-{self._job.frames[-1]} on {armature.name}"
        status.show(context, self._text, 0.0)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _work(self):
        def progress(done, total):
            self._done = int(1000 * done / max(total, 1))
            return self._cancelled

        try:
            results = run(self._job, progress).results
            self._outcome = (results, review(self._job, results))
        except Exception as exc:  # handed to the main thread, which reports it with its traceback
            self._outcome = exc

    def modal(self, context, event):
        if event.type == 'ESC':
            self._cancelled = True
        if event.type != 'TIMER':
            return {'RUNNING_MODAL'}
        wm = context.window_manager
        wm.progress_update(self._done)
        status.show(context, self._text, self._done / 1000)
        if self._thread.is_alive():
            return {'RUNNING_MODAL'}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        status.clear(context)
        if isinstance(self._outcome, Exception):
            raise self._outcome
        armature = bpy.data.objects.get(self._job.armature_name)
        if self._cancelled or armature is None:
            self.report({'WARNING'}, "Solve cancelled: nothing was keyed")
            return {'CANCELLED'}
        return self._finished(apply(armature, self._job, *self._outcome))


def flip(context, armature, bone, frame_start, frame_end):
    """Put ``bone`` on its other depth branch on ``frame_start`` and re-solve the frames up to ``frame_end`` from there."""
    from ..solver import flip_bone, solve_frame

    if bone not in armature.data.bones:
        raise UserError(f"Choose the bone to flip: armature '{armature.name}' has no bone '{bone}'")
    job = prepare(context, armature, frame_start, frame_end)
    if job.frames[0] != frame_start:
        raise UserError(f"Frame {frame_start} has no feature lines: add lines there before flipping")
    current = job.to_solver(pose_at(context.scene, armature, frame_start, job.skeleton, job.scale))
    args = (job.skeleton, *job.view_at(frame_start), job.features_at(frame_start))
    here = solve_frame(*args, current, frame=frame_start, start=current, mode=job.mode, settings=job.settings, hints=job.hints)
    if not here.solved:
        raise UserError(f"Frame {frame_start} does not solve ({here.message}): add feature lines there before flipping")
    flipped = flip_bone(*args, here, bone, mode=job.mode, settings=job.settings)
    if not flipped.solved:
        raise UserError(f"Bone '{bone}' does not fit on its other side on frame {frame_start} ({flipped.message})")
    results = [flipped]
    if frame_end > frame_start:
        job.frames, job.initial = job.frames[1:], flipped.pose
        results += run(job).results
    return apply(armature, job, results)


class VAS_OT_flip_bone(_RangeOperator, bpy.types.Operator):
    """Flip the bone towards or away from the camera (the image cannot tell which) on the current frame, and re-solve the range after it"""

    bl_idname = "vas.flip_bone"
    bl_label = "Flip Bone"
    bl_options = {'REGISTER', 'UNDO'}

    bone: StringProperty(name="Bone", description="Bone to flip (default: the active pose bone, else the chosen bone)")

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        bone = self.bone or (context.active_pose_bone.name if context.active_pose_bone else armature.vas.active_bone)
        summary = flip(context, armature, bone, *self.frame_range(context))
        self.report({'INFO'}, f"Flipped '{bone}'. " + summary.message())
        return {'FINISHED'}


def settle(context, armature, index, keep):
    """Keep (``keep``) or Flip the stored decision ``index``: a hint on its frame_clear on the branch
    the solve took (Keep) or the other (Flip), then its frames re-solved. Returns (hint, summary)."""
    listed = hint_store.decisions(armature)
    if not 0 <= index < len(listed):
        raise UserError(f"Armature '{armature.name}' has no depth decision {index + 1} (it lists {len(listed)}): solve again to list them")
    decision = listed[index]
    if decision.bone not in armature.data.bones:
        raise UserError(f"Armature '{armature.name}' has no bone '{decision.bone}' any more: solve again to list its decisions")
    nearer = (decision.taken == "nearer") == keep
    hint = DepthHint(decision.frame_clear, decision.bone, nearer)
    hint_store.set_hint(armature, hint)
    summary = _flipped_stretch(context, armature, decision, hint)
    if summary is None:
        summary = solve(context, armature, decision.frame, decision.frame_end, reviewed=False)
    hint_store.replace_decision(armature, decision, type(decision)(**{**decision.as_dict(), "taken": "nearer" if nearer else "farther"}))
    return hint, summary


def _flipped_stretch(context, armature, decision, hint):
    """The decision's keyed frames put on ``hint``'s branch without solving them again
    (``solver.sequence.flip_stretch``: mirrored, smoothed with the solved frames either side held),
    through every view; a hint the keys already keep keys nothing. None when a frame of the range
    was not keyed by a solve or has no lines (then the range is solved again with the hint)."""
    from ..solver.sequence import flip_stretch

    frames = list(range(decision.frame, decision.frame_end + 1))
    solved = solved_frames(armature)  # read once: a decision can span a hundred frames
    if not all(k in solved for k in frames):
        return None
    job = prepare(context, armature, decision.frame, decision.frame_end)
    if list(job.frames) != frames:
        return None
    ends = [k for k in (decision.frame - 1, decision.frame_end + 1) if k in solved]
    keyed = dict(zip(frames + ends, (job.to_solver(p) for p in poses_at(context.scene, armature, frames + ends, job.skeleton, job.scale))))
    others = [h for h in job.hints if (int(h.frame), h.bone) != (hint.frame, hint.bone)]
    result = flip_stretch(job.skeleton, job.camera, job.camera_from_armature, job.features, frames, [keyed[k] for k in frames], hint,
                          before=keyed.get(decision.frame - 1), after=keyed.get(decision.frame_end + 1), hints=others,
                          mode=job.mode, settings=job.settings)
    return apply(armature, job, result.results)


class VAS_OT_settle_depth_decision(bpy.types.Operator):
    """Keep the depth the solve took for this bone, or Flip it to the other one, as a hint, and re-solve the decision's frames"""

    bl_idname = "vas.settle_depth_decision"
    bl_label = "Keep or Flip Depth"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Decision", description="Row of the Depth Review list", min=0)
    keep: BoolProperty(name="Keep", description="Keep the branch the solve took (off: flip to the other)", default=True)

    @classmethod
    def poll(cls, context):
        return _RangeOperator.poll.__func__(cls, context)

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        hint, summary = settle(context, armature, self.index, self.keep)
        self.report({'INFO'}, f"{'Kept' if self.keep else 'Flipped'} '{hint.bone}' (tail {'nearer' if hint.tail_nearer else 'farther'} "
                    f"on frame {hint.frame}). " + (summary.message() if summary.results else "The keys already hold it"))
        return {'FINISHED'}


class VAS_OT_clear_solve(ArmatureOperator, _RangeOperator, bpy.types.Operator):
    """Delete what the solve wrote on the frames (default: the scene's range): the keys in its own action (bone rotations, root location, residual, doubt), its lines' residuals, feet and depth decisions there; the animation's own keys and the depth hints stay"""

    bl_idname = "vas.clear_solve"
    bl_label = "Clear Solve"
    bl_options = {'REGISTER', 'UNDO'}
    no_armature = "Select the armature whose solve to clear (make it the active object)"

    def frame_range(self, context):
        scene = context.scene
        start = self.frame_start if self.properties.is_property_set("frame_start") else scene.frame_start
        end = self.frame_end if self.properties.is_property_set("frame_end") else scene.frame_end
        return start, end

    def execute(self, context):
        armature = active_armature(context)
        start, end = self.frame_range(context)
        frames = np.arange(start, end + 1)
        removed = keying.remove_keys(armature, frames, [b.name for b in armature.data.bones])
        # What else the solve left on those frames: read by the line list, the overlay's colours
        # and the doubt, it would still show a solve that is gone.
        residuals = feature_store.clear_residuals(armature, start, end)
        feet = len(set(int(k) for k in frames) & set(feature_store.stored_feet_frames(armature)))
        if feet:
            feature_store.store_foot_ends(armature, frames, None, None)
        dropped = hint_store.drop_decisions(armature, start, end)
        if removed == 0 and not (residuals or feet or dropped):
            self.report({'INFO'}, f"No solve on frames {start}-{end}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Removed {removed} keys on frames {start}-{end}" + (f" and {dropped} depth decisions" if dropped else ""))
        return {'FINISHED'}


classes = (VAS_OT_solve, VAS_OT_flip_bone, VAS_OT_settle_depth_decision, VAS_OT_clear_solve)
register, unregister = bpy.utils.register_classes_factory(classes)
