"""The shipped real-footage clip (tests/data/footage/sports2d_walk.mp4) loads in Blender as a movie
clip with the documented frames and size, both directly and through vas.load_video."""
import pytest

import footage_labels as fl

FRAMES = fl.TRIM["last"] - fl.TRIM["first"] + 1


def test_blender_loads_the_clip_with_the_documented_frames_and_size(blender):
    clip = blender.data.movieclips.load(fl.CLIP_PATH)
    assert clip.frame_duration == FRAMES == 170
    assert tuple(clip.size) == fl.trimmed_size() == (884, 496)
    assert clip.fps == pytest.approx(30.0)


def test_load_video_sets_the_scene_to_the_clip(blender):
    bpy = blender
    assert bpy.ops.vas.load_video(filepath=fl.CLIP_PATH) == {"FINISHED"}
    scene = bpy.context.scene
    clip = scene.active_clip
    assert (scene.frame_start, scene.frame_end) == (clip.frame_start, clip.frame_start + FRAMES - 1)
    assert (scene.render.resolution_x, scene.render.resolution_y) == fl.trimmed_size()
    # Blender's frame for a label: the clip's 0-based frame + the clip's first scene frame.
    assert fl.trimmed_frame(100) + clip.frame_start == 61
