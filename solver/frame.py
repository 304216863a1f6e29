"""What a frame is to the solver: a skeleton, the settings, the mode, and what each camera saw.

``View``: one camera (intrinsics, the armature-to-camera transform ``camera_from_armature`` folded
from the armature's and the camera's world matrices, whether the focal length is solved) and the
features seen through it on this frame. ``Frame``: the skeleton, ``SolveSettings``, the mode
(``settings.MODES``), the frame number and its views: one per camera that sees the frame, in the
caller's order. The objective sums the image rows of every view; the first (the lead) is the one
whose focal length is solved (``solve_focal``), in which the body is placed on a cold start and
whose camera proposes the depth mirrors (a mirror is a property of one camera; the summed
objective scores them), and the camera a FrameResult reports. The report's residuals cover every
view (``FrameResult.feature_view``).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .depth_hints import HintRows, checked_hints
from .features import FeatureSet, checked_features, frame_features
from .geometry import Camera, Pose
from .objective import BodyRows, GroundRows, ImageRows, PlaneRows, Priors, Problem
from .per_bone import per_bone_problem
from .settings import SolveSettings, checked_mode
from .skeleton import Skeleton

# How far (metres) two solid limbs' axes may come inside their clearance per sigma (``BodyRows``).
BODY_SIGMA_M = 0.01

__all__ = ["View", "Frame", "frame_rows", "plane_bones", "frame_problem"]


@dataclass(frozen=True)
class View:
    """One camera's look at the frame. camera: Camera; R (3, 3), t (3,): camera_from_armature,
    ``X_cam = R @ X_armature + t``; solve_focal: the focal length is a parameter; features: the
    FeatureSet seen through this camera (None until given: ``with_features``); index: the view's
    place in the caller's list of cameras (``FrameResult.feature_view``)."""

    camera: Camera
    R: np.ndarray
    t: np.ndarray
    solve_focal: bool
    features: FeatureSet | None = None
    index: int = 0

    @classmethod
    def of(cls, camera, camera_from_armature, solve_focal, features=None, index=0) -> "View":
        """The view after checking its camera and transform (ValueError naming the fix)."""
        if not isinstance(camera, Camera):
            raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
        if not isinstance(camera_from_armature, Pose) or camera_from_armature.R.shape != (3, 3):
            raise ValueError("camera_from_armature must be one Pose (R (3, 3), t (3,)) mapping armature space to the camera")
        R = camera_from_armature.R
        # Blender's matrices are single precision: a rotation read from one is orthonormal to about 1e-7.
        if not (np.abs(R.T @ R - np.eye(3)).max() < 1e-4 and np.linalg.det(R) > 0.0):
            raise ValueError("camera_from_armature.R must be a rotation (orthonormal, determinant +1); take a scale or a "
                             f"mirror out of it first, got {np.round(R, 4).tolist()}")
        return cls(camera, camera_from_armature.R, camera_from_armature.t, bool(solve_focal), features, int(index))

    @property
    def camera_from_armature(self) -> Pose:
        return Pose(self.R, self.t)

    def with_features(self, features: FeatureSet) -> "View":
        return dataclasses.replace(self, features=features)


@dataclass(frozen=True)
class Frame:
    """One frame to solve: skeleton, settings, mode, its number, its views (a tuple of View) and
    the user's depth hints on it (a tuple of ``depth_hints.DepthHint``)."""

    skeleton: Skeleton
    settings: SolveSettings
    mode: str
    views: tuple
    number: int = 0
    hints: tuple = ()

    @classmethod
    def of(cls, skeleton, camera, camera_from_armature, features, frame=None, *, mode="articulated", settings=None,
           solve_focal=None, hints=()) -> "Frame":
        """The frame of one camera's features after the input checks (ValueError naming the
        problem): ``features`` a FeatureSet or a list of Feature, narrowed to ``frame`` (None: the
        only frame they have); solve_focal: default ``settings.solve_focal``; hints: DepthHints,
        those of this frame kept."""
        settings = SolveSettings() if settings is None else settings
        checked_mode(mode)
        solve_focal = settings.solve_focal if solve_focal is None else solve_focal
        if isinstance(features, (list, tuple)) and len(features) and all(isinstance(f, (FeatureSet, list, tuple)) for f in features):
            return cls._of_views(skeleton, camera, camera_from_armature, features, frame, mode, settings, solve_focal, hints)
        view = View.of(camera, camera_from_armature, solve_focal)
        fs, number = frame_features(skeleton, features, frame)
        return cls(skeleton, settings, mode, (view.with_features(fs),), number, checked_hints(skeleton, hints, number))

    @classmethod
    def _of_views(cls, skeleton, cameras, poses, features, frame, mode, settings, solve_focal, hints) -> "Frame":
        """``of`` for several cameras, as ``sequence.solve_sequence`` takes them (lists, one entry per
        view, a camera or transform one value or a per-frame mapping): the views with features on
        the frame, those with some weight first (the lead), else the first view; only the first
        camera's focal length is solved."""
        for name, value in (("camera", cameras), ("camera_from_armature", poses)):
            if not isinstance(value, (list, tuple)) or len(value) != len(features):
                raise ValueError(f"features are given for {len(features)} views: {name} must be a list of {len(features)}, one per view")
        sets = [checked_features(skeleton, f) for f in features]
        if frame is None:
            numbers = np.unique(np.concatenate([fs.frame for fs in sets]))
            if len(numbers) > 1:
                raise ValueError(f"features span frames {numbers[0]}..{numbers[-1]}: say which frame to solve")
            frame = int(numbers[0]) if len(numbers) else 0
        number = int(frame)
        views = []
        for v, (camera, pose, fs) in enumerate(zip(cameras, poses, sets)):
            here = fs.select(fs.frame == number)
            if len(here) or v == 0:
                camera = camera.get(number) if isinstance(camera, Mapping) else camera
                pose = pose.get(number) if isinstance(pose, Mapping) else pose
                views.append(View.of(camera, pose, solve_focal and v == 0, here, v))
        seeing = [view for view in views if len(view.features)] or views[:1]
        seeing.sort(key=lambda view: not np.any(view.features.weight > 0.0))
        return cls(skeleton, settings, mode, tuple(seeing), number, checked_hints(skeleton, hints, number))

    @property
    def view(self) -> View:
        """The first view: the one placing, the depth flips and the report work in."""
        return self.views[0]

    @property
    def features(self) -> FeatureSet:
        """The first view's features (those placing and the mirrors' candidates start from)."""
        return self.view.features

    @property
    def all_features(self) -> FeatureSet:
        """Every view's features in one FeatureSet, the views in order (the first's own for one view)."""
        if len(self.views) == 1:
            return self.view.features
        sets = [view.features for view in self.views]
        return FeatureSet(*(np.concatenate([getattr(f, name) for f in sets]) for name in FeatureSet.__dataclass_fields__))

    @property
    def feature_view(self) -> np.ndarray:
        """(M,) the view (``View.index``) of each of ``all_features``."""
        return np.concatenate([np.full(len(view.features), view.index, dtype=np.intp) for view in self.views])

    def image_rows(self, views=None) -> list:
        """ImageRows of ``views`` (default all), each with its own features, the first view the lead."""
        sigma_px = self.settings.feature_sigma_px
        return [ImageRows(self.skeleton, view, view.features, sigma_px, self.view) for view in (self.views if views is None else views)]

    def with_features(self, features: FeatureSet, number: int | None = None) -> "Frame":
        """This frame with the first view's features replaced (and its number, when given)."""
        views = (self.view.with_features(features),) + self.views[1:]
        return dataclasses.replace(self, views=views, number=self.number if number is None else int(number))

    def priors(self, target=None, scale: float = 1.0, information=None) -> Priors:
        """The stabilisation rows towards ``target`` (None: rest pull and limits only)."""
        return Priors(self.skeleton, self.settings, target, scale, self.view, information)


def frame_rows(frame: Frame) -> list:
    """Rows of one frame's objective that depend on the pose: the image of every view first (what
    the reports and the lost-track check read), then the pull of its lined limbs towards the plane
    facing a lone camera, the ground contact when asked and the depth hints."""
    rows = frame.image_rows()
    plane = plane_bones(frame)
    if len(plane):
        rows.append(PlaneRows(frame.skeleton, rows[0], plane, frame.settings.plane_sigma))
    if frame.skeleton.body_clearance is not None and rows and np.isfinite(BODY_SIGMA_M):
        rows.append(BodyRows(frame.skeleton, rows[0], BODY_SIGMA_M))
    if frame.settings.ground is not None:
        rows.append(GroundRows(frame.skeleton, frame.view, frame.settings.ground))
    if frame.hints:
        rows.append(HintRows(frame.skeleton, frame.view, frame.hints))
    return rows


def plane_bones(frame: Frame) -> np.ndarray:
    """The bones ``PlaneRows`` pulls on a frame: those with one feature of weight on it, a line
    (which cannot tell which way the bone leans; more lines or points on a bone can), not a root,
    at least a tenth of the longest bone's length (the limbs, not the offsets and hand bases),
    when one camera sees the frame and ``plane_sigma`` is finite; else none."""
    sk, features = frame.skeleton, frame.features
    if len(frame.views) != 1 or not np.isfinite(frame.settings.plane_sigma):
        return np.zeros(0, dtype=np.intp)
    used = features.weight > 0.0
    count = np.bincount(features.bone[used], minlength=len(sk))
    lines = np.bincount(features.bone[used & features.is_line], minlength=len(sk))
    return np.flatnonzero((count == 1) & (lines == 1) & (sk.parents >= 0) & (sk.lengths >= 0.1 * sk.lengths.max()))


def frame_problem(frame: Frame, pose) -> Problem:
    """One frame's objective without a temporal prior (rest pull and limits only), linearised
    around ``pose`` for the per-bone fits: what ``smoothing`` sums over frames."""
    priors = frame.priors()
    if frame.mode == "per_bone":
        return per_bone_problem(frame, priors, pose)[0]
    return Problem(frame.skeleton, frame.view, frame_rows(frame), priors, frame.settings)
