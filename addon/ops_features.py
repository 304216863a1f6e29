"""Feature lines: drawing them in the Clip Editor, making them from tracking markers and annotation
strokes, importing and exporting them, and converting between the file and the data model."""
import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..solver import Camera
from . import coords, draw_tool, feature_store, features_io, files, hint_store, overlay, rig
from .errors import UserError, reports_user_errors
from .properties import ArmatureOperator, active_armature, actor_clip, actor_views, context_view, view_name, view_shown

_ASPECT_TOLERANCE = 1e-3

# How an import meets the armature's lines: the operator's choices (Replace first, the default),
# and ALL for the solve command's --features (the file's lines are the only ones).
IMPORT_MODES = (
    ('REPLACE', "Replace", "Replace the armature's lines on the frames and bones the file has lines for"),
    ('APPEND', "Append", "Add the file's lines to the armature's"),
)
REPLACE_ALL = 'ALL'


def _rescaled(camera, image_size):
    """The camera in pixels of another image of the same shape."""
    scale = image_size[0] / camera.image_size[0]
    return Camera(
        focal_px=camera.focal_px * scale,
        principal_px=tuple(v * scale for v in camera.principal_px),
        image_size=tuple(image_size),
    )


def _check_in_range(camera_data, **values):
    """UserError when a value is outside the camera's property range: Blender would clamp it and
    the lines would no longer fit the camera the file describes."""
    for name, value in values.items():
        prop = camera_data.bl_rna.properties[name]
        if not prop.hard_min <= value <= prop.hard_max:
            raise UserError(f"The feature file's camera needs {prop.name.lower()} {value:g} on camera '{camera_data.name}' "
                            f"(its sensor and the render size), outside Blender's {prop.hard_min:g} to {prop.hard_max:g}: "
                            "check the file's focal_px and principal_px. Nothing was imported")


def _check_shape(image_size, clip):
    file_w, file_h = image_size
    clip_w, clip_h = clip.size
    if abs(file_w * clip_h - file_h * clip_w) > _ASPECT_TOLERANCE * file_w * clip_h:
        raise UserError(f"The feature file's image is {file_w}x{file_h} but clip '{clip.name}' is {clip_w}x{clip_h}: "
                        "the shapes differ, so the file was made for another video. Nothing was imported")


def import_features(context, armature, text, mode='REPLACE'):
    """Validate ``text`` as a feature file and add its features to ``armature``; return (count, note).

    mode: 'REPLACE' removes the armature's features on the (frame, bone) pairs the file has
    features for first, so importing a file again changes nothing; 'APPEND' keeps them all;
    REPLACE_ALL removes every feature. Each feature keeps the source and confidence the file
    gives it (else it is 'IMPORTED'). The file's depth hints (version 2) go to the armature's:
    'REPLACE' replaces the armature's hints on the file's hints' frames and bones, 'APPEND' adds
    those on frames and bones without one, REPLACE_ALL replaces every hint when the file has any.
    Nothing changes unless the whole file is valid. A camera in the file sets the armature's camera
    lens and shift to match it. Features naming a view (version 2) go to the armature's view filmed
    by that camera (``properties.actor_views``), a file's "views" set those views' frame offsets;
    a feature naming a camera none of the armature's views has refuses the file.
    """
    if mode not in {item[0] for item in IMPORT_MODES} | {REPLACE_ALL}:
        raise ValueError(f"unknown import mode {mode!r}")
    features = feature_store.writable(armature)
    clip = actor_clip(armature)
    views = actor_views(armature)
    names = [view_name(v) for v in views]
    parsed = features_io.parse(text, armature.data.bones.keys(), coords.clip_frame_range(clip), names)
    index_of = {name: i for i, name in enumerate(names)}
    for info in parsed.views:
        view = views[index_of[info.camera]] if info.camera in index_of else None
        if view is not None and view.index > 0 and view.clip is not None:
            _check_shape(info.image_size, view.clip)
    file_w, file_h = parsed.image_size
    clip_w, clip_h = clip.size
    if abs(file_w * clip_h - file_h * clip_w) > _ASPECT_TOLERANCE * file_w * clip_h:
        raise UserError(
            f"The feature file's image is {file_w}x{file_h} but clip '{clip.name}' is {clip_w}x{clip_h}: "
            "the shapes differ, so the file was made for another video. Nothing was imported"
        )
    camera_obj = armature.vas.camera
    note = ""
    if parsed.camera is not None:
        if camera_obj is None:
            note = "; the file's camera was ignored because the armature has no camera set"
        else:
            lens, shift_x, shift_y = coords.lens_for(_rescaled(parsed.camera, clip.size), camera_obj.data, context.scene.render)
            _check_in_range(camera_obj.data, lens=lens, shift_x=shift_x, shift_y=shift_y)
            camera_obj.data.lens, camera_obj.data.shift_x, camera_obj.data.shift_y = lens, shift_x, shift_y
            note = f"; camera '{camera_obj.name}' set to the file's lens ({lens:.2f} mm)"
    if mode == REPLACE_ALL:
        features.clear()
    elif mode == 'REPLACE':
        in_view = [0 if parsed.view(i) is None else index_of[parsed.view(i)] for i in range(len(parsed.features))]
        replaced = feature_store.remove_on(features, {(f.frame, f.bone, v) for f, v in zip(parsed.features, in_view)}, views=True)
        if replaced:
            note += f"; {replaced} features on the file's frames and bones were replaced"
    for index, feature in enumerate(parsed.features):
        origin = parsed.origin(index)
        source = 'IMPORTED' if origin.source is None else feature_store.source_item(origin.source)
        name = parsed.view(index)
        feature_store.add(features, feature, parsed.image_size_of(name), source, origin.confidence, 0 if name is None else index_of[name])
    for info in parsed.views:
        if info.camera in index_of and index_of[info.camera] > 0:
            view = armature.vas.views[index_of[info.camera] - 1]
            view.frame_offset, view.sub_frame = info.frame_offset, info.sub_frame
    if parsed.hints:
        hinted = {(h.frame, h.bone) for h in parsed.hints}
        if mode == 'APPEND':
            held = {(h.frame, h.bone) for h in hint_store.hints_of(armature)}
            hint_store.replace_hints(armature, [h for h in parsed.hints if (h.frame, h.bone) not in held], set())
        else:
            hint_store.replace_hints(armature, parsed.hints, None if mode == REPLACE_ALL else hinted)
        note += f"; {len(parsed.hints)} depth hints"
    return len(parsed.features), note


def export_features(context, armature):
    """The armature's features as feature-file text, in pixels of its clip."""
    clip = actor_clip(armature)
    size = tuple(clip.size)
    camera_obj = armature.vas.camera
    camera = None if camera_obj is None else coords.solver_camera(camera_obj.data, context.scene.render, size)
    items = feature_store.features_of(armature)
    views = actor_views(armature)
    sizes = [size] + [tuple(v.clip.size) if v.clip is not None else size for v in views[1:]]

    def view_of(item):
        index = feature_store.view_of(item)
        if index >= len(views):
            raise UserError(f"Armature '{armature.name}' has features in view {index + 1}, which it does not have "
                            f"(it has {len(views)}): load that view's video again or delete those features")
        return index

    indices = [view_of(item) for item in items]
    features = tuple(feature_store.read(item, sizes[v]) for item, v in zip(items, indices))
    origins = tuple(features_io.Origin(feature_store.source_name(item), feature_store.confidence(item)) for item in items)
    several = any(indices)
    infos = ()
    if len(views) > 1 and several:
        infos = tuple(features_io.ViewInfo(view_name(v), sizes[v.index],
                                           None if v.camera is None else coords.solver_camera(v.camera.data, context.scene.render, sizes[v.index]),
                                           v.frame_offset, armature.vas.views[v.index - 1].sub_frame) for v in views[1:])
    feature_views = tuple(None if v == 0 else view_name(views[v]) for v in indices) if several else None
    return features_io.dump(features_io.FeatureFile(size, camera, features, origins, tuple(hint_store.hints_of(armature)),
                                                    feature_views, infos))


class _ArmatureOperator(ArmatureOperator):
    no_armature = "Select the armature the feature lines belong to (make it the active object)"


def _bone_for_new_lines(armature):
    """The panel's chosen bone; UserError when it is unset or not in the armature."""
    bone = armature.vas.active_bone
    if bone not in armature.data.bones:
        raise UserError(
            f"Choose the bone to draw for in the Video & Animation panel (armature '{armature.name}' has no bone '{bone}')"
            if bone else "Choose the bone to draw for in the Video & Animation panel"
        )
    return bone


def _selected_track_pair(clip):
    """The two selected tracks of the clip's active tracking object, the active track first."""
    tracking_object = clip.tracking.objects.active
    selected = [t for t in tracking_object.tracks if t.select]
    if len(selected) != 2:
        raise UserError(f"Select exactly two tracking markers in clip '{clip.name}' (now {len(selected)} selected)")
    active = tracking_object.tracks.active
    if active in selected:
        selected.remove(active)
        return active, selected[0]
    return tuple(sorted(selected, key=lambda t: t.name))


def lines_from_tracks(clip, first, second):
    """[(scene frame, (x0, y0, x1, y1) normalised)] for every clip frame where both tracks have an enabled marker."""
    lines = []
    for marker in first.markers:
        if marker.mute:
            continue
        other = second.markers.find_frame(marker.frame, exact=True)
        if other is None or other.mute:
            continue
        # Markers count clip frames from 1 (bl_operators/clip.py: scene = clip frame + frame_start - 1).
        lines.append((marker.frame + clip.frame_start - 1, (*marker.co, *other.co)))
    return lines


def features_from_tracks(armature, view=None):
    """Add a line for the chosen bone per frame where the two selected markers of ``view``'s clip (an
    ActorView; default the first) both exist, in that view; return (added, track names)."""
    view, clip = _view_and_clip(armature, view)
    bone = _bone_for_new_lines(armature)
    first, second = _selected_track_pair(clip)
    lines = [(f, im) for f, im in lines_from_tracks(clip, first, second) if np.hypot(im[2] - im[0], im[3] - im[1]) > 0]
    if not lines:
        raise UserError(f"Tracks '{first.name}' and '{second.name}' share no frame with both markers enabled: track them further")
    features = feature_store.writable(armature)
    added = 0
    for frame, image in lines:
        # Running the operator again on the same tracks adds nothing twice.
        if not feature_store.has_line(features, frame, bone, image, view.index):
            feature_store.add_line(features, frame, bone, image, 'TRACKS', view=view.index)
            added += 1
    return added, (first.name, second.name)


def clip_annotation(clip):
    """The clip's annotation data: ``clip.annotation`` on 5.x, ``clip.grease_pencil`` on 4.5."""
    return getattr(clip, "annotation", None) if hasattr(clip, "annotation") else getattr(clip, "grease_pencil", None)


def straight_line(points, tolerance=0.05):
    """The straight segment a stroke (N, 2) draws, or None when it is not straight.

    The line is the total-least-squares fit through the points; its ends are the projections of the
    stroke's first and last point, so the stroke's direction (head to tail) is kept. Straight means
    no point is further from the line than ``tolerance`` times the segment's length.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) < 2:
        return None
    centre = points.mean(axis=0)
    direction = np.linalg.svd(points - centre)[2][0]
    along = (points - centre) @ direction
    length = abs(along[-1] - along[0])
    if length <= 0.0:
        return None
    across = np.abs((points - centre) @ np.array([-direction[1], direction[0]]))
    if across.max() > tolerance * length:
        return None
    return centre + np.outer(along[[0, -1]], direction)


def _stroke_to_normalised(stroke, size):
    """A stroke's points in normalised clip coordinates, or None for a stroke not on the image."""
    points = np.array([tuple(p.co)[:2] for p in stroke.points]).reshape(-1, 2)
    if stroke.display_mode == '2DSPACE':
        return overlay.view_to_normalised(points, size)
    if stroke.display_mode == '2DIMAGE':
        return points
    return None


def _view_and_clip(armature, view):
    """(view, its clip): ``view`` (an ActorView), default the first; UserError when it has no clip."""
    view = actor_views(armature)[0] if view is None else view
    if view.index == 0:
        return view, actor_clip(armature)
    if view.clip is None:
        raise UserError(f"View '{view_name(view)}' of armature '{armature.name}' has no clip: choose it in the Video panel")
    return view, view.clip


def features_from_annotations(armature, view=None):
    """Replace the armature's annotation lines in ``view`` (an ActorView; default the first) with one
    per straight stroke of its clip; return (added, skipped strokes).

    A stroke belongs to the bone its layer is named after, else to the chosen bone.
    """
    view, clip = _view_and_clip(armature, view)
    annotation = clip_annotation(clip)
    strokes = [(layer, frame, stroke) for layer in (annotation.layers if annotation else ()) for frame in layer.frames for stroke in frame.strokes]
    if not strokes:
        raise UserError(f"Clip '{clip.name}' has no annotation strokes: draw straight strokes along the limbs with the Annotate tool")
    size = overlay.view_size(clip)
    lines, skipped = [], 0
    for layer, frame, stroke in strokes:
        bone = layer.info if layer.info in armature.data.bones else armature.vas.active_bone
        points = _stroke_to_normalised(stroke, size)
        line = None if points is None or bone not in armature.data.bones else straight_line(points)
        if line is None:
            skipped += 1
        else:
            lines.append((frame.frame_number, bone, line.ravel()))
    if not lines:
        raise UserError(
            f"None of the {len(strokes)} annotation strokes became a line: draw straight strokes, on layers named after bones "
            "or with the bone chosen in the Video & Animation panel"
        )
    features = feature_store.writable(armature)
    feature_store.remove(features, [i for i, item in enumerate(features) if item.source == 'ANNOTATION' and item.view == view.index])
    for frame, bone, image in lines:
        feature_store.add_line(features, frame, bone, image, 'ANNOTATION', view=view.index)
    return len(lines), skipped


class VAS_OT_features_from_tracks(_ArmatureOperator, bpy.types.Operator):
    """Make a feature line for the chosen bone on every frame where the two selected tracking markers both exist"""

    bl_idname = "vas.features_from_tracks"
    bl_label = "Lines from Tracks"
    bl_options = {'REGISTER', 'UNDO'}

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        added, names = features_from_tracks(armature, context_view(context, armature))
        self.report({'INFO'}, f"Added {added} lines for '{armature.vas.active_bone}' from tracks '{names[0]}' and '{names[1]}'")
        return {'FINISHED'}


class VAS_OT_features_from_annotations(_ArmatureOperator, bpy.types.Operator):
    """Turn the clip's straight annotation strokes into feature lines (replacing lines made from annotations before)"""

    bl_idname = "vas.features_from_annotations"
    bl_label = "Lines from Annotations"
    bl_options = {'REGISTER', 'UNDO'}

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        added, skipped = features_from_annotations(armature, context_view(context, armature))
        note = f"; {skipped} strokes were not straight or had no bone" if skipped else ""
        self.report({'WARNING' if skipped else 'INFO'}, f"Made {added} feature lines from annotation strokes{note}")
        return {'FINISHED'}


_DRAW_MODES = (
    (draw_tool.DRAG_LINES, "Drag Lines", "Drag along the limb from the joint at the bone's head to the joint at its tail"),
    (draw_tool.CLICK_JOINTS, "Click Joints", "Click a chain's joints one after another (hip, knee, ankle, toe: "
     "thigh, shin and foot lines), from the bone under Draw For along its chain"),
)

# Draw For follows the active bone when it changes: {armature's session_uid: the active bone seen last}.
_active_seen = {}


def follow_active_bone(armature):
    """Set Draw For to the armature's active bone when that changed since last seen (a bone picked
    in Pose Mode or the Outliner), or when Draw For is empty; return whether Draw For changed."""
    bone = armature.data.bones.active
    name = None if bone is None else bone.name
    changed = _active_seen.get(armature.session_uid, name) != name
    _active_seen[armature.session_uid] = name
    if name is None or name == armature.vas.active_bone:
        return False
    if armature.vas.active_bone and not changed:
        return False  # Draw For chosen in the panel since: kept
    if armature.library is not None or armature.override_library is not None:
        return False  # Blender cannot change a linked armature's settings here
    armature.vas.active_bone = name
    return True


@persistent
def _follow_active_bone(_scene, _depsgraph=None):
    obj = getattr(bpy.context, "active_object", None)
    if obj is not None and obj.type == 'ARMATURE':
        follow_active_bone(obj)


def apply_edit(features, frame, edit, view=0):
    """Make the change a draw tool press asked for (``draw_tool.press``) on ``frame`` in ``view`` (an
    index of ``properties.actor_views``): return the index of the line an ``AddLine`` added, or None."""
    if not isinstance(edit, draw_tool.AddLine):
        return None
    feature_store.add_line(features, frame, edit.bone, (*edit.start, *edit.end), 'DRAWN', endpoints_are_joints=edit.joints, view=view)
    return len(features) - 1


def _region_to_normalised(context, region_xy):
    view = context.region.view2d.region_to_view(*region_xy)
    return tuple(overlay.view_to_normalised(view, overlay.view_size(context.space_data.clip)))


def draw_unavailable_reason(space, armature):
    """Why feature lines cannot be drawn in editor ``space`` for ``armature``, or None: they go into
    the view whose clip the Clip Editor shows (``properties.view_shown``), never into another."""
    if space is None or space.type != 'CLIP_EDITOR':
        return "Feature lines are drawn in the Clip Editor, over the video"
    if space.clip is None:
        return "Load the video first: the Clip Editor shows no clip"
    if armature is None:
        return "Select the armature to draw feature lines for (make it the active object)"
    if view_shown(armature, space.clip, in_clip_editor=True) is None:
        return (f"The Clip Editor shows '{space.clip.name}', which is none of armature '{armature.name}''s views: show one of "
                "its views (Video panel) or load this video for it with Load Video")
    return None


def _draw_unavailable_reason(context):
    """Why feature lines cannot be drawn here, or None."""
    return draw_unavailable_reason(context.space_data, active_armature(context))


class VAS_OT_draw_feature_line(bpy.types.Operator):
    """Draw feature lines for the bone under Draw For on the current frame: drag from joint to joint (Drag Lines) or click the joints of a chain in turn (Click Joints); Ctrl+drag an end to move it, X or Delete removes the line under the cursor, Esc leaves"""

    bl_idname = "vas.draw_feature_line"
    bl_label = "Draw Feature Lines"
    bl_options = {'REGISTER', 'UNDO'}

    mode: EnumProperty(name="Mode", items=_DRAW_MODES, default=draw_tool.DRAG_LINES)

    @classmethod
    def poll(cls, context):
        reason = _draw_unavailable_reason(context)
        if reason is not None:
            cls.poll_message_set(reason)
        return reason is None

    @reports_user_errors
    def invoke(self, context, _event):
        armature = active_armature(context)
        feature_store.writable(armature)
        follow_active_bone(armature)
        bone = _bone_for_new_lines(armature)
        self._chains = draw_tool.chains_of(rig.children_at_tail(armature))
        self._state = draw_tool.begin(self.mode, bone, context.scene.frame_current, armature.vas.draw_joint_lines)
        self._changed = False
        self._view = context_view(context, armature).index  # the view the lines go into, held while drawing
        context.window_manager.modal_handler_add(self)
        context.workspace.status_text_set(draw_tool.status(self._state))
        return {'RUNNING_MODAL'}

    def _frame_lines(self, context, armature):
        """Indices, (K, 2, 2) normalised ends and (K, 2, 2) region pixels of the lines on the frame."""
        indices, image = feature_store.on_frame(armature, context.scene.frame_current, self._view)
        size = overlay.view_size(context.space_data.clip)
        view2d = context.region.view2d
        region = [[view2d.view_to_region(*p, clip=False) for p in overlay.normalised_to_view(line, size)] for line in image]
        return indices, image, np.array(region, dtype=float).reshape(-1, 2, 2)

    def _hit(self, context, armature, region_xy):
        """(feature index, end, its normalised (x, y)) of the endpoint near the mouse, or None."""
        indices, image, region = self._frame_lines(context, armature)
        hit = overlay.nearest_endpoint(region_xy, region[:, 0], region[:, 1])
        return None if hit is None else (indices[hit[0]], hit[1], tuple(image[hit]))

    def modal(self, context, event):
        armature = active_armature(context)
        if draw_unavailable_reason(context.space_data, armature) is not None or context_view(context, armature).index != self._view:
            return self._finish(context)  # another armature, editor or view's clip: the lines drawn so far stay
        context.area.tag_redraw()
        follow_active_bone(armature)
        self._state = draw_tool.sync(self._state, armature.vas.active_bone, context.scene.frame_current, armature.vas.draw_joint_lines)
        result = self._handle(context, armature, event)
        if armature.vas.active_bone != self._state.bone:
            armature.vas.active_bone = self._state.bone  # the chain moved on: Draw For shows the next bone
        if result == {'RUNNING_MODAL'}:
            context.workspace.status_text_set(draw_tool.status(self._state))
            overlay.show_pending_joint(self._state.joint)
        return result

    def _handle(self, context, armature, event):
        features = feature_store.features_of(armature)
        region_xy = np.array((event.mouse_region_x, event.mouse_region_y), dtype=float)
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            self._state, leave = draw_tool.cancel(self._state) if event.type == 'RIGHTMOUSE' else (self._state, True)
            return self._finish(context) if leave else {'RUNNING_MODAL'}
        drag = self._state.drag
        if drag is None and not overlay.in_region(region_xy, (context.region.width, context.region.height)):
            return {'PASS_THROUGH'}  # the sidebar, header or another editor: Draw For can be changed there
        if event.type == 'MOUSEMOVE' and drag is not None:
            feature_store.set_end(features[drag.index], drag.end, _region_to_normalised(context, region_xy))
            return {'RUNNING_MODAL'}
        if event.type == 'LEFTMOUSE' and event.value == 'PRESS':
            hit = self._hit(context, armature, region_xy)
            uv = _region_to_normalised(context, region_xy)
            drawn = feature_store.counts_on_frame(armature, context.scene.frame_current, self._view)
            self._state, edit = draw_tool.press(self._state, uv, hit, event.ctrl, self._chains, drawn)
            index = apply_edit(features, context.scene.frame_current, edit, self._view)
            if index is not None and edit.drag:
                self._state = draw_tool.dragging(self._state, index)
            elif index is not None and feature_store.has_no_length(features[index], context.space_data.clip.size):
                feature_store.remove(features, [index])  # two clicks on one joint, a pixel apart
            self._changed = self._changed or edit is not None
            return {'RUNNING_MODAL'}
        if event.type == 'LEFTMOUSE' and event.value == 'RELEASE' and drag is not None:
            kept = True
            # A click without a drag leaves no zero-length line behind.
            if drag.new and feature_store.has_no_length(features[drag.index], context.space_data.clip.size):
                feature_store.remove(features, [drag.index])
                kept = False
            self._state = draw_tool.release(self._state, kept, self._chains,
                                            feature_store.counts_on_frame(armature, context.scene.frame_current, self._view))
            return {'RUNNING_MODAL'}
        if event.type in {'X', 'DEL'} and event.value == 'PRESS':
            indices, _, region = self._frame_lines(context, armature)
            hit = overlay.nearest_segment(region_xy, region[:, 0], region[:, 1])
            if hit is not None:
                feature_store.remove(features, [indices[hit]])
                self._changed = True
            return {'RUNNING_MODAL'}
        return {'PASS_THROUGH'}

    def _finish(self, context):
        context.workspace.status_text_set(None)
        overlay.show_pending_joint(None)
        if context.area is not None:
            context.area.tag_redraw()
        return {'FINISHED'} if self._changed else {'CANCELLED'}


def _feature_at(armature, index):
    """The feature at ``index`` of the armature's collection; UserError when there is none."""
    features = feature_store.features_of(armature)
    if not 0 <= index < len(features):
        raise UserError(f"Armature '{armature.name}' has no feature line {index + 1} (it has {len(features)}): "
                        "the list changed, choose the line again")
    return features[index]


class VAS_OT_enable_feature_line(_ArmatureOperator, bpy.types.Operator):
    """Use a feature line in the solve, or leave it out; a tracked line becomes yours, so the next Track keeps the choice"""

    bl_idname = "vas.enable_feature_line"
    bl_label = "Use Feature Line"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="Index", description="The line's number in the armature's feature lines, from 0", min=0)
    enable: BoolProperty(name="Use", description="Use the line in the solve (off: leave it out)", default=True)

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        feature_store.writable(armature)
        item = _feature_at(armature, self.index)
        feature_store.set_enabled(item, self.enable)
        self.report({'INFO'}, f"Frame {item.frame}, '{item.bone}': line {'used' if self.enable else 'left out'}")
        return {'FINISHED'}


class VAS_OT_go_to_feature_line(_ArmatureOperator, bpy.types.Operator):
    """Go to a feature line's frame and draw for its bone"""

    bl_idname = "vas.go_to_feature_line"
    bl_label = "Go to Feature Line"
    bl_options = {'REGISTER'}

    index: IntProperty(name="Index", description="The line's number in the armature's feature lines, from 0", min=0)

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        item = _feature_at(armature, self.index)
        context.scene.frame_set(item.frame)
        if armature.library is None and armature.override_library is None:
            armature.vas.active_bone = item.bone
            armature.vas.active_feature_index = self.index
        return {'FINISHED'}


class VAS_OT_import_features(_ArmatureOperator, bpy.types.Operator, ImportHelper):
    """Import feature lines and points for the active armature from a feature file (JSON)"""

    bl_idname = "vas.import_features"
    bl_label = "Import Features"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    mode: EnumProperty(name="Mode", items=IMPORT_MODES, default='REPLACE')

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        try:
            with open(self.filepath, encoding="utf-8-sig") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as exc:
            self.report({'ERROR'}, f"Cannot read feature file '{self.filepath}' ({exc}): choose a readable .json file")
            return {'CANCELLED'}
        count, note = import_features(context, armature, text, self.mode)
        self.report({'INFO'}, f"Imported {count} features for '{armature.name}'{note}")
        return {'FINISHED'}


class VAS_OT_export_features(_ArmatureOperator, bpy.types.Operator, ExportHelper):
    """Export the active armature's feature lines and points to a feature file (JSON)"""

    bl_idname = "vas.export_features"
    bl_label = "Export Features"

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        files.check_outputs([("feature file", self.filepath)], files.scene_files(bpy))
        files.write_text(self.filepath, export_features(context, armature), "the feature file")
        self.report({'INFO'}, f"Exported {len(armature.vas.features)} features to '{self.filepath}'")
        return {'FINISHED'}


classes = (
    VAS_OT_draw_feature_line,
    VAS_OT_enable_feature_line,
    VAS_OT_go_to_feature_line,
    VAS_OT_features_from_tracks,
    VAS_OT_features_from_annotations,
    VAS_OT_import_features,
    VAS_OT_export_features,
)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.app.handlers.depsgraph_update_post.append(_follow_active_bone)


def unregister():
    if _follow_active_bone in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_follow_active_bone)
    _unregister_classes()
