"""Feature correspondences: what the user saw of each bone, in the image and on the bone.

``Feature`` is one correspondence (a frame, a bone, a kind, image coordinates in pixels from the
top-left corner, model coordinates in the bone's rest space, metres, +Y along the bone; ``"bone"``
means head to tail for a line and the head for a point; a weight; and for a line whether its
endpoints are the joints themselves; whether it is enabled). It is the one representation of a
feature outside Blender: the feature file's reader produces it, its writer takes it, the add-on
converts its data model to and from it, and the solver takes it. ``FeatureSet`` holds many as
arrays, the form the solver works on; ``FeatureSet.from_arrays`` builds one in bulk. The checks of
a feature live here (the file reader adds only what JSON itself can get wrong).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .skeleton import Skeleton
from .validation import as_finite_array

__all__ = ["FEATURE_KINDS", "MIN_LINE_LENGTH", "too_short", "Feature", "FeatureSet", "checked_features", "frame_features", "bone_equations", "seen_bones"]

FEATURE_KINDS = ("line", "point")
# A line shorter than this has no direction: pixels in the image, metres on the model.
MIN_LINE_LENGTH = 1e-6


@dataclass(frozen=True)
class Feature:
    """One feature correspondence.

    frame: int; bone: name or index; kind: "line" or "point"; image: (2, 2) segment endpoints or
    (2,) point, pixels, top-left origin; model: "bone" or bone-local rest coordinates, (2, 3) for
    a line, (3,) for a point (metres); endpoints_are_joints: a line's image endpoints are the
    images of its model endpoints (not just somewhere on the limb); weight: >= 0; enabled: False
    leaves the feature out of the solve (``FeatureSet.from_features``), kept for the user.
    """

    frame: int
    bone: object
    kind: str
    image: object
    model: object = "bone"
    endpoints_are_joints: bool = False
    weight: float = 1.0
    enabled: bool = True


def too_short(start, end) -> np.ndarray:
    """(...) bool: lines from ``start`` to ``end`` (..., D) shorter than MIN_LINE_LENGTH (no direction)."""
    return np.linalg.norm(np.asarray(end, dtype=float) - np.asarray(start, dtype=float), axis=-1) < MIN_LINE_LENGTH


@dataclass(frozen=True)
class FeatureSet:
    """Features as arrays (M features, any frames); build with ``from_features`` / ``from_arrays``.

    frame: (M,) int; bone: (M,) bone index; is_line: (M,) bool; image: (M, 2, 2) pixels (a point
    in row 0, repeated in row 1); model: (M, 2, 3) bone-local rest coordinates (a point in row 0);
    endpoints_are_joints: (M,) bool, a line's endpoints are its joints; weight: (M,) >= 0; index: (M,) position of
    each feature in the input, so results map back to the caller's list.
    """

    frame: np.ndarray
    bone: np.ndarray
    is_line: np.ndarray
    image: np.ndarray
    model: np.ndarray
    endpoints_are_joints: np.ndarray
    weight: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def from_features(cls, skeleton: Skeleton, features) -> "FeatureSet":
        """A list of ``Feature`` -> FeatureSet of the enabled ones (``index``: their positions in
        the list); ValueError naming the feature and bone on bad input."""
        index = np.array([m for m, f in enumerate(features) if f.enabled], dtype=np.intp)
        features = [f for f in features if f.enabled]
        M = len(features)
        frame = np.zeros(M, dtype=np.int64)
        bone = np.zeros(M, dtype=np.intp)
        is_line = np.zeros(M, dtype=bool)
        image = np.zeros((M, 2, 2))
        model = np.zeros((M, 2, 3))
        joints = np.zeros(M, dtype=bool)
        weight = np.zeros(M)
        for m, f in enumerate(features):
            where = f"feature {int(index[m])} (frame {f.frame}, bone {f.bone!r})"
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
        return cls._checked(frame, bone, is_line, image, model, joints, weight, index)

    @classmethod
    def from_arrays(cls, skeleton: Skeleton, frame, bone, kind, image, model=None, endpoints_are_joints=False, weight=1.0,
                    index=None) -> "FeatureSet":
        """Bulk input. frame: (M,) int; bone: (M,) names or indices; kind: (M,) "line"/"point";
        image: (M, 2, 2) (points in row 0); model: None for "bone" everywhere, or (M, 2, 3) with
        NaN rows meaning "bone"; endpoints_are_joints, weight: scalars or (M,); index: (M,) the
        features' own numbers, which results and messages name (default 0..M-1)."""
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
        index = np.arange(M) if index is None else np.asarray(index, dtype=np.intp).reshape(M)
        return cls._checked(frames.astype(np.int64), bone_idx, is_line, image, model, joints.copy(), weight.copy(), index)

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
        for bad, what in ((is_line & too_short(image[:, 0], image[:, 1]), "image"), (is_line & too_short(model[:, 0], model[:, 1]), "model")):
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


def checked_features(skeleton: Skeleton, features) -> FeatureSet:
    """``features`` (a FeatureSet or a list of Feature) as a FeatureSet checked against the
    skeleton: ValueError names the first bad feature."""
    fs = features if isinstance(features, FeatureSet) else FeatureSet.from_features(skeleton, features)
    if fs.bone.size and (fs.bone.max() >= len(skeleton) or fs.bone.min() < 0):
        bad = fs.bone.max() if fs.bone.max() >= len(skeleton) else fs.bone.min()
        raise ValueError(f"features refer to bone {int(bad)}, the skeleton has bones 0..{len(skeleton) - 1}")
    if isinstance(features, FeatureSet):
        # Built or changed without from_arrays / from_features (``dataclasses.replace``): the
        # same checks, so that a NaN or a negative weight is named, not met as NaN further on.
        FeatureSet._checked(fs.frame, fs.bone, fs.is_line, fs.image, fs.model, fs.endpoints_are_joints, fs.weight, fs.index)
    return fs


def frame_features(skeleton: Skeleton, features, frame) -> tuple:
    """(FeatureSet, frame number) of the one frame to solve: ``checked_features``, narrowed to
    ``frame`` (None: the only frame they have; ValueError when they have several)."""
    fs = checked_features(skeleton, features)
    if frame is None:
        frames = fs.frames
        if len(frames) > 1:
            raise ValueError(f"features span frames {frames[0]}..{frames[-1]}: say which frame to solve")
        frame = int(frames[0]) if len(frames) else 0
    # The sequence hands over one frame's features already: then they are the frame's as they are.
    here = fs.frame == frame
    return (fs if here.all() else fs.select(here)), int(frame)


def bone_equations(skeleton: Skeleton, fs: FeatureSet) -> np.ndarray:
    """(N,) image equations per bone from its own features with weight > 0."""
    per = np.where(fs.is_line & fs.endpoints_are_joints, 4, 2) * (fs.weight > 0.0)
    return np.bincount(fs.bone, weights=per, minlength=len(skeleton))


def seen_bones(skeleton: Skeleton, fs: FeatureSet) -> np.ndarray:
    """(N,) bones some feature sees: they or a descendant carry a feature with weight > 0."""
    own = bone_equations(skeleton, fs) > 0
    return np.any(skeleton.ancestors & own[:, None], axis=0)


def _frame_number(where, frame) -> int:
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise ValueError(f"{where}: frame must be an integer, got {frame!r}")
    return int(frame)
