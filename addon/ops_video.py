"""Loading a video: the movie clip, the camera background, and the scene set up to match."""
import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import feature_store
from .errors import UserError, reports_user_errors
from .properties import ArmatureOperator, active_armature, actor_views, view_name

# A freshly loaded clip's tracking camera holds Blender's defaults (24 mm on a 35 mm sensor);
# only values the user (or a camera solve) changed say anything about the real lens.
_DEFAULT_TRACKING_FOCAL_MM = 24.0
_DEFAULT_TRACKING_SENSOR_MM = 35.0


def tracking_camera_is_set(clip):
    """True when the clip's tracking camera carries a real lens rather than Blender's defaults."""
    camera = clip.tracking.camera
    if clip.tracking.reconstruction.is_valid:
        return True
    return (
        abs(camera.focal_length - _DEFAULT_TRACKING_FOCAL_MM) > 1e-6
        or abs(camera.sensor_width - _DEFAULT_TRACKING_SENSOR_MM) > 1e-6
    )


def _scene_camera(scene):
    if scene.camera is not None and scene.camera.type == 'CAMERA':
        return scene.camera
    data = bpy.data.cameras.new("Video Camera")
    obj = bpy.data.objects.new("Video Camera", data)
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def _show_clip_behind(camera_obj, clip):
    data = camera_obj.data
    data.show_background_images = True
    for background in data.background_images:
        if background.source == 'MOVIE_CLIP' and background.clip == clip:
            break
    else:
        background = data.background_images.new()
        background.source = 'MOVIE_CLIP'
        background.clip = clip
    background.show_background_image = True
    background.clip_user.use_render_undistorted = False


def _match_scene_to_clip(scene, clip):
    scene.frame_start = clip.frame_start
    scene.frame_end = clip.frame_start + clip.frame_duration - 1
    if clip.fps > 0:
        fps = max(1, round(clip.fps))
        scene.render.fps = fps
        scene.render.fps_base = fps / clip.fps
    scene.render.resolution_x, scene.render.resolution_y = clip.size
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0


def _match_lenses(camera_obj, clip):
    """One focal length for both: the clip's tracking camera wins when it is set."""
    lens, tracking = camera_obj.data, clip.tracking.camera
    if tracking_camera_is_set(clip):
        lens.sensor_fit = 'HORIZONTAL'
        lens.sensor_width = tracking.sensor_width
        lens.lens = tracking.focal_length
    else:
        tracking.units = 'MILLIMETERS'
        tracking.sensor_width = lens.sensor_width if lens.sensor_fit != 'VERTICAL' else lens.sensor_height
        tracking.focal_length = lens.lens


def _named_camera(name):
    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != 'CAMERA':
        cameras = sorted(o.name for o in bpy.data.objects if o.type == 'CAMERA')
        raise UserError(f"No camera object '{name}' in the file (cameras: {', '.join(cameras) or 'none'}): "
                        "name the camera that filmed the video")
    if obj.data is None:
        raise UserError(f"Camera object '{name}' has no camera data: give it a camera or choose another")
    return obj


def _read_clip(filepath):
    path = bpy.path.abspath(filepath)
    if not filepath or not os.path.isfile(path):
        raise UserError(f"Video file not found: '{filepath}'. Choose an existing movie file or image sequence")
    try:
        clip = bpy.data.movieclips.load(path, check_existing=True)
    except RuntimeError as exc:
        raise UserError(f"Blender cannot open '{filepath}' as a video ({exc}). Use a movie file or an image sequence") from None
    if clip.frame_duration < 1 or clip.size[0] < 1:
        if clip.users == 0:
            bpy.data.movieclips.remove(clip)
        raise UserError(f"'{filepath}' has no readable frames. Re-encode it (for example to H.264 MP4) and load it again")
    return clip


def _add_view(armature, clip, camera_obj):
    """Make ``clip`` filmed by ``camera_obj`` a further view of ``armature`` (the view of that camera
    when it has one already); return the view's index (``properties.actor_views``)."""
    for index, view in enumerate(armature.vas.views):
        if view.camera == camera_obj:
            view.clip = clip
            return index + 1
    view = armature.vas.views.add()
    view.clip, view.camera = clip, camera_obj
    return len(armature.vas.views)


def load_video(context, filepath, camera=""):
    """Load ``filepath`` as the active clip and set the scene up around it; return the clip.

    camera: the name of the camera object that filmed it (default: the scene camera). When the
    active armature has a first view (its Clip and Camera) filmed by another camera, the video
    becomes a further view of it (``VAS_PG_view``), shown behind that camera, and the scene's
    frames and size stay the first view's. Raises UserError when the file is missing, Blender
    cannot read frames from it, or there is no such camera.
    """
    camera_obj = _named_camera(camera) if camera else None
    clip = _read_clip(filepath)
    scene = context.scene
    target = context.active_object
    armature = target if target is not None and target.type == 'ARMATURE' else None
    further = (camera_obj is not None and armature is not None and armature.vas.clip is not None
               and armature.vas.camera is not None and armature.vas.camera != camera_obj)
    if further:
        _show_clip_behind(camera_obj, clip)
        _match_lenses(camera_obj, clip)
        _add_view(armature, clip, camera_obj)
        return clip
    scene.active_clip = clip
    if camera_obj is None:
        camera_obj = _scene_camera(scene)
    _show_clip_behind(camera_obj, clip)
    _match_scene_to_clip(scene, clip)
    _match_lenses(camera_obj, clip)
    for area in (context.screen.areas if context.screen else ()):
        if area.type == 'CLIP_EDITOR':
            area.spaces.active.clip = clip
    if armature is not None:
        armature.vas.clip = clip
        armature.vas.camera = camera_obj
    return clip


class VAS_OT_load_video(bpy.types.Operator):
    """Load a video as the movie clip behind the scene camera and match the scene's frames, fps and size to it"""

    bl_idname = "vas.load_video"
    bl_label = "Load Video"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File Path", subtype='FILE_PATH')
    camera: StringProperty(name="Camera", description="Camera object that filmed the video (default: the scene camera); "
                           "another camera than the active armature's adds the video as a further view of it")
    filter_movie: BoolProperty(default=True, options={'HIDDEN', 'SKIP_SAVE'})
    filter_image: BoolProperty(default=True, options={'HIDDEN', 'SKIP_SAVE'})
    filter_folder: BoolProperty(default=True, options={'HIDDEN', 'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def invoke(self, context, _event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    @reports_user_errors
    def execute(self, context):
        clip = load_video(context, self.filepath, self.camera)
        armature = context.active_object
        views = len(armature.vas.views) + 1 if armature is not None and armature.type == 'ARMATURE' else 1
        self.report({'INFO'}, f"Loaded '{clip.name}': {clip.frame_duration} frames, {clip.size[0]}x{clip.size[1]}"
                    + (f" (view {views} of '{armature.name}')" if views > 1 and self.camera else ""))
        return {'FINISHED'}


def _view_at(armature, index):
    """The armature's view ``index`` (``properties.actor_views``); UserError when it has none."""
    views = actor_views(armature)
    if not 0 <= index < len(views):
        raise UserError(f"Armature '{armature.name}' has no view {index + 1} (it has {len(views)}): the list changed, "
                        "choose the view again")
    return views[index]


def show_view(context, armature, index):
    """Make view ``index`` the armature's Shown View and put its clip in every Clip Editor of the
    screen (drawing, tracking, the overlay and the lists then work on it); return the view.
    UserError when the view has no clip."""
    view = _view_at(armature, index)
    if view.clip is None:
        raise UserError(f"View {index + 1} ('{view_name(view)}') of armature '{armature.name}' has no clip: choose its clip "
                        "in the Video panel or load its video with Load Video and its camera")
    feature_store.writable(armature)
    armature.vas.shown_view = index
    for area in (context.screen.areas if context.screen else ()):
        if area.type == 'CLIP_EDITOR':
            area.spaces.active.clip = view.clip
    return view


def remove_view(armature, index, delete_features=False):
    """Remove further view ``index`` from the armature with its features (only with
    ``delete_features`` when it has any: nothing goes unasked); return how many features went.
    The first view is the armature's Clip and Camera and is not removed."""
    view = _view_at(armature, index)
    if index == 0:
        raise UserError(f"View 1 is armature '{armature.name}''s own Clip and Camera: choose another clip or camera for it "
                        "in the Video panel instead")
    feature_store.writable(armature)
    count = feature_store.count_in_view(armature, index)
    if count and not delete_features:
        raise UserError(f"View {index + 1} ('{view_name(view)}') has {count} feature lines: remove them with the view "
                        "(Delete Features, or confirm in the Video panel) or export them first. Nothing was removed")
    removed = feature_store.remove_view(armature, index)
    armature.vas.views.remove(index - 1)
    settings = armature.vas
    if settings.shown_view == index:
        settings.shown_view = 0
    elif settings.shown_view > index:
        settings.shown_view -= 1
    settings.active_feature_index = min(settings.active_feature_index, len(settings.features) - 1)
    return removed


class VAS_OT_show_view(ArmatureOperator, bpy.types.Operator):
    """Show this view's clip in the Clip Editor: drawing, tracking, the overlay and the line list work on that view"""

    bl_idname = "vas.show_view"
    bl_label = "Show View"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="View", description="The view's number, from 0 (the armature's Clip and Camera)", min=0)
    no_armature = "Select the armature whose view to show"

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        view = show_view(context, armature, self.index)
        self.report({'INFO'}, f"Showing view {view.index + 1} ('{view_name(view)}'): clip '{view.clip.name}'")
        return {'FINISHED'}


class VAS_OT_remove_view(ArmatureOperator, bpy.types.Operator):
    """Remove this further view (its clip and camera stay in the file); its feature lines go with it once you confirm"""

    bl_idname = "vas.remove_view"
    bl_label = "Remove View"
    bl_options = {'REGISTER', 'UNDO'}

    index: IntProperty(name="View", description="The view's number, from 1 (0 is the armature's Clip and Camera)", min=0)
    delete_features: BoolProperty(name="Delete Features", description="Remove the view's feature lines with it "
                                  "(without: a view with lines is not removed)", default=False)
    no_armature = "Select the armature whose view to remove"

    @reports_user_errors
    def invoke(self, context, event):
        armature = active_armature(context)
        view = _view_at(armature, self.index)
        count = feature_store.count_in_view(armature, self.index)
        if not count or self.index == 0:
            return self.execute(context)
        # The user confirms the loss of the lines here; a script says so with delete_features.
        self.delete_features = True
        return context.window_manager.invoke_confirm(
            self, event, title="Remove View", message=f"Remove view '{view_name(view)}' and its {count} feature lines?",
            confirm_text="Remove", icon='WARNING')

    @reports_user_errors
    def execute(self, context):
        armature = active_armature(context)
        name = view_name(_view_at(armature, self.index))
        removed = remove_view(armature, self.index, self.delete_features)
        self.report({'INFO'}, f"Removed view '{name}' of '{armature.name}'" + (f" and its {removed} feature lines" if removed else ""))
        return {'FINISHED'}


classes = (VAS_OT_load_video, VAS_OT_show_view, VAS_OT_remove_view)
register, unregister = bpy.utils.register_classes_factory(classes)
