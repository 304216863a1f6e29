"""Clip <-> solver pixels, and Blender cameras as solver cameras, checked against Blender's own projection."""
import numpy as np
import pytest

from scene_helpers import add_rig, installed

# (sensor_fit, render size, pixel aspect, shift, image size): every sensor-fit branch, portrait
# and landscape, non-square render pixels and lens shift.
CAMERAS = [
    ("HORIZONTAL", (1920, 1080), (1, 1), (0.0, 0.0), (1920, 1080)),
    ("HORIZONTAL", (1920, 1080), (1, 1), (0.1, -0.05), (960, 540)),
    ("AUTO", (720, 1280), (1, 1), (0.05, 0.2), (720, 1280)),
    ("VERTICAL", (1280, 720), (1, 1), (-0.1, 0.1), (1280, 720)),
    ("AUTO", (960, 1080), (2, 1), (0.1, 0.1), (1920, 1080)),
    ("VERTICAL", (1000, 1000), (1, 2), (0.0, -0.1), (500, 1000)),
]


def test_normalised_and_pixels_round_trip(installed_extension):
    coords = installed("coords")
    uv = np.array([[0.0, 0.0], [1.0, 1.0], [0.25, 0.75]])
    px = coords.normalised_to_pixels(uv, (320, 240))
    # Bottom-left origin, y up -> top-left origin, y down.
    np.testing.assert_allclose(px, [[0.0, 240.0], [320.0, 0.0], [80.0, 60.0]])
    np.testing.assert_allclose(coords.pixels_to_normalised(px, (320, 240)), uv)


@pytest.mark.parametrize("fit, render_size, aspect, shift, image_size", CAMERAS)
def test_projection_matches_world_to_camera_view(blender, fit, render_size, aspect, shift, image_size):
    bpy = blender
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    coords = installed("coords")
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = render_size
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = aspect
    cam = scene.camera
    cam.data.sensor_fit, cam.data.lens = fit, 42.0
    cam.data.sensor_width, cam.data.sensor_height = 36.0, 20.0
    cam.data.shift_x, cam.data.shift_y = shift
    rig = add_rig(bpy)
    rig.location = (0.3, -0.2, 0.1)
    rig.rotation_euler = (0.1, 0.2, 0.7)
    rig.scale = (0.5, 0.5, 0.5)
    bpy.context.view_layer.update()

    camera = coords.solver_camera(cam.data, scene.render, image_size)
    pose, scale = coords.camera_from_armature(cam, rig)
    points = np.random.default_rng(1).uniform(-1.0, 1.0, (20, 3)) + (0.0, 0.0, 1.0)
    ours = coords.project(camera, pose, scale, points)
    theirs = []
    for p in points:
        ndc = world_to_camera_view(scene, cam, rig.matrix_world @ Vector(p))
        assert ndc.z > 0
        theirs.append(ndc.xy)
    np.testing.assert_allclose(ours, coords.normalised_to_pixels(np.array(theirs), image_size), atol=1e-6 * max(image_size))


def test_camera_frame_of_another_shape_is_refused(blender):
    bpy = blender
    coords = installed("coords")
    errors = installed("errors")
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = 1920, 1080
    with pytest.raises(errors.UserError, match="different shape from the clip"):
        coords.solver_camera(scene.camera.data, scene.render, (640, 480))


def test_lens_for_inverts_intrinsics(blender):
    bpy = blender
    coords = installed("coords")
    from video_animation_studio.solver import Camera

    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = 1280, 720
    target = Camera(focal_px=1400.0, principal_px=(600.0, 380.0), image_size=(1280, 720))
    data = scene.camera.data
    data.lens, data.shift_x, data.shift_y = coords.lens_for(target, data, scene.render)
    got = coords.solver_camera(data, scene.render, (1280, 720))
    assert got.focal_px == pytest.approx(1400.0)
    assert got.principal_px == pytest.approx((600.0, 380.0))


def test_unevenly_scaled_armature_is_refused(blender):
    bpy = blender
    coords = installed("coords")
    errors = installed("errors")
    rig = add_rig(bpy)
    rig.scale = (1.0, 2.0, 1.0)
    bpy.context.view_layer.update()
    with pytest.raises(errors.UserError, match="apply its scale"):
        coords.camera_from_armature(bpy.context.scene.camera, rig)
