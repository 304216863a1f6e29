"""An armature as plain arrays: rest pose, forward kinematics and the chain Jacobian.

Conventions follow Blender's armature so the add-on can copy arrays in and key arrays out:

- Armature space is the armature object's own space (``bone.head_local``, ``bone.matrix_local``).
- ``rest_matrices[i]`` is ``bone.matrix_local``: a 4x4 whose rotation columns are the bone's X, Y,
  Z axes in armature space (+Y from head to tail) and whose translation is the head.
- A pose holds, per bone, the local rotation and location of ``pose_bone.matrix_basis`` (pose-bone
  space, applied in the bone's rest frame). Forward kinematics is Blender's, for bones that inherit
  rotation and scale (the default)::

      M_world[i] = M_world[parent] @ (rest[parent]^-1 @ rest[i]) @ basis[i]     (child)
      M_world[i] = rest[i] @ basis[i]                                           (root)

  so ``M_world`` is ``pose_bone.matrix``. Locations are solved only for root bones; other bones
  keep theirs (zero unless the caller set them) because Blender ignores location on connected bones.
- Joint limits bound the components of each bone's local rotation vector (axis times angle, in
  radians, about the bone's rest X, Y and Z); for moderate angles these are Euler angles, so the
  add-on maps Blender's IK limits (``ik_min_x``, ``lock_ik_y``, ...) onto them. ``rest_sigmas``
  say, in the same coordinates, how far a bone usually turns from rest about each axis: the fit
  pulls weakly towards rest with them (Blender's ``ik_stiffness_x/y/z`` map here), which is what
  decides between depth flips that the image and the limits leave open.

Parameters of a fit (``Skeleton.parameter_count``): a small rotation ``delta`` (3 per bone) applied
on the right of each local rotation, ``R <- R @ exp(delta)``, then a location increment (3 per root
bone) in pose-bone space. Under ``delta_a`` every point ``X`` carried by bone ``a`` or a descendant
moves by ``omega x (X - head_a)`` with ``omega = W_a delta_a``, which gives the chain Jacobian in
closed form (``point_jacobian``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import all_of, einsum, rotation_from_vector, skew, vector_from_rotation
from .validation import as_finite_array

__all__ = [
    "Skeleton",
    "SkeletonPose",
    "rest_matrices_from_bones",
    "rotation_from_y",
    "quaternion_from_matrix",
    "matrix_from_quaternion",
]

# Bones shorter than this (metres, Blender's own minimum) have no direction to take a frame from.
_MIN_BONE_LENGTH = 1e-6
_IDENTITY4 = np.eye(4)


# The (x, z) corner of rotation_from_y's frame is I - u u^T / theta, u = (x, z).
_EYE2 = np.eye(2)


def rotation_from_y(v: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors -> (..., 3, 3) the smallest rotation taking +Y onto each.

    This is Blender's zero-roll bone frame (``vec_roll_to_mat3``)::

        [[1 - x^2 / theta, x, -x z / theta],
         [-x,              y, -z          ],      theta = 1 + y
         [-x z / theta,    z, 1 - z^2 / theta]]

    Where v is -Y itself the axis is undefined and, as in Blender, the frame turns half about Z
    instead. The four corner entries are built as one 2 x 2 product (the flips build frames for
    every level of the skeleton, so the number of array operations is what costs).
    """
    v = np.asarray(v, dtype=float)
    y = v[..., 1]
    u = v[..., ::2]
    uu = u[..., :, None] * u[..., None, :]
    theta_alt = uu[..., 0, 0] + uu[..., 1, 1]
    up = y > 0.0
    # 1 + y, computed without cancellation where v points nearly along -Y (x^2 + z^2 = 1 - y^2).
    theta = np.where(up, 1.0 + y, theta_alt / np.maximum(1.0 - y, 1.0))
    regular = up | (theta_alt > 1e-24)
    every = bool(all_of(regular, axis=None))
    if not every:
        theta = np.where(regular, theta, 1.0)
    B = np.empty(v.shape + (3,))
    B[..., ::2, ::2] = _EYE2 - uu / theta[..., None, None]
    B[..., :, 1] = v
    B[..., 1, ::2] = -u
    if not every:
        B[~regular] = np.diag([-1.0, -1.0, 1.0])
    return B


def rest_matrices_from_bones(heads, tails, rolls=None) -> np.ndarray:
    """Blender's ``bone.matrix_local`` from edit-bone head, tail and roll (``vec_roll_to_mat3``).

    heads, tails: (N, 3) armature space; rolls: (N,) radians or None for zero. Returns (N, 4, 4).
    """
    heads = as_finite_array("heads", heads, (None, 3))
    tails = as_finite_array("tails", tails, (heads.shape[0], 3))
    n = heads.shape[0]
    rolls = np.zeros(n) if rolls is None else as_finite_array("rolls", rolls, (n,))
    d = tails - heads
    length = np.linalg.norm(d, axis=-1)
    if np.any(length < _MIN_BONE_LENGTH):
        i = int(np.argmin(length))
        raise ValueError(f"bone {i} has zero length (head == tail), so it has no rest direction")
    B = rotation_from_y(d / length[:, None])
    roll = rotation_from_vector(B[:, :, 1] * rolls[:, None])
    M = np.zeros((n, 4, 4))
    M[:, :3, :3] = roll @ B
    M[:, :3, 3] = heads
    M[:, 3, 3] = 1.0
    return M


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (w, x, y, z), Blender's order, w >= 0."""
    R = np.asarray(R, dtype=float)
    w = vector_from_rotation(R)
    angle = np.linalg.norm(w, axis=-1)
    half = 0.5 * angle
    # sin(a/2)/a, with its Taylor series where a is tiny.
    s = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    q = np.concatenate([np.cos(half)[..., None], w * s[..., None]], axis=-1)
    return q * np.where(q[..., :1] < 0.0, -1.0, 1.0)


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z), any non-zero norm -> (..., 3, 3) rotations."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValueError("quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


@dataclass(frozen=True)
class SkeletonPose:
    """Local (pose-bone space) transforms of every bone, as ``pose_bone.matrix_basis`` holds them.

    rotations: (..., N, 3, 3) local rotation matrices; locations: (..., N, 3) local locations
    (metres, pose-bone space; only root bones' are solved). Leading axes are a batch (frames).
    """

    rotations: np.ndarray
    locations: np.ndarray

    def __post_init__(self):
        R = np.asarray(self.rotations, dtype=float)
        t = np.asarray(self.locations, dtype=float)
        if R.shape[-2:] != (3, 3) or t.shape != R.shape[:-1]:
            raise ValueError(f"SkeletonPose needs rotations (..., N, 3, 3) and locations (..., N, 3), got {R.shape}, {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise ValueError("SkeletonPose rotations and locations must be finite")
        object.__setattr__(self, "rotations", R)
        object.__setattr__(self, "locations", t)

    @classmethod
    def _of_floats(cls, R: np.ndarray, t: np.ndarray) -> "SkeletonPose":
        """A pose of float arrays of the right shapes that the solver computed: ``__post_init__``'s
        finiteness check without its conversions (the fit builds one every step)."""
        if not (all_of(np.isfinite(R), axis=None) and all_of(np.isfinite(t), axis=None)):
            raise ValueError("SkeletonPose rotations and locations must be finite")
        pose = object.__new__(cls)
        object.__setattr__(pose, "rotations", R)
        object.__setattr__(pose, "locations", t)
        return pose

    @classmethod
    def from_quaternions(cls, quaternions, locations) -> "SkeletonPose":
        """quaternions: (..., N, 4) (w, x, y, z); locations: (..., N, 3)."""
        return cls(matrix_from_quaternion(quaternions), locations)

    @property
    def quaternions(self) -> np.ndarray:
        """(..., N, 4) local rotations as (w, x, y, z), ready for ``pose_bone.rotation_quaternion``."""
        return quaternion_from_matrix(self.rotations)

    @property
    def rotation_vectors(self) -> np.ndarray:
        """(..., N, 3) local rotations as axis times angle (radians), the joint-limit coordinates."""
        return vector_from_rotation(self.rotations)

    def __getitem__(self, index) -> "SkeletonPose":
        """Select along the leading (frame) axes."""
        return SkeletonPose(self.rotations[index], self.locations[index])


def _check_clearance(skeleton, pairs, clearance):
    """``Skeleton``'s body_clearance checked: ((K, 2) intp, (K,) float), or ValueError naming the fault."""
    pairs = np.asarray(pairs)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer) or len(pairs) == 0:
        raise ValueError(f"Skeleton body_clearance pairs must be (K, 2) bone indices, got shape {pairs.shape}")
    pairs = pairs.astype(np.intp)
    n = len(skeleton.names)
    if np.any((pairs < 0) | (pairs >= n)) or np.any(pairs[:, 0] == pairs[:, 1]):
        raise ValueError("Skeleton body_clearance pairs must be two different bones of the skeleton")
    if np.any(skeleton.root_of[pairs[:, 0]] != skeleton.root_of[pairs[:, 1]]):
        raise ValueError("Skeleton body_clearance pairs must be bones of one tree (one root)")
    clearance = as_finite_array("Skeleton body_clearance clearances", clearance, (len(pairs),))
    if np.any(clearance <= 0.0):
        raise ValueError("Skeleton body_clearance clearances must be positive metres")
    return pairs, clearance


class Skeleton:
    """The rest armature: names, hierarchy, rest matrices and optional joint limits.

    names: N unique bone names; parents: (N,) parent index or -1 for a root bone; heads, tails:
    (N, 3) rest positions in armature space (``bone.head_local``, ``bone.tail_local``, metres);
    rest_matrices: (N, 4, 4) ``bone.matrix_local`` (default: from heads and tails with zero roll);
    limits: None or (lower, upper), each (N, 3) radians on the local rotation vector, ``-inf`` /
    ``inf`` for a free axis; rest_sigmas: None or (N, 3) radians, positive (``inf`` for no pull),
    the usual reach of each bone from rest about its X, Y, Z (None: the solve settings' default);
    rest_centres: None or (N, 3) local rotation vectors c: a bone whose c is not zero has its rest
    pull measure its turn from exp(c) instead of from rest (a body model's neutral stance: the
    arms hanging on a T-pose rig); the limits stay on the turn from rest. body_clearance: None or
    (pairs (K, 2) bone indices, clearances (K,) metres): pairs of bones of one tree whose axes
    stay at least that far apart (a body model's solid limbs, ``objective.BodyRows``).
    """

    def __init__(self, names, parents, heads, tails, rest_matrices=None, limits=None, rest_sigmas=None, rest_centres=None,
                 body_clearance=None):
        names = [str(name) for name in names]
        n = len(names)
        if n == 0:
            raise ValueError("Skeleton needs at least one bone")
        if len(set(names)) != n:
            dupes = sorted({name for name in names if names.count(name) > 1})
            raise ValueError(f"Skeleton bone names must be unique, repeated: {dupes}")
        parents = np.asarray(parents)
        if parents.shape != (n,) or not np.issubdtype(parents.dtype, np.integer):
            raise ValueError(f"Skeleton parents must be {n} integers (-1 for a root), got {parents!r}")
        parents = parents.astype(np.intp)
        bad = np.flatnonzero((parents < -1) | (parents >= n) | (parents == np.arange(n)))
        if bad.size:
            raise ValueError(f"bone {names[bad[0]]!r} has an invalid parent index {parents[bad[0]]}")
        heads = as_finite_array("Skeleton heads", heads, (n, 3))
        tails = as_finite_array("Skeleton tails", tails, (n, 3))
        lengths = np.linalg.norm(tails - heads, axis=-1)
        short = np.flatnonzero(lengths < _MIN_BONE_LENGTH)
        if short.size:
            raise ValueError(f"bone {names[short[0]]!r} has zero length (head == tail)")
        if rest_matrices is None:
            rest = rest_matrices_from_bones(heads, tails)
        else:
            rest = as_finite_array("Skeleton rest_matrices", rest_matrices, (n, 4, 4))
            _check_rest_matrices(names, rest, heads, tails, lengths)

        self.names = tuple(names)
        self.parents = parents
        self.heads = heads
        self.tails = tails
        self.lengths = lengths
        self.rest_matrices = rest
        self.depth = _depths(names, parents)
        self.levels = tuple(np.flatnonzero(self.depth == d) for d in range(int(self.depth.max()) + 1))
        self._jumps = _pointer_jumps(parents)
        self.roots = np.flatnonzero(parents < 0)
        # The roots' rows of a pose's locations: a slice where they are consecutive (one root), a
        # cheaper index than the array.
        self._root_rows = slice(self.roots[0], self.roots[-1] + 1) if np.all(np.diff(self.roots) == 1) else self.roots
        self.index = {name: i for i, name in enumerate(names)}
        # ancestors[b, a]: bone a is bone b or one of its ancestors, i.e. a moves what b carries.
        anc = np.eye(n, dtype=bool)
        for level in self.levels[1:]:
            anc[level] |= anc[parents[level]]
        self.ancestors = anc
        # root_of[b]: the root of bone b's tree.
        self.root_of = self.roots[np.argmax(anc[:, self.roots], axis=1)]
        # Offsets of each bone's rest frame in its parent's rest frame (the armature's for roots).
        parent_rest = np.where((parents >= 0)[:, None, None], rest[np.maximum(parents, 0)], np.eye(4))
        offset = np.linalg.solve(parent_rest, rest)
        self.offset_rotations = offset[:, :3, :3]
        self.offset_translations = offset[:, :3, 3]
        # The same offsets as exact 4x4 transforms (``forward`` applies them in one product).
        self._offsets = np.zeros((n, 4, 4))
        self._offsets[:, :3, :3] = self.offset_rotations
        self._offsets[:, :3, 3] = self.offset_translations
        self._offsets[:, 3, 3] = 1.0
        # ``forward``'s slots for one pose with what every pose shares: the bones' last rows, the
        # identity in the two slots after them.
        self._forward_template = np.zeros((n + 2, 4, 4))
        self._forward_template[:, 3, 3] = 1.0
        self._forward_template[n:] = _IDENTITY4
        self.limits = None if limits is None else _check_limits(names, limits)
        if rest_sigmas is None:
            self.rest_sigmas = None
        else:
            sig = np.array(rest_sigmas, dtype=float)
            if sig.shape != (n, 3) or np.any(np.isnan(sig)) or np.any(sig <= 0.0):
                raise ValueError(f"Skeleton rest_sigmas must be ({n}, 3) positive radians (inf for none), got shape {sig.shape}")
            self.rest_sigmas = sig
        self.rest_centres = None if rest_centres is None else as_finite_array("Skeleton rest_centres", rest_centres, (n, 3))
        self.body_clearance = None if body_clearance is None else _check_clearance(self, *body_clearance)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"Skeleton({len(self)} bones, roots {[self.names[r] for r in self.roots]})"

    def bone_index(self, bone) -> int:
        """Index of a bone given by name or index; ValueError naming the bone when unknown."""
        if isinstance(bone, (int, np.integer)) and not isinstance(bone, bool):
            if 0 <= bone < len(self):
                return int(bone)
            raise ValueError(f"bone index {bone} is out of range for a skeleton of {len(self)} bones")
        try:
            return self.index[bone]
        except (KeyError, TypeError):
            raise ValueError(f"unknown bone {bone!r}: the skeleton has no bone of that name") from None

    @property
    def parameter_count(self) -> int:
        """3 rotation parameters per bone, then 3 location parameters per root bone."""
        return 3 * len(self) + 3 * len(self.roots)

    def rest_pose(self, frames: tuple = ()) -> SkeletonPose:
        """Identity local transforms, with leading shape ``frames``."""
        n = len(self)
        return SkeletonPose(np.broadcast_to(np.eye(3), frames + (n, 3, 3)).copy(), np.zeros(frames + (n, 3)))

    def forward(self, pose: SkeletonPose, frame=None):
        """Forward kinematics: local pose -> armature-space bone frames.

        Returns W (..., N, 3, 3), the rotation of ``pose_bone.matrix``, and heads (..., N, 3), its
        translation. frame: None, or (R (3, 3), t (3,)) to have them in the frame X' = R X + t
        instead (the camera's: the fit's rows want them there), composed into the chain rather
        than applied to its result. Vectorised over bones: the loop runs over log2 of the chain
        depth only.
        """
        R, loc = pose.rotations, pose.locations
        n = len(self)
        if R.shape[-3] != n:
            raise ValueError(f"pose has {R.shape[-3]} bones, the skeleton {n}")
        # Each bone's transform in its parent's frame, (rest_parent^-1 rest) @ basis, as 4x4s so
        # that one product composes rotation and translation together. Two more slots follow the
        # bones: n holds ``frame`` (the identity without one), the parent of every root; n + 1 the
        # identity, where every chain has arrived.
        if R.ndim == 3:  # one pose: the constant entries come with a copy of the template
            M = self._forward_template.copy()
        else:
            M = np.empty(R.shape[:-3] + (n + 2, 4, 4))
            M[..., :n, 3, :] = (0.0, 0.0, 0.0, 1.0)
            M[..., n:, :, :] = _IDENTITY4
        M[..., :n, :3, :3] = R
        M[..., :n, :3, 3] = loc
        M[..., :n, :, :] = self._offsets @ M[..., :n, :, :]
        if frame is not None:
            M[..., n, :3, :3], M[..., n, :3, 3] = frame
        # Pointer jumping: each round prepends to every bone the product its jump target holds
        # (the identity once its chain is complete), so chains of depth D compose in
        # ceil(log2(D + 2)) rounds of one product over all bones at once.
        for targets in self._jumps:
            M[..., :n, :, :] = M[..., targets, :, :] @ M[..., :n, :, :]
        # Contiguous copies: the callers gather bones from them, which is several times slower on
        # the strided views.
        return np.ascontiguousarray(M[..., :n, :3, :3]), np.ascontiguousarray(M[..., :n, :3, 3])

    def matrices(self, pose: SkeletonPose) -> np.ndarray:
        """(..., N, 4, 4) ``pose_bone.matrix`` for every bone."""
        W, H = self.forward(pose)
        M = np.zeros(W.shape[:-2] + (4, 4))
        M[..., :3, :3] = W
        M[..., :3, 3] = H
        M[..., 3, 3] = 1.0
        return M

    def joints(self, pose: SkeletonPose):
        """Armature-space heads and tails (..., N, 3) of the posed bones."""
        W, H = self.forward(pose)
        return H, H + W[..., :, :, 1] * self.lengths[:, None]

    def bone_points(self, W, H, bones, local_points):
        """Armature-space positions of bone-local rest points: (K,) bone indices, (K, 3) -> (K, 3)."""
        return H[..., bones, :] + einsum("...kij,kj->...ki", W[..., bones, :, :], local_points)

    def point_jacobian(self, W, H, bones, points, frame=None, layout=None, overwrite=False):
        """d points / d parameters through the chain.

        W, H: bone frames (N, 3, 3), (N, 3) from ``forward``, optionally rotated into another frame
        (the Jacobian is equivariant, so the articulated fit works in camera coordinates); frame:
        (3, 3) the rotation taking armature space into that frame, None for the identity; bones:
        (K,) the bone carrying each point; points: (K, 3) in the same frame as W and H; layout:
        ``jacobian_layout(bones, frame)``, for callers that linearise the same points often (it
        already holds ``frame``, which is then not read again); overwrite: fill the layout's own
        Jacobian and return it (the entries its pairs do not cover never change), for a caller that
        is done with the last one before it asks again.
        Returns (K, 3, parameter_count).
        """
        kk, aa, where, J = self.jacobian_layout(bones, frame) if layout is None else layout
        if not overwrite:
            J = J.copy()
        # omega x (X - head_a) with omega = W_a delta_a, for every (point, ancestor) pair; the
        # other pairs are zero.
        J.ravel()[where] = -skew(points[kk] - H[aa]) @ W[aa]
        return J

    def jacobian_layout(self, bones, frame=None):
        """What ``point_jacobian`` of the points on ``bones`` (K,) shares over poses: the (point,
        ancestor) pairs (kk, aa), the flat positions (E, 3, 3) of their blocks in the Jacobian, and
        the Jacobian (K, 3, parameter_count) with only the root locations' columns filled (those
        are the same for every pose, given the frame)."""
        n = len(self)
        P = self.parameter_count
        moves = self.ancestors[bones]
        K = len(bones)
        kk, aa = np.nonzero(moves)
        i = np.arange(3)
        where = (3 * P * kk + 3 * aa)[:, None, None] + P * i[None, :, None] + i[None, None, :]
        J = np.zeros((K, 3, P))
        # A root's location is in its rest frame and moves the root's whole tree rigidly.
        loc_frame = self.offset_rotations[self.roots]
        if frame is not None:
            loc_frame = frame @ loc_frame
        J_loc = einsum("rij,kr->kirj", loc_frame, moves[:, self.roots].astype(float))
        J[:, :, 3 * n :] = J_loc.reshape(K, 3, 3 * len(self.roots))
        return kk, aa, where, J

    def apply_step(self, pose: SkeletonPose, step: np.ndarray) -> SkeletonPose:
        """The pose after a correction ``step`` (parameter_count,) laid out as ``point_jacobian``."""
        n = len(self)
        R = pose.rotations @ rotation_from_vector(step[: 3 * n].reshape(n, 3))
        loc = pose.locations.copy()
        loc[self._root_rows] += step[3 * n :].reshape(-1, 3)
        return SkeletonPose._of_floats(R, loc)


def _pointer_jumps(parents) -> tuple:
    """Rounds of ``forward``'s pointer jumping: per round, every bone's jump target (an index into
    ``forward``'s slots). A bone's target starts as its parent (slot n, the frame, for a root) and
    jumps to the target's target after each round; slot n's target is n + 1, the identity, which
    is its own. The rounds end when every target is n + 1."""
    n = len(parents)
    jump = np.append(np.where(np.asarray(parents) >= 0, parents, n), [n + 1, n + 1])
    rounds = []
    while np.any(jump[:n] <= n):
        rounds.append(jump[:n].copy())
        jump = jump[jump]
    return tuple(rounds)


def _depths(names, parents) -> np.ndarray:
    n = len(parents)
    depth = np.full(n, -1)
    for i in range(n):
        chain = []
        j = i
        while j >= 0 and depth[j] < 0:
            if j in chain:
                raise ValueError(f"bone {names[j]!r} is its own ancestor (the parents form a cycle)")
            chain.append(j)
            j = parents[j]
        d = -1 if j < 0 else depth[j]
        for k in reversed(chain):
            d += 1
            depth[k] = d
    return depth


def _check_rest_matrices(names, rest, heads, tails, lengths):
    R = rest[:, :3, :3]
    err = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    axis = (tails - heads) / lengths[:, None]
    checks = [
        (err > 1e-5, "rotation is not orthonormal"),
        (det < 0.0, "rotation is a reflection"),
        (np.linalg.norm(rest[:, :3, 3] - heads, axis=-1) > 1e-5 * np.maximum(1.0, np.abs(heads).max(axis=-1)), "translation is not the head"),
        (np.sum(R[:, :, 1] * axis, axis=-1) < 1.0 - 1e-5, "Y axis does not point from head to tail"),
        (np.any(rest[:, 3] != np.array([0.0, 0.0, 0.0, 1.0]), axis=-1), "last row is not (0, 0, 0, 1)"),
    ]
    for bad, what in checks:
        if bad.any():
            raise ValueError(f"Skeleton rest_matrices: bone {names[int(np.argmax(bad))]!r}: {what}")


def _check_limits(names, limits):
    try:
        lower, upper = limits
    except (TypeError, ValueError):
        raise ValueError("Skeleton limits must be a pair (lower, upper) of (N, 3) arrays") from None
    n = len(names)
    lower = np.array(lower, dtype=float)
    upper = np.array(upper, dtype=float)
    if lower.shape != (n, 3) or upper.shape != (n, 3):
        raise ValueError(f"Skeleton limits lower and upper must have shape ({n}, 3), got {lower.shape}, {upper.shape}")
    bad = np.isnan(lower) | np.isnan(upper) | (lower > upper)
    if bad.any():
        i = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"Skeleton limits of bone {names[i]!r} must be lower <= upper and not NaN, got {lower[i]}, {upper[i]}")
    return lower, upper
