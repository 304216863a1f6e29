"""The "Video & Animation" sidebar tab, in the Clip Editor and the 3D View.

Each panel exists in both editors (the same draw code, two space types): the video and the
armature's clip and camera, the bones with their feature counts on the current frame and the
tools that make features, and the solve with the current frame's residual (its estimator terms in
an Advanced sub-panel, closed at first). The Feature Tracking
panel (the Track button and the tracked lines to redraw) is the Clip Editor's only.
"""
import textwrap

import bpy

from . import body, feature_store, hint_store, line_list
from .keying import DOUBT_PROPERTY, RESIDUAL_PROPERTY
from .ops_solve import floor_offer
from .ops_track import tracking_frame_range, tracking_unavailable_reason
from .properties import active_armature, actor_views, context_view, view_clock, view_name

CATEGORY = "Video & Animation"


class _Panel:
    bl_region_type = 'UI'
    bl_category = CATEGORY


class _ArmaturePanel(_Panel):
    @classmethod
    def poll(cls, context):
        return active_armature(context) is not None


class _VideoPanel(_Panel):
    bl_label = "Video"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        layout.operator("vas.load_video", icon='FILE_MOVIE')
        clip = scene.active_clip
        if clip is None:
            layout.label(text="No clip loaded", icon='INFO')
            return
        col = layout.column(align=True)
        col.label(text=clip.name, icon='SEQUENCE')
        col.label(text=f"{clip.size[0]} x {clip.size[1]} px, {clip.fps:g} fps, {clip.frame_duration} frames")
        armature = active_armature(context)
        if armature is None:
            layout.label(text="Select the armature to animate", icon='ARMATURE_DATA')
            return
        _draw_views(layout, context, armature)


def _draw_views(layout, context, armature):
    """The armature's views, each with its clip, camera and (further views) frame offset; the one
    shown has its eye open (Show View puts a view's clip in the Clip Editor), further views can go."""
    settings = armature.vas
    shown = context_view(context, armature)
    layout.label(text=f"Views of '{armature.name}'" if settings.views else "View", icon='CAMERA_DATA')
    for view in actor_views(armature):
        box = layout.box()
        row = box.row(align=True)
        is_shown = shown is not None and shown.index == view.index
        row.operator("vas.show_view", text="", icon='HIDE_OFF' if is_shown else 'HIDE_ON', depress=is_shown).index = view.index
        row.label(text=f"{view.index + 1}: {view_name(view)} ({feature_store.count_in_view(armature, view.index)} features)")
        if view.index > 0:
            row.operator("vas.remove_view", text="", icon='X').index = view.index
        col = box.column(align=True)
        data = settings if view.index == 0 else settings.views[view.index - 1]
        col.prop(data, "clip")
        col.prop(data, "camera")
        if view.index > 0:
            row = col.row(align=True)
            row.prop(data, "frame_offset")
            row.prop(data, "sub_frame", text="Sub-frame")
            rate, _ = view_clock(armature, view)
            if abs(rate - 1.0) > 1e-9:
                col.label(text=f"{view.clip.fps:g} fps against the first view's {settings.clip.fps:g}: its lines are "
                          "interpolated onto the first view's frames", icon='INFO')


def bone_filter(bones, pattern, shown_flag, alphabetical=False):
    """The bone list's (flags, order) for ``filter_items``: the bones whose names contain
    ``pattern`` (any case, '*' for any letters) carry ``shown_flag``, the others 0 ([] when there is
    no pattern: all shown); the order is alphabetical when asked, else the armature's own ([]).
    Blender applies the list's Invert and Reverse to these itself."""
    helpers = bpy.types.UI_UL_list
    flags = helpers.filter_items_by_name(pattern, shown_flag, bones, "name")
    order = helpers.sort_items_by_name(bones, "name") if alphabetical else []
    return flags, order


class VAS_UL_bones(bpy.types.UIList):
    """The armature's bones with the number of features each has on the current frame; the filter
    field below the list finds a bone by name."""

    def filter_items(self, context, data, propname):
        # Counted once per redraw here rather than once per row in draw_item.
        armature = data.id_data
        frame = context.scene.frame_current
        view = context_view(context, armature)
        self.counts = {} if view is None else feature_store.counts_on_frame(armature, frame, view.index)
        return bone_filter(getattr(data, propname), self.filter_name, self.bitflag_filter_item, self.use_filter_sort_alpha)

    def draw_item(self, _context, layout, _data, item, _icon, _active_data, _active_propname, _index=0):
        row = layout.row()
        row.label(text=item.name, icon='BONE_DATA')
        count = getattr(self, "counts", {}).get(item.name, 0)
        row.label(text=str(count) if count else "-")


class _FeaturesPanel(_ArmaturePanel):
    bl_label = "Feature Lines"

    def draw(self, context):
        layout = self.layout
        armature = active_armature(context)
        settings = armature.vas
        view = context_view(context, armature)
        where = "" if not settings.views else (" in no view of it" if view is None else f" in {view_name(view)}")
        layout.label(text=f"Bones (features on frame {context.scene.frame_current}{where})")
        layout.template_list("VAS_UL_bones", "", armature.data, "bones", settings, "active_bone_index", rows=5)
        layout.prop_search(settings, "active_bone", armature.data, "bones", text="Draw For")
        layout.prop(settings, "draw_joint_lines")
        col = layout.column(align=True)
        col.operator("vas.draw_feature_line", icon='GREASEPENCIL').mode = 'DRAG'
        col.operator("vas.draw_feature_line", text="Click Joints", icon='BONE_DATA').mode = 'CLICK'
        col.operator("vas.features_from_tracks", icon='TRACKER')
        col.operator("vas.features_from_annotations", icon='STROKE')
        row = layout.row(align=True)
        row.operator("vas.import_features", icon='IMPORT')
        row.operator("vas.export_features", icon='EXPORT')
        line_list.draw(layout, armature, context.scene.frame_current)
        layout.label(text=f"{len(settings.features)} features in all")


class _SolvePanel(_ArmaturePanel):
    """What an animator decides first (the frames, the floor, smooth motion), then the body model;
    the estimator's terms are in the Advanced sub-panel."""

    bl_label = "Solve"

    def draw(self, context):
        layout = self.layout
        armature = active_armature(context)
        settings = armature.vas
        scene = context.scene
        row = layout.row(align=True)
        row.prop(scene, "frame_start", text="Frames")
        row.prop(scene, "frame_end", text="")
        col = layout.column(align=True)
        col.prop(settings, "use_ground")
        offer = floor_offer(scene, armature)
        if offer:
            col.label(text=offer, icon='INFO')
        if settings.use_ground:
            col.prop(settings, "ground_bones")
            col.prop(settings, "ground_height")
        layout.prop(settings, "use_smoothing")
        col = layout.column(align=True)
        frame = scene.frame_current
        op = col.operator("vas.solve", text="Solve Frame", icon='POSE_HLT')
        op.frame_start = op.frame_end = frame
        op = col.operator("vas.solve", text="Solve Scene Range", icon='ARMATURE_DATA')
        op.frame_start, op.frame_end = scene.frame_start, scene.frame_end
        row = layout.row(align=True)
        row.operator("vas.flip_bone", icon='ARROW_LEFTRIGHT')
        row.operator("vas.clear_solve", icon='X')
        if RESIDUAL_PROPERTY in armature:
            layout.label(text=f"Residual on frame {frame}: {armature[RESIDUAL_PROPERTY]:.2f} px", icon='DRIVER_DISTANCE')
        if DOUBT_PROPERTY in armature:
            layout.label(text=f"Doubt on frame {frame}: {armature[DOUBT_PROPERTY]:.2f} px", icon='ERROR')
        col = layout.column(align=True)
        col.prop(settings, "body_model")
        if settings.body_model == 'AUTO':
            col.prop(settings, "body_map")
        for n, line in enumerate(textwrap.wrap(body.summary_of(armature), 44)):
            col.label(text=line, icon='OUTLINER_OB_ARMATURE' if n == 0 else 'BLANK1')


class _SolveAdvancedPanel(_ArmaturePanel):
    """The estimator's terms: how the fit weighs the motion so far, outlying lines, the depth one view
    leaves open, and retries."""

    bl_label = "Advanced"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        settings = active_armature(context).vas
        layout.prop(settings, "solve_mode")
        layout.prop(settings, "prior_strength")
        col = layout.column(align=True)
        col.prop(settings, "robust_loss")
        if settings.robust_loss != 'NONE':
            col.prop(settings, "robust_scale_px")
        layout.prop(settings, "use_depth_pull")
        layout.prop(settings, "solve_restarts")
        layout.prop(settings, "solve_both_ways")


class _DepthHintsPanel(_ArmaturePanel):
    """The chosen bone's depth hints (which end is nearer the camera), set on the current frame, removable."""

    bl_label = "Depth Hints"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        armature = active_armature(context)
        bone = context.active_pose_bone.name if context.active_pose_bone else armature.vas.active_bone
        if bone not in armature.data.bones:
            layout.label(text="Choose a bone (Pose Mode or the bone list)", icon='INFO')
            return
        layout.label(text=f"{bone} on frame {context.scene.frame_current}:", icon='BONE_DATA')
        row = layout.row(align=True)
        row.operator("vas.set_depth_hint", text="Tail Nearer", icon='TRIA_DOWN').tail_nearer = True
        row.operator("vas.set_depth_hint", text="Tail Farther", icon='TRIA_UP').tail_nearer = False
        col = layout.column(align=True)
        for hint in (h for h in hint_store.hints_of(armature) if h.bone == bone):
            row = col.row(align=True)
            row.label(text=f"Frame {hint.frame}: tail {'nearer' if hint.tail_nearer else 'farther'}")
            op = row.operator("vas.remove_depth_hint", text="", icon='X')
            op.frame, op.bone = hint.frame, bone
        layout.operator("vas.clear_depth_hints", icon='TRASH')


class _DepthReviewPanel(_ArmaturePanel):
    """The last solve's depth decisions, most frames in doubt first: go to one, keep its depth or flip it."""

    bl_label = "Depth Review"
    bl_options = {'DEFAULT_CLOSED'}
    _MAX_LISTED = 12

    def draw(self, context):
        layout = self.layout
        armature = active_armature(context)
        listed = hint_store.decisions(armature)
        if not listed:
            layout.label(text="Solve to list the depth decisions", icon='INFO')
            return
        col = layout.column(align=True)
        for index, decision in enumerate(listed[: self._MAX_LISTED]):
            row = col.row(align=True)
            text = f"{decision.bone} {decision.frame}-{decision.frame_end}: {decision.taken} ({decision.doubt:.2f})"
            icon = 'CHECKMARK' if hint_store.is_settled(armature, decision) else 'QUESTION'
            row.operator("vas.go_to_depth_decision", text=text, icon=icon, emboss=False).index = index
            op = row.operator("vas.settle_depth_decision", text="Keep")
            op.index, op.keep = index, True
            op = row.operator("vas.settle_depth_decision", text="Flip")
            op.index, op.keep = index, False
        if len(listed) > self._MAX_LISTED:
            col.label(text=f"... and {len(listed) - self._MAX_LISTED} more")


class CLIP_PT_vas_tracking(_Panel, bpy.types.Panel):
    bl_space_type = 'CLIP_EDITOR'
    bl_label = "Feature Tracking"
    _MAX_LISTED = 12

    def draw(self, context):
        layout = self.layout
        reason = tracking_unavailable_reason()
        if reason is not None:
            col = layout.column(align=True)
            for n, line in enumerate(textwrap.wrap(reason, 40)):
                col.label(text=line, icon='ERROR' if n == 0 else 'BLANK1')
            return
        first, last = tracking_frame_range(context)
        op = layout.operator("vas.track_features", text=f"Track Frames {first}-{last}", icon='TRACKER')
        op.frame_start, op.frame_end = first, last
        armature = active_armature(context)
        if armature is None:
            return
        layout.prop(armature.vas, "track_method")
        layout.prop(armature.vas, "track_leave_doubted_out")
        marks = feature_store.doubted_lines(armature, view=context_view(context, armature).index)
        if not marks:
            return
        row = layout.row(align=True)
        row.label(text=f"Doubted ({len(marks)} lines):", icon='ERROR')
        row.operator("vas.jump_to_doubted_line", text="", icon='TRIA_LEFT').direction = 'PREVIOUS'
        row.operator("vas.jump_to_doubted_line", text="", icon='TRIA_RIGHT').direction = 'NEXT'
        col = layout.column(align=True)
        features = feature_store.features_of(armature)
        for mark in marks[: self._MAX_LISTED]:
            left_out = "" if features[mark.index].enabled else ", left out"
            text = f"Frame {mark.frame}: {mark.bone} ({mark.confidence:.2f}{left_out})"
            col.operator("vas.go_to_feature_line", text=text, emboss=False).index = mark.index
        if len(marks) > self._MAX_LISTED:
            col.label(text=f"... and {len(marks) - self._MAX_LISTED} more")


def _in_both_editors(panel, name, parent=None):
    """A panel class per editor: CLIP_PT_vas_<name> and VIEW3D_PT_vas_<name>, each a sub-panel of
    that editor's CLIP_PT_vas_<parent> / VIEW3D_PT_vas_<parent> when a parent is named."""
    return tuple(
        type(f"{prefix}_PT_vas_{name}", (panel, bpy.types.Panel),
             {"bl_space_type": space, **({"bl_parent_id": f"{prefix}_PT_vas_{parent}"} if parent else {})})
        for prefix, space in (("CLIP", 'CLIP_EDITOR'), ("VIEW3D", 'VIEW_3D'))
    )


classes = (
    VAS_UL_bones,
    *line_list.classes,
    *_in_both_editors(_VideoPanel, "video"),
    *_in_both_editors(_FeaturesPanel, "features"),
    *_in_both_editors(_SolvePanel, "solve"),
    *_in_both_editors(_SolveAdvancedPanel, "solve_advanced", parent="solve"),
    *_in_both_editors(_DepthHintsPanel, "depth_hints", parent="solve"),
    *_in_both_editors(_DepthReviewPanel, "depth_review", parent="solve"),
    CLIP_PT_vas_tracking,
)
register, unregister = bpy.utils.register_classes_factory(classes)
