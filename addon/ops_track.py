"""Tracking feature lines through the video: ``vas.track_features``, ``vas.jump_to_doubted_line`` and the functions the ``track``
command and the Feature Tracking panel (``panels``) share.

The tracker itself (``tracker``) needs OpenCV; this module imports it only when tracking runs, so
the rest of the extension works without OpenCV and the operator says why it is disabled.

Which lines belong together: on every frame, the lines drawn for one bone with the same model side
are numbered in the order they were added; line n of a bone on one frame continues as line n of
that bone on the next frame it was drawn on. Lines whose endpoints are joints are tied together
where the armature joins their bones (a bone's tail is its connected child's head), so a line
dragged off a joint is put back by its partners. Tracked lines are written with source 'TRACKED'
and a ``confidence`` custom property (0..1); their weight is the drawn line's weight times that
confidence, so the solve trusts an uncertain line less, and with the armature's Leave Doubted
Lines Out those below ``feature_store.LOW_CONFIDENCE`` (the doubted lines the panel lists for redrawing) are written
disabled, so the solve leaves them out. Lines the user made (drawn, from markers,
annotations or a file) are never changed, and a tracked line the user moved, enabled or
disabled is the user's (``feature_store.take_over``): a drawn line the next Track starts from, or
for a line left out, a frame and bone where it writes none.

With the armature's Track With set to Pose Model, ``DetectionJob`` takes the tracker's place: the
person's joints found on every frame by ``tracker.pose_model`` (shown where the person is by the
box round the lines the user made on a frame, renewed on every frame that has them), written as
tracked joint lines on the limb bones (``keypoints.LIMB_LINES``: upper arms, forearms, thighs,
shins), each line's confidence the lower visibility of its two joints; frames and bones where the
user made or left out a line keep the user's.
"""
import collections
import os
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import body, coords, feature_store, keying, keypoints, rig, status
from .errors import UserError, reports_user_errors
from .properties import (ArmatureOperator, active_armature, actor_views, context_view, direction_property, nearest_frame,
                         nearest_scene_frame, view_clock, view_name)

# How long one modal step may keep the interface waiting, in seconds.
_STEP_BUDGET_S = 0.1

_cv2_reason = []


def tracking_unavailable_reason():
    """None when OpenCV can be imported, else a sentence saying why tracking is disabled."""
    if not _cv2_reason:
        try:
            import cv2  # noqa: F401  (only whether it imports matters here)

            _cv2_reason.append(None)
        except Exception as exc:  # a broken binary raises more than ImportError
            _cv2_reason.append(
                f"Feature tracking is disabled: OpenCV (cv2) could not be loaded ({exc}). "
                "Install the build of this extension made for your platform, which bundles OpenCV"
            )
    return _cv2_reason[0]


def _endpoint_joint(bone, model, end):
    """The joint (bone name, 'head' or 'tail') that a line's model endpoint is, or None.

    model: None for the bone's own axis, else the line's (2, 3) bone-local rest points."""
    if model is None:
        return bone.name, ("head", "tail")[end]
    point = np.asarray(model[end], float)
    tolerance = 1e-4 * max(bone.length, 1e-3)
    if np.linalg.norm(point) < tolerance:
        return bone.name, "head"
    if np.linalg.norm(point - (0.0, bone.length, 0.0)) < tolerance:
        return bone.name, "tail"
    return None


def joint_groups(armature, tracks, features):
    """Groups of (track, end) whose endpoints are one joint of ``armature``, for ``LineTracker``.

    Only lines whose endpoints are joints (``endpoints_are_joints``) take part. A bone's head is
    its parent's tail when it is connected to the parent or sits on the parent's tail in the rest
    pose; two lines of one bone share both joints. Bones the armature lacks are left out.
    """
    from .tracker.joints import JointSets

    bones = armature.data.bones
    joints = JointSets()
    for bone in bones:
        if rig.on_parent_tail(bone):
            joints.join((bone.name, "head"), (bone.parent.name, "tail"))
    members = collections.defaultdict(list)
    for number, (_key, index) in enumerate(tracks):
        item = features[index]
        if not item.endpoints_are_joints or item.bone not in bones:
            continue
        model = None if item.use_bone_axis else np.reshape(item.model, (2, 3))
        for end in (0, 1):
            joint = _endpoint_joint(bones[item.bone], model, end)
            if joint is not None:
                members[joints.find(joint)].append((number, end))
    return [group for group in members.values() if len(group) >= 2]


def frame_source(clip, color=False, cached_blocks=3):
    """A ``tracker.FrameSource`` over the clip's own file with the clip's frame mapping (its frames
    in colour too when ``color``; ``cached_blocks`` of them kept)."""
    from .tracker import FrameSource

    path = bpy.path.abspath(clip.filepath, library=clip.library)
    return FrameSource(path, is_sequence=clip.source == 'SEQUENCE', frame_start=clip.frame_start, frame_offset=clip.frame_offset,
                       color=color, cached_blocks=cached_blocks)


def solved_pose_segments(scene, armature, bones, frames, image_size, view=None):
    """Where the keyed pose puts each bone on each frame: (F, L, 2, 2) pixels, NaN for unknown bones.

    Evaluates the armature's animation frame by frame (the scene's frame is restored) and projects
    each bone's head and tail through the camera of ``view`` (an ``properties.ActorView``; default
    the first, the armature's Camera), its frames moved by the view's frame offset onto the
    animation's. None when the armature has no animation or the view no camera.
    """
    view = actor_views(armature)[0] if view is None else view
    camera_obj = view.camera
    if camera_obj is None or camera_obj.type != 'CAMERA' or not keying.is_animated(armature):
        return None
    camera = coords.solver_camera(camera_obj.data, scene.render, image_size)
    clock = view_clock(armature, view)  # the scene frame each of the view's frames shows
    out = np.full((len(frames), len(bones), 2, 2), np.nan)
    known = [i for i, name in enumerate(bones) if name in armature.pose.bones]
    current = scene.frame_current
    try:
        for f, frame in enumerate(frames):
            scene.frame_set(nearest_scene_frame(clock, frame))
            pose, scale = coords.camera_from_armature(camera_obj, armature)
            ends = np.array([[armature.pose.bones[bones[i]].head, armature.pose.bones[bones[i]].tail] for i in known], float)
            if known:
                out[f, known] = coords.project(camera, pose, scale, ends)
    finally:
        scene.frame_set(current)
    return out


def view_clip(armature, view):
    """The clip of ``view`` (an ``properties.ActorView``) to track on; UserError when it has none or
    its file is gone."""
    where = f"view {view.index + 1} ('{view_name(view)}') of armature '{armature.name}'"
    if view.clip is None:
        raise UserError(f"The {where} has no clip: load its video (Load Video with its camera) or choose its clip in "
                        "the Video panel")
    path = bpy.path.abspath(view.clip.filepath, library=view.clip.library)
    if view.clip.source == 'MOVIE' and not os.path.isfile(path):
        raise UserError(f"The video of the {where}, '{path}', is not there: put the file back or load the video again "
                        "(Load Video with its camera)")
    return view.clip


def _job_view(armature, first, last, view):
    """(the view, whether the armature has several, its clip, the clip's scene frames) for a job
    over frames first..last of view index ``view``; UserError when the range or the view is wrong."""
    if last < first:
        raise UserError(f"The frame range {first}-{last} ends before it starts")
    views = actor_views(armature)
    if not 0 <= view < len(views):
        raise UserError(f"Armature '{armature.name}' has no view {view + 1} (it has {len(views)}): choose one of its views")
    clip = view_clip(armature, views[view])
    # Checked before any work: the solved pose of every frame of a range far past the clip
    # is slow to compute before the video says it has ended (docs/decisions/addon.md).
    start, end = coords.clip_frame_range(clip)
    if first < start or last > end:
        raise UserError(f"Frames {first}-{last} run outside the clip, which covers scene frames {start}-{end}: "
                        "track within them")
    return views[view], len(views) > 1, clip, (start, end)


class TrackingJob:
    """Everything one tracking run needs, gathered before any data changes: the lines of one view
    (``view``, an index of ``properties.actor_views``) tracked on that view's clip.

    ``steps()`` advances the tracker and yields (done, total); ``apply()`` then writes the result
    in one go, so an error or a cancel before it leaves the features as they were.
    """

    def __init__(self, scene, armature, first, last, use_solved_pose=True, view=0):
        from .tracker import LineTracker

        self.view, self.several, clip, _ = _job_view(armature, first, last, view)
        self.armature_name = armature.name
        self.first, self.last = first, last
        features = feature_store.writable(armature)
        self.tracks, drawn = feature_store.drawn_lines(features, first, last, view)
        in_view = f" in view '{view_name(self.view)}'" if self.several else ""
        if not self.tracks:
            raise UserError(f"No feature lines are drawn on frames {first}-{last}{in_view}: draw the lines on at least one "
                            "frame of the range first")
        # Read now: another view's track applied first moves the items after its lines.
        self.templates = [feature_store.line_template(features[index]) for _key, index in self.tracks]
        self.source = frame_source(clip)
        size = self.source.size
        drawn_px = np.full((last - first + 1, len(self.tracks), 2, 2), np.nan)
        for (frame, number), index in drawn.items():
            drawn_px[frame - first, number] = feature_store.image_px(features[index], size)
        bones = [key[0] for key, _ in self.tracks]
        prediction = solved_pose_segments(scene, armature, bones, range(first, last + 1), size, self.view) if use_solved_pose else None
        joints = joint_groups(armature, self.tracks, features)
        self.tracker = LineTracker(self.source, first, last, drawn_px, prediction=prediction, joints=joints or None)

    def steps(self):
        yield from self.tracker.steps()

    def run(self):
        for _ in self.steps():
            pass

    def close(self):
        """Release the video; safe to call again (apply, cancel and errors all end here)."""
        self.source.close()

    def apply(self):
        """Replace the TRACKED lines on the range by the new ones; return the number written."""
        result = self.tracker.result
        self.close()
        armature = bpy.data.objects[self.armature_name]
        features = feature_store.features_of(armature)
        leave_out = armature.vas.track_leave_doubted_out
        view = self.view.index
        users_left_out = feature_store.left_out_by_user(features, self.first, self.last, view)
        new = []
        size = self.source.size
        for f, number in zip(*np.nonzero(result.tracked_mask())):
            # A line the user left out on a frame says the bone is not to be had there.
            if (int(result.frames[f]),) + self.tracks[number][0][:-1] in users_left_out:
                continue
            confidence = float(result.confidence[f, number])
            image = coords.pixels_to_normalised(result.endpoints_px[f, number], size).ravel()
            new.append((int(result.frames[f]), number, tuple(image), confidence))
        feature_store.remove(features, feature_store.tracked_on(features, self.first, self.last, view))
        for frame, number, image, confidence in new:
            feature_store.add_tracked(features, frame, self.templates[number], image, confidence,
                                      enabled=not (leave_out and confidence < feature_store.LOW_CONFIDENCE), view=view)
        armature.vas.active_feature_index = min(armature.vas.active_feature_index, len(features) - 1)
        return len(new)

    def summary(self, written):
        features = feature_store.features_of(bpy.data.objects[self.armature_name])
        marks = feature_store.doubted_lines(bpy.data.objects[self.armature_name])
        low = sum(self.first <= mark.frame <= self.last and features[mark.index].view == self.view.index for mark in marks)
        in_view = f" in view '{view_name(self.view)}'" if self.several else ""
        return (f"Tracked {len(self.tracks)} feature lines{in_view} over frames {self.first}-{self.last}: {written} lines "
                f"written, {low} doubted")


# A frame's lines seed the model's crop when they cover this many bones (one short line is no
# box round the person).
_MIN_SEED_BONES = 3


class DetectionJob:
    """The pose model over frames first..last of one view (an index of ``properties.actor_views``);
    gathered before any data changes, written by ``apply`` in one go."""

    def __init__(self, scene, armature, first, last, use_solved_pose=True, view=0):
        from .tracker import pose_model

        self.view, self.several, clip, (start, end) = _job_view(armature, first, last, view)
        roles = body.recognised(armature, rig.skeleton(armature))
        if not roles.humanoid:
            raise UserError(f"The pose model finds a person's joints, and armature '{armature.name}' is not recognised as a "
                            f"humanoid ({roles.reason}): choose its Bone Map in the Solve panel, or track with Optical Flow")
        self.bones = keypoints.limb_bones(roles)
        self.armature_name = armature.name
        self.first, self.last, self.clip_range = first, last, (start, end)
        in_view = f" in view '{view_name(self.view)}'" if self.several else ""
        features = feature_store.features_of(armature)
        self.source = frame_source(clip, color=True)
        size = self.source.size
        ends, bones_on = {}, {}
        for item in features:
            if (item.source != 'TRACKED' and item.view == view and first <= item.frame <= last
                    and feature_store.KINDS[item.kind] == "line"):
                ends.setdefault(item.frame, []).append(feature_store.image_px(item, size))
                bones_on.setdefault(item.frame, set()).add(item.bone)
        seeds = {frame: pose_model.box_round(np.concatenate(points)) for frame, points in ends.items()
                 if len(bones_on[frame]) >= _MIN_SEED_BONES}
        if not seeds:
            self.source.close()
            raise UserError(f"The pose model starts from where the person is: draw the lines of at least {_MIN_SEED_BONES} "
                            f"bones on one frame of {first}-{last}{in_view} first")
        self.seed_frames = sorted(seeds)
        frames = range(first, last + 1)
        self._detections = pose_model.detections(self.source.image, frames, seeds)
        self._count = len(frames)
        self.found = {}

    def steps(self):
        for frame, detection in self._detections:
            self.found[frame] = detection
            yield len(self.found), self._count

    def run(self):
        for _ in self.steps():
            pass

    def close(self):
        """Release the video; safe to call again."""
        self.source.close()

    def keypoints(self):
        """The detections as a ``keypoints.Keypoints`` record on the scene's frames."""
        from .tracker import pose_model

        frames = np.array(sorted(self.found), dtype=np.int64)
        xy = np.full((len(frames), len(pose_model.NAMES), 2), np.nan)
        confidence = np.zeros((len(frames), len(pose_model.NAMES)))
        for f, frame in enumerate(frames):
            detection = self.found[int(frame)]
            if detection is not None:
                xy[f], confidence[f] = detection.xy, detection.visibility
        return keypoints.Keypoints("BlazePose", pose_model.NAMES, frames, xy, confidence)

    def apply(self):
        """Replace the TRACKED lines of the limb bones on the range by the detected ones; return the
        number written."""
        self.close()
        armature = bpy.data.objects[self.armature_name]
        features = feature_store.features_of(armature)
        view = self.view.index
        size = self.source.size
        found = self.keypoints()
        lines = keypoints.joint_lines(found, self.bones, int(found.frames[0]), self.clip_range, size) if len(found.frames) else ()
        users = {(item.frame, item.bone) for item in features
                 if item.source != 'TRACKED' and item.view == view and self.first <= item.frame <= self.last}
        lines = [line for line in lines if (line.frame, line.bone) not in users]
        limbs = set(self.bones.values())
        feature_store.remove(features, [i for i in feature_store.tracked_on(features, self.first, self.last, view)
                                        if features[i].bone in limbs])
        leave_out = armature.vas.track_leave_doubted_out
        for line in lines:
            doubted = line.weight < feature_store.LOW_CONFIDENCE
            item = feature_store.add(features, line, size, 'TRACKED', confidence=line.weight, view=view)
            item.enabled = not (leave_out and doubted)
        armature.vas.active_feature_index = min(armature.vas.active_feature_index, len(features) - 1)
        return len(lines)

    def summary(self, written):
        armature = bpy.data.objects[self.armature_name]
        features = feature_store.features_of(armature)
        low = sum(self.first <= mark.frame <= self.last and features[mark.index].view == self.view.index
                  for mark in feature_store.doubted_lines(armature))
        in_view = f" in view '{view_name(self.view)}'" if self.several else ""
        missed = [f for f, detection in sorted(self.found.items()) if detection is None]
        none = f"; no person found on {len(missed)} frames (first {missed[0]})" if missed else ""
        return (f"Found the joints of {len(self.bones)} limb bones{in_view} over frames {self.first}-{self.last} with the "
                f"pose model (placed from the lines on frames {', '.join(map(str, self.seed_frames[:5]))}"
                f"{' ...' if len(self.seed_frames) > 5 else ''}): {written} lines written, {low} doubted{none}")


def views_to_track(armature, camera="", every=False, shown=None):
    """The view indices a track covers: every view with lines drawn (``every``), the view filmed by
    the camera object named ``camera``, or else ``shown`` (an ``properties.ActorView``, default the
    first). UserError naming a camera none of the armature's views has, or a shown clip that is none."""
    views = actor_views(armature)
    if every:
        drawn = sorted({feature_store.view_of(f) for f in feature_store.features_of(armature) if f.source != 'TRACKED'})
        return [v for v in drawn if v < len(views)] or [0]
    if camera:
        for view in views:
            if view.camera is not None and view.camera.name == camera:
                return [view.index]
        raise UserError(f"Armature '{armature.name}' has no view filmed by '{camera}' (its views: "
                        f"{', '.join(view_name(v) for v in views)}): name one of them")
    if shown is None:
        return [0]
    return [shown.index]


def tracking_jobs(scene, armature, first, last, use_solved_pose, views):
    """One ``TrackingJob`` per view index of ``views``, all made before any runs (none is applied
    unless every one could be made). With several views each covers the part of first..last its
    clip has. The armature's Track With chooses the job: the line tracker or the pose model
    (``DetectionJob``)."""
    job_type = DetectionJob if armature.vas.track_method == 'POSE_MODEL' else TrackingJob
    jobs = []
    try:
        for index in views:
            view = actor_views(armature)[index]
            start, end = first, last
            if len(views) > 1:
                clip_first, clip_last = coords.clip_frame_range(view_clip(armature, view))
                start, end = max(first, clip_first), min(last, clip_last)
            jobs.append(job_type(scene, armature, start, end, use_solved_pose, index))
    except UserError:
        for job in jobs:
            job.close()
        raise
    return jobs


def track_armature(scene, armature, first, last, use_solved_pose=True, views=(0,)):
    """Track the armature's lines in ``views`` (indices of ``properties.actor_views``) over frames
    first..last at once; return a summary sentence. Nothing is written unless every view tracked."""
    jobs = tracking_jobs(scene, armature, first, last, use_solved_pose, views)
    try:
        for job in jobs:
            job.run()
    finally:
        for job in jobs:
            job.close()
    return "; ".join(job.summary(job.apply()) for job in jobs)


def tracking_frame_range(context):
    """The frames the panel's Track button covers: the preview range when it is on, else the scene's."""
    scene = context.scene
    if scene.use_preview_range:
        return scene.frame_preview_start, scene.frame_preview_end
    return scene.frame_start, scene.frame_end


class VAS_OT_track_features(bpy.types.Operator):
    """Track the feature lines drawn on some frames through the video to the frames between and around them"""

    bl_idname = "vas.track_features"
    bl_label = "Track Feature Lines"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start", description="First scene frame to track (default: the scene's range)")
    frame_end: IntProperty(name="End", description="Last scene frame to track (default: the scene's range)")
    use_solved_pose: BoolProperty(
        name="Use Solved Pose",
        description="Let the armature's keyed pose guide the lines where it is animated",
        default=True,
    )
    camera: StringProperty(name="View", description="Track the view filmed by this camera object "
                           "(default: the view whose clip the Clip Editor shows)")
    all_views: BoolProperty(name="Every View", description="Track the lines of every view of the armature, each on its own clip",
                            default=False)

    @classmethod
    def poll(cls, context):
        reason = tracking_unavailable_reason()
        if reason is None:
            armature = active_armature(context)
            if armature is None:
                reason = "Select the armature whose feature lines to track"
            elif armature.vas.clip is None:
                reason = "The armature has no clip: load the video first"
            elif context_view(context, armature) is None:
                clip = context.space_data.clip
                shows = "no clip" if clip is None else f"'{clip.name}', which is none of armature '{armature.name}''s views"
                reason = f"The Clip Editor shows {shows}: show one of its views (Video panel)"
        if reason is not None:
            cls.poll_message_set(reason)
        return reason is None

    @classmethod
    def description(cls, _context, _properties):
        reason = tracking_unavailable_reason()
        return cls.__doc__ if reason is None else f"{cls.__doc__}.\n{reason}"

    def _range(self, context):
        first, last = tracking_frame_range(context)
        if self.properties.is_property_set("frame_start"):
            first = self.frame_start
        if self.properties.is_property_set("frame_end"):
            last = self.frame_end
        self.frame_start, self.frame_end = first, last
        return first, last

    def _jobs(self, context):
        armature = active_armature(context)
        views = views_to_track(armature, self.camera, self.all_views, context_view(context, armature))
        return tracking_jobs(context.scene, armature, *self._range(context), self.use_solved_pose, views)

    def _steps(self, jobs):
        """(done, total) over every job's steps in turn."""
        for number, job in enumerate(jobs):
            for done, total in job.steps():
                yield number * total + done, len(jobs) * total

    @staticmethod
    def _apply(jobs):
        return "; ".join(job.summary(job.apply()) for job in jobs)

    @reports_user_errors
    def execute(self, context):
        wm = context.window_manager
        jobs = self._jobs(context)
        wm.progress_begin(0, 1)
        try:
            for done, total in self._steps(jobs):
                wm.progress_update(done / total)
        finally:
            wm.progress_end()
            for job in jobs:
                job.close()
        self.report({'INFO'}, self._apply(jobs))
        return {'FINISHED'}

    @reports_user_errors
    def invoke(self, context, _event):
        if context.window is None:
            return self.execute(context)
        self._tracking = self._jobs(context)
        self._stepping = self._steps(self._tracking)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.progress_begin(0, 1)
        wm.modal_handler_add(self)
        status.show(context, "Tracking feature lines", 0.0)
        return {'RUNNING_MODAL'}

    def _stop(self, context):
        for job in self._tracking:
            job.close()
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        status.clear(context)

    @reports_user_errors
    def modal(self, context, event):
        if event.type == 'ESC':
            self._stop(context)
            self.report({'WARNING'}, "Tracking cancelled: no feature lines were changed")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'RUNNING_MODAL'}
        deadline = time.perf_counter() + _STEP_BUDGET_S
        try:
            for done, total in self._stepping:
                if time.perf_counter() > deadline:
                    context.window_manager.progress_update(done / total)
                    status.show(context, "Tracking feature lines", done / total)
                    return {'RUNNING_MODAL'}
        except UserError:
            # The video failed under way: the timer and progress go before the error is reported.
            self._stop(context)
            raise
        self._stop(context)
        self.report({'INFO'}, self._apply(self._tracking))
        return {'FINISHED'}


def doubted_frame(armature, frame, direction, view=None):
    """The nearest frame after (direction 'NEXT') or before ('PREVIOUS') ``frame`` with a doubted
    line (in ``view``, an index, when given), or None."""
    return nearest_frame({mark.frame for mark in feature_store.doubted_lines(armature, view=view)}, frame, direction)


class VAS_OT_jump_to_doubted_line(ArmatureOperator, bpy.types.Operator):
    """Go to the next (or previous) frame with a tracked line the tracker doubts, to check or redraw it"""

    bl_idname = "vas.jump_to_doubted_line"
    bl_label = "Jump to Doubted Line"
    bl_options = {'REGISTER'}

    direction: direction_property("a doubted line")

    no_armature = "Select the armature whose tracked lines to check"

    def execute(self, context):
        scene = context.scene
        armature = active_armature(context)
        frame = doubted_frame(armature, scene.frame_current, self.direction, context_view(context, armature).index)
        if frame is None:
            where = "after" if self.direction == 'NEXT' else "before"
            self.report({'INFO'}, f"No doubted line {where} frame {scene.frame_current}")
            return {'CANCELLED'}
        scene.frame_set(frame)
        return {'FINISHED'}


classes = (VAS_OT_track_features, VAS_OT_jump_to_doubted_line)
register, unregister = bpy.utils.register_classes_factory(classes)
