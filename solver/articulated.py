"""Whole-body solve of one frame: Lowe's articulated fit (1991) and the paper's per-bone mode.

Frames and conventions
----------------------
The solver works in *armature space* (the armature object's own space, ``bone.matrix_local``'s)
seen through a camera in the OpenCV convention (x right, y down, z forward; image pixels from the
top-left corner). The add-on folds the armature object's world matrix, the Blender camera's world
matrix and ``R_cv_from_blender_camera = diag(1, -1, -1)`` into one known extrinsic::

    camera_from_armature = Pose(R, t):   X_cam = R @ X_armature + t
    R, t from  diag(1, -1, -1, 1) @ camera.matrix_world^-1 @ armature.matrix_world

and solves the root bone's transform and every bone's local rotation in pose-bone space, so a
result keys directly: ``pose_bone.rotation_quaternion = result.quaternions[i]`` (w, x, y, z) for
every bone and ``pose_bone.location = result.locations[i]`` for the root(s). See ``skeleton`` for
the forward kinematics these follow.

Features
--------
``Feature`` (or ``FeatureSet.from_arrays`` for bulk input): a frame, a bone (name or index), a
kind, image coordinates in pixels, model coordinates in the bone's rest space (metres, +Y along the
bone; ``"bone"`` means head to tail for a line and the head for a point), a weight, and for a line
whether its endpoints are the joints themselves. A pure line is matched line to line (paper 2.1:
distances of the image endpoints from the projected model line, so any visible stretch of the limb
will do). A line whose endpoints are the joints adds point terms: its two endpoints are matched as
points (which contains the line-to-line distance as the across-line component).

Modes
-----
``"articulated"`` (default; Lowe 1991): one least-squares problem over the root's location and
rotation, 3 rotation parameters per bone (and the focal length when asked) with every feature;
stabilisation rows pull each bone towards a prior pose (the previous frame extrapolated by its
velocity, see ``sequence``; the rest pose when there is none), every non-root bone weakly towards
its rest pose (so a bone's twist, which a line along it cannot see, stays put), and soft joint
limits. A bone with a single line is solvable. When the image stops fitting (rms above
``recover_factor`` sigmas: the prior has dragged the body off, mostly in depth) the frame is
re-solved without the temporal rows. Each bone's depth flip (``flips``) is built (for a hinge
and a hinge's parent, also with the parent turned about itself so that the hinge bends in its
plane), the most promising one re-fitted, and taken when it costs less: continuity and limits decide.

``"per_bone"`` (the paper, 2.2): every bone with at least 6 equations (three lines, or three
points, or a line through its joints and one more line) is fitted rigidly with ``rigid.fit_pose``.
Those poses are then joined into the skeleton by least squares: each fitted bone's position and
orientation, weighted by the inverse covariance of its own fit, become observations of the
skeleton parameters, so bone lengths are kept and children stay attached. Bones with fewer
features are solved in the same step from their image features (``bone_method`` "articulated"),
bones without any stay at the prior ("prior").

Results never hold NaN: a frame that cannot be solved keeps its prior (or start) pose, with status
"failed" and a message; a bone no feature sees is "prior".
"""
from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field

import numpy as np

from . import lsq
from .blas import single_threaded
from .flips import hinge_axes, mirror_angles, mirror_frames, mirror_poses
from .geometry import Camera, Pose, line_distances, project_points, rotation_from_vector, skew, vector_from_rotation
from .rigid import DEFAULT_ROBUST_SCALE_PX, fit_pose_batch
from .skeleton import Skeleton, SkeletonPose, quaternion_from_matrix
from .validation import as_finite_array

__all__ = [
    "MODES",
    "FEATURE_KINDS",
    "BONE_STATUSES",
    "FRAME_STATUSES",
    "BONE_METHODS",
    "Feature",
    "FeatureSet",
    "GroundContact",
    "SolveSettings",
    "FrameResult",
    "solve_frame",
    "flip_bone",
]

MODES = ("articulated", "per_bone")
FEATURE_KINDS = ("line", "point")
BONE_STATUSES = ("solved", "prior", "ambiguous", "failed")
FRAME_STATUSES = ("solved", "no_features", "failed")
BONE_METHODS = ("articulated", "rigid", "prior")

# Nearer than this (metres in front of the camera centre) a model point counts as behind it.
_MIN_DEPTH = 1e-6
# Headings tried when a frame has no prior pose (Lowe's iteration converges from within ~90 deg).
_START_HEADINGS_DEG = (0.0, 90.0, 180.0, 270.0)
# Depth flips per frame: rounds of (every bone's mirror, the most promising re-fitted briefly).
_FLIP_ROUNDS = 1
_FLIP_REFINED = 1
_FLIP_ITERATIONS = 5
# A re-solve after lost track must fit this much better (rms ratio) to replace the tracked pose.
_RECOVERY_GAIN = 0.7
# A raw mirror worse than this (objective units) is not worth re-fitting.
_FLIP_REFINE_MARGIN = 2.0
# Fewer equations than this and a bone's rigid fit is underdetermined (6 pose parameters).
_RIGID_EQUATIONS = 6
# The range of every SolveSettings sigma (inf too: no pull) and of solve_frame's prior_scale (their
# squares' inverses are precisions: beyond it they overflow a float or swamp every other term).
SIGMA_RANGE = (1e-30, 1e30)
# The smallest variance (m^2, rad^2) a rigid fit's covariance is taken to have (``_rigid_fits``).
_TINY_VARIANCE = 1e-24


@dataclass(frozen=True)
class Feature:
    """One feature correspondence.

    frame: int; bone: name or index; kind: "line" or "point"; image: (2, 2) segment endpoints or
    (2,) point, pixels, top-left origin; model: "bone" or bone-local rest coordinates, (2, 3) for
    a line, (3,) for a point (metres); endpoints_are_joints: a line's image endpoints are the
    images of its model endpoints (not just somewhere on the limb); weight: >= 0.
    """

    frame: int
    bone: object
    kind: str
    image: object
    model: object = "bone"
    endpoints_are_joints: bool = False
    weight: float = 1.0


@dataclass(frozen=True)
class FeatureSet:
    """Features as arrays (M features, any frames); build with ``from_features`` / ``from_arrays``.

    frame: (M,) int; bone: (M,) bone index; is_line: (M,) bool; image: (M, 2, 2) pixels (a point
    in row 0, repeated in row 1); model: (M, 2, 3) bone-local rest coordinates (a point in row 0);
    joints: (M,) bool, a line's endpoints are its joints; weight: (M,) >= 0; index: (M,) position of
    each feature in the input, so results map back to the caller's list.
    """

    frame: np.ndarray
    bone: np.ndarray
    is_line: np.ndarray
    image: np.ndarray
    model: np.ndarray
    joints: np.ndarray
    weight: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def from_features(cls, skeleton: Skeleton, features) -> "FeatureSet":
        """A list of ``Feature`` -> FeatureSet; ValueError naming the feature and bone on bad input."""
        features = list(features)
        M = len(features)
        frame = np.zeros(M, dtype=np.int64)
        bone = np.zeros(M, dtype=np.intp)
        is_line = np.zeros(M, dtype=bool)
        image = np.zeros((M, 2, 2))
        model = np.zeros((M, 2, 3))
        joints = np.zeros(M, dtype=bool)
        weight = np.zeros(M)
        for m, f in enumerate(features):
            where = f"feature {m} (frame {f.frame}, bone {f.bone!r})"
            if f.kind not in FEATURE_KINDS:
                raise ValueError(f"{where}: kind must be one of {FEATURE_KINDS}, got {f.kind!r}")
            try:
                bone[m] = skeleton.bone_index(f.bone)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
            frame[m] = _frame_number(where, f.frame)
            is_line[m] = f.kind == "line"
            k = 2 if is_line[m] else 1
            image[m] = as_finite_array(f"{where} image", f.image, (2, 2) if k == 2 else (2,))
            if isinstance(f.model, str):
                if f.model != "bone":
                    raise ValueError(f"{where}: model must be 'bone' or bone-local coordinates, got {f.model!r}")
                model[m, 1, 1] = skeleton.lengths[bone[m]] if k == 2 else 0.0
            else:
                model[m] = as_finite_array(f"{where} model", f.model, (2, 3) if k == 2 else (3,))
            joints[m] = bool(f.endpoints_are_joints) and is_line[m]
            weight[m] = f.weight
        return cls._checked(frame, bone, is_line, image, model, joints, weight)

    @classmethod
    def from_arrays(cls, skeleton: Skeleton, frame, bone, kind, image, model=None, endpoints_are_joints=False, weight=1.0) -> "FeatureSet":
        """Bulk input. frame: (M,) int; bone: (M,) names or indices; kind: (M,) "line"/"point";
        image: (M, 2, 2) (points in row 0); model: None for "bone" everywhere, or (M, 2, 3) with
        NaN rows meaning "bone"; endpoints_are_joints, weight: scalars or (M,)."""
        kind = np.asarray(kind)
        M = len(kind)
        unknown = sorted(set(kind.tolist()) - set(FEATURE_KINDS))
        if unknown:
            raise ValueError(f"feature kind must be one of {FEATURE_KINDS}, got {unknown}")
        is_line = kind == "line"
        bone_idx = np.array([skeleton.bone_index(b) for b in np.asarray(bone, dtype=object).reshape(M)], dtype=np.intp)
        frames = np.asarray(frame)
        if frames.shape != (M,) or not np.issubdtype(frames.dtype, np.integer):
            raise ValueError(f"feature frame must be {M} integers, got {frames.dtype} {frames.shape}")
        image = as_finite_array("feature image", image, (M, 2, 2)).copy()
        image[~is_line, 1] = image[~is_line, 0]
        default = np.zeros((M, 2, 3))
        default[:, 1, 1] = np.where(is_line, skeleton.lengths[bone_idx], 0.0)
        if model is None:
            model = default
        else:
            model = np.array(model, dtype=float)
            if model.shape != (M, 2, 3):
                raise ValueError(f"feature model must have shape ({M}, 2, 3), got {model.shape}")
            use_bone = np.isnan(model).any(axis=(1, 2))
            model[use_bone] = default[use_bone]
            as_finite_array("feature model", model, (M, 2, 3))
        model[~is_line, 1] = model[~is_line, 0]
        joints = np.broadcast_to(np.asarray(endpoints_are_joints, dtype=bool), (M,)) & is_line
        weight = np.broadcast_to(np.asarray(weight, dtype=float), (M,))
        return cls._checked(frames.astype(np.int64), bone_idx, is_line, image, model, joints.copy(), weight.copy())

    @classmethod
    def _checked(cls, frame, bone, is_line, image, model, joints, weight, index=None) -> "FeatureSet":
        """The FeatureSet of these arrays, or ValueError naming the first bad feature (by ``index``,
        the features' positions in the caller's input; default: their order here)."""
        index = np.arange(len(frame)) if index is None else index
        for name, values in (("image", image), ("model", model)):
            bad = ~np.isfinite(values).all(axis=(1, 2))
            if bad.any():
                m = int(np.argmax(bad))
                raise ValueError(f"feature {int(index[m])} (frame {int(frame[m])}): its {name} coordinates must be finite")
        bad = ~np.isfinite(weight) | (weight < 0.0)
        if bad.any():
            m = int(np.argmax(bad))
            raise ValueError(f"feature {int(index[m])}: weight must be a finite number >= 0, got {weight[m]}")
        img_len = np.linalg.norm(image[:, 1] - image[:, 0], axis=-1)
        mod_len = np.linalg.norm(model[:, 1] - model[:, 0], axis=-1)
        for bad, what in ((is_line & (img_len < 1e-9), "image"), (is_line & (mod_len < 1e-12), "model")):
            if bad.any():
                m = int(np.argmax(bad))
                raise ValueError(f"feature {int(index[m])} (frame {frame[m]}): the line has zero length in the {what}")
        return cls(frame, bone, is_line, image, model, joints, weight, index)

    def select(self, which) -> "FeatureSet":
        """The features at ``which`` (a boolean mask or indices), keeping their input indices."""
        return FeatureSet(*(getattr(self, name)[which] for name in self.__dataclass_fields__))

    def at_frame(self, frame: int) -> "FeatureSet":
        return self.select(self.frame == frame)

    @property
    def frames(self) -> np.ndarray:
        """Sorted frame numbers that have features."""
        return np.unique(self.frame)


def _frame_number(where, frame) -> int:
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise ValueError(f"{where}: frame must be an integer, got {frame!r}")
    return int(frame)


@dataclass(frozen=True)
class GroundContact:
    """Feet on a floor: a prior for walking shots, where the image alone barely sees depth.

    bones: names or indices of the bones that touch the floor (feet, toes); points: None for
    every bone's head and tail, or per bone a (K, 3) array of bone-local rest points (metres, +Y
    along the bone: e.g. the sole under the bone's axis) or None for its head and tail; plane: (normal (3,), offset) in
    armature space, the floor being normal . X = offset with the normal pointing up (away from
    below the floor). Per frame, no contact point goes below the floor (a one-sided row per point,
    ``penetration_sigma_m``) and the lowest one touches it (``sigma_m``): something is always on
    the ground when walking. Which point is lowest is re-chosen at every evaluation.
    """

    bones: tuple
    points: tuple | None = None
    plane: tuple = ((0.0, 0.0, 1.0), 0.0)
    sigma_m: float = 0.01
    penetration_sigma_m: float = 0.005

    def __post_init__(self):
        if len(self.bones) == 0:
            raise ValueError("GroundContact needs at least one bone")
        if self.points is not None and len(self.points) != len(self.bones):
            raise ValueError(f"GroundContact points must give one array per bone ({len(self.bones)}), got {len(self.points)}")
        normal, offset = self.plane
        normal = as_finite_array("GroundContact plane normal", normal, (3,))
        if not np.linalg.norm(normal) > 0.0 or not np.isfinite(float(offset)):
            raise ValueError(f"GroundContact plane must be a non-zero normal and a finite offset, got {self.plane!r}")
        for name in ("sigma_m", "penetration_sigma_m"):
            value = float(getattr(self, name))
            if not value > 0.0:
                raise ValueError(f"GroundContact {name} must be positive, got {value!r}")


@dataclass(frozen=True)
class SolveSettings:
    """How a frame is solved. Sigmas are the standard deviations of Lowe's stabilisation rows.

    feature_sigma_px: image noise; every residual is divided by it so priors and image rows share
        units.
    rotation_sigma_rad: how far (radians) a bone may depart from the prior pose in one frame;
        ``sequence`` scales it with the gap since the last solved frame. A single view barely sees
        depth, so over a sequence this is what holds each bone on its side of the image plane and
        the body at its depth: 0.075 rad and 0.025 m (about 4 degrees a frame off the predicted
        motion) tracked the CMU walk at 42 mm mean joint error over 12 runs of 60 frames, 0.15 rad
        and 0.05 m at 85 mm (``sequence``).
    location_sigma_m: the same for a root's location (metres).
    rest_sigma_rad: weak pull of every non-root bone towards its rest rotation (what keeps the
        twist about a bone, which no line along the bone can see, from wandering), for skeletons
        without their own ``rest_sigmas``.
    limit_sigma_rad: softness of the joint limits (the skeleton's ``limits``).
    robust: None, "huber", "tukey" or (kind, scale_px); scale defaults to the 95% efficient
        threshold times feature_sigma_px. Tukey starts under Huber, as ``rigid`` does.
    solve_focal / focal_sigma_px: refine the focal length (free, or pulled to the camera's).
    max_iterations: Levenberg-Marquardt iterations per start.
    step_tolerance: a step below this (radians, metres, pixels of focal) ends the iteration, and
        so does a step that lowers the objective by less than cost_tolerance (objective units).
    max_rms_px: a frame (or a bone's own features) fitting worse than this has failed.
    recover_factor: a tracked frame whose image rms exceeds this many feature sigmas is re-solved
        without the temporal prior (lost track), and keeps that solution if it fits clearly better.
        ``sequence.solve_sequence``'s ``track_recover_factor`` can re-solve tracked frames so
        from fewer sigmas (it still counts a frame lost, for backtracking and restarts, from this).
    flip_min_angle_deg, ambiguity_margin: a bone whose mirror (depth flip) is at least this far
        from the chosen pose and costs less than ``ambiguity_margin`` more (objective units, where
        one sigma of any row costs 0.5) is reported ambiguous, with its alternative.
    ground: a ``GroundContact`` (feet on the floor), or None.
    """

    feature_sigma_px: float = 1.0
    rotation_sigma_rad: float = 0.075
    location_sigma_m: float = 0.025
    rest_sigma_rad: float = 1.0
    limit_sigma_rad: float = 0.02
    robust: object = None
    solve_focal: bool = False
    focal_sigma_px: float = np.inf
    max_iterations: int = 20
    step_tolerance: float = 1e-7
    cost_tolerance: float = 1e-2
    max_rms_px: float = 20.0
    recover_factor: float = 2.0
    flip_min_angle_deg: float = 15.0
    ambiguity_margin: float = 2.0
    ground: GroundContact | None = None

    def __post_init__(self):
        for name in ("feature_sigma_px", "rotation_sigma_rad", "location_sigma_m", "rest_sigma_rad", "limit_sigma_rad", "focal_sigma_px", "max_rms_px"):
            value = float(getattr(self, name))
            if not value > 0.0:
                raise ValueError(f"SolveSettings {name} must be positive, got {value!r}")
            # Their precisions are 1 / sigma^2: far outside this they overflow a float (inf: no pull).
            if not (SIGMA_RANGE[0] <= value <= SIGMA_RANGE[1] or value == np.inf):
                raise ValueError(f"SolveSettings {name} must be between {SIGMA_RANGE[0]:g} and {SIGMA_RANGE[1]:g} "
                                 f"(or inf), got {value!r}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"SolveSettings max_iterations must be at least 1, got {self.max_iterations!r}")
        _robust_phases(self)
        if self.ground is not None and not isinstance(self.ground, GroundContact):
            raise ValueError(f"SolveSettings ground must be a GroundContact or None, got {type(self.ground).__name__}")


def _robust_phases(settings: SolveSettings):
    """[(kind, scale_px), ...] phases of the iteration: plain, Huber, or Huber then Tukey."""
    robust = settings.robust
    if robust is None:
        return [(None, 1.0)]
    kind, scale = (robust, None) if isinstance(robust, str) else tuple(robust)
    if kind not in ("huber", "tukey"):
        raise ValueError(f"SolveSettings robust must be None, 'huber', 'tukey' or (kind, scale_px), got {robust!r}")
    scale = DEFAULT_ROBUST_SCALE_PX[kind] * settings.feature_sigma_px if scale is None else float(scale)
    if not np.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"SolveSettings robust scale must be a positive number of pixels, got {scale!r}")
    if kind == "huber":
        return [("huber", scale)]
    # Tukey ignores residuals beyond its scale, so from a poor start it could ignore every feature.
    return [("huber", DEFAULT_ROBUST_SCALE_PX["huber"] * settings.feature_sigma_px), ("tukey", scale)]


class _OnFirstRead:
    """A dataclass field whose value may be given as a function of no arguments: it is called the
    first time the field is read, and its answer kept as the value (a field that costs something
    to compute and that most callers never read). The default is None."""

    def __set_name__(self, owner, name):
        self.slot = "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return None
        value = obj.__dict__[self.slot]
        if callable(value):
            value = value()
            obj.__dict__[self.slot] = value
        return value

    def __set__(self, obj, value):
        obj.__dict__[self.slot] = value


@dataclass(frozen=True)
class FrameResult:
    """The solve of one frame, ready to key.

    pose: SkeletonPose, local (pose-bone space) rotations and locations of every bone; quaternions
    (N, 4) (w, x, y, z) and locations (N, 3) are the same, for ``pose_bone.rotation_quaternion`` /
    ``pose_bone.location``; root_location / root_quaternion: those of the (first) root bone; heads,
    tails: (N, 3) armature-space joints of the solved pose (for an overlay).
    status: "solved" | "no_features" | "failed"; message says why.
    bone_status: (N,) "solved" | "prior" (no feature sees the bone or its children) | "ambiguous"
    (its depth flip fits as well: see ``alternatives``) | "failed" (its own features fit worse
    than max_rms_px, or the frame failed); bone_method: (N,) "articulated" | "rigid" | "prior".
    residuals_px: (M,) per feature of the frame, in ``feature_index`` order (the FeatureSet's
    input indices): RMS over a line's two endpoint distances, a point's image distance, or the RMS
    over a joint line's two endpoint distances; rms_px over all features (weighted).
    flip_angle_deg: (N,) angle between each bone's direction and its mirror (0: none or the same);
    flip_cost: (N,) how much more the mirror costs (objective units; inf where there is none);
    alternatives: bone name -> SkeletonPose of the mirrored pose, for the ambiguous bones.
    information: (P, P) precision of the solved parameters (image and temporal rows; see
    ``Skeleton.parameter_count`` for the layout), None when the frame was not solved: how well
    the frame determined each parameter (its inverse is the covariance; ``sequence`` no longer
    carries it forward as the next frame's prior). Nothing in the solve reads it, so it is
    computed the first time it is read (the same numbers as at the solve: a result holds what
    it takes, ``_Problem.detached``).
    recovered: the frame lost track (its prior no longer let the image fit, or put the body
    behind the camera) and was solved without the prior instead (the message says so):
    ``sequence`` then predicts the next frame from this pose alone, with no velocity across the
    jump.
    """

    frame: int
    status: str
    message: str
    pose: SkeletonPose
    camera: Camera
    bone_status: np.ndarray
    bone_method: np.ndarray
    residuals_px: np.ndarray
    feature_index: np.ndarray
    rms_px: float
    iterations: int
    objective: float
    heads: np.ndarray
    tails: np.ndarray
    flip_angle_deg: np.ndarray
    flip_cost: np.ndarray
    alternatives: dict = field(default_factory=dict)
    root: int = 0
    information: np.ndarray | None = _OnFirstRead()
    recovered: bool = False

    @property
    def quaternions(self) -> np.ndarray:
        return quaternion_from_matrix(self.pose.rotations)

    @property
    def locations(self) -> np.ndarray:
        return self.pose.locations

    @property
    def root_location(self) -> np.ndarray:
        return self.pose.locations[self.root]

    @property
    def root_quaternion(self) -> np.ndarray:
        return self.quaternions[self.root]

    @property
    def solved(self) -> bool:
        return self.status == "solved"


def inverse_right_jacobian(phi):
    """(..., 3) rotation vectors -> (..., 3, 3) d log(exp(phi) exp(d)) / d d at d = 0."""
    theta2 = (phi * phi).sum(axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    any_small = small.any()
    safe = np.where(small, 1.0, theta) if any_small else theta
    # Beyond ~3 rad the coefficient blows up as sin -> 0; the rows only steer, so cap it there.
    coeff = 1.0 / (safe * safe) - (1.0 + np.cos(safe)) / (2.0 * safe * np.maximum(np.sin(safe), 1e-3))
    if any_small:
        coeff = np.where(small, 1.0 / 12.0 + theta2 / 720.0, coeff)
    # I + K / 2 + coeff K^2 with K = skew(phi), K^2 = phi phi^T - theta^2 I.
    J = coeff[..., None, None] * (phi[..., :, None] * phi[..., None, :]) + skew(0.5 * phi)
    J.reshape(J.shape[:-2] + (9,))[..., ::4] += (1.0 - coeff * theta2)[..., None]
    return J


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

    def __call__(self, argument):
        if argument is self.argument:
            return self.value
        previous, value = self.previous
        if argument is not previous:
            value = self.function(argument)
        self.previous = (self.argument, self.value)
        self.argument, self.value = argument, value
        return value


class _Priors:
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

    def __init__(self, skeleton: Skeleton, settings: SolveSettings, target: SkeletonPose | None, scale: float, camera: Camera, view,
                 information: np.ndarray | None = None):
        n = len(skeleton)
        self.skeleton = skeleton
        self.target = target
        sigmas = np.full((n, 3), settings.rest_sigma_rad) if skeleton.rest_sigmas is None else skeleton.rest_sigmas
        # The root's orientation is the body's heading: nothing pulls it to rest.
        self.rest_precision = np.where((skeleton.parents >= 0)[:, None], sigmas**-2.0, 0.0)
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
        self.focal_target = camera.focal_px
        self.focal_precision = settings.focal_sigma_px**-2 if view.solve_focal else 0.0
        # Keyed by the identity of the (immutable) pose or rotations asked last.
        self._rotation_vectors = _LastArgument(self._rotation_vectors_of)
        self._rotation_terms = _LastArgument(self._rotation_terms_of)
        self._temporal_residual = _LastArgument(self._temporal_residual_of)

    def detached(self) -> "_Priors":
        """A copy with empty caches (``_Problem.detached``)."""
        priors = copy.copy(self)
        priors._rotation_vectors = _LastArgument(priors._rotation_vectors_of)
        priors._rotation_terms = _LastArgument(priors._rotation_terms_of)
        priors._temporal_residual = _LastArgument(priors._temporal_residual_of)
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
        returns rv and how far each component lies outside its limits (..., N, 3; zero inside
        them, None without limits). The rest rows weigh rv with ``rest_precision``, the limit rows
        the excess with ``limit_precision`` where it is not zero."""
        rv = self._rotation_vectors(R)[0]
        return rv, self._excess(rv)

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

    def bone_costs(self, R) -> np.ndarray:
        """(..., N) each bone's rest pull and joint-limit cost (objective units) at local rotations
        R (..., N, 3, 3): a batch the fit does not evaluate, so nothing is cached."""
        rv = vector_from_rotation(R)
        return 0.5 * self._rotation_squares(rv, self._excess(rv)).sum(axis=-1)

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
            total = 0.5 * (squares.sum(axis=(-2, -1)) + loc * (rl * rl).sum(axis=(-2, -1)))
        else:
            total = 0.5 * squares.sum(axis=(-2, -1))
            if self.target is not None:
                r, _ = self._temporal_residual(pose)
                total = total + 0.5 * np.sum((r @ self._information) * r, axis=-1)
        if self.focal_precision:
            total = total + 0.5 * self.focal_precision * (np.asarray(focal) - self.focal_target) ** 2
        return total

    def add(self, A, g, pose: SkeletonPose, focal, rest: bool = True):
        """Add the stabilisation rows at ``pose`` to the normal equations (in place); ``rest=False``
        leaves out the rest pull and the limits (``_Problem.information``)."""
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
                if excess is None:
                    W[0] = self.rest_precision
                    np.multiply(self.rest_precision, rv, out=Wr[0])
                else:
                    limit = np.where(excess != 0.0, self.limit_precision, 0.0)
                    np.add(self.rest_precision, limit, out=W[0])
                    Wr[0] = self.rest_precision * rv + limit * excess
            if with_target and sigmas:
                rot, loc = self.sigma_precisions
                W[-1] = rot
                np.multiply(rot, vectors[-1], out=Wr[-1])
            Jb, JbT = J[:blocks], JT[:blocks]
            _add_to_blocks(A, ((JbT * W[:, :, None, :]) @ Jb).sum(axis=0))
            g[: 3 * n] += np.einsum("knij,knj->ni", JbT, Wr).reshape(-1)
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


def _add_to_blocks(A, blocks):
    """A[3b:3b+3, 3b:3b+3] += blocks[b] for every bone b, in place: one indexed update of A's flat
    view (the normal equations build A C-contiguous), else of its rows and columns."""
    positions = _block_positions(len(blocks), A.shape[-1])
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


@dataclass(frozen=True)
class _View:
    camera: Camera
    R: np.ndarray
    t: np.ndarray
    solve_focal: bool


def _chain_points(skeleton: Skeleton, pose: SkeletonPose, bones, local, R=None, t=None):
    """Bone frames and the points ``local`` (K, 3) on ``bones`` (K,) for any pose (batched), in
    armature space or, given the rotation R and translation t, in the frame X' = R X + t (the
    camera's): (W, H, X) ready for ``Skeleton.point_jacobian(W, H, bones, X, frame=R)``."""
    W, H = skeleton.forward(pose, None if R is None else (R, t))
    return W, H, skeleton.bone_points(W, H, bones, local)


class _GroundRows:
    """``GroundContact`` rows of one frame: one per contact point, its depth below the floor
    (zero above it), weighted by penetration_sigma_m; and one for the lowest point's height
    above the floor, weighted by sigma_m. Heights are in metres along the plane's unit normal."""

    robust = False

    def __init__(self, skeleton: Skeleton, view: _View, ground: GroundContact):
        self.skeleton = skeleton
        self.view = view
        bones = [skeleton.bone_index(b) for b in ground.bones]
        points = [None] * len(bones) if ground.points is None else ground.points
        local = [np.array([[0.0, 0.0, 0.0], [0.0, skeleton.lengths[b], 0.0]]) if p is None else np.asarray(p, dtype=float).reshape(-1, 3)
                 for b, p in zip(bones, points)]
        if not all(np.all(np.isfinite(p)) for p in local):
            raise ValueError("GroundContact points must be finite")
        self.point_bone = np.concatenate([np.full(len(p), b, dtype=np.intp) for b, p in zip(bones, local)])
        self.point_local = np.concatenate(local)
        normal, offset = ground.plane
        length = np.linalg.norm(normal)
        self.normal = np.asarray(normal, dtype=float) / length
        self.offset = float(offset) / length
        K = len(self.point_bone)
        self.weights = np.append(np.full(K, ground.penetration_sigma_m**-2), ground.sigma_m**-2)
        self.n_rows = K + 1

    def detached(self):
        """These rows keep no caches (``_Problem.detached``)."""
        return self

    def _heights(self, pose):
        W, H, X = _chain_points(self.skeleton, pose, self.point_bone, self.point_local)
        return W, H, X, X @ self.normal - self.offset

    def residuals(self, pose, focal, frames=None):
        """(..., K + 1) metres: each point's depth below the floor, then the lowest point's height.
        frames (camera axes, see ``_ImageRows.residuals``) are not used: the floor is in armature space."""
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


def _frame_rows(skeleton, view, fs, settings):
    """Rows of one frame's objective that depend on the pose: the image first (what the
    reports and the lost-track check read), then the ground contact when asked."""
    rows = [_ImageRows(skeleton, view, fs, settings.feature_sigma_px)]
    if settings.ground is not None:
        rows.append(_GroundRows(skeleton, view, settings.ground))
    return rows


class _ImageRows:
    """The image residuals of one frame's features, for any pose (batched) and linearised."""

    robust = True

    def __init__(self, skeleton: Skeleton, view: _View, features: FeatureSet, sigma_px: float):
        self.skeleton = skeleton
        self.view = view
        self.features = features
        self.sigma_px = sigma_px
        line = features.is_line
        pure = np.flatnonzero(line & ~features.joints)
        joint = np.flatnonzero(line & features.joints)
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
        self._camera_points = _LastArgument(self._camera_points_of)
        self._jacobian_layout = None  # on the first linearise: many rows are only ever evaluated

    def detached(self) -> "_ImageRows":
        """A copy sharing the arrays, with empty caches (``_Problem.detached``)."""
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
        else:
            X = self.skeleton.bone_points(*frames, self.point_bone, self.point_local)
        in_front = (X[..., 2] > _MIN_DEPTH).all(axis=-1)
        if not in_front.all():
            # Scored inf (``in_front``): its points set to one dummy point keep the arithmetic
            # finite (its lines then have no length: NaN distances, ``line_distances``).
            X = np.where(in_front[..., None, None], X, 1.0)
        uv = project_points(np.asarray(focal)[..., None], self.view.camera.principal, X)
        return self._stack(uv), in_front

    def linearise(self, pose: SkeletonPose, focal):
        """Residuals (rows,) and Jacobian (rows, parameters) at one pose."""
        Wc, Hc, X = self._camera_points(pose)
        if self._jacobian_layout is None:
            self._jacobian_layout = self.skeleton.jacobian_layout(self.point_bone, self.view.R)
        Jx = self.skeleton.point_jacobian(Wc, Hc, self.point_bone, X, layout=self._jacobian_layout)
        uv, duv, xy = project_points(focal, self.view.camera.principal, X, jacobian=True)
        Juv = duv @ Jx
        if self.view.solve_focal:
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


class _PoseRows:
    """Per-bone mode: each rigidly fitted bone's pose as an observation of the skeleton.

    Residual per fitted bone: (head - fitted position, log(W @ fitted_R^T)) in camera axes, the
    parameters of ``rigid`` (translation, then rotation about the camera axes), whitened with the
    Cholesky factor of the fit's inverse covariance, so the join weighs each fit by its precision.
    """

    robust = False

    def __init__(self, skeleton: Skeleton, view: _View, bones, R_fit, t_fit, information):
        self.skeleton = skeleton
        self.view = view
        self.bones = np.asarray(bones, dtype=np.intp)
        self.R_fit = R_fit
        self.t_fit = t_fit
        # information = V diag(w) V^T, so e^T information e = |diag(sqrt(w)) V^T e|^2. Not a
        # Cholesky factor: a fit that barely sees one direction (a bone's twist about itself, its
        # surface lines close to its axis) has information with a condition number near 1e11, and
        # rounding left it not positive definite (the CMU walk with three lines per bone failed
        # there, on a finger); a direction rounding puts below zero gets no weight.
        w, V = np.linalg.eigh(0.5 * (information + np.swapaxes(information, -1, -2)))
        self.whiten = np.sqrt(np.clip(w, 0.0, None))[..., :, None] * np.swapaxes(V, -1, -2)
        self.weights = np.ones(6 * len(self.bones))
        self.n_rows = 6 * len(self.bones)

    def detached(self):
        """These rows keep no caches (``_Problem.detached``)."""
        return self

    def _errors(self, pose):
        W, H = self.skeleton.forward(pose)
        Wc = self.view.R @ W[..., self.bones, :, :]
        Hc = H[..., self.bones, :] @ self.view.R.T + self.view.t
        rot = vector_from_rotation(Wc @ np.swapaxes(self.R_fit, -1, -2))
        return np.concatenate([Hc - self.t_fit, rot], axis=-1), W, H

    def residuals(self, pose, focal, frames=None):
        """Whitened pose errors; frames (see ``_ImageRows.residuals``) are not used."""
        e, _, _ = self._errors(pose)
        r = np.einsum("bij,...bj->...bi", self.whiten, e)
        return r.reshape(r.shape[:-2] + (-1,)), np.ones(r.shape[:-2], dtype=bool)

    def linearise(self, pose, focal):
        e, W, H = self._errors(pose)
        sk = self.skeleton
        Wc = self.view.R @ W
        Hc = H @ self.view.R.T + self.view.t
        J_pos = sk.point_jacobian(Wc, Hc, self.bones, Hc[self.bones], frame=self.view.R)
        # A rotation delta_a of an ancestor turns the bone by omega = Wc_a delta_a (camera axes).
        n = len(sk)
        J_rot = np.zeros((len(self.bones), 3, J_pos.shape[-1]))
        turn = Wc[None] * sk.ancestors[self.bones][:, :, None, None]
        dlog = np.swapaxes(inverse_right_jacobian(e[:, 3:]), -1, -2)
        J_rot[:, :, : 3 * n] = (dlog[:, None] @ turn).transpose(0, 2, 1, 3).reshape(len(self.bones), 3, 3 * n)
        J = np.concatenate([J_pos, J_rot], axis=1)
        if self.view.solve_focal:
            J = np.concatenate([J, np.zeros(J.shape[:2] + (1,))], axis=-1)
        r = np.einsum("bij,bj->bi", self.whiten, e).ravel()
        return r, (self.whiten @ J).reshape(-1, J.shape[-1])


class _Problem:
    """One frame's objective: image (and per-bone pose) rows plus stabilisation, minimised by
    Levenberg-Marquardt on the lsq primitives."""

    def __init__(self, skeleton: Skeleton, view: _View, rows, priors: _Priors, settings: SolveSettings):
        self.skeleton = skeleton
        self.view = view
        self.rows = rows
        self.priors = priors
        self.settings = settings
        self.phases = _robust_phases(settings)
        self.n_params = skeleton.parameter_count + int(view.solve_focal)

    def objective(self, pose: SkeletonPose, focal, phase: int = -1, frames=None) -> np.ndarray:
        """(...,) objective of a pose or a batch of poses; inf where a model point is behind the
        camera. frames: the poses' bone frames in camera axes, when known (``_mirrors``)."""
        kind, scale = self.phases[phase]
        total = self.priors.cost(pose, focal)
        # A solved focal length stays positive: an image mirrored about its centre fits exactly
        # with -f (a camera rolled half a turn), and a Camera cannot hold that.
        valid = np.asarray(focal) > 0.0 if self.view.solve_focal else True
        for rows in self.rows:
            r, ok = rows.residuals(pose, focal, frames)
            rho = lsq.robust_cost(r, kind, scale) if rows.robust and kind is not None else 0.5 * r * r
            total = total + (rows.weights * rho).sum(axis=-1)
            valid = valid & ok
        # NaN (a line projected to a point) is as unusable as a point behind the camera.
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

    def detached(self) -> "_Problem":
        """The same objective without what its evaluations left in caches (poses, their points,
        the Jacobian's layout): what a FrameResult keeps to compute its information later."""
        return _Problem(self.skeleton, self.view, [rows.detached() for rows in self.rows], self.priors.detached(), self.settings)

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
        for phase in range(len(self.phases)):
            cost = float(self.objective(pose, focal, phase))
            if not np.isfinite(cost):
                return pose, focal, cost, iterations
            lam = lsq.LAMBDA_INITIAL
            for _ in range(max_iterations):
                A, g = self.normal_equations(pose, focal, phase)
                iterations += 1
                while True:
                    h = lsq.solve_damped(A, g, lam)
                    new_pose, new_focal = self.apply(pose, focal, h)
                    new_cost = float(self.objective(new_pose, new_focal, phase))
                    if new_cost <= cost:
                        break
                    lam = lam * lsq.LAMBDA_UP
                    if lam > lsq.LAMBDA_MAX:
                        break
                if lam > lsq.LAMBDA_MAX:
                    break
                # Lowe's iteration converges in a few steps where the image determines the pose; in the
                # curved, nearly flat valleys of what it cannot see (a bone's twist) it would crawl.
                small = np.abs(h).max() <= self.settings.step_tolerance or cost - new_cost <= self.settings.cost_tolerance
                pose, focal, cost = new_pose, new_focal, new_cost
                lam = max(lam * lsq.LAMBDA_DOWN, lsq.LAMBDA_MIN)  # lsq.next_lambda of an accepted step, on a float
                if small:
                    break
        return pose, focal, cost, iterations


def _view(camera, camera_from_armature, solve_focal) -> _View:
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
    if not isinstance(camera_from_armature, Pose) or camera_from_armature.R.shape != (3, 3):
        raise ValueError("camera_from_armature must be one Pose (R (3, 3), t (3,)) mapping armature space to the camera")
    R = camera_from_armature.R
    # Blender's matrices are single precision: a rotation read from one is orthonormal to about 1e-7.
    if not (np.abs(R.T @ R - np.eye(3)).max() < 1e-4 and np.linalg.det(R) > 0.0):
        raise ValueError("camera_from_armature.R must be a rotation (orthonormal, determinant +1); take a scale or a "
                         f"mirror out of it first, got {np.round(R, 4).tolist()}")
    return _View(camera, camera_from_armature.R, camera_from_armature.t, bool(solve_focal))


def _frame_features(skeleton, features, frame):
    fs = features if isinstance(features, FeatureSet) else FeatureSet.from_features(skeleton, features)
    if fs.bone.size and (fs.bone.max() >= len(skeleton) or fs.bone.min() < 0):
        bad = fs.bone.max() if fs.bone.max() >= len(skeleton) else fs.bone.min()
        raise ValueError(f"features refer to bone {int(bad)}, the skeleton has bones 0..{len(skeleton) - 1}")
    if isinstance(features, FeatureSet):
        # Built or changed without from_arrays / from_features (``dataclasses.replace``): the
        # same checks, so that a NaN or a negative weight is named, not met as NaN further on.
        FeatureSet._checked(fs.frame, fs.bone, fs.is_line, fs.image, fs.model, fs.joints, fs.weight, fs.index)
    if frame is None:
        frames = fs.frames
        if len(frames) > 1:
            raise ValueError(f"features span frames {frames[0]}..{frames[-1]}: say which frame to solve")
        frame = int(frames[0]) if len(frames) else 0
    # The sequence hands over one frame's features already: then they are the frame's as they are.
    here = fs.frame == frame
    return (fs if here.all() else fs.select(here)), int(frame)


def _placed(skeleton, view, fs, pose: SkeletonPose) -> SkeletonPose:
    """``pose`` with its roots translated so the features' model points cover their image points.

    Weak perspective: the depth makes the spread of the projected model points match the spread
    of the image points, and the centroids line up.
    """
    use = fs.weight > 0.0
    rows = _ImageRows(skeleton, view, fs.select(use), 1.0)
    _, _, X = rows._camera_points(pose)
    image = np.where(fs.is_line[use, None, None], fs.image[use], fs.image[use, :1])
    keep = np.stack([np.ones(int(use.sum()), dtype=bool), fs.is_line[use]], axis=1).ravel()
    q = image.reshape(-1, 2)[keep]
    f, c = view.camera.focal_px, view.camera.principal
    centre = X.mean(axis=0)
    spread_model = np.sqrt(np.mean(np.sum((X[:, :2] - centre[:2]) ** 2, axis=-1)))
    spread_image = np.sqrt(np.mean(np.sum((q - q.mean(axis=0)) ** 2, axis=-1)))
    depth = f * spread_model / spread_image if spread_model > 0.0 and spread_image > 1e-6 else max(centre[2], 1.0)
    target = np.append((q.mean(axis=0) - c) * depth / f, depth)
    shift = view.R.T @ (target - centre)
    loc = pose.locations.copy()
    roots = skeleton.roots
    loc[roots] += np.einsum("rji,j->ri", skeleton.offset_rotations[roots], shift)
    return SkeletonPose(pose.rotations, loc)


def _heading_starts(skeleton, view, fs, base: SkeletonPose):
    """Cold starts: the base pose turned about the image's vertical axis and placed on the features."""
    up = view.R.T @ np.array([0.0, -1.0, 0.0])
    starts = []
    for heading in _START_HEADINGS_DEG:
        turn = rotation_from_vector(up * np.radians(heading))
        R = base.rotations.copy()
        C = skeleton.offset_rotations[skeleton.roots]
        R[skeleton.roots] = np.swapaxes(C, -1, -2) @ turn @ C @ R[skeleton.roots]
        starts.append(_placed(skeleton, view, fs, SkeletonPose(R, base.locations)))
    return starts


def _equations(skeleton, fs):
    """(N,) image equations per bone from its own features with weight > 0."""
    per = np.where(fs.is_line & fs.joints, 4, 2) * (fs.weight > 0.0)
    return np.bincount(fs.bone, weights=per, minlength=len(skeleton))


def _with_data(skeleton, fs):
    """(N,) bones some feature sees: they or a descendant carry a feature with weight > 0."""
    own = _equations(skeleton, fs) > 0
    return np.any(skeleton.ancestors & own[:, None], axis=0)


def _rigid_fits(skeleton, view, fs, base: SkeletonPose, settings):
    """The paper's per-part fits: (bones, R (B, 3, 3), t (B, 3), information (B, 6, 6)) for every
    bone with enough features whose fit converged and is well conditioned."""
    fs = fs.select(fs.weight > 0.0)
    bones = np.flatnonzero(_equations(skeleton, fs) >= _RIGID_EQUATIONS)
    if not len(bones):
        return bones, None, None, None
    joint = fs.is_line & fs.joints
    pure = fs.is_line & ~fs.joints
    # Points per feature: a joint line's two endpoints, or a point.
    p_model = np.concatenate([fs.model[joint, 0], fs.model[joint, 1], fs.model[~fs.is_line, 0]])
    p_image = np.concatenate([fs.image[joint, 0], fs.image[joint, 1], fs.image[~fs.is_line, 0]])
    p_bone = np.concatenate([fs.bone[joint], fs.bone[joint], fs.bone[~fs.is_line]])
    p_weight = np.concatenate([fs.weight[joint], fs.weight[joint], fs.weight[~fs.is_line]])
    X, uv, pw = _padded(bones, p_bone, p_model, p_image, p_weight)
    L, l, lw = _padded(bones, fs.bone[pure], fs.model[pure], fs.image[pure], fs.weight[pure])
    W, H = skeleton.forward(base)
    R0 = view.R @ W[bones]
    t0 = H[bones] @ view.R.T + view.t
    kind, scale = _robust_phases(settings)[-1]
    fit = fit_pose_batch(
        view.camera,
        Pose(R0, t0),
        points=(X, uv) if X.shape[1] else None,
        lines=(L, l) if L.shape[1] else None,
        weights=(pw if X.shape[1] else None, lw if L.shape[1] else None),
        robust=None if kind is None else (kind, scale),
        max_iterations=settings.max_iterations,
    )
    good = np.isin(fit.status, ("converged", "max_iterations")) & np.all(np.isfinite(fit.covariance), axis=(1, 2))
    cov = fit.covariance[good][:, :6, :6]
    # information = inv(covariance), through its eigen-decomposition with the variances floored: a
    # fit with no residual at all (exact features, variance 0: covariance 0) is held as tightly as
    # floats allow instead of failing to invert. The floor is far below any conditioned fit's.
    c, V = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, -1, -2)))
    c = np.maximum(c, np.maximum(c[..., -1:] * 1e-15, _TINY_VARIANCE))
    information = (V / c[..., None, :]) @ np.swapaxes(V, -1, -2)
    return bones[good], fit.pose.R[good], fit.pose.t[good], information


def _padded(bones, owner, model, image, weight):
    """Group features by bone into (B, K, ...) arrays padded with weight 0 (copies of a real row)."""
    counts = np.array([np.count_nonzero(owner == b) for b in bones])
    K = int(counts.max()) if len(counts) else 0
    shape = (len(bones), K)
    M = np.zeros(shape + model.shape[1:])
    I = np.zeros(shape + image.shape[1:])
    w = np.zeros(shape)
    for k, b in enumerate(bones):
        idx = np.flatnonzero(owner == b)
        if len(idx):
            # Padding repeats a real feature so that no padded line has zero length.
            fill = np.concatenate([idx, np.full(K - len(idx), idx[0])])
            M[k], I[k], w[k, : len(idx)] = model[fill], image[fill], weight[idx]
    return M, I, w


def _unsolved(skeleton, view, fs, frame, pose, status, message, settings):
    rows = _ImageRows(skeleton, view, fs, settings.feature_sigma_px)
    r, ok = rows.residuals(pose, view.camera.focal_px) if rows.n_rows else (np.zeros(0), True)
    res = rows.feature_rms(r) if ok else np.full(len(fs), np.inf)
    res = np.where(np.isnan(res), np.inf, res)  # a line projected to a point: no distance, never NaN
    n = len(skeleton)
    heads, tails = skeleton.joints(pose)
    bone_status = np.full(n, "failed" if status == "failed" else "prior", dtype=object)
    return FrameResult(
        frame=frame, status=status, message=message, pose=pose, camera=view.camera,
        bone_status=bone_status, bone_method=np.full(n, "prior", dtype=object),
        residuals_px=res, feature_index=fs.index, rms_px=float("inf") if status == "failed" else 0.0,
        iterations=0, objective=float("inf"), heads=heads, tails=tails,
        flip_angle_deg=np.zeros(n), flip_cost=np.full(n, np.inf), root=int(skeleton.roots[0]),
    )


def _per_bone_problem(skeleton, view, fs, priors, settings, base):
    """The paper's mode: rigid fits of the bones that have enough features, joined by ``_PoseRows``,
    plus the image rows of the other bones. Returns (problem, rigid (N,) bool)."""
    bones, R_fit, t_fit, info = _rigid_fits(skeleton, view, fs, base, settings)
    rigid = np.zeros(len(skeleton), dtype=bool)
    rigid[bones] = True
    rest = fs.select(~rigid[fs.bone])
    rows = [_PoseRows(skeleton, view, bones, R_fit, t_fit, info)] if len(bones) else []
    if np.any(rest.weight > 0.0):
        rows.append(_ImageRows(skeleton, view, rest, settings.feature_sigma_px))
    if settings.ground is not None:
        rows.append(_GroundRows(skeleton, view, settings.ground))
    return _Problem(skeleton, view, rows, priors, settings), rigid


def frame_problem(skeleton, view, fs, mode, settings, pose):
    """One frame's objective without a temporal prior (rest pull and limits only), linearised
    around ``pose`` for the per-bone fits: what ``sequence``'s smoothing pass sums over frames."""
    priors = _Priors(skeleton, settings, None, 1.0, view.camera, view)
    if mode == "per_bone":
        return _per_bone_problem(skeleton, view, fs, priors, settings, pose)[0]
    return _Problem(skeleton, view, _frame_rows(skeleton, view, fs, settings), priors, settings)


def _solve(skeleton, view, fs, frame, priors, start, mode, settings, choose_flips):
    base = start if start is not None else priors.target if priors.target is not None else skeleton.rest_pose()
    if not np.any(fs.weight > 0.0):
        return _unsolved(skeleton, view, fs, frame, base, "no_features", f"frame {frame} has no features with weight > 0: the pose is held", settings)
    focal = view.camera.focal_px
    cold = start is None and priors.target is None
    problem = _Problem(skeleton, view, _frame_rows(skeleton, view, fs, settings), priors, settings)
    method = np.where(_with_data(skeleton, fs), "articulated", "prior").astype(object)
    best = (base, focal, np.inf, 0)
    iterations = 0
    recovered = False
    # A per-bone solve from a prior that puts the body behind the camera starts from an
    # articulated recovery, as a cold one starts from an articulated solve.
    behind = mode == "per_bone" and not cold and not np.isfinite(problem.objective(base, focal))
    if mode == "articulated" or cold or behind:
        # A cold per-bone solve takes its rigid fits' initial poses from an articulated solve.
        for s in _heading_starts(skeleton, view, fs, base) if cold else [base]:
            trial = problem.minimise(s, focal)
            iterations += trial[3]
            if trial[2] < best[2]:
                best = trial
        if priors.target is not None:
            # A prior that puts part of the body behind the camera (a pose or extrapolation far
            # off, a camera moved) cannot even be scored: recovered like a lost frame, from the
            # features, rather than failed (in a sequence every later frame would be predicted
            # from the same prior and fail too).
            warm = problem
            problem, best, extra = _recovered(skeleton, view, fs, problem, best, settings)
            iterations += extra
            recovered = problem is not warm
    if mode == "per_bone":
        seed = best[0] if np.isfinite(best[2]) else base
        # Recovered: the prior it could not use is left out of the per-bone fit too.
        held = _Priors(skeleton, settings, None, 1.0, view.camera, view) if recovered else priors
        problem, rigid = _per_bone_problem(skeleton, view, fs, held, settings, seed)
        best = problem.minimise(seed, focal)
        iterations += best[3]
        method[rigid] = "rigid"
    pose, focal, objective, _ = best
    if not np.isfinite(objective):
        return _unsolved(skeleton, view, fs, frame, base, "failed", f"frame {frame}: every start puts part of the body behind the camera; give a start pose in front of it", settings)

    frames = _camera_frames(skeleton, view, problem, pose)
    candidates = _flip_candidates(skeleton, view, fs, pose, settings, frames)
    mirrors = _mirrors(skeleton, view, problem, pose, focal, candidates, settings, frames, objective=objective)
    for _ in range(_FLIP_ROUNDS if choose_flips else 0):
        switched = False
        alt_poses, angles, alt_objective = mirrors
        # The raw mirror is not at its own optimum (the rest of the body adapted to this branch):
        # re-fit the most promising ones before comparing.
        for k in np.argsort(alt_objective)[:_FLIP_REFINED]:
            if not alt_objective[k] < objective + _FLIP_REFINE_MARGIN:
                continue
            trial = problem.minimise(alt_poses[k], focal, _FLIP_ITERATIONS)
            iterations += trial[3]
            if trial[2] < objective:
                pose, focal, objective, _ = trial
                switched = True
                break
        if not switched:
            break
        mirrors = _mirrors(skeleton, view, problem, pose, focal, candidates, settings, _camera_frames(skeleton, view, problem, pose),
                           objective=objective)
    return report_frame(skeleton, view, fs, frame, problem, pose, focal, iterations, method, settings, mirrors=(candidates, mirrors),
                        objective=objective, recovered=recovered)


def _image_rms(rows, pose, focal) -> float:
    """RMS image error per feature endpoint, as FrameResult.rms_px (inf if behind the camera or a
    line projects to a point)."""
    r, ok = rows.residuals(pose, focal)
    if not ok:
        return np.inf
    res = rows.feature_rms(r)
    w = rows.feature_weight * rows.feature_endpoints
    rms = float(np.sqrt(np.sum(w * res**2) / np.sum(w)))
    return np.inf if np.isnan(rms) else rms


def _recovered(skeleton, view, fs, problem, best, settings):
    """Lost track: when the image no longer fits (rms above recover_factor noise sigmas) the prior
    has pulled the pose off (typically the whole body drifting in depth, which the image barely
    sees). Re-solve without the temporal rows from the pose re-placed on the features, and keep it
    if it fits again (rms within recover_factor sigmas) and clearly better; else also from the cold
    starts, and keep the best of all if it fits clearly better. A ``best`` behind the camera (its
    objective inf: the prior put the body there) counts as lost, with an rms of inf. (The cold
    starts are not screened after a few iterations: on the CMU walk their order after 5 or 8 is
    not the order at convergence.) Returns (problem, best, iterations)."""
    rows = problem.rows[0]
    rms = _image_rms(rows, best[0], best[1])  # inf when best is behind the camera
    limit = settings.recover_factor * settings.feature_sigma_px
    if not rms > limit:
        return problem, best, 0
    free = _Problem(skeleton, view, problem.rows, _Priors(skeleton, settings, None, 1.0, view.camera, view), settings)
    trials = [free.minimise(_placed(skeleton, view, fs, best[0]), best[1])]
    iterations = trials[0][3]
    placed_rms = _image_rms(rows, trials[0][0], trials[0][1])
    if not (placed_rms <= limit and placed_rms < _RECOVERY_GAIN * rms):
        cold = [free.minimise(start, best[1]) for start in _heading_starts(skeleton, view, fs, skeleton.rest_pose())]
        trials += cold
        iterations += sum(t[3] for t in cold)
    trial_rms = [_image_rms(rows, t[0], t[1]) for t in trials]
    k = int(np.argmin(trial_rms))
    if trial_rms[k] < _RECOVERY_GAIN * rms:
        return free, trials[k], iterations
    return problem, best, iterations


def _camera_frames(skeleton, view, problem, pose):
    """``pose``'s bone frames in camera axes, (W, H) of ``Skeleton.forward(pose, (R, t))``: those
    the problem's image rows computed for it (the same numbers), else new ones."""
    for rows in problem.rows:
        if isinstance(rows, _ImageRows):
            return rows._camera_points(pose)[:2]
    return skeleton.forward(pose, (view.R, view.t))


def _flip_candidates(skeleton, view, fs, pose, settings, frames=None):
    """Bones with features whose mirror is at least flip_min_angle_deg away: smaller flips move a
    bone's tail by less than a quarter of its length and are never reported ambiguous. frames:
    ``_camera_frames`` of the pose, when known."""
    angles = np.degrees(mirror_angles(skeleton, pose, Pose(view.R, view.t), frames))
    return np.flatnonzero((_equations(skeleton, fs) > 0) & (angles >= settings.flip_min_angle_deg))


def _mirrors(skeleton, view, problem, pose, focal, candidates, settings, frames=None, reach=None, only=None, objective=None):
    """Each candidate bone's depth flip: (poses (C,), angles_deg (C,), objectives (C,)); frames:
    ``_camera_frames`` of the pose and objective its ``problem.objective``, when known.

    A hinge (``flips.hinge_axes``: a knee, an elbow) and a hinge's parent have two mirrors
    (``flips.mirror_poses``): every bone keeping its twist, or each hinge's parent turned about
    itself so that the hinge still bends in its plane; the one that costs less is the bone's flip.
    A wrong branch reached by twisting an upper arm so that its elbow bends out of the image plane
    is undone by the second (the first keeps the twist, so its elbow bends sideways, and it would
    never be taken). The second can save about what the first pays for the rest pull and limits of
    the bones it seats otherwise (the turned parent and all below it), so it is built only where
    that could bring the flip below ``reach`` (objective units; None: the pose's own objective
    plus the refine and ambiguity margins, which leaves it out of most tracked frames), and only
    for the bones ``only`` ((N,) bool; None: all). Flips further up re-seat hinges too, but their
    second mirror came within the refine margin on 3 of 1639 CMU walk candidates."""
    if len(candidates) == 0:  # a zero-size batch of poses cannot go through the residual reshapes
        return SkeletonPose(np.zeros((0,) + pose.rotations.shape), np.zeros((0,) + pose.locations.shape)), np.zeros(0), np.zeros(0)
    C = len(candidates)
    flip = np.zeros((C, len(skeleton)), dtype=bool)
    flip[np.arange(C), candidates] = True
    camera_from_armature = Pose(view.R, view.t)
    # The mirrors' own bone frames stand in for the forward kinematics of the whole batch.
    poses, angles, mirrored = mirror_frames(skeleton, pose, camera_from_armature, flip, settings.limit_sigma_rad, frames)
    angles = np.degrees(angles[np.arange(C), candidates])
    costs = problem.objective(poses, focal, frames=mirrored)
    hinge = hinge_axes(skeleton) >= 0
    involved = hinge.copy()
    involved[skeleton.parents[hinge]] = True
    if only is not None:
        involved &= only
    hinged = np.flatnonzero(involved[candidates])
    if len(hinged):
        if reach is None:
            own = float(problem.objective(pose, focal)) if objective is None else objective
            reach = own + max(_FLIP_REFINE_MARGIN, settings.ambiguity_margin)
        # The bones the second mirror may seat otherwise: the turned parent (of a flipped hinge,
        # or the flipped parent of hinges) and everything below it.
        b = candidates[hinged]
        reseated = skeleton.ancestors[:, np.where(hinge[b], skeleton.parents[b], b)].T
        saving = np.sum(problem.priors.bone_costs(poses.rotations[hinged]) * reseated, axis=-1)
        hinged = hinged[costs[hinged] - saving < reach]
    if not len(hinged):
        return poses, angles, costs
    turned, _, turned_frames = mirror_frames(skeleton, pose, camera_from_armature, flip[hinged], settings.limit_sigma_rad, frames,
                                             hinges=True)
    turned_objective = problem.objective(turned, focal, frames=turned_frames)
    better = turned_objective < costs[hinged]
    rotations = poses.rotations.copy()
    rotations[hinged[better]] = turned.rotations[better]
    costs[hinged[better]] = turned_objective[better]
    return SkeletonPose(rotations, poses.locations), angles, costs


def _problem_image_rows(skeleton, view, fs, problem, settings):
    """The image rows of all of ``fs`` as ``problem`` holds them (their points at the solved pose
    are then computed already), else new ones (the per-bone mode's problem has only some)."""
    for rows in problem.rows:
        if isinstance(rows, _ImageRows) and rows.features is fs and rows.sigma_px == settings.feature_sigma_px:
            return rows
    return _ImageRows(skeleton, view, fs, settings.feature_sigma_px)


def report_frame(skeleton, view, fs, frame, problem, pose, focal, iterations, method, settings, ambiguous=None, mirrors=None,
                 objective=None, recovered=False) -> FrameResult:
    """The FrameResult of ``pose`` on ``problem``: residuals, statuses and depth-flip alternatives.

    ambiguous: (N,) bool decided elsewhere, or None to judge it on this frame; mirrors:
    (candidates, ``_mirrors`` at this pose) and objective (``problem.objective`` at this pose)
    when already computed; recovered: the pose was solved without the prior (``FrameResult``)."""
    n = len(skeleton)
    objective = float(problem.objective(pose, focal)) if objective is None else objective
    if mirrors is None:
        frames = _camera_frames(skeleton, view, problem, pose)
        candidates = _flip_candidates(skeleton, view, fs, pose, settings, frames)
        # With the ambiguity decided elsewhere only the ambiguous bones' alternatives are wanted:
        # the other bones' flip costs are their plain mirrors'.
        mirrors = (candidates, _mirrors(skeleton, view, problem, pose, focal, candidates, settings, frames, only=ambiguous,
                                        objective=objective))
    candidates, (alt_poses, angles, alt_objective) = mirrors
    camera = view.camera.with_focal(focal) if view.solve_focal else view.camera
    rows = _problem_image_rows(skeleton, view, fs, problem, settings)
    r, _ = rows.residuals(pose, focal)
    res = rows.feature_rms(r)
    endpoints = rows.feature_endpoints
    w = fs.weight
    rms = float(np.sqrt(np.sum(w * endpoints * res**2) / np.sum(w * endpoints)))
    bone_sq = np.bincount(fs.bone, weights=w * endpoints * res**2, minlength=n)
    bone_n = np.bincount(fs.bone, weights=w * endpoints, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        bone_rms = np.sqrt(bone_sq / bone_n)

    flip_angle = np.zeros(n)
    flip_cost = np.full(n, np.inf)
    flip_angle[candidates] = angles
    flip_cost[candidates] = alt_objective - objective
    if ambiguous is None:
        ambiguous = flip_cost < settings.ambiguity_margin
    ambiguous = ambiguous & (flip_angle >= settings.flip_min_angle_deg)
    alternatives = {skeleton.names[b]: alt_poses[k] for k, b in enumerate(candidates) if ambiguous[b]}

    status = np.where(method == "prior", "prior", "solved").astype(object)
    status[ambiguous] = "ambiguous"
    status[bone_rms > settings.max_rms_px] = "failed"
    heads, tails = skeleton.joints(pose)
    failed = not rms <= settings.max_rms_px
    message = (
        f"frame {frame}: rms {rms:.3g} px is above max_rms_px {settings.max_rms_px:g}: the features do not fit the skeleton"
        if failed
        else f"frame {frame}: solved, rms {rms:.3g} px, {iterations} iterations, {int(ambiguous.sum())} ambiguous bones"
        + (", recovered without the prior (it no longer fitted)" if recovered else "")
    )
    if failed:
        status[:] = "failed"
    return FrameResult(
        frame=frame, status="failed" if failed else "solved", message=message, pose=pose, camera=camera,
        bone_status=status, bone_method=method, residuals_px=res, feature_index=fs.index, rms_px=rms,
        iterations=iterations, objective=float(objective), heads=heads, tails=tails,
        flip_angle_deg=flip_angle, flip_cost=flip_cost, alternatives=alternatives, root=int(skeleton.roots[0]),
        information=None if failed else functools.partial(problem.detached().information, pose, focal),
        recovered=recovered and not failed,
    )


@single_threaded
def solve_frame(
    skeleton: Skeleton,
    camera: Camera,
    camera_from_armature: Pose,
    features,
    prior: SkeletonPose | None = None,
    *,
    frame: int | None = None,
    start: SkeletonPose | None = None,
    prior_scale: float = 1.0,
    prior_information: np.ndarray | None = None,
    mode: str = "articulated",
    settings: SolveSettings | None = None,
) -> FrameResult:
    """Solve one frame.

    features: a FeatureSet or a list of Feature (``frame`` picks one frame when they span more).
    prior: the pose to stabilise towards (the previous frame extrapolated by its velocity, as
    ``sequence`` does), or None: then the rest pose anchors the bones, the root is free, and the
    iteration starts from four headings placed on the features. start: where to start iterating
    (default: the prior), e.g. the frame's last solution while a feature is dragged. prior_scale:
    multiplies the prior's sigmas (frames since the prior was solved). prior_information: (P, P)
    precision of the prior over the skeleton's parameters instead of those sigmas (no caller in
    the package passes one: ``sequence`` explains why it holds every parameter with the sigmas).
    mode: "articulated" or
    "per_bone". Raises ValueError for invalid input (unknown bones, bad arrays); anything the
    solve finds is the result's status.
    """
    settings = SolveSettings() if settings is None else settings
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not (np.isfinite(prior_scale) and SIGMA_RANGE[0] <= prior_scale <= SIGMA_RANGE[1]):
        raise ValueError(f"prior_scale must be a positive number between {SIGMA_RANGE[0]:g} and {SIGMA_RANGE[1]:g}, got {prior_scale!r}")
    view = _view(camera, camera_from_armature, settings.solve_focal)
    fs, frame = _frame_features(skeleton, features, frame)
    for name, p in (("prior", prior), ("start", start)):
        if p is not None and (not isinstance(p, SkeletonPose) or p.rotations.shape != (len(skeleton), 3, 3)):
            raise ValueError(f"{name} must be a SkeletonPose of the skeleton's {len(skeleton)} bones")
    P = skeleton.parameter_count
    if prior_information is not None:
        prior_information = as_finite_array("prior_information", prior_information, (P, P))
    priors = _Priors(skeleton, settings, prior, prior_scale, camera, view, prior_information)
    return _solve(skeleton, view, fs, frame, priors, start, mode, settings, choose_flips=True)


@single_threaded
def flip_bone(
    skeleton: Skeleton,
    camera: Camera,
    camera_from_armature: Pose,
    features,
    result: FrameResult,
    bone,
    *,
    mode: str = "articulated",
    settings: SolveSettings | None = None,
) -> FrameResult:
    """The add-on's per-bone flip: ``result`` re-solved with ``bone`` on its other depth branch.

    The mirror pose (``flips.mirror_poses``; of a hinge or a hinge's parent, the cheaper of its two
    mirrors on this frame, see ``_mirrors``) is the start and the prior, so the other bones stay
    where they were and the iteration keeps the flipped bone on its new branch. Solve the frames
    after it with this result as their prior (``sequence.solve_sequence(initial=...)``) to carry
    the flip through a range.
    """
    settings = SolveSettings() if settings is None else settings
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    i = skeleton.bone_index(bone)
    view = _view(camera, camera_from_armature, settings.solve_focal)
    fs, frame = _frame_features(skeleton, features, result.frame)
    if np.any(fs.weight > 0.0):
        # Of the bone's mirrors (``_mirrors``), the one the frame alone (image, rest pull, limits) prefers.
        problem = frame_problem(skeleton, view, fs, mode, settings, result.pose)
        mirrored = _mirrors(skeleton, view, problem, result.pose, result.camera.focal_px, np.array([i]), settings, reach=np.inf)[0][0]
    else:
        flip = np.zeros((1, len(skeleton)), dtype=bool)
        flip[0, i] = True
        mirrored = mirror_poses(skeleton, result.pose, camera_from_armature, flip)[0][0]
    priors = _Priors(skeleton, settings, mirrored, 1.0, camera, view)
    return _solve(skeleton, view, fs, frame, priors, mirrored, mode, settings, choose_flips=False)
