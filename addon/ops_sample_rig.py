"""Add > Armature > Sample Walker: the project's humanoid test subject, optionally walking."""
import bpy
from bpy.props import BoolProperty


class VAS_OT_add_sample_rig(bpy.types.Operator):
    """Add the sample walker at the 3D cursor: a 21-bone humanoid armature with a body skinned to it and Feet on Floor on, walking if asked"""

    bl_idname = "vas.add_sample_rig"
    bl_label = "Add Sample Walker"
    bl_options = {'REGISTER', 'UNDO'}

    walk: BoolProperty(
        name="Walk",
        description="Key a walk (1.3 m/s towards -Y) over the scene's frame range at the scene's frame rate",
        default=False,
    )

    @classmethod
    def poll(cls, context):
        # Bones can only be made in Edit Mode, which the build enters from Object Mode.
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode to add the Sample Walker")
        return context.mode == 'OBJECT' and context.view_layer is not None

    def execute(self, context):
        # Imported here so registering the extension stays fast.
        from .sample_rig import build_walker, key_walk
        from ..sample_rigs.walk import walk_cycle

        scene = context.scene
        rig = build_walker(context, "Walker", scene.cursor.location.copy())
        # The walker walks on a floor at its feet: Feet on Floor pins the depth a single view leaves loose.
        rig.vas.use_ground, rig.vas.ground_height = True, scene.cursor.location.z
        for obj in context.selected_objects:
            obj.select_set(False)
        rig.select_set(True)
        context.view_layer.objects.active = rig
        if self.walk:
            frames = scene.frame_end - scene.frame_start + 1
            key_walk(rig, walk_cycle(frames, scene.render.fps / scene.render.fps_base), scene.frame_start)
            self.report({'INFO'}, f"Added '{rig.name}' walking over frames {scene.frame_start}-{scene.frame_end}")
        else:
            self.report({'INFO'}, f"Added '{rig.name}'")
        return {'FINISHED'}


def _menu_entry(self, _context):
    self.layout.operator(VAS_OT_add_sample_rig.bl_idname, icon='OUTLINER_OB_ARMATURE')


classes = (VAS_OT_add_sample_rig,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.VIEW3D_MT_armature_add.append(_menu_entry)


def unregister():
    bpy.types.VIEW3D_MT_armature_add.remove(_menu_entry)
    _unregister_classes()
