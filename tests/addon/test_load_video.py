"""vas.load_video on a real MP4 written by OpenCV."""
import pytest


def _add_armature(bpy):
    data = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def test_load_video_sets_up_clip_camera_and_scene(blender, movie_file):
    bpy = blender
    scene = bpy.context.scene
    rig = _add_armature(bpy)
    scene.camera.data.lens = 35.0

    assert bpy.ops.vas.load_video(filepath=str(movie_file)) == {"FINISHED"}

    clip = scene.active_clip
    assert clip is not None and bpy.path.abspath(clip.filepath) == str(movie_file)
    assert tuple(clip.size) == (320, 240) and clip.frame_duration == 48
    assert (scene.frame_start, scene.frame_end) == (clip.frame_start, clip.frame_start + 47)
    assert scene.render.fps / scene.render.fps_base == pytest.approx(24.0)
    assert (scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage) == (320, 240, 100)
    background = scene.camera.data.background_images[0]
    assert scene.camera.data.show_background_images
    assert background.source == "MOVIE_CLIP" and background.clip == clip
    # No lens on the clip yet, so the scene camera's is copied to the clip's tracking camera.
    assert clip.tracking.camera.focal_length == pytest.approx(35.0)
    assert rig.vas.clip == clip and rig.vas.camera == scene.camera


def test_load_video_twice_reuses_clip_and_background(blender, movie_file):
    bpy = blender
    bpy.ops.vas.load_video(filepath=str(movie_file))
    bpy.ops.vas.load_video(filepath=str(movie_file))
    assert len(bpy.data.movieclips) == 1
    assert len(bpy.context.scene.camera.data.background_images) == 1


def test_tracking_camera_lens_wins_when_set(blender, movie_file):
    bpy = blender
    clip = bpy.data.movieclips.load(str(movie_file))
    clip.tracking.camera.sensor_width = 36.0
    clip.tracking.camera.focal_length = 50.0
    bpy.ops.vas.load_video(filepath=str(movie_file))
    lens = bpy.context.scene.camera.data
    assert lens.lens == pytest.approx(50.0) and lens.sensor_width == pytest.approx(36.0)


def test_creates_a_camera_when_the_scene_has_none(blender, movie_file):
    bpy = blender
    scene = bpy.context.scene
    bpy.data.objects.remove(scene.camera)
    assert scene.camera is None
    bpy.ops.vas.load_video(filepath=str(movie_file))
    assert scene.camera is not None and scene.camera.type == "CAMERA"
    assert scene.camera.data.background_images[0].clip == scene.active_clip


@pytest.mark.parametrize("name, content, message", [
    ("missing.mp4", None, "Video file not found"),
    ("junk.mp4", b"this is not a video", "no readable frames"),
])
def test_bad_video_is_refused_and_changes_nothing(blender, tmp_path, name, content, message):
    bpy = blender
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    scene = bpy.context.scene
    before = (scene.frame_start, scene.frame_end, scene.render.resolution_x, len(bpy.data.movieclips))
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.vas.load_video(filepath=str(path))
    assert (scene.frame_start, scene.frame_end, scene.render.resolution_x, len(bpy.data.movieclips)) == before
    assert scene.active_clip is None
