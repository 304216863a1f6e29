"""How a frame is solved: the modes, the settings, and the floor the feet stand on."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rigid import DEFAULT_ROBUST_SCALE_PX
from .validation import as_finite_array

__all__ = ["MODES", "SIGMA_RANGE", "GroundContact", "SolveSettings", "checked_mode", "robust_phases"]

# "articulated": every bone at once (Lowe 1991); "per_bone": the paper's, bones fitted alone, then joined.
MODES = ("articulated", "per_bone")
# The range of every SolveSettings sigma (inf too: no pull) and of solve_frame's prior_scale (their
# squares' inverses are precisions: beyond it they overflow a float or swamp every other term).
SIGMA_RANGE = (1e-30, 1e30)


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

    Foot lock (the smoothing pass, ``foot_lock``): a contact point within ``lock_height_m`` of the
    floor on two consecutive frames, having moved less than ``lock_speed_m`` between them in the
    poses the pass starts from, is planted there and held still (``lock_sigma_m`` per frame; None
    turns the lock off). The plant pass (after it and the choice between passes, ``foot_lock.planted``):
    in the smoothed poses, a contact point moving under ``plant_speed_m`` a frame across the line
    of sight is planted once within ``plant_height_m`` of the floor, stays planted while that slow
    and within ``plant_release_m``, gaps of up to ``plant_gap_frames`` bridged, and is held still
    (``plant_sigma_m`` per frame; None turns the plant pass off).
    """

    bones: tuple
    points: tuple | None = None
    plane: tuple = ((0.0, 0.0, 1.0), 0.0)
    sigma_m: float = 0.01
    penetration_sigma_m: float = 0.005
    lock_sigma_m: float | None = 0.005
    lock_height_m: float = 0.02
    lock_speed_m: float = 0.15
    plant_sigma_m: float | None = 0.005
    plant_height_m: float = 0.04
    plant_speed_m: float = 0.02
    plant_release_m: float = 0.12
    plant_gap_frames: int = 3

    def __post_init__(self):
        if len(self.bones) == 0:
            raise ValueError("GroundContact needs at least one bone")
        if self.points is not None and len(self.points) != len(self.bones):
            raise ValueError(f"GroundContact points must give one array per bone ({len(self.bones)}), got {len(self.points)}")
        normal, offset = self.plane
        normal = as_finite_array("GroundContact plane normal", normal, (3,))
        if not np.linalg.norm(normal) > 0.0 or not np.isfinite(float(offset)):
            raise ValueError(f"GroundContact plane must be a non-zero normal and a finite offset, got {self.plane!r}")
        optional = tuple(name for name in ("lock_sigma_m", "plant_sigma_m") if getattr(self, name) is not None)
        for name in ("sigma_m", "penetration_sigma_m", "lock_height_m", "lock_speed_m", "plant_height_m", "plant_speed_m",
                     "plant_release_m") + optional:
            value = float(getattr(self, name))
            if not value > 0.0:
                raise ValueError(f"GroundContact {name} must be positive, got {value!r}")
        if isinstance(self.plant_gap_frames, bool) or not isinstance(self.plant_gap_frames, (int, np.integer)) or self.plant_gap_frames < 0:
            raise ValueError(f"GroundContact plant_gap_frames must be a whole number of frames, 0 or more, got {self.plant_gap_frames!r}")


@dataclass(frozen=True)
class SolveSettings:
    """How a frame is solved. Sigmas are the standard deviations of Lowe's stabilisation rows.

    feature_sigma_px: image noise; every residual is divided by it so priors and image rows share
        units.
    rotation_sigma_rad: how far (radians) a bone may depart from the prior pose in one frame;
        ``sequence`` scales it with the gap since the last solved frame. A single view barely sees
        depth, so over a sequence this is what holds each bone on its side of the image plane and
        the body at its depth (the defaults' evidence: docs/decisions/solver.md).
    location_sigma_m: the same for a root's location (metres).
    rest_sigma_rad: weak pull of every non-root bone towards its rest rotation (what keeps the
        twist about a bone, which no line along the bone can see, from wandering), for skeletons
        without their own ``rest_sigmas``.
    limit_sigma_rad: softness of the joint limits (the skeleton's ``limits``).
    plane_sigma: how far a bone with lines on a frame may lean along the line of sight (tail beyond
        head, as a share of its length) per sigma of ``objective.PlaneRows``' weak pull towards the
        plane facing the camera, which settles the body's depth one view leaves open; frames seen
        by one camera only (a second view sees the depth); inf turns it off.
    robust: None, "huber", "tukey" or (kind, scale_px); scale defaults to the 95% efficient
        threshold times feature_sigma_px. "tukey" is minimised after a Huber phase at Huber's
        default scale (``robust_phases``), not with ``rigid``'s shrinking threshold.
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
    plane_sigma: float = 0.5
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
        for name in ("feature_sigma_px", "rotation_sigma_rad", "location_sigma_m", "rest_sigma_rad", "limit_sigma_rad", "plane_sigma", "focal_sigma_px",
                     "max_rms_px"):
            value = float(getattr(self, name))
            if not value > 0.0:
                raise ValueError(f"SolveSettings {name} must be positive, got {value!r}")
            # Their precisions are 1 / sigma^2: far outside this they overflow a float (inf: no pull).
            if not (SIGMA_RANGE[0] <= value <= SIGMA_RANGE[1] or value == np.inf):
                raise ValueError(f"SolveSettings {name} must be between {SIGMA_RANGE[0]:g} and {SIGMA_RANGE[1]:g} "
                                 f"(or inf), got {value!r}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"SolveSettings max_iterations must be at least 1, got {self.max_iterations!r}")
        robust_phases(self)
        if self.ground is not None and not isinstance(self.ground, GroundContact):
            raise ValueError(f"SolveSettings ground must be a GroundContact or None, got {type(self.ground).__name__}")


def checked_mode(mode) -> str:
    """``mode`` when it is one of MODES, else ValueError naming them."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    return mode


def robust_phases(settings: SolveSettings):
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

