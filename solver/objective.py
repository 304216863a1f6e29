"""One frame's objective: its terms (image, floor, stabilisation) and the minimiser.

A term is a set of residual rows with ``residuals(pose, focal, frames=None)`` for any pose or
batch of poses, ``linearise(pose, focal)`` at one pose, ``weights`` and ``detached()``:
``ImageRows`` (the features of one view), ``GroundRows`` (feet on the floor), ``PlaneRows`` (limbs
towards the plane facing the camera), ``BodyRows`` (a body model's limbs kept out of each other)
and, in the per-bone
mode, ``per_bone.PoseRows``. ``Priors`` are Lowe's stabilisation rows on the parameters (temporal,
rest pull, soft joint limits). ``Problem`` sums them and minimises by Levenberg-Marquardt
(``lsq.levenberg_marquardt``). Parameters: ``Skeleton.parameter_count`` (each bone's rotation, the
roots' locations), then the focal length when it is solved.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import copy
import functools

import numpy as np

from . import lsq
from .features import FeatureSet
from .geometry import (add_reduce, all_of, einsum, inverse_right_jacobian, line_distances, max_of, project_points, rotation_from_vector,
                       skew, vector_from_rotation)
from .settings import GroundContact, SolveSettings, robust_phases
from .skeleton import Skeleton, SkeletonPose

if TYPE_CHECKING:
    from .frame import View

__all__ = ["MIN_DEPTH", "Priors", "contact_points", "BodyRows", "GroundRows", "ImageRows", "PlaneRows", "Problem"]

# Nearer than this (metres in front of the camera centre) a model point counts as behind it.
MIN_DEPTH = 1e-6


class _FramesIn:
    """A pose's bone frames in a camera's axes, as the image rows' cache holds them (a callable
    that pickles, where a lambda would not: a pass solved in another process comes back whole)."""

    def __init__(self, skeleton, frame):
        self.skeleton, self.frame = skeleton, frame

    def __call__(self, pose):
        return self.skeleton.forward(pose, self.frame) + (None,)


class _LastArgument:
    """``function`` remembered for the last two arguments it was called with, matched by identity.

    The LM loop evaluates a pose's objective and then linearises at that same pose object, so
    each piece of work the two share is done once. Two entries, because between the solve and
    its report the depth flips evaluate a batch of mirror poses, which would otherwise push the
    solved pose out. Poses are never changed in place (and the entries hold them, so an identity
    is never reused while remembered).
    """

    def __init__(self, function):
        self.function = function
        self.argument = self.value = None
        self.previous = (None, None)

    def __getstate__(self):
        # Pickled (a pass solved in another process), the function alone: what it remembered would
        # only make the result larger to send.
        return {"function": self.function, "argument": None, "value": None, "previous": (None, None)}

    def __call__(self, argument):
        if argument is self.argument:
            return self.value
        previous, value = self.previous
        if argument is not previous:
            value = self.function(argument)
        self.previous = (self.argument, self.value)
        self.argument, self.value = argument, value
        return value


class Priors:
    """Lowe's stabilisation rows on the pose parameters: temporal, rest and soft joint limits.

    The temporal rows pull towards ``target`` with independent sigmas (``rotation_sigma_rad``,
    ``location_sigma_m`` times ``scale``) or, given ``information`` (P, P) over the skeleton's
    parameters, with that full precision (a caller's own; ``sequence`` uses the sigmas, see there
    why).

    Every row of the sigma kind sits on one bone's rotation vector or one root's location, so its
    normal-equation terms are 3 x 3 blocks on the diagonal: ``add`` builds those per bone, the
    rest pull, the limits and the temporal rows in one product, instead of the dense (P, P)
    products a full precision needs (they were the main cost of the rows in an iteration).
    """

    def __init__(self, skeleton: Skeleton, settings: SolveSettings, target: SkeletonPose | None, scale: float, view,
                 information: np.ndarray | None = None):
        n = len(skeleton)
        self.skeleton = skeleton
        self.target = target
        sigmas = np.full((n, 3), settings.rest_sigma_rad) if skeleton.rest_sigmas is None else skeleton.rest_sigmas
        # The root's orientation is the body's heading: nothing pulls it to rest.
        self.rest_precision = np.where((skeleton.parents >= 0)[:, None], sigmas**-2.0, 0.0)
        # Bones whose rest pull holds them about a rest centre (``Skeleton.rest_centres``) rather
        # than the rest pose: it measures their turn from the centre, log(C^T R), with its own
        # Jacobian (``add``); the limits stay on the turn from rest.
        centres = skeleton.rest_centres
        centred = np.zeros(0, dtype=np.intp) if centres is None else np.flatnonzero(np.any(centres != 0.0, axis=1) & (skeleton.parents >= 0))
        self._centred = centred if len(centred) else None
        if self._centred is not None:
            self._centres_T = np.swapaxes(rotation_from_vector(centres[centred]), -1, -2)
            self._uncentred_precision = self.rest_precision.copy()
            self._uncentred_precision[centred] = 0.0
        # The temporal rows' precisions as sigmas: (rotations, roots' locations); None when there
        # is no target or ``information`` is a caller's full matrix.
        self.sigma_precisions = None
        self._information = None
        if target is not None and information is None:
            self.sigma_precisions = ((settings.rotation_sigma_rad * scale) ** -2, (settings.location_sigma_m * scale) ** -2)
        elif information is not None:
            # Only the symmetric part of a caller's precision counts (exactly the same matrix when
            # symmetric); ``add`` relies on the symmetry.
            self._information = 0.5 * (information + information.T)
        self.limits = skeleton.limits
        self.limit_precision = settings.limit_sigma_rad**-2
        self.focal_target = view.camera.focal_px
        self.focal_precision = settings.focal_sigma_px**-2 if view.solve_focal else 0.0
        # Keyed by the identity of the (immutable) pose or rotations asked last.
        self._rotation_vectors = _LastArgument(self._rotation_vectors_of)
        self._rotation_terms = _LastArgument(self._rotation_terms_of)
        self._temporal_residual = _LastArgument(self._temporal_residual_of)
        self._centred_vectors = _LastArgument(self._centred_vectors_of)

    def detached(self) -> "Priors":
        """A copy with empty caches (``Problem.detached``)."""
        priors = copy.copy(self)
        priors._rotation_vectors = _LastArgument(priors._rotation_vectors_of)
        priors._rotation_terms = _LastArgument(priors._rotation_terms_of)
        priors._temporal_residual = _LastArgument(priors._temporal_residual_of)
        priors._centred_vectors = _LastArgument(priors._centred_vectors_of)
        return priors

    @property
    def information(self) -> np.ndarray | None:
        """(P, P) precision of the temporal rows (the sigmas' diagonal, or the caller's matrix), or
        None without a target."""
        if self.sigma_precisions is None:
            return self._information
        rot, loc = self.sigma_precisions
        n, roots = len(self.skeleton), len(self.skeleton.roots)
        return np.diag(np.concatenate([np.full(3 * n, rot), np.full(3 * roots, loc)]))

    def _rotation_vectors_of(self, R):
        """(K, ..., N, 3): the local rotation vectors and, with a target, those of each bone's
        turn from it (K = 2, else 1), from one ``vector_from_rotation`` over both (the same
        numbers as two); ``add`` hands the pair to one ``inverse_right_jacobian`` as it is."""
        if self.target is None:
            return vector_from_rotation(R[None])
        both = np.empty((2,) + R.shape)
        both[0] = R
        np.matmul(self.target.rotations.swapaxes(-1, -2), R, out=both[1])
        return vector_from_rotation(both)

    def _rotation_terms_of(self, R):
        """Rest pull and limits, both functions of the local rotation vectors rv (..., N, 3):
        returns the rest rows' residual (rv, each centred bone's turn from its centre in its row)
        and how far each component of rv lies outside its limits (..., N, 3; zero inside them,
        None without limits). The rest rows weigh their residual with ``rest_precision``, the limit
        rows the excess with ``limit_precision`` where it is not zero."""
        rv = self._rotation_vectors(R)[0]
        return self._rest_residual(R, rv), self._excess(rv)

    def _centred_vectors_of(self, R):
        """(..., C, 3) each centred bone's turn from its rest centre, log(C^T R), as a rotation vector."""
        return vector_from_rotation(self._centres_T @ R[..., self._centred, :, :])

    def _rest_residual(self, R, rv):
        """(..., N, 3) the rest rows' residual at local rotations R with rotation vectors rv."""
        if self._centred is None:
            return rv
        rest = rv.copy()
        rest[..., self._centred, :] = self._centred_vectors(R)
        return rest

    def _excess(self, rv):
        """How far each component of rotation vectors rv (..., N, 3) lies outside the limits (zero
        inside them), or None without limits."""
        if self.limits is None:
            return None
        lower, upper = self.limits
        return rv - np.minimum(np.maximum(rv, lower), upper)

    def _rotation_squares(self, rv, excess):
        """(..., N, 3) precision times residual squared of the rest pull and the limit rows."""
        squares = self.rest_precision * rv * rv
        if excess is not None:
            squares = squares + self.limit_precision * excess * excess
        return squares

    def bone_costs(self, R, which=None) -> np.ndarray:
        """(..., N) each bone's rest pull and joint-limit cost (objective units) at local rotations
        R (..., N, 3, 3), or (K, N) at ``R[which]`` for a batch R (B, N, 3, 3) the objective was
        just evaluated at (its rotation vectors are then read from the cache: the same numbers,
        ``vector_from_rotation`` being elementwise)."""
        if which is None:
            rv = vector_from_rotation(R)
            return 0.5 * self._rotation_squares(self._rest_residual(R, rv), self._excess(rv)).sum(axis=-1)
        rv, excess = self._rotation_terms(R)
        return 0.5 * self._rotation_squares(rv[which], None if excess is None else excess[which]).sum(axis=-1)

    def _temporal_residual_of(self, pose: SkeletonPose):
        """(..., P) current minus target, rotations in the tangent at the target, then locations;
        and the rotation vectors (..., N, 3)."""
        rt = self._rotation_vectors(pose.rotations)[1]
        lead = rt.shape[:-2]
        return np.concatenate([rt.reshape(lead + (-1,)), self._location_residual(pose).reshape(lead + (-1,))], axis=-1), rt

    def _location_residual(self, pose: SkeletonPose):
        """(..., roots, 3) the roots' locations minus the target's."""
        roots = self.skeleton.roots
        return pose.locations[..., roots, :] - self.target.locations[roots]

    def cost(self, pose: SkeletonPose, focal) -> np.ndarray:
        # 0.5 * precision * residual^2 summed over the rows, those shaped like rv summed together.
        squares = self._rotation_squares(*self._rotation_terms(pose.rotations))
        if self.sigma_precisions is not None:
            rot, loc = self.sigma_precisions
            rt = self._rotation_vectors(pose.rotations)[1]
            rl = self._location_residual(pose)
            squares = squares + rot * rt * rt
            total = 0.5 * (add_reduce(squares, axis=(-2, -1)) + loc * add_reduce(rl * rl, axis=(-2, -1)))
        else:
            total = 0.5 * add_reduce(squares, axis=(-2, -1))
            if self.target is not None:
                r, _ = self._temporal_residual(pose)
                total = total + 0.5 * np.sum((r @ self._information) * r, axis=-1)
        if self.focal_precision:
            total = total + 0.5 * self.focal_precision * (np.asarray(focal) - self.focal_target) ** 2
        return total

    def add(self, A, g, pose: SkeletonPose, focal, rest: bool = True):
        """Add the stabilisation rows at ``pose`` to the normal equations (in place); ``rest=False``
        leaves out the rest pull and the limits (``Problem.information``)."""
        n = len(self.skeleton)
        with_target = self.target is not None
        sigmas = self.sigma_precisions is not None
        # (rv) or (rv, rt); the rest pull and the limits have the Jacobian d rv / d step =
        # Jr^-1(rv), the temporal rotations Jr^-1(rt): one call for the rows asked (the same
        # numbers as one each).
        vectors = self._rotation_vectors(pose.rotations)[0 if rest else 1 :]
        if len(vectors):
            J = inverse_right_jacobian(vectors)
            JT = J.swapaxes(-1, -2)
        # Per bone, the precision and the precision-weighted residual of the block-diagonal rows
        # (W, Wr (blocks, n, 3)): the rest pull with the limits on rv, then (sigmas) the temporal
        # rows on rt; their J^T W J and J^T Wr land on A's 3 x 3 diagonal blocks and g.
        blocks = int(rest) + int(with_target and sigmas)
        if blocks:
            W = np.empty((blocks, n, 3))
            Wr = np.empty((blocks, n, 3))
            if rest:
                rv, excess = self._rotation_terms(pose.rotations)
                # A centred bone's rest rows have their own Jacobian: added below.
                precision = self.rest_precision if self._centred is None else self._uncentred_precision
                if excess is None:
                    W[0] = precision
                    np.multiply(precision, rv, out=Wr[0])
                else:
                    limit = np.where(excess != 0.0, self.limit_precision, 0.0)
                    np.add(precision, limit, out=W[0])
                    Wr[0] = precision * rv + limit * excess
            if with_target and sigmas:
                rot, loc = self.sigma_precisions
                W[-1] = rot
                np.multiply(rot, vectors[-1], out=Wr[-1])
            Jb, JbT = J[:blocks], JT[:blocks]
            products = (JbT * W[:, :, None, :]) @ Jb
            _add_to_blocks(A, products[0] if blocks == 1 else products.sum(axis=0))
            g[: 3 * n] += einsum("knij,knj->ni", JbT, Wr).reshape(-1)
            if rest and self._centred is not None:
                c = self._centred
                rc = self._centred_vectors(pose.rotations)
                Jc = inverse_right_jacobian(rc)
                JcT = Jc.swapaxes(-1, -2)
                precision = self.rest_precision[c]
                _add_to_blocks(A, (JcT * precision[:, None, :]) @ Jc, c)
                g[(3 * c[:, None] + np.arange(3)).ravel()] += einsum("cij,cj->ci", JcT, precision * rc).reshape(-1)
        if with_target:
            if sigmas:
                m = 3 * n + 3 * len(self.skeleton.roots)
                locations = np.arange(3 * n, m)
                A[locations, locations] += loc
                g[3 * n : m] += loc * self._location_residual(pose).reshape(-1)
            else:
                r, _ = self._temporal_residual(pose)
                P = len(r)
                # d r / d step: J = blockdiag(Jr^-1(rt) per bone, I on the locations). L is
                # symmetric, so J^T L J = J^T (J^T L)^T: twice J^T applied to the rows of a matrix.
                JtL = _block_rows_product(JT[-1], self._information)
                A[:P, :P] += _block_rows_product(JT[-1], JtL.T)
                g[:P] += JtL @ r
        if self.focal_precision:
            A[-1, -1] += self.focal_precision
            g[-1] += self.focal_precision * (focal - self.focal_target)


@functools.cache
def _block_positions(n, P):
    """Flat positions in a C-ordered (P, P) matrix of its first n diagonal 3 x 3 blocks, (n, 3, 3)."""
    i = 3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]
    return i * P + np.swapaxes(i, -1, -2)


def _add_to_blocks(A, blocks, bones=None):
    """A[3b:3b+3, 3b:3b+3] += blocks[b] for every bone b (or the k-th block for ``bones[k]``), in
    place: one indexed update of A's flat view (the normal equations build A C-contiguous), else
    of its rows and columns."""
    positions = _block_positions(len(blocks), A.shape[-1]) if bones is None else _block_positions(int(bones.max()) + 1, A.shape[-1])[bones]
    if A.flags.c_contiguous:
        A.reshape(-1)[positions] += blocks
    else:
        A[positions // A.shape[-1], positions % A.shape[-1]] += blocks


def _block_rows_product(blocks, X):
    """blockdiag(blocks, I) @ X: blocks (n, 3, 3) act on the first 3n rows of X (P, Q), the
    remaining rows (the roots' locations) are copied. Returns a new (P, Q) array."""
    m = 3 * len(blocks)
    out = X.copy()
    out[:m] = (blocks @ X[:m].reshape(len(blocks), 3, -1)).reshape(m, -1)
    return out


def _chain_points(skeleton: Skeleton, pose: SkeletonPose, bones, local, R=None, t=None):
    """Bone frames and the points ``local`` (K, 3) on ``bones`` (K,) for any pose (batched), in
    armature space or, given the rotation R and translation t, in the frame X' = R X + t (the
    camera's): (W, H, X) ready for ``Skeleton.point_jacobian(W, H, bones, X, frame=R)``."""
    W, H = skeleton.forward(pose, None if R is None else (R, t))
    return W, H, skeleton.bone_points(W, H, bones, local)


def contact_points(skeleton: Skeleton, ground: GroundContact):
    """``ground``'s contact points and floor: (bones (K,), bone-local points (K, 3), the floor's
    unit normal (3,), its offset along it)."""
    bones = [skeleton.bone_index(b) for b in ground.bones]
    points = [None] * len(bones) if ground.points is None else ground.points
    local = [np.array([[0.0, 0.0, 0.0], [0.0, skeleton.lengths[b], 0.0]]) if p is None else np.asarray(p, dtype=float).reshape(-1, 3)
             for b, p in zip(bones, points)]
    if not all(np.all(np.isfinite(p)) for p in local):
        raise ValueError("GroundContact points must be finite")
    normal, offset = ground.plane
    length = np.linalg.norm(normal)
    return (np.concatenate([np.full(len(p), b, dtype=np.intp) for b, p in zip(bones, local)]), np.concatenate(local),
            np.asarray(normal, dtype=float) / length, float(offset) / length)


class GroundRows:
    """``GroundContact`` rows of one frame: one per contact point, its depth below the floor
    (zero above it), weighted by penetration_sigma_m; and one for the lowest point's height
    above the floor, weighted by sigma_m. Heights are in metres along the plane's unit normal."""

    robust = False

    def __init__(self, skeleton: Skeleton, view: View, ground: GroundContact):
        self.skeleton = skeleton
        self.view = view
        self.point_bone, self.point_local, self.normal, self.offset = contact_points(skeleton, ground)
        K = len(self.point_bone)
        self.weights = np.append(np.full(K, ground.penetration_sigma_m**-2), ground.sigma_m**-2)
        self.n_rows = K + 1

    def detached(self):
        """These rows keep no caches (``Problem.detached``)."""
        return self

    def _heights(self, pose):
        W, H, X = _chain_points(self.skeleton, pose, self.point_bone, self.point_local)
        return W, H, X, X @ self.normal - self.offset

    def residuals(self, pose, focal, frames=None):
        """(..., K + 1) metres: each point's depth below the floor, then the lowest point's height.
        frames (camera axes, see ``ImageRows.residuals``) are not used: the floor is in armature space."""
        _, _, _, h = self._heights(pose)
        r = np.concatenate([np.minimum(h, 0.0), h.min(axis=-1, keepdims=True)], axis=-1)
        return r, np.ones(h.shape[:-1], dtype=bool)

    def linearise(self, pose, focal):
        W, H, X, h = self._heights(pose)
        dh = self.normal @ self.skeleton.point_jacobian(W, H, self.point_bone, X)
        below = (h < 0.0)[:, None]
        J = np.concatenate([np.where(below, dh, 0.0), dh[np.argmin(h)][None]])
        if self.view.solve_focal:
            J = np.concatenate([J, np.zeros((len(J), 1))], axis=-1)
        return np.append(np.minimum(h, 0.0), h.min()), J


class ImageRows:
    """The image residuals of one frame's features, for any pose (batched) and linearised.

    lead: the view whose focal length the problem passes (and solves) and in whose camera axes
    bone frames are handed to ``residuals``, when that is another view than ``view`` (a frame seen
    by several cameras): these rows then project with their own camera's fixed focal length and
    turn the frames they are given into their own camera's axes."""

    robust = True

    def __init__(self, skeleton: Skeleton, view: View, features: FeatureSet, sigma_px: float, lead: View | None = None):
        self.skeleton = skeleton
        self.view = view
        lead = None if lead is None or lead is view else lead
        # Another camera's rows: (R, t) from the lead camera's axes to this one's, its focal, and
        # whether the problem's parameters end in the lead's focal length (a zero column here).
        self.relative = None if lead is None else (view.R @ lead.R.T, view.t - view.R @ lead.R.T @ lead.t)
        self.fixed_focal = None if lead is None else view.camera.focal_px
        self.pad_focal = lead is not None and lead.solve_focal
        self.features = features
        self.sigma_px = sigma_px
        line = features.is_line
        pure = np.flatnonzero(line & ~features.endpoints_are_joints)
        joint = np.flatnonzero(line & features.endpoints_are_joints)
        single = np.flatnonzero(~line)
        # The model points: those matched as points (each point, then the first and the second
        # endpoints of the joint lines), then the pure lines' first and second endpoints. Each
        # kind is then a slice of the projected points, in the order of its residual rows.
        feature = np.concatenate([single, joint, joint, pure, pure])
        end = np.concatenate([np.zeros(len(single) + len(joint), dtype=np.intp), np.ones(len(joint), dtype=np.intp),
                              np.zeros(len(pure), dtype=np.intp), np.ones(len(pure), dtype=np.intp)])
        self.point_bone = features.bone[feature]
        self.point_local = features.model[feature, end]
        n_points = len(single) + 2 * len(joint)
        self.points = slice(0, n_points)
        self.line_ends = (slice(n_points, n_points + len(pure)), slice(n_points + len(pure), n_points + 2 * len(pure)))
        self.line_image = features.image[pure]
        self.point_image = np.concatenate([features.image[single, 0], features.image[joint, 0], features.image[joint, 1]])
        # Residual rows, in order: pure lines (2 each), points (2 each, u then v).
        owner = np.concatenate([np.repeat(pure, 2), np.repeat(np.concatenate([single, joint, joint]), 2)])
        self.row_feature = owner
        w = features.weight[owner] / sigma_px**2
        self.weights = w
        # Endpoints per feature, the divisor of its RMS: lines and joint lines 2, points 1.
        self.feature_endpoints = np.where(line, 2.0, 1.0)
        self.n_rows = len(owner)
        self.feature_weight = features.weight
        self._principal = view.camera.principal  # a property that builds a new array each time
        self._camera_points = _LastArgument(self._camera_points_of)
        self._jacobian_layout = None  # on the first linearise: many rows are only ever evaluated

    def detached(self) -> "ImageRows":
        """A copy sharing the arrays, with empty caches (``Problem.detached``)."""
        rows = copy.copy(self)
        rows._camera_points = _LastArgument(rows._camera_points_of)
        rows._jacobian_layout = None
        return rows

    def _camera_points_of(self, pose):
        return _chain_points(self.skeleton, pose, self.point_bone, self.point_local, self.view.R, self.view.t)

    def _stack(self, uv):
        parts = []
        if len(self.line_image):
            a, b = (uv[..., ends, :] for ends in self.line_ends)
            parts.append(line_distances(a, b, self.line_image).reshape(uv.shape[:-2] + (-1,)))
        if len(self.point_image):
            parts.append((uv[..., self.points, :] - self.point_image).reshape(uv.shape[:-2] + (-1,)))
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=-1)

    def residuals(self, pose: SkeletonPose, focal, frames=None):
        """(..., rows) residuals in pixels and (...,) whether every model point is in front.
        frames: the pose's bone frames in camera axes (W, H) when the caller has them already
        (``flips.mirror_frames``), else they come from the forward kinematics."""
        if frames is None:
            _, _, X = self._camera_points(pose)
        elif self.relative is None:
            X = self.skeleton.bone_points(*frames, self.point_bone, self.point_local)
        else:
            R, t = self.relative
            W, H = frames
            X = self.skeleton.bone_points(R @ W, H @ R.T + t, self.point_bone, self.point_local)
        if self.fixed_focal is not None:
            focal = np.full(np.shape(focal), self.fixed_focal)
        in_front = all_of(X[..., 2] > MIN_DEPTH, axis=-1)
        if not all_of(in_front, axis=None):
            # Scored inf (``in_front``): its points set to one dummy point keep the arithmetic
            # finite (its lines then have no length: NaN distances, ``line_distances``).
            X = np.where(in_front[..., None, None], X, 1.0)
        uv = project_points(np.asarray(focal)[..., None], self._principal, X)
        return self._stack(uv), in_front

    def linearise(self, pose: SkeletonPose, focal, camera_columns: bool = False):
        """Residuals (rows,) and Jacobian (rows, parameters) at one pose. camera_columns: six more
        columns after the pose's (before the focal length's), the camera's own motion as
        ``X' = exp(w) X + s`` on the camera-frame points, w then s (``calibration``)."""
        Wc, Hc, X = self._camera_points(pose)
        focal = focal if self.fixed_focal is None else self.fixed_focal
        if self._jacobian_layout is None:
            self._jacobian_layout = self.skeleton.jacobian_layout(self.point_bone, self.view.R)
        # The layout's Jacobian is overwritten in place: it is read only into Juv below.
        Jx = self.skeleton.point_jacobian(Wc, Hc, self.point_bone, X, layout=self._jacobian_layout, overwrite=True)
        if camera_columns:
            Jx = np.concatenate([Jx, -skew(X), np.broadcast_to(np.eye(3), X.shape + (3,))], axis=-1)
        uv, duv, xy = project_points(focal, self._principal, X, jacobian=True)
        Juv = duv @ Jx
        if self.pad_focal:
            Juv = np.concatenate([Juv, np.zeros(Juv.shape[:-1] + (1,))], axis=-1)
        elif self.view.solve_focal and self.fixed_focal is None:
            Juv = np.concatenate([Juv, xy[..., None]], axis=-1)
        r_parts, J_parts = [], []
        if len(self.line_image):
            a, b = self.line_ends
            dist, dda, ddb = line_distances(uv[a], uv[b], self.line_image, jacobian=True)
            r_parts.append(dist.ravel())
            J_parts.append((dda @ Juv[a] + ddb @ Juv[b]).reshape(-1, Juv.shape[-1]))
        if len(self.point_image):
            p = self.points
            r_parts.append((uv[p] - self.point_image).ravel())
            J_parts.append(Juv[p].reshape(-1, Juv.shape[-1]))
        if len(r_parts) == 1:
            return r_parts[0], J_parts[0]
        return np.concatenate(r_parts), np.concatenate(J_parts)

    def feature_rms(self, r):
        """(rows,) -> per-feature RMS in pixels (M,)."""
        sq = np.bincount(self.row_feature, weights=r * r, minlength=len(self.feature_endpoints))
        return np.sqrt(sq / self.feature_endpoints)


class PlaneRows:
    """A weak pull of ``bones`` (``frame.plane_bones``: the limbs with one line each) towards the
    plane facing the camera: one row per bone, how far (metres) its tail lies beyond its head along
    the line of sight through its middle, saturating (``_saturated``). One view sees a body's depth
    only as far as its bones' lengths allow: nearer, every bone
    can lean out of that plane to keep its image, and only a bone lying in it stops the body going
    farther. Of the depths the image allows this prefers the farthest, where a limb lies in that
    plane, as Taylor (2000) takes the smallest scale; a limb's two depth branches lean alike, so it
    does not choose between them. The bone frames are the image rows' (``ImageRows._camera_points``),
    computed once per pose for both."""

    robust = False

    def __init__(self, skeleton: Skeleton, image_rows: ImageRows, bones, sigma: float):
        self.skeleton = skeleton
        self.view = image_rows.view
        self._frames = image_rows._camera_points
        self.bones = np.asarray(bones, dtype=np.intp)
        self.lengths = skeleton.lengths[self.bones]
        self._scale = 1.0 / (float(sigma) * self.lengths)
        self.weights = self._scale**2
        self.n_rows = len(self.bones)
        moves = skeleton.ancestors[self.bones]
        self._pairs = np.nonzero(moves)  # (row, bone whose rotation moves that row's bone)
        self._three = np.arange(3)
        # d point / d root location, (K, 3, 3 roots): the same for every pose (``jacobian_layout``).
        self._locations = 3 * len(skeleton)
        self._root_block = skeleton.jacobian_layout(self.bones, self.view.R)[3][:, :, self._locations:]

    def detached(self):
        """A copy with a cache of its own for the bone frames (``Problem.detached``): it no longer
        holds the image rows', with the poses they were evaluated at."""
        rows = copy.copy(self)
        rows._frames = _LastArgument(_FramesIn(self.skeleton, (self.view.R, self.view.t)))
        return rows

    def _leans(self, W, H):
        e = W[..., 1][..., self.bones, :] * self.lengths[:, None]  # head to tail: each bone's Y axis
        m = H[..., self.bones, :] + 0.5 * e
        norm = np.sqrt((m * m).sum(axis=-1))
        u = m / norm[..., None]
        return (e * u).sum(axis=-1), e, m, u, norm

    def residuals(self, pose, focal, frames=None):
        W, H = frames if frames is not None else self._frames(pose)[:2]
        d = self._leans(W, H)[0]
        return self._saturated(d)[0], np.ones(d.shape[:-1], dtype=bool)

    def _saturated(self, d):
        """r = d / sqrt(1 + x^2), x = d / (sigma length): a row costs at most half a unit (one
        sigma's), so the pull settles ties the image leaves and never fights it; and dr / dd."""
        x = d * self._scale
        s = 1.0 / np.sqrt(1.0 + x * x)
        return d * s, s * s * s

    def linearise(self, pose, focal):
        W, H, _ = self._frames(pose)
        d, e, m, u, norm = self._leans(W, H)
        # d d = p_t . d tail + p_h . d head, with g = (e - d u) / |m|, p_t = u + g / 2 and
        # p_h = g / 2 - u; a turn omega = W_a delta of bone a moves a point X by omega x (X - head_a),
        # so d d = delta . W_a^T (q - head_a x g), q = tail x p_t + head x p_h: per bone, then per
        # (bone, ancestor) pair one product with [W_a^T, -W_a^T skew(head_a)].
        g = (e - d[:, None] * u) / norm[:, None]
        head = H[self.bones]
        q = (skew(head + e) @ (u + 0.5 * g)[:, :, None] + skew(head) @ (0.5 * g - u)[:, :, None])[:, :, 0]
        WT = W.swapaxes(-1, -2)
        M = np.concatenate([WT, -(WT @ skew(H))], axis=-1)  # (N, 3, 6)
        k, a = self._pairs
        J = np.zeros((self.n_rows, self.skeleton.parameter_count + int(self.view.solve_focal)))
        J[k[:, None], 3 * a[:, None] + self._three] = einsum("eij,ej->ei", M[a], np.concatenate([q, g], axis=-1)[k])
        # A root's location moves the bone's middle, not its direction: d d = g . d middle.
        J[:, self._locations:self.skeleton.parameter_count] = einsum("ki,kic->kc", g, self._root_block)
        r, dr = self._saturated(d)
        return r, J * np.reshape(dr, (-1, 1))


def _closest(p1, d1, p2, d2, aa, ee):
    """Closest points of segments p1 + s d1 and p2 + t d2 (..., K, 3), aa = |d1|^2 and ee = |d2|^2
    (K,): (s, t) (..., K) in [0, 1] (the usual clamped solution, Ericson 2005, 5.1.9)."""
    r = p1 - p2
    bb, cc, ff = einsum("...i,...i->...", d1, d2), einsum("...i,...i->...", d1, r), einsum("...i,...i->...", d2, r)
    den = aa * ee - bb * bb
    parallel = den <= 1e-12 * aa * ee
    s = np.clip(np.where(parallel, 0.0, (bb * ff - cc * ee) / np.where(parallel, 1.0, den)), 0.0, 1.0)
    t = np.clip((bb * s + ff) / ee, 0.0, 1.0)
    s = np.clip((bb * t - cc) / aa, 0.0, 1.0)
    return s, t


class BodyRows:
    """Bodies are solid: one row per pair of bones that cannot pass through each other (a body
    model's legs, each forearm and hand against the torso: ``Skeleton.body_clearance``), how far
    (metres) their axes come closer than ``clearance``, zero beyond it. One view leaves each
    limb's depth two ways; the other way often puts a leg through the other or an arm through the
    chest, which the image, the joints' ranges and the rest pull all allow. The bone frames are the
    image rows' (``ImageRows._camera_points``), computed once per pose for all of them."""

    robust = False

    def __init__(self, skeleton: Skeleton, image_rows: ImageRows, sigma: float):
        self.skeleton = skeleton
        self.view = image_rows.view
        self._frames = image_rows._camera_points
        pairs, self.clearance = skeleton.body_clearance
        self.a, self.b = pairs[:, 0], pairs[:, 1]
        self.n_rows = len(self.a)
        self.weights = np.full(self.n_rows, 1.0 / float(sigma) ** 2)
        self.lengths = skeleton.lengths
        self._aa, self._ee = self.lengths[self.a] ** 2, self.lengths[self.b] ** 2
        # Per row, the bones whose turn moves one of the pair and not the other (a shared
        # ancestor moves both alike): (row, bone) with +1 for a's chain, -1 for b's.
        moves = skeleton.ancestors[self.a].astype(int) - skeleton.ancestors[self.b].astype(int)
        self._rows, self._bones = np.nonzero(moves)
        self._signs = moves[self._rows, self._bones].astype(float)

    def detached(self):
        """A copy with a cache of its own for the bone frames (``Problem.detached``)."""
        rows = copy.copy(self)
        rows._frames = _LastArgument(_FramesIn(self.skeleton, (self.view.R, self.view.t)))
        return rows

    def _gaps(self, W, H):
        E = W[..., 1] * self.lengths[:, None]  # head to tail
        p1, d1, p2, d2 = H[..., self.a, :], E[..., self.a, :], H[..., self.b, :], E[..., self.b, :]
        s, t = _closest(p1, d1, p2, d2, self._aa, self._ee)
        P1 = p1 + s[..., None] * d1
        P2 = p2 + t[..., None] * d2
        v = P1 - P2
        return np.sqrt(einsum("...i,...i->...", v, v)), P1, P2, v

    def residuals(self, pose, focal, frames=None):
        W, H = frames if frames is not None else self._frames(pose)[:2]
        d = self._gaps(W, H)[0]
        return np.maximum(self.clearance - d, 0.0), np.ones(d.shape[:-1], dtype=bool)

    def linearise(self, pose, focal):
        W, H, _ = self._frames(pose)
        d, P1, P2, v = self._gaps(W, H)
        r = np.maximum(self.clearance - d, 0.0)
        J = np.zeros((self.n_rows, self.skeleton.parameter_count + int(self.view.solve_focal)))
        on = (r > 0.0)[self._rows]
        k, j, sign = self._rows[on], self._bones[on], self._signs[on]
        if len(k):
            # The closest points held where they are (the distance is a minimum over them): a turn
            # omega = W_j delta of bone j moves a point X of its chain by omega x (X - head_j), so
            # d d = n . (d P1 - d P2) = delta . W_j^T ((X - head_j) x n), X = P1 on a's chain
            # (sign +1), P2 on b's (-1); r = clearance - d.
            n = v[k] / np.maximum(d[k], 1e-12)[:, None]
            X = np.where((sign > 0)[:, None], P1[k], P2[k])
            lever = np.cross(X - H[j], n)
            J[k[:, None], 3 * j[:, None] + np.arange(3)] = -sign[:, None] * einsum("eji,ej->ei", W[j], lever)
        return r, J


class Problem:
    """One frame's objective: image (and per-bone pose) rows plus stabilisation, minimised by
    Levenberg-Marquardt on the lsq primitives."""

    def __init__(self, skeleton: Skeleton, view: View, rows, priors: Priors, settings: SolveSettings):
        self.skeleton = skeleton
        self.view = view
        self.rows = rows
        self.priors = priors
        self.settings = settings
        self.phases = robust_phases(settings)
        self.n_params = skeleton.parameter_count + int(view.solve_focal)

    def objective(self, pose: SkeletonPose, focal, phase: int = -1, frames=None) -> np.ndarray:
        """(...,) objective of a pose or a batch of poses; inf where a model point is behind the
        camera. frames: the poses' bone frames in camera axes, when known (``flip_search.mirrors``)."""
        kind, scale = self.phases[phase]
        total = self.priors.cost(pose, focal)
        # A solved focal length stays positive: an image mirrored about its centre fits exactly
        # with -f (a camera rolled half a turn), and a Camera cannot hold that.
        valid = np.asarray(focal) > 0.0 if self.view.solve_focal else True
        for rows in self.rows:
            r, ok = rows.residuals(pose, focal, frames)
            rho = lsq.robust_cost(r, kind, scale) if rows.robust and kind is not None else 0.5 * r * r
            total = total + add_reduce(rows.weights * rho, axis=-1)
            valid = valid & ok
        # NaN (a line projected to a point) is as unusable as a point behind the camera.
        if total.ndim == 0 and valid and total == total:  # one usable pose: no array calls on its scalars
            return total
        valid = valid & ~np.isnan(total)
        return total if np.all(valid) else np.where(valid, total, np.inf)

    def normal_equations(self, pose, focal, phase: int = -1, rest: bool = True):
        kind, scale = self.phases[phase]
        P = self.n_params
        A = g = None
        for rows in self.rows:
            r, J = rows.linearise(pose, focal)
            # Without a robust kind every IRLS weight is 1: the product would be the weights.
            w = rows.weights * lsq.robust_weights(r, kind, scale) if rows.robust and kind is not None else rows.weights
            Ar, gr = lsq.normal_equations(J, r, w)
            if A is None:  # new arrays: the first rows' are the sums so far
                A, g = Ar, gr
            else:
                A += Ar
                g += gr
        if A is None:
            A, g = np.zeros((P, P)), np.zeros(P)
        self.priors.add(A, g, pose, focal, rest)
        return A, g

    def detached(self) -> "Problem":
        """The same objective without what its evaluations left in caches (poses, their points,
        the Jacobian's layout): what a FrameResult keeps to compute its information later."""
        return Problem(self.skeleton, self.view, [rows.detached() for rows in self.rows], self.priors.detached(), self.settings)

    def information(self, pose, focal) -> np.ndarray:
        """(P, P) precision of the skeleton parameters at ``pose`` from the image rows and the
        temporal prior (not the rest pull or the limits, which hold for any frame alone):
        ``FrameResult.information``."""
        A, _ = self.normal_equations(pose, focal, rest=False)
        P = self.skeleton.parameter_count
        return A[:P, :P]

    def apply(self, pose, focal, h):
        n0 = self.skeleton.parameter_count
        return self.skeleton.apply_step(pose, h[:n0]), (focal + h[n0] if self.view.solve_focal else focal)

    def minimise(self, pose: SkeletonPose, focal: float, max_iterations: int | None = None):
        """Returns (pose, focal, objective, iterations); objective inf if the start is unusable."""
        max_iterations = self.settings.max_iterations if max_iterations is None else max_iterations
        iterations = 0
        cost = np.inf
        state = (pose, focal)
        for phase in range(len(self.phases)):
            cost = float(self.objective(*state, phase))
            if not np.isfinite(cost):
                return state[0], state[1], cost, iterations

            def step(state, system, lam):
                h = lsq.solve_damped(*system, lam)
                return h, self.apply(*state, h)

            def converged(h, cost, new_cost):
                # Lowe's iteration converges in a few steps where the image determines the pose; in
                # the curved, nearly flat valleys of what it cannot see (a bone's twist) it would crawl.
                return max_of(np.abs(h), axis=None) <= self.settings.step_tolerance or cost - new_cost <= self.settings.cost_tolerance

            state, cost, used, _ = lsq.levenberg_marquardt(
                state, cost, lambda state: self.normal_equations(*state, phase), step, lambda state: float(self.objective(*state, phase)),
                converged, max_iterations)
            iterations += used
        return state[0], state[1], cost, iterations
