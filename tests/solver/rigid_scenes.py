"""Synthetic rigid parts seen by a pinhole camera, for the rigid-fit tests (seeded, no files)."""
import numpy as np

from video_animation_studio.solver import Camera
from video_animation_studio.solver.geometry import rotation_from_vector, vector_from_rotation

CAMERA = Camera(1400.0, image_size=(1280, 720))


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_part(rng, n_points=8, n_lines=0, size=0.6, depth=(3.5, 5.0), lateral=0.4):
    """A part of ``size`` metres at ``depth`` metres: pose (R, t), points (N, 3), segments (M, 2, 3)."""
    R = random_rotation(rng)
    t = np.array([rng.uniform(-lateral, lateral), rng.uniform(-lateral, lateral) / 2, rng.uniform(*depth)])
    X = rng.uniform(-size / 2, size / 2, (n_points, 3))
    L = np.empty((n_lines, 2, 3))
    for m in range(n_lines):
        while True:
            L[m] = rng.uniform(-size / 2, size / 2, (2, 3))
            if np.linalg.norm(L[m, 1] - L[m, 0]) > size / 3:
                break
    return R, t, X, L


def project(R, t, X, camera=CAMERA):
    """Pinhole images of X (..., N, 3) under poses R (..., 3, 3), t (..., 3)."""
    Xc = X @ np.swapaxes(R, -1, -2) + t[..., None, :]
    return camera.focal_px * Xc[..., :2] / Xc[..., 2:3] + camera.principal


def project_paper(R, t, X, camera=CAMERA):
    """The paper's Eq. 4 with (Dx, Dy, Dz) that put the model origin where the pinhole pose does."""
    Dx, Dy = camera.focal_px * t[:2] / t[2] + camera.principal
    Y = X @ R.T
    return camera.focal_px * Y[..., :2] / (Y[..., 2:3] + t[2]) + np.array([Dx, Dy])


def partial_segments(rng, R, t, L, noise_px=0.0, shortest=0.3, projector=project):
    """Image segments: a random visible stretch (at least ``shortest`` of it) of each model segment."""
    s0 = rng.uniform(0.0, 1.0 - shortest, len(L))
    s1 = s0 + rng.uniform(shortest, 1.0, len(L)) * (1.0 - s0)
    ends = np.stack([L[:, 0] + s[:, None] * (L[:, 1] - L[:, 0]) for s in (s0, s1)], axis=1)
    return projector(R, t, ends) + rng.normal(0.0, noise_px, ends.shape[:-1] + (2,)) * (noise_px > 0)


def perturbed(rng, R, t, degrees, depth_error=0.05):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return rotation_from_vector(axis * np.radians(degrees)) @ R, t * np.array([1.0, 1.0, 1.0 + depth_error])


def rotation_error_deg(R_est, R_true):
    return np.degrees(np.linalg.norm(vector_from_rotation(R_est @ np.swapaxes(R_true, -1, -2)), axis=-1))
