"""The solve of one frame as the caller gets it: ``FrameResult``, and the report that builds it."""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from . import flip_search
from .flip_search import camera_frames, flip_candidates
from .geometry import Camera
from .objective import ImageRows
from .skeleton import SkeletonPose, quaternion_from_matrix

__all__ = ["BONE_STATUSES", "FRAME_STATUSES", "BONE_METHODS", "FrameResult", "unsolved", "report_frame", "image_rms"]

BONE_STATUSES = ("solved", "prior", "ambiguous", "failed")
FRAME_STATUSES = ("solved", "no_features", "failed")
BONE_METHODS = ("articulated", "rigid", "prior")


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
    it takes, ``objective.Problem.detached``).
    recovered: the frame lost track (its prior no longer let the image fit, or put the body
    behind the camera) and was solved without the prior instead (the message says so):
    ``sequence`` then predicts the next frame from this pose alone, with no velocity across the
    jump.
    jumped: a depth flip the image and anatomy alone (without the temporal rows) prefer by a clear
    margin was taken against the branch the prior carried (``strategy.solve(free_flips=True)``);
    ``sequence`` then predicts the next frame as after a recovered one.
    feature_view: (M,) the view (camera, by its place in the caller's list) each residual's
    feature belongs to (all 0 for one camera; ``feature_index`` counts within each view's own
    features); view_rms_px: {view: rms_px of its features alone} for the views that see the
    frame; camera: the first of those views' (the one whose focal length is solved).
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
    feature_view: np.ndarray | None = None
    jumped: bool = False
    view_rms_px: dict | None = None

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


def unsolved(frame, pose, status, message) -> FrameResult:
    """The FrameResult of a frame left at ``pose`` unsolved (status "no_features" or "failed")."""
    skeleton, view = frame.skeleton, frame.view
    parts = []
    for rows in frame.image_rows():
        r, ok = rows.residuals(pose, view.camera.focal_px) if rows.n_rows else (np.zeros(0), True)
        parts.append(rows.feature_rms(r) if ok else np.full(len(rows.features), np.inf))
    res = np.concatenate(parts)
    res = np.where(np.isnan(res), np.inf, res)  # a line projected to a point: no distance, never NaN
    n = len(skeleton)
    heads, tails = skeleton.joints(pose)
    bone_status = np.full(n, "failed" if status == "failed" else "prior", dtype=object)
    rms = float("inf") if status == "failed" else 0.0
    return FrameResult(
        frame=frame.number, status=status, message=message, pose=pose, camera=view.camera,
        bone_status=bone_status, bone_method=np.full(n, "prior", dtype=object),
        residuals_px=res, feature_index=frame.all_features.index, rms_px=rms,
        iterations=0, objective=float("inf"), heads=heads, tails=tails,
        flip_angle_deg=np.zeros(n), flip_cost=np.full(n, np.inf), root=int(skeleton.roots[0]),
        feature_view=frame.feature_view, view_rms_px={view.index: rms for view in frame.views},
    )


def image_rms(rows, pose, focal) -> float:
    """RMS image error per feature endpoint over the ImageRows ``rows`` (a list: every view's), as
    FrameResult.rms_px (inf if behind a camera or a line projects to a point)."""
    sq = total = 0.0
    for part in rows:
        r, ok = part.residuals(pose, focal)
        if not ok:
            return np.inf
        res = part.feature_rms(r)
        w = part.feature_weight * part.feature_endpoints
        sq, total = sq + np.sum(w * res**2), total + np.sum(w)
    rms = float(np.sqrt(sq / total))
    return np.inf if np.isnan(rms) else rms


def _problem_image_rows(frame, problem):
    """The image rows of all of each view's features as ``problem`` holds them (their points at
    the solved pose are then computed already), else new ones (the per-bone mode's problem has
    only some)."""
    sigma_px = frame.settings.feature_sigma_px
    out = []
    for view in frame.views:
        held = [rows for rows in problem.rows
                if isinstance(rows, ImageRows) and rows.features is view.features and rows.view is view and rows.sigma_px == sigma_px]
        out.append(held[0] if held else frame.image_rows([view])[0])
    return out


def report_frame(frame, problem, pose, focal, iterations, method, ambiguous=None, mirrors=None, objective=None,
                 recovered=False, jumped=False) -> FrameResult:
    """The FrameResult of ``pose`` on ``problem``: residuals, statuses and depth-flip alternatives.

    ambiguous: (N,) bool decided elsewhere, or None to judge it on this frame; mirrors:
    (candidates, ``flip_search.mirrors`` at this pose) and objective (``problem.objective`` at this pose)
    when already computed; recovered: the pose was solved without the prior, jumped: it took a flip
    against the prior's branch (``FrameResult``)."""
    skeleton, view, fs, settings = frame.skeleton, frame.view, frame.features, frame.settings
    n = len(skeleton)
    objective = float(problem.objective(pose, focal)) if objective is None else objective
    if mirrors is None:
        frames = camera_frames(frame, problem, pose)
        candidates = flip_candidates(frame, pose, frames)
        # With the ambiguity decided elsewhere only the ambiguous bones' alternatives are wanted:
        # the other bones' flip costs are their plain mirrors'.
        mirrors = (candidates, flip_search.mirrors(frame, problem, pose, focal, candidates, frames, only=ambiguous,
                                                   objective=objective))
    candidates, (alt_poses, angles, alt_objective) = mirrors
    camera = view.camera.with_focal(focal) if view.solve_focal else view.camera
    per_view = []
    for rows in _problem_image_rows(frame, problem):
        r, _ = rows.residuals(pose, focal)
        per_view.append((rows.feature_rms(r), rows.feature_endpoints, rows.features.weight))
    res, endpoints, w = (np.concatenate(parts) for parts in zip(*per_view))
    fs = frame.all_features
    rms = float(np.sqrt(np.sum(w * endpoints * res**2) / np.sum(w * endpoints)))
    view_rms = {frame.view.index: rms} if len(per_view) == 1 else {
        view.index: float(np.sqrt(np.sum(wv * ev * rv**2) / np.sum(wv * ev))) for view, (rv, ev, wv) in zip(frame.views, per_view)}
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
        f"frame {frame.number}: rms {rms:.3g} px is above max_rms_px {settings.max_rms_px:g}: the features do not fit the skeleton"
        if failed
        else f"frame {frame.number}: solved, rms {rms:.3g} px, {iterations} iterations, {int(ambiguous.sum())} ambiguous bones"
        + (", recovered without the prior (it no longer fitted)" if recovered else "")
        + (", a limb put on the depth branch the image and its joint limits prefer" if jumped else "")
    )
    if failed:
        status[:] = "failed"
    return FrameResult(
        frame=frame.number, status="failed" if failed else "solved", message=message, pose=pose, camera=camera,
        bone_status=status, bone_method=method, residuals_px=res, feature_index=fs.index, rms_px=rms,
        iterations=iterations, objective=float(objective), heads=heads, tails=tails,
        flip_angle_deg=flip_angle, flip_cost=flip_cost, alternatives=alternatives, root=int(skeleton.roots[0]),
        information=None if failed else functools.partial(problem.detached().information, pose, focal),
        recovered=recovered and not failed, feature_view=frame.feature_view, view_rms_px=view_rms, jumped=jumped and not failed,
    )


