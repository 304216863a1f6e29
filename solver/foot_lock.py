"""Foot lock: planted feet held still in the smoothing pass.

A walking foot rests on the floor for a while, then swings. The per-frame solve pins the lowest
contact point to the floor (``GroundContact``) but not where on the floor, so a planted foot
slides from frame to frame with the depth the single view leaves loose. ``FootLock`` finds the
planted pairs of frames in the poses the smoothing pass starts from (a contact point near the
floor on both frames, moving little between them) and adds a row per pair and point pulling its
two positions together, ``lock_sigma_m`` apart: the rows join neighbouring frames only, so they
fit the pass's banded normal equations.
"""
from __future__ import annotations

import numpy as np

from .objective import contact_points
from .settings import GroundContact
from .skeleton import Skeleton, SkeletonPose

__all__ = ["FootLock"]


class FootLock:
    """pairs: (k, j) the frame k (of the run) and contact point j planted from k to k + 1."""

    def __init__(self, skeleton: Skeleton, ground: GroundContact, pairs: np.ndarray):
        self.skeleton = skeleton
        self.point_bone, self.point_local, _, _ = contact_points(skeleton, ground)
        self.pairs = pairs
        self.precision = ground.lock_sigma_m**-2

    @classmethod
    def of(cls, skeleton: Skeleton, ground: GroundContact | None, rotations, locations) -> "FootLock | None":
        """The lock over a run's poses (F, N, 3, 3), (F, N, 3), or None when there is nothing to
        hold (no floor, the lock off, no planted pair)."""
        if ground is None or ground.lock_sigma_m is None or len(rotations) < 2:
            return None
        bones, local, normal, offset = contact_points(skeleton, ground)
        X = _points(skeleton, bones, local, rotations, locations)
        low = X @ normal - offset < ground.lock_height_m
        slow = np.linalg.norm(X[1:] - X[:-1], axis=-1) < ground.lock_speed_m
        pairs = np.argwhere(low[1:] & low[:-1] & slow)
        return cls(skeleton, ground, pairs) if len(pairs) else None

    def _points(self, rotations, locations):
        return _points(self.skeleton, self.point_bone, self.point_local, rotations, locations)

    def slides(self, rotations, locations) -> np.ndarray:
        """(pairs,) metres each planted point moves between its two frames."""
        X = self._points(rotations, locations)
        k, j = self.pairs.T
        return np.linalg.norm(X[k + 1, j] - X[k, j], axis=-1)

    def cost(self, rotations, locations) -> float:
        return 0.5 * self.precision * float(np.sum(self.slides(rotations, locations) ** 2))

    def add(self, D, U1, g, rotations, locations):
        """Add the rows to the banded normal equations of the run's frames (in place; D, U1 and g
        indexed by the run's frames, the skeleton's parameters first)."""
        sk = self.skeleton
        P = sk.parameter_count
        W, H = sk.forward(SkeletonPose(rotations, locations))
        X = sk.bone_points(W, H, self.point_bone, self.point_local)
        w = self.precision
        for k in np.unique(self.pairs[:, 0]):
            j = self.pairs[self.pairs[:, 0] == k, 1]
            A = sk.point_jacobian(W[k], H[k], self.point_bone[j], X[k, j])  # (J, 3, P)
            B = sk.point_jacobian(W[k + 1], H[k + 1], self.point_bone[j], X[k + 1, j])
            r = X[k + 1, j] - X[k, j]  # (J, 3)
            A, B = A.reshape(-1, P), B.reshape(-1, P)
            D[k, :P, :P] += w * A.T @ A
            D[k + 1, :P, :P] += w * B.T @ B
            U1[k, :P, :P] -= w * A.T @ B
            g[k, :P] -= w * A.T @ r.ravel()
            g[k + 1, :P] += w * B.T @ r.ravel()


def _points(skeleton, bones, local, rotations, locations):
    W, H = skeleton.forward(SkeletonPose(rotations, locations))
    return skeleton.bone_points(W, H, bones, local)
