"""The "Video & Animation" sidebar tab, in the Clip Editor and the 3D View."""
import bpy

from .properties import active_armature

CATEGORY = "Video & Animation"


class _VideoPanel:
    bl_region_type = 'UI'
    bl_category = CATEGORY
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
        settings = armature.vas
        layout.prop(settings, "clip")
        layout.prop(settings, "camera")


class CLIP_PT_vas_video(_VideoPanel, bpy.types.Panel):
    bl_space_type = 'CLIP_EDITOR'


class VIEW3D_PT_vas_video(_VideoPanel, bpy.types.Panel):
    bl_space_type = 'VIEW_3D'


classes = (CLIP_PT_vas_video, VIEW3D_PT_vas_video)
register, unregister = bpy.utils.register_classes_factory(classes)
