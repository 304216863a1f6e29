"""Coordinates between Blender and the solver.

- Clip (as tracking markers store them): normalised 0..1, origin at the bottom left.
- Solver image: pixels of the clip, origin at the top left, y down: ``pixel = (u W, (1 - v) H)``.
- Solver camera frame: x right, y down, z forward; Blender's camera looks down -Z with +Y up, so
  ``R_cv_from_blender_camera = diag(1, -1, -1)``.

The intrinsics follow Blender's own view-plane computation (``BKE_camera_params_compute_viewplane``:
sensor fit, pixel aspect, lens shift), so a point projects to the same clip position as
``bpy_extras.object_utils.world_to_camera_view`` puts it. Everything below is plain arithmetic on
numbers read from Blender; nothing imports ``bpy``.
"""
import numpy as np

from ..solver import Camera, Pose
from .errors import UserError

R_CV_FROM_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])

# Relative focal difference between x and y beyond which the clip's pixels are not square in the
# camera's frame (the solver's pinhole has square pixels).
_SQUARE_PIXEL_TOLERANCE = 1e-3
# A camera or armature farther than this from the origin (metres) is a mistake, and single precision
# there leaves millimetres (at 1e5 m, steps of 8 mm).
_FAR_M = 1e5


def normalised_to_pixels(uv, image_size):
    """(..., 2) normalised clip coordinates (bottom-left origin) -> (..., 2) pixels (top-left origin)."""
    uv = np.asarray(uv, dtype=float)
    w, h = image_size
    return np.stack([uv[..., 0] * w, (1.0 - uv[..., 1]) * h], axis=-1)


def pixels_to_normalised(px, image_size):
    """Inverse of ``normalised_to_pixels``."""
    px = np.asarray(px, dtype=float)
    w, h = image_size
    return np.stack([px[..., 0] / w, 1.0 - px[..., 1] / h], axis=-1)


def clip_frame_range(clip):
    """(first, last) scene frames the clip covers: its file's frames (``frame_duration`` is the
    file's whatever the offset) moved by ``frame_offset``, as Blender reads them (file frame =
    scene frame - frame_start + 1 + frame_offset)."""
    first = clip.frame_start - clip.frame_offset
    return first, first + clip.frame_duration - 1


def effective_sensor_fit(sensor_fit, frame_width, frame_height):
    """'HORIZONTAL' or 'VERTICAL': AUTO fits the sensor to the longer side of the displayed frame."""
    if sensor_fit == 'AUTO':
        return 'HORIZONTAL' if frame_width >= frame_height else 'VERTICAL'
    return sensor_fit


def intrinsics(lens_mm, sensor_width_mm, sensor_height_mm, sensor_fit, shift, render_size, pixel_aspect, image_size):
    """Focal lengths and principal point, in pixels of an image of ``image_size`` filling the camera frame.

    render_size: (resolution_x, resolution_y); pixel_aspect: (pixel_aspect_x, pixel_aspect_y);
    shift: (shift_x, shift_y). Returns (fx, fy, cx, cy); fx == fy when the image has the frame's shape.
    """
    winx, winy = (float(v) for v in render_size)
    aspx, aspy = (float(v) for v in pixel_aspect)
    width, height = (float(v) for v in image_size)
    # Blender takes the sensor height only for an explicit VERTICAL fit; AUTO uses the width along the longer side.
    sensor_mm = sensor_height_mm if sensor_fit == 'VERTICAL' else sensor_width_mm
    ycor = aspy / aspx
    fit = effective_sensor_fit(sensor_fit, aspx * winx, aspy * winy)
    viewfac = winx if fit == 'HORIZONTAL' else ycor * winy
    # The frame at unit depth is winx x (ycor winy) render pixels of size sensor / (lens viewfac).
    unit = sensor_mm / (lens_mm * viewfac)
    frame_w, frame_h = winx * unit, ycor * winy * unit
    shift_x, shift_y = (float(s) * viewfac * unit for s in shift)
    fx, fy = width / frame_w, height / frame_h
    return fx, fy, width / 2.0 - shift_x * fx, height / 2.0 + shift_y * fy


def solver_camera(camera_data, render, image_size):
    """The solver ``Camera`` for a Blender camera datablock, in pixels of the clip (``image_size``).

    Raises UserError for a camera the pinhole model cannot represent.
    """
    if camera_data.type != 'PERSP':
        raise UserError(f"Camera '{camera_data.name}' is {camera_data.type.lower()}: set its type to Perspective to solve with it")
    fx, fy, cx, cy = intrinsics(
        camera_data.lens,
        camera_data.sensor_width,
        camera_data.sensor_height,
        camera_data.sensor_fit,
        (camera_data.shift_x, camera_data.shift_y),
        (render.resolution_x, render.resolution_y),
        (render.pixel_aspect_x, render.pixel_aspect_y),
        image_size,
    )
    if abs(fx - fy) > _SQUARE_PIXEL_TOLERANCE * fx:
        raise UserError(
            f"The camera frame ({render.resolution_x}x{render.resolution_y} at pixel aspect "
            f"{render.pixel_aspect_x:g}:{render.pixel_aspect_y:g}) has a different shape from the clip "
            f"({image_size[0]}x{image_size[1]}): set the render resolution to the clip's size with square pixels"
        )
    return Camera(focal_px=fx, principal_px=(cx, cy), image_size=tuple(int(v) for v in image_size))


def lens_for(camera, camera_data, render):
    """(lens_mm, shift_x, shift_y) that make ``camera_data`` project like the solver ``camera``.

    The inverse of ``intrinsics``: the focal length is proportional to the lens, and the principal
    point moves linearly with the shift independently of the lens.
    """
    def at(shift):
        return intrinsics(
            camera_data.lens, camera_data.sensor_width, camera_data.sensor_height, camera_data.sensor_fit, shift,
            (render.resolution_x, render.resolution_y), (render.pixel_aspect_x, render.pixel_aspect_y), camera.image_size,
        )

    fx, _, cx0, cy0 = at((0.0, 0.0))
    _, _, cx1, cy1 = at((1.0, 1.0))
    cx, cy = camera.principal_px
    return camera_data.lens * camera.focal_px / fx, (cx - cx0) / (cx1 - cx0), (cy - cy0) / (cy1 - cy0)


def _matrix(m):
    return np.array([list(row) for row in m], dtype=float)


def camera_from_armature(camera_obj, armature_obj):
    """The armature-space -> solver-camera transform: (Pose, scale).

    ``X_cv = scale * R @ X_armature + t``; ``scale`` is the armature object's uniform scale (rigs
    imported in centimetres carry 0.01), the camera object's own scale is ignored as Blender's
    projection ignores it. Raises UserError for a non-uniformly scaled armature.
    """
    cam = _matrix(camera_obj.matrix_world)
    arm = _matrix(armature_obj.matrix_world)
    for obj, m in ((camera_obj, cam), (armature_obj, arm)):
        if not (np.all(np.isfinite(m)) and np.abs(m[:3, 3]).max() <= _FAR_M):
            raise UserError(f"Object '{obj.name}' is placed beyond {_FAR_M:g} m or not at a finite place "
                            f"({', '.join(f'{v:g}' for v in m[:3, 3])}): move it nearer the scene's origin before solving")
    cam[:3, :3] /= np.linalg.norm(cam[:3, :3], axis=0)
    relative = np.linalg.solve(cam, arm)
    linear = R_CV_FROM_BLENDER_CAMERA @ relative[:3, :3]
    scales = np.linalg.norm(linear, axis=0)
    if np.ptp(scales) > 1e-6 * scales.max() or np.linalg.det(linear) <= 0.0:
        raise UserError(
            f"Armature '{armature_obj.name}' is scaled unevenly or mirrored ({', '.join(f'{s:g}' for s in scales)}): "
            "apply its scale (Object > Apply > Scale) before solving"
        )
    scale = float(scales.mean())
    return Pose(R=linear / scale, t=R_CV_FROM_BLENDER_CAMERA @ relative[:3, 3]), scale


def project(camera, pose, scale, points_armature):
    """(..., 3) armature-space points -> (..., 2) solver pixels; the overlay and tests use it."""
    X = scale * np.einsum("ij,...j->...i", pose.R, np.asarray(points_armature, dtype=float)) + pose.t
    return camera.focal_px * X[..., :2] / X[..., 2:3] + camera.principal
