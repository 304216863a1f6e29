"""Cameras, poses, rotations and the two image features (points, lines) with exact derivatives.

Conventions (see docs/architecture): camera frame x right, y down, z forward; a pose maps model
to camera, ``X_cam = R @ X_model + t``; image pixels have their origin at the top-left corner.
Every function here broadcasts over leading axes, so the rigid fit, the batch fit and the
articulated fit share one implementation of the projection and its Jacobians.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .validation import as_finite_array

# ``np.einsum`` without its Python wrapper, which is what it calls for ``optimize=False`` (its
# default): the same numbers, and the wrapper is a third of an einsum's cost on the few-element
# arrays of the flips and the fit.
try:
    from numpy._core.multiarray import c_einsum as einsum
except ImportError:  # numpy < 2
    from numpy.core.multiarray import c_einsum as einsum

# The ndarray reductions without their Python wrappers (``x.sum(axis=a)`` is ``add_reduce(x, axis=a)``,
# ``x.all()`` is ``all_of(x, axis=None)``): the same numbers, in what every fit iteration calls.
add_reduce, all_of, any_of, max_of = np.add.reduce, np.logical_and.reduce, np.logical_or.reduce, np.maximum.reduce

__all__ = [
    "Camera",
    "Pose",
    "skew",
    "rotation_from_vector",
    "vector_from_rotation",
    "inverse_right_jacobian",
    "project_points",
    "line_distances",
]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with square pixels.

    focal_px: focal length in pixels; principal_px: (cx, cy) in pixels, top-left origin
    (defaults to the image centre); image_size: (width, height) in pixels.
    """

    focal_px: float
    principal_px: tuple[float, float] | None = None
    image_size: tuple[int, int] | None = None

    def __post_init__(self):
        f = float(self.focal_px)
        if not np.isfinite(f) or f <= 0.0:
            raise ValueError(f"Camera focal_px must be a positive finite number of pixels, got {self.focal_px!r}")
        object.__setattr__(self, "focal_px", f)
        if self.image_size is not None:
            w, h = (int(v) for v in self.image_size)
            if w <= 0 or h <= 0:
                raise ValueError(f"Camera image_size must be two positive pixel counts, got {self.image_size!r}")
            object.__setattr__(self, "image_size", (w, h))
        if self.principal_px is None:
            if self.image_size is None:
                raise ValueError("Camera needs principal_px or image_size (the principal point defaults to the image centre)")
            object.__setattr__(self, "principal_px", (self.image_size[0] / 2.0, self.image_size[1] / 2.0))
        c = as_finite_array("Camera principal_px", self.principal_px, (2,))
        object.__setattr__(self, "principal_px", (float(c[0]), float(c[1])))

    @property
    def principal(self) -> np.ndarray:
        """(2,) float: the principal point in pixels."""
        return np.asarray(self.principal_px, dtype=float)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float: the intrinsic matrix K, as OpenCV takes it."""
        cx, cy = self.principal_px
        return np.array([[self.focal_px, 0.0, cx], [0.0, self.focal_px, cy], [0.0, 0.0, 1.0]])

    def with_focal(self, focal_px: float) -> "Camera":
        return replace(self, focal_px=float(focal_px))


@dataclass(frozen=True)
class Pose:
    """Model -> camera transform: ``X_cam = R @ X_model + t``.

    R: (..., 3, 3) rotation matrices; t: (..., 3) translations in model units. The leading axes
    are a batch (``fit_pose_batch`` takes and returns one Pose holding B poses).
    """

    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        R = np.asarray(self.R, dtype=float)
        t = np.asarray(self.t, dtype=float)
        if R.shape[-2:] != (3, 3):
            raise ValueError(f"Pose R must have shape (..., 3, 3), got {R.shape}")
        if t.shape[-1:] != (3,) or t.shape[:-1] != R.shape[:-2]:
            raise ValueError(f"Pose t must have shape {R.shape[:-2] + (3,)} to match R {R.shape}, got {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise ValueError("Pose R and t must be finite (found NaN or infinity)")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def _checked(cls, R: np.ndarray, t: np.ndarray) -> "Pose":
        """A Pose of float arrays the solver computed (finite, right shapes): without
        ``__post_init__``'s checks, which cost a single fit more than one of its iterations."""
        pose = object.__new__(cls)
        object.__setattr__(pose, "R", R)
        object.__setattr__(pose, "t", t)
        return pose

    def apply(self, X_model: np.ndarray) -> np.ndarray:
        """(..., N, 3) model points -> (..., N, 3) camera points."""
        return np.einsum("...ij,...nj->...ni", self.R, X_model) + self.t[..., None, :]


# skew(w) == (w @ _SKEW).reshape(3, 3): one matrix product instead of six assignments, which is
# most of the cost on the small arrays of a single fit's iterations (and exact for finite input:
# each entry is one component times +-1; an infinite component would spread NaN).
_SKEW = np.array([[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0], [0, -1, 0, 1, 0, 0, 0, 0, 0]], dtype=float)
_IDENTITY = np.eye(3)


def skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices, ``skew(w) @ v == cross(w, v)``."""
    w = np.asarray(w, dtype=float)
    return (w @ _SKEW).reshape(w.shape[:-1] + (3, 3))


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rodrigues: (..., 3) rotation vectors (axis * angle, radians) -> (..., 3, 3) matrices."""
    w = np.asarray(w, dtype=float)
    if w.shape == (3,):
        return _rotation_from_one_vector(*w.tolist())
    theta2 = add_reduce(w * w, axis=-1)
    small = theta2 < 1e-16
    any_small = any_of(small, axis=None)
    safe2 = np.where(small, 1.0, theta2) if any_small else theta2
    theta = np.sqrt(safe2)
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / safe2
    if any_small:
        # Taylor series below the threshold keeps the result exact to double precision near zero.
        a = np.where(small, 1.0 - theta2 / 6.0, a)
        b = np.where(small, 0.5 - theta2 / 24.0, b)
    K = (w @ _SKEW).reshape(w.shape[:-1] + (3, 3))
    return _IDENTITY + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _rotation_entries(x: float, y: float, z: float) -> tuple:
    """The nine entries, row by row, of ``rotation_from_vector((x, y, z))`` in scalar arithmetic
    (Rodrigues' formula, the Taylor series near zero): a rigid fit updates its rotation every
    iteration, and on one vector this is several times faster than array code."""
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return (
        1.0 - b * (y * y + z * z), bxy - az, bxz + ay,
        bxy + az, 1.0 - b * (x * x + z * z), byz - ax,
        bxz - ay, byz + ax, 1.0 - b * (x * x + y * y),
    )


def _rotation_from_one_vector(x: float, y: float, z: float) -> np.ndarray:
    """``rotation_from_vector`` for a single vector (``_rotation_entries`` as a 3 x 3 array)."""
    return np.array(_rotation_entries(x, y, z)).reshape(3, 3)


# Flat positions (row-major 3 x 3) of R[2, 1], R[0, 2], R[1, 0] and of R[1, 2], R[2, 0], R[0, 1]:
# their differences are 2 sin(theta) times the axis.
_ANTISYMMETRIC_PLUS = np.array([7, 2, 3])
_ANTISYMMETRIC_MINUS = np.array([5, 6, 1])


def vector_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of ``rotation_from_vector``: (..., 3, 3) -> (..., 3), angles in [0, pi]."""
    R = np.asarray(R, dtype=float)
    # The same arithmetic as clip(trace) / stack / where, in fewer and cheaper numpy calls: on the
    # nine entries in a row, the antisymmetric part is two gathers and one subtraction.
    flat = R.reshape(R.shape[:-2] + (9,))
    cos = (flat[..., 0] + flat[..., 4] + flat[..., 8] - 1.0) / 2.0
    cos = np.minimum(np.maximum(cos, -1.0), 1.0)
    theta = np.arccos(cos)
    v = flat.take(_ANTISYMMETRIC_PLUS, axis=-1) - flat.take(_ANTISYMMETRIC_MINUS, axis=-1)
    # Most batches have neither tiny nor near-pi angles: one reduction says so. |cos| <= 1 - 1e-8
    # puts every angle within [1.4e-4, pi - 1.4e-4], clear of both thresholds below.
    small = near_pi = None
    if cos.size and max_of(np.abs(cos), axis=None) > 1.0 - 1e-8:
        small = theta < 1e-6 if theta.min() < 1e-6 else None
        near_pi = theta > np.pi - 1e-4 if theta.max() > np.pi - 1e-4 else None
    if small is not None:
        scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, np.sin(theta))))
    else:
        scale = theta / (2.0 * np.sin(theta))
    w = v * scale[..., None]
    if near_pi is not None:
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part instead.
        B = (R[near_pi] + np.eye(3)) / 2.0
        k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        axis = B[np.arange(len(k)), :, k]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.sign(np.sum(axis * v[near_pi], axis=-1))
        sign[sign == 0] = 1.0
        w[near_pi] = axis * (sign * theta[near_pi])[..., None]
    return w


def inverse_right_jacobian(phi):
    """(..., 3) rotation vectors -> (..., 3, 3) d log(exp(phi) exp(d)) / d d at d = 0."""
    theta2 = add_reduce(phi * phi, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    any_small = any_of(small, axis=None)
    safe = np.where(small, 1.0, theta) if any_small else theta
    # Beyond ~3 rad the coefficient blows up as sin -> 0; the rows only steer, so cap it there.
    coeff = 1.0 / (safe * safe) - (1.0 + np.cos(safe)) / (2.0 * safe * np.maximum(np.sin(safe), 1e-3))
    if any_small:
        coeff = np.where(small, 1.0 / 12.0 + theta2 / 720.0, coeff)
    # I + K / 2 + coeff K^2 with K = skew(phi), K^2 = phi phi^T - theta^2 I.
    J = coeff[..., None, None] * (phi[..., :, None] * phi[..., None, :]) + skew(0.5 * phi)
    J.reshape(J.shape[:-2] + (9,))[..., ::4] += (1.0 - coeff * theta2)[..., None]
    return J


def project_points(focal_px, principal_px, X_cam: np.ndarray, jacobian: bool = False):
    """Exact pinhole projection of camera-frame points.

    X_cam: (..., 3) with z > 0. focal_px: scalar or (...) broadcastable; principal_px: (..., 2).
    Returns uv (..., 2); with ``jacobian=True`` also d uv / d X_cam (..., 2, 3) and
    d uv / d focal_px (..., 2).
    """
    X_cam = np.asarray(X_cam, dtype=float)
    f = np.asarray(focal_px, dtype=float)[..., None]
    inv_z = 1.0 / X_cam[..., 2:3]
    xy = X_cam[..., :2] * inv_z
    uv = f * xy + principal_px
    if not jacobian:
        return uv
    J = np.zeros(X_cam.shape[:-1] + (2, 3))
    fz = f * inv_z
    J[..., 0, 0] = fz[..., 0]
    J[..., 1, 1] = fz[..., 0]
    J[..., :, 2] = -fz * xy
    return uv, J, xy


def line_distances(a_uv: np.ndarray, b_uv: np.ndarray, q_uv: np.ndarray, jacobian: bool = False):
    """Signed distances of image points from the infinite line through two projected points.

    The line is taken in normal form ``n . (q - a) = 0`` with unit ``n`` (never the slope form,
    which fails on vertical limbs). a_uv, b_uv: (..., 2) projected model endpoints; q_uv: (..., K, 2)
    measured image points (K = 2 for a segment's endpoints). Returns d (..., K); with
    ``jacobian=True`` also d d / d a (..., K, 2) and d d / d b (..., K, 2), exact, through the normal.
    """
    a = np.asarray(a_uv, dtype=float)[..., None, :]
    b = np.asarray(b_uv, dtype=float)[..., None, :]
    q = np.asarray(q_uv, dtype=float)
    dist, d_da, d_db = _line_distances(a[..., 0], a[..., 1], b[..., 0], b[..., 1], q[..., 0], q[..., 1])
    if not jacobian:
        return dist
    return dist, np.stack(d_da, axis=-1), np.stack(d_db, axis=-1)


def _line_distances(ax, ay, bx, by, qx, qy):
    """``line_distances`` on separate coordinate arrays (any broadcasting shapes): the distances
    and the (x, y) pairs of d d / d a and d d / d b. The rigid fit keeps coordinates apart, on the
    first axis of its arrays, and calls this directly."""
    dx, dy = bx - ax, by - ay
    # A model segment along a viewing ray projects to a point and has no normal: NaN distances
    # (the articulated fit scores them inf), without numpy's warning about 0 / 0.
    length = np.sqrt(dx * dx + dy * dy)
    length = np.where(length > 0.0, length, np.nan)
    nx, ny = -dy / length, dx / length
    sx, sy = qx - ax, qy - ay
    dist = nx * sx + ny * sy
    # d dist / d b = (s_perp - dist d / |d|) / |d| with s_perp = (sy, -sx); d dist / d a = -that - n.
    dbx = (sy - dist * dx / length) / length
    dby = (-sx - dist * dy / length) / length
    return dist, (-dbx - nx, -dby - ny), (dbx, dby)
