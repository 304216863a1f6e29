"""vas.import_keypoints: a pose detector's 2D keypoints as joint lines on the active armature."""
import os

import bpy
from bpy.props import BoolProperty, CollectionProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from . import body, coords, feature_store, keypoints, rig
from .errors import UserError, reports_user_errors
from .properties import active_armature, actor_clip


def import_keypoints(armature, paths, first_frame=None, replace=True):
    """Read ``paths`` (``keypoints.read``) and add their joint lines to ``armature``; return (count, note).

    The file's first frame lands on scene frame ``first_frame`` (default: the clip's first). With
    ``replace`` the armature's imported lines on the same frames and bones go first. Nothing
    changes unless the whole input is valid.
    """
    features = feature_store.writable(armature)
    clip = actor_clip(armature)
    found = keypoints.read(paths)
    roles = body.recognised(armature, rig.skeleton(armature))
    if not roles.humanoid:
        raise UserError(f"Keypoints need a humanoid rig: armature '{armature.name}' is not one ({roles.reason}); "
                        "choose its Bone Map in the Solve panel. Nothing was imported")
    bones = keypoints.limb_bones(roles)
    first = clip.frame_start if first_frame is None else first_frame
    lines = keypoints.joint_lines(found, bones, first, coords.clip_frame_range(clip), tuple(clip.size))
    if replace:
        feature_store.remove(features, feature_store.imported_on(features, {(f.frame, f.bone) for f in lines}))
    for line in lines:
        feature_store.add(features, line, tuple(clip.size), 'IMPORTED')
    lined = sorted({line.bone for line in lines})
    unlined = sorted(set(bones.values()) - set(lined))
    note = f" ({found.fmt}, {len(found.frames)} frames; bones: {', '.join(lined)}"
    return len(lines), note + (f"; no lines for {', '.join(unlined)}" if unlined else "") + ")"


class VAS_OT_import_keypoints(bpy.types.Operator, ImportHelper):
    """Import a pose detector's 2D keypoints (COCO-17 JSON, OpenPose JSON, Sports2D/Pose2Sim TRC) as joint lines on the active armature"""

    bl_idname = "vas.import_keypoints"
    bl_label = "Import Keypoints"
    bl_options = {'REGISTER', 'UNDO'}

    filter_glob: StringProperty(default="*.json;*.trc", options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})
    first_frame: IntProperty(name="First Frame", description="Scene frame of the file's first frame (0: the clip's first frame)")
    replace: BoolProperty(name="Replace", description="Remove lines imported before on the same frames and bones", default=True)

    @classmethod
    def poll(cls, context):
        armature = active_armature(context)
        if armature is None:
            cls.poll_message_set("Select the armature to import the keypoints onto (make it the active object)")
        elif armature.vas.clip is None:
            cls.poll_message_set(f"Armature '{armature.name}' has no clip: load the video first (the keypoints are placed on its frames)")
        return armature is not None and armature.vas.clip is not None

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        names = [f.name for f in self.files if f.name]
        # Several OpenPose files picked at once come as names in one folder.
        paths = [os.path.join(self.directory, n) for n in names] if len(names) > 1 else self.filepath
        count, note = import_keypoints(armature, paths, self.first_frame or None, self.replace)
        self.report({'INFO'}, f"Imported {count} joint lines for '{armature.name}'{note}")
        return {'FINISHED'}


def _menu(self, _context):
    self.layout.operator(VAS_OT_import_keypoints.bl_idname, text="Pose Keypoints as Feature Lines (.json, .trc)")


classes = (VAS_OT_import_keypoints,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.TOPBAR_MT_file_import.append(_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
