"""Depth hints and the Depth Review: vas.set_depth_hint, vas.remove_depth_hint, vas.clear_depth_hints,
vas.go_to_depth_decision, vas.jump_to_depth_decision (Keep and Flip, which re-solve, are ``ops_solve``'s vas.settle_depth_decision).

A hint says which end of a bone is nearer the camera on one frame; every solve keeps it
(``solver.depth_hints``). The Depth Review lists the depth decisions of the last solve
(``hint_store.decisions``).
"""
import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..solver.depth_hints import DepthHint
from . import hint_store
from .errors import UserError, reports_user_errors
from .properties import ArmatureOperator, active_armature, direction_property, nearest_frame


def chosen_bone(context, armature, bone=""):
    """``bone``, else the active pose bone, else the bone chosen in the Feature Lines panel; UserError when none is a bone of the armature."""
    name = bone or (context.active_pose_bone.name if context.active_pose_bone else armature.vas.active_bone)
    if name not in armature.data.bones:
        raise UserError(f"Choose the bone: armature '{armature.name}' has no bone '{name}'" if name else
                        "Choose the bone: select it in Pose Mode or in the Feature Lines panel's bone list")
    return name


class VAS_OT_set_depth_hint(ArmatureOperator, bpy.types.Operator):
    """Say which end of the bone is nearer the camera on the current frame: every solve keeps it (solve again to see it)"""

    bl_idname = "vas.set_depth_hint"
    bl_label = "Set Depth Hint"
    bl_options = {'REGISTER', 'UNDO'}

    tail_nearer: BoolProperty(name="Tail Nearer", description="The bone's tail is nearer the camera than its head (off: farther)",
                              default=True)
    bone: StringProperty(name="Bone", description="Bone the hint is about (default: the active pose bone, else the chosen bone)")

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        bone = chosen_bone(context, armature, self.bone)
        frame = context.scene.frame_current
        hint_store.set_hint(armature, DepthHint(frame, bone, self.tail_nearer))
        self.report({'INFO'}, f"'{bone}' on frame {frame}: tail {'nearer' if self.tail_nearer else 'farther'}; solve to apply it")
        return {'FINISHED'}


class VAS_OT_remove_depth_hint(ArmatureOperator, bpy.types.Operator):
    """Remove the bone's depth hint on the frame (default: the active bone's on the current frame)"""

    bl_idname = "vas.remove_depth_hint"
    bl_label = "Remove Depth Hint"
    bl_options = {'REGISTER', 'UNDO'}

    frame: IntProperty(name="Frame", description="Frame of the hint (default: the current frame)")
    bone: StringProperty(name="Bone", description="Bone of the hint (default: the active pose bone, else the chosen bone)")

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        bone = chosen_bone(context, armature, self.bone)
        frame = self.frame if self.properties.is_property_set("frame") else context.scene.frame_current
        if not hint_store.remove_hint(armature, frame, bone):
            self.report({'INFO'}, f"'{bone}' has no depth hint on frame {frame}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Removed the depth hint of '{bone}' on frame {frame}")
        return {'FINISHED'}


class VAS_OT_clear_depth_hints(ArmatureOperator, bpy.types.Operator):
    """Remove every depth hint of the armature (or of one bone)"""

    bl_idname = "vas.clear_depth_hints"
    bl_label = "Clear Depth Hints"
    bl_options = {'REGISTER', 'UNDO'}

    bone: StringProperty(name="Bone", description="Only this bone's hints (default: every bone's)")

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        if self.bone and self.bone not in armature.data.bones:
            raise UserError(f"Armature '{armature.name}' has no bone '{self.bone}'")
        removed = hint_store.clear_hints(armature, self.bone or None)
        self.report({'INFO'}, f"Removed {removed} depth hints")
        return {'FINISHED'} if removed else {'CANCELLED'}


class VAS_OT_go_to_depth_decision(ArmatureOperator, bpy.types.Operator):
    """Go to the frame where the decision's two branches lie furthest apart and make its bone the active one"""

    bl_idname = "vas.go_to_depth_decision"
    bl_label = "Go to Depth Decision"
    bl_options = {'REGISTER'}

    index: IntProperty(name="Decision", description="Row of the Depth Review list", min=0)

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        listed = hint_store.decisions(armature)
        if self.index >= len(listed):
            raise UserError(f"Armature '{armature.name}' has no depth decision {self.index + 1}: solve again to list them")
        _go_to(context, armature, listed[self.index])
        return {'FINISHED'}


def _go_to(context, armature, decision):
    """Put the scene on the decision's ``frame_clear`` and make its bone the selected, active one."""
    context.scene.frame_set(decision.frame_clear)
    bone = armature.data.bones.get(decision.bone)
    if bone is not None:
        for other in armature.pose.bones:
            _selectable(other).select = other.name == bone.name
        armature.data.bones.active = bone
        armature.vas.active_bone = bone.name


def next_decision(decisions, frame, direction):
    """The decision to check after (``'NEXT'``) or before (``'PREVIOUS'``) ``frame``: the nearest
    ``frame_clear`` that way, the first of those on it in the list's order; None at the end."""
    nearest = nearest_frame({d.frame_clear for d in decisions}, frame, direction)
    return None if nearest is None else next(d for d in decisions if d.frame_clear == nearest)


class VAS_OT_jump_to_depth_decision(ArmatureOperator, bpy.types.Operator):
    """Go to the next (or previous) frame where the last solve made a depth decision, with its bone active, to Keep or Flip it"""

    bl_idname = "vas.jump_to_depth_decision"
    bl_label = "Jump to Depth Decision"
    bl_options = {'REGISTER'}

    direction: direction_property("a depth decision")

    def execute(self, context):
        armature = active_armature(context)
        scene = context.scene
        decision = next_decision(hint_store.decisions(armature), scene.frame_current, self.direction)
        if decision is None:
            where = "after" if self.direction == 'NEXT' else "before"
            self.report({'INFO'}, f"No depth decision of '{armature.name}' {where} frame {scene.frame_current} (solve to list them)")
            return {'CANCELLED'}
        _go_to(context, armature, decision)
        return {'FINISHED'}


def _selectable(pose_bone):
    """What holds a bone's selection: the pose bone (Blender 5.0 and later), else its bone."""
    return pose_bone if hasattr(pose_bone, "select") else pose_bone.bone


classes = (VAS_OT_set_depth_hint, VAS_OT_remove_depth_hint, VAS_OT_clear_depth_hints, VAS_OT_go_to_depth_decision,
           VAS_OT_jump_to_depth_decision)
register, unregister = bpy.utils.register_classes_factory(classes)
