"""Retarget to Character: the active armature's motion onto a character rig (``retarget``)."""
import bpy
from bpy.props import IntProperty, StringProperty

from .errors import UserError, reports_user_errors
from .properties import active_armature


def _poll_message(context):
    """Why Retarget cannot run here, or None."""
    armature = active_armature(context)
    if armature is None:
        return "Select the solved armature (make it the active object) and the character to retarget onto"
    if context.mode not in {'OBJECT', 'POSE'}:
        return "Switch to Object Mode or Pose Mode to retarget"
    return None


def other_armature(context, source):
    """The one selected armature other than ``source``, or None."""
    others = [obj for obj in context.selected_objects if obj.type == 'ARMATURE' and obj != source]
    return others[0] if len(others) == 1 else None


class VAS_OT_retarget(bpy.types.Operator):
    """Key a character rig with the active armature's motion: its bones paired with the armature's by body part, then baked by Blender into a new action on the character"""

    bl_idname = "vas.retarget"
    bl_label = "Retarget to Character"
    bl_options = {'REGISTER', 'UNDO'}

    target: StringProperty(name="Character", description="Armature to key with the motion (default: the other selected armature)")
    frame_start: IntProperty(name="Start", description="First frame to retarget (default: the first solved frame, else the "
                             "armature's action's, else the scene's)")
    frame_end: IntProperty(name="End", description="Last frame to retarget (default: the last solved frame, else the "
                           "armature's action's, else the scene's)")

    @classmethod
    def poll(cls, context):
        reason = _poll_message(context)
        if reason is not None:
            cls.poll_message_set(reason)
        return reason is None

    def _target(self, context, source):
        if not self.target:
            target = other_armature(context, source)
            if target is None:
                raise UserError("Choose the character: select it with the solved armature active, or name it under Character")
            return target
        target = bpy.data.objects.get(self.target)
        if target is None or target.type != 'ARMATURE':
            raise UserError(f"No armature '{self.target}' to retarget onto: choose the character under Character")
        return target

    def _frame(self, name):
        return getattr(self, name) if self.properties.is_property_set(name) else None

    @reports_user_errors
    def execute(self, context):
        from . import retarget

        source = active_armature(context)
        done = retarget.retarget(context, source, self._target(context, source), self._frame("frame_start"), self._frame("frame_end"))
        self.report({'INFO'}, done.message())
        return {'FINISHED'}

    def invoke(self, context, _event):
        from .retarget import animated_range

        source = active_armature(context)
        if not self.properties.is_property_set("frame_start") and not self.properties.is_property_set("frame_end"):
            self.frame_start, self.frame_end = animated_range(source, context.scene)
        if not self.target:
            target = other_armature(context, source)
            self.target = target.name if target is not None else ""
        return context.window_manager.invoke_props_dialog(self)

    def draw(self, context):
        layout = self.layout
        layout.prop_search(self, "target", context.scene, "objects")
        row = layout.row(align=True)
        row.prop(self, "frame_start")
        row.prop(self, "frame_end")


classes = (VAS_OT_retarget,)
register, unregister = bpy.utils.register_classes_factory(classes)
