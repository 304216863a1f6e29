"""Depth hints: the user's word on which end of a bone is nearer the camera, kept by every solve.

One view cannot tell a limb's depth where it swings through the plane facing the camera: both
branches fit the image (``flips``). A ``DepthHint`` settles one bone on one frame: its tail nearer
the camera than its head, or farther. A sequence is solved as without hints; then each hint the
result breaks has its bone's stretch (from the branch point before the hint to the next, where
the bone's mirror angle dips: ``branch_starts``, the stretches ``depth_review`` lists) re-solved
from that bone's mirror (``settled``), and the smoothing pass holds every hint as a one-sided
row on the bone's depth along the optical axis (``HintRows``: zero while it holds with
``HINT_MARGIN`` of the bone's length to spare, then ``HINT_SIGMA_M`` per metre, so no prior
overrides it). A hint the solve already keeps changes nothing. A single frame solved with hints
(``strategy.solve_frame(hints=...)``) holds them as rows too, starting a warm frame whose start
breaks one from that bone's mirror (``hinted_start``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .flips import mirror_angles, mirror_poses
from .geometry import Pose
from .skeleton import Skeleton, SkeletonPose

__all__ = ["BRANCH_ANGLE_DEG", "PROMINENCE_DEG", "HINT_SIGMA_M", "HINT_MARGIN", "DepthHint", "checked_hints", "branch_starts",
           "hint_depths", "HintRows", "broken", "hinted_start", "settled"]

# A local minimum of a bone's mirror angle under this is a branch point (degrees).
BRANCH_ANGLE_DEG = 25.0
# A branch point's dip: the mirror angle rises this far (degrees) on both sides of it.
PROMINENCE_DEG = 15.0
# How strongly a broken hint is held (metres of depth per unit of objective weight).
HINT_SIGMA_M = 0.002
# A hint holds when the tail's depth differs from the head's by this share of the bone's length.
HINT_MARGIN = 0.01


@dataclass(frozen=True)
class DepthHint:
    """frame: the frame number; bone: its name or index; tail_nearer: True when the bone's tail is
    nearer the camera than its head on that frame (the feature file's ``"tail": "nearer"``)."""

    frame: int
    bone: object
    tail_nearer: bool


def checked_hints(skeleton: Skeleton, hints, frame=None) -> tuple:
    """``hints`` (DepthHints) checked (ValueError naming a bad one), those of ``frame`` when given."""
    out = []
    for h in hints:
        if not isinstance(h, DepthHint):
            raise ValueError(f"depth hints must be DepthHint, got {type(h).__name__}")
        skeleton.bone_index(h.bone)  # ValueError naming an unknown bone
        if not isinstance(h.tail_nearer, (bool, np.bool_)):
            raise ValueError(f"DepthHint tail_nearer must be True or False, got {h.tail_nearer!r}")
        if frame is None or int(h.frame) == int(frame):
            out.append(h)
    return tuple(out)


def branch_starts(angles, limit_rad, prominence_rad):
    """Indices where a stretch starts: 0, and each local minimum of ``angles`` (F,) under the limit
    that the angle rises at least ``prominence_rad`` above on both sides (up to the stretch's ends
    or a lower minimum): a shallow dip in noise is no branch point."""
    F = len(angles)
    starts = [0]
    for k in range(1, F):
        a = angles[k]
        if not (a < limit_rad and a <= angles[k - 1] and (k + 1 == F or a < angles[k + 1])):
            continue
        risen = []
        for side in (range(k - 1, -1, -1), range(k + 1, F)):
            top = a
            for j in side:
                if angles[j] < a:
                    break
                top = max(top, angles[j])
            risen.append(top - a)
        if min(risen) >= prominence_rad or (k + 1 == F and risen[0] >= prominence_rad):
            starts.append(k)
    return starts


def _bones(skeleton, hints):
    return np.array([skeleton.bone_index(h.bone) for h in hints], dtype=np.intp)


def hint_depths(skeleton: Skeleton, pose: SkeletonPose, R, t, bones) -> np.ndarray:
    """(..., K) the depth (camera z) of each bone's tail minus its head's, for any pose (batched)."""
    W, H = skeleton.forward(pose, (R, t))
    ends = skeleton.bone_points(W, H, np.concatenate([bones, bones]),
                                np.concatenate([np.zeros((len(bones), 3)), np.stack([np.zeros(len(bones)), skeleton.lengths[bones],
                                                                                    np.zeros(len(bones))], axis=-1)]))
    K = len(bones)
    return ends[..., K:, 2] - ends[..., :K, 2]


class HintRows:
    """One row per hint of a frame: how far (metres) the bone's tail lies on the wrong side of its
    head in depth, counting the margin; zero while the hint holds."""

    robust = False

    def __init__(self, skeleton: Skeleton, view, hints):
        self.skeleton = skeleton
        self.view = view
        self.bones = _bones(skeleton, hints)
        # Wanted: sign * (z_tail - z_head) >= margin, sign -1 for a tail nearer the camera.
        self.sign = np.array([-1.0 if h.tail_nearer else 1.0 for h in hints])
        self.margin = HINT_MARGIN * skeleton.lengths[self.bones]
        self.weights = np.full(len(hints), HINT_SIGMA_M**-2)
        self.n_rows = len(hints)
        tails = np.stack([np.zeros(len(self.bones)), skeleton.lengths[self.bones], np.zeros(len(self.bones))], axis=-1)
        self._bone_of_point = np.concatenate([self.bones, self.bones])
        self._local = np.concatenate([np.zeros((len(self.bones), 3)), tails])

    def detached(self):
        """These rows keep no caches (``Problem.detached``)."""
        return self

    def _shortfall(self, d):
        return np.minimum(self.sign * d - self.margin, 0.0)

    def residuals(self, pose, focal, frames=None):
        d = hint_depths(self.skeleton, pose, self.view.R, self.view.t, self.bones)
        r = self._shortfall(d)
        return r, np.ones(r.shape[:-1], dtype=bool)

    def linearise(self, pose, focal):
        sk = self.skeleton
        W, H = sk.forward(pose, (self.view.R, self.view.t))
        X = sk.bone_points(W, H, self._bone_of_point, self._local)
        J = sk.point_jacobian(W, H, self._bone_of_point, X, frame=self.view.R)[:, 2]  # (2K, P): d depth
        K = len(self.bones)
        d = X[K:, 2] - X[:K, 2]
        r = self._shortfall(d)
        Jr = np.where((r < 0.0)[:, None], self.sign[:, None] * (J[K:] - J[:K]), 0.0)
        if self.view.solve_focal:
            Jr = np.concatenate([Jr, np.zeros((K, 1))], axis=-1)
        return r, Jr


def broken(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, hints) -> np.ndarray:
    """(K,) bool: which hints ``pose`` breaks (its bone's tail on the other side of its head in depth)."""
    if not hints:
        return np.zeros(0, dtype=bool)
    bones = _bones(skeleton, hints)
    d = hint_depths(skeleton, pose, camera_from_armature.R, camera_from_armature.t, bones)
    wanted = np.array([-1.0 if h.tail_nearer else 1.0 for h in hints])
    return wanted * d < 0.0


def hinted_start(skeleton: Skeleton, pose: SkeletonPose, camera_from_armature: Pose, hints, limit_sigma_rad: float) -> SkeletonPose:
    """``pose`` with every bone whose hint it breaks put on its mirror (the image of every joint
    kept, a hinge's parent turned so the hinge still bends in its plane): where a hinted frame's
    iteration starts, so it need not cross the branch point itself."""
    off = broken(skeleton, pose, camera_from_armature, hints)
    if not off.any():
        return pose
    flips = np.zeros((1, len(skeleton)), dtype=bool)
    flips[0, _bones(skeleton, [h for h, b in zip(hints, off) if b])] = True
    mirrored = mirror_poses(skeleton, pose, camera_from_armature, flips, limit_sigma_rad, hinges=True)[0]
    return SkeletonPose(mirrored.rotations[0], mirrored.locations[0])


def settled(skeleton: Skeleton, frames, results, hinted, resolve, camera_from_armature):
    """The pass's ``results`` (one per frame number in ``frames``, increasing) with every hint it
    breaks settled: the hinted bone's stretch (its consecutive solved frames between the branch
    points around the hint, ``branch_starts`` as the review lists them) put on the hinted branch,
    each frame of it re-solved from that bone's mirror of its pose (``resolve(k, hints, pose) ->
    FrameResult``, hints: those on frame k). A hint the pass keeps changes nothing. hinted:
    {frame: hints}; camera_from_armature(k): the Pose of frame k. Returns the new list and how many
    frames were re-solved."""
    index = {int(k): i for i, k in enumerate(frames)}
    # Which hints the pass broke, judged before any frame is re-solved: re-solving a frame for one
    # hint holds every hint on that frame, and a hint kept so on its own frame alone still needs its
    # stretch carried onto its branch.
    was_broken = {(int(h), n): bool(results[index[int(h)]].solved and broken(
        skeleton, results[index[int(h)]].pose, camera_from_armature(int(h)), [hint]).any())
        for h in hinted if int(h) in index for n, hint in enumerate(hinted[h])}
    results = list(results)
    changed = 0
    limit, prominence = np.radians(BRANCH_ANGLE_DEG), np.radians(PROMINENCE_DEG)
    for h in sorted(hinted):
        i = index.get(int(h))
        if i is None or not results[i].solved:
            continue
        for n, hint in enumerate(hinted[h]):
            if not (was_broken[(int(h), n)] or broken(skeleton, results[i].pose, camera_from_armature(int(h)), [hint]).any()):
                continue
            b = skeleton.bone_index(hint.bone)
            lo, hi = i, i
            while lo > 0 and int(frames[lo - 1]) == int(frames[lo]) - 1 and results[lo - 1].solved:
                lo -= 1
            while hi + 1 < len(frames) and int(frames[hi + 1]) == int(frames[hi]) + 1 and results[hi + 1].solved:
                hi += 1
            angles = np.array([mirror_angles(skeleton, results[j].pose, camera_from_armature(int(frames[j])))[b]
                               for j in range(lo, hi + 1)])
            starts = branch_starts(angles, limit, prominence) + [hi - lo + 1]
            first = lo + max(s for s in starts if s <= i - lo)
            last = lo + min(s for s in starts if s > i - lo) - 1
            for j in range(first, last + 1):
                k = int(frames[j])
                here = DepthHint(k, b, hint.tail_nearer)
                start = hinted_start(skeleton, results[j].pose, camera_from_armature(k), [here], limit_sigma_rad=0.02)
                if start is results[j].pose:
                    continue  # this frame is on the hinted branch already
                trial = resolve(k, hinted.get(k, ()), start)
                if trial.solved:
                    results[j] = trial
                    changed += 1
    return results, changed
