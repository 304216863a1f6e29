"""Feature lines: importing and exporting them, and converting between the file and the data model."""
import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..solver import Camera
from . import coords, features_io
from .errors import UserError
from .properties import active_armature

_ASPECT_TOLERANCE = 1e-3


def actor_clip(armature):
    """The armature's clip; UserError when it has none."""
    clip = armature.vas.clip
    if clip is None:
        raise UserError(f"Armature '{armature.name}' has no clip: load the video or choose its clip in the Video panel")
    return clip


def store_feature(item, feature, image_size, source):
    """Fill a VAS_PG_feature from a ``features_io.Feature`` in pixels of ``image_size``."""
    image = coords.pixels_to_normalised(feature.image_px, image_size).ravel()
    model = feature.model or ((0.0, 0.0, 0.0),)
    item.frame = feature.frame
    item.bone = feature.bone
    item.kind = feature.kind
    # A point repeats its coordinate in the unused second half, so both halves always hold valid values.
    item.image = tuple(image) * (2 if feature.kind == 'POINT' else 1)
    item.use_bone_axis = feature.model is None
    item.model = tuple(v for point in model for v in point) * (2 if len(model) == 1 else 1)
    item.endpoints_are_joints = feature.endpoints_are_joints
    item.weight = feature.weight
    item.enabled = feature.enabled
    item.source = source


def feature_of(item, image_size):
    """The ``features_io.Feature`` (pixels of ``image_size``) of a VAS_PG_feature."""
    count = 2 if item.kind == 'LINE' else 1
    image = coords.normalised_to_pixels(np.reshape(item.image[: 2 * count], (count, 2)), image_size)
    model = None if item.use_bone_axis else tuple(tuple(item.model[3 * i : 3 * i + 3]) for i in range(count))
    return features_io.Feature(
        frame=item.frame,
        bone=item.bone,
        kind=item.kind,
        image_px=tuple(tuple(float(v) for v in p) for p in image),
        model=model,
        endpoints_are_joints=item.endpoints_are_joints,
        weight=item.weight,
        enabled=item.enabled,
    )


def _rescaled(camera, image_size):
    """The camera in pixels of another image of the same shape."""
    scale = image_size[0] / camera.image_size[0]
    return Camera(
        focal_px=camera.focal_px * scale,
        principal_px=tuple(v * scale for v in camera.principal_px),
        image_size=tuple(image_size),
    )


def import_features(context, armature, text, replace=False):
    """Validate ``text`` as a feature file and add its features to ``armature``; return (count, note).

    Nothing changes unless the whole file is valid. A camera in the file sets the armature's
    camera lens and shift to match it.
    """
    clip = actor_clip(armature)
    parsed = features_io.parse(text, armature.data.bones.keys(), coords.clip_frame_range(clip))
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
            camera_obj.data.lens, camera_obj.data.shift_x, camera_obj.data.shift_y = lens, shift_x, shift_y
            note = f"; camera '{camera_obj.name}' set to the file's lens ({lens:.2f} mm)"
    features = armature.vas.features
    if replace:
        features.clear()
    for feature in parsed.features:
        store_feature(features.add(), feature, parsed.image_size, 'IMPORTED')
    return len(parsed.features), note


def export_features(context, armature):
    """The armature's features as feature-file text, in pixels of its clip."""
    clip = actor_clip(armature)
    size = tuple(clip.size)
    camera_obj = armature.vas.camera
    camera = None if camera_obj is None else coords.solver_camera(camera_obj.data, context.scene.render, size)
    features = tuple(feature_of(item, size) for item in armature.vas.features)
    return features_io.dump(features_io.FeatureFile(size, camera, features))


class _ArmatureOperator:
    @classmethod
    def poll(cls, context):
        return active_armature(context) is not None


class VAS_OT_import_features(_ArmatureOperator, bpy.types.Operator, ImportHelper):
    """Import feature lines and points for the active armature from a feature file (JSON)"""

    bl_idname = "vas.import_features"
    bl_label = "Import Features"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    replace: BoolProperty(name="Replace", description="Remove the armature's features before importing", default=False)

    def execute(self, context):
        armature = active_armature(context)
        try:
            with open(self.filepath, encoding="utf-8") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as exc:
            self.report({'ERROR'}, f"Cannot read feature file '{self.filepath}' ({exc}): choose a readable .json file")
            return {'CANCELLED'}
        try:
            count, note = import_features(context, armature, text, self.replace)
        except UserError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Imported {count} features for '{armature.name}'{note}")
        return {'FINISHED'}


class VAS_OT_export_features(_ArmatureOperator, bpy.types.Operator, ExportHelper):
    """Export the active armature's feature lines and points to a feature file (JSON)"""

    bl_idname = "vas.export_features"
    bl_label = "Export Features"

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def execute(self, context):
        armature = active_armature(context)
        try:
            text = export_features(context, armature)
            with open(self.filepath, "w", encoding="utf-8") as f:
                f.write(text)
        except UserError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except OSError as exc:
            self.report({'ERROR'}, f"Cannot write '{self.filepath}' ({exc}): choose a folder you can write to")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported {len(armature.vas.features)} features to '{self.filepath}'")
        return {'FINISHED'}


classes = (VAS_OT_import_features, VAS_OT_export_features)
register, unregister = bpy.utils.register_classes_factory(classes)
