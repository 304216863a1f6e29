"""The depth decisions of a solve, listed for the user to settle (issue 22's Depth Review).

Where a limb swings through the plane facing the camera its two depth branches meet (its mirror
angle, ``flips.mirror_angles``, falls to a minimum near zero): the solve chose one there and kept
it by continuity until the next such point. Each such stretch of a bone is a ``Decision``: its
branch point, the frame before the next one, the frame of the stretch where the two branches lie
furthest apart (``frame_clear``: where a hint is best placed and a person best sees the
difference), the branch taken there (the tail nearer or farther than the head), what the other
branch costs on that frame against the one taken, both re-fitted briefly (``other_cost``,
objective units; below zero the frame alone would rather have it) and a doubt from that (1 when the frame
cannot tell the branches apart, towards 0 as the other costs more), scaled down where the two
branches lie close in depth (a bone near the plane facing the camera: little to see, little lost). The first frame of a solve
is a branch point for every bone: a cold start decides every limb.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .depth_hints import BRANCH_ANGLE_DEG, PROMINENCE_DEG, branch_starts
from .features import FeatureSet, bone_equations
from .flip_search import mirrors
from .flips import mirror_angles
from .frame import Frame, View, frame_problem
from .settings import SolveSettings
from .skeleton import Skeleton, SkeletonPose

__all__ = ["Decision", "depth_decisions", "BRANCH_ANGLE_DEG", "DOUBT_SCALE"]

# The other branch's extra cost (objective units) at which the doubt falls to 1/e.
DOUBT_SCALE = 3.0
# Branches whose tails lie this share of the bone's length apart in depth or more count in full.
APART_SHARE = 0.5
# Iterations of the other branch's brief re-fit on frame_clear.
_REFIT_ITERATIONS = 5


@dataclass(frozen=True)
class Decision:
    bone: str
    frame: int
    frame_end: int
    frame_clear: int
    taken: str  # "nearer" | "farther": the bone's tail against its head on frame_clear
    other_cost: float
    doubt: float

    def as_dict(self) -> dict:
        return {"bone": self.bone, "frame": self.frame, "frame_end": self.frame_end, "frame_clear": self.frame_clear,
                "taken": self.taken, "other_cost": self.other_cost, "doubt": self.doubt}


def depth_decisions(skeleton: Skeleton, camera, camera_from_armature, features, frames, poses, *, bones=None,
                    settings: SolveSettings | None = None, focal=None) -> list:
    """The decisions of a solve, most doubtful first.

    frames: (F,) the solved frame numbers, consecutive runs of them; poses: their solved poses
    (a list of SkeletonPose, or one stacked (F, N) SkeletonPose); features: the FeatureSet (or
    Features) solved; camera, camera_from_armature: one Camera and Pose (the first view);
    bones: the limb bones to review (names or indices; default every bone with features of at
    least a tenth of the longest bone's length); focal: (F,) the focal lengths solved (default the
    camera's). A stretch breaks at a gap in the frame numbers too.
    """
    settings = SolveSettings() if settings is None else settings
    fs = features if isinstance(features, FeatureSet) else FeatureSet.from_features(skeleton, features)
    frames = np.asarray(frames, dtype=np.int64)
    if isinstance(poses, SkeletonPose):
        poses = [SkeletonPose(poses.rotations[i], poses.locations[i]) for i in range(len(frames))]
    if len(poses) != len(frames):
        raise ValueError(f"depth_decisions needs one pose per frame, got {len(poses)} poses for {len(frames)} frames")
    focal = np.full(len(frames), camera.focal_px) if focal is None else np.asarray(focal, dtype=float)
    view = View.of(camera, camera_from_armature, False)
    if bones is None:
        seen = bone_equations(skeleton, fs) > 0
        bones = np.flatnonzero(seen & (skeleton.lengths >= 0.1 * skeleton.lengths.max()) & (skeleton.parents >= 0))
    else:
        bones = np.array([skeleton.bone_index(b) for b in bones], dtype=np.intp)
    if not len(frames) or not len(bones):
        return []
    # Each pose's bone frames in camera axes, once: the mirror angles and the tails' depths come from them.
    cams = [skeleton.forward(p, (view.R, view.t)) for p in poses]
    angles = np.stack([mirror_angles(skeleton, p, camera_from_armature, c)[bones] for p, c in zip(poses, cams)])  # (F, B)
    depths = np.stack([W[bones, 2, 1] * skeleton.lengths[bones] for W, _ in cams])  # (F, B): tail z - head z
    runs = np.split(np.arange(len(frames)), np.flatnonzero(np.diff(frames) != 1) + 1)
    limit = np.radians(BRANCH_ANGLE_DEG)
    frames_at = {}
    decisions = []
    for run in runs:
        for column, b in enumerate(bones):
            starts = branch_starts(angles[run, column], limit, np.radians(PROMINENCE_DEG)) + [len(run)]
            for a, z in zip(starts[:-1], starts[1:]):
                stretch = run[a:z]
                clear = int(stretch[np.argmax(angles[stretch, column])])
                k = int(frames[clear])
                if k not in frames_at:
                    frames_at[k] = Frame(skeleton, settings, "articulated", (view.with_features(fs.select(fs.frame == k)),), k)
                frame = frames_at[k]
                pose = poses[clear]
                problem = frame_problem(frame, pose)
                if np.any(frame.features.weight > 0.0):
                    mirrored = mirrors(frame, problem, pose, focal[clear], np.array([b]), reach=np.inf)[0]
                    other = SkeletonPose(mirrored.rotations[0], mirrored.locations[0])
                    # Both re-fitted alike: the smoothed pose is not at its frame's own minimum.
                    extra = float(problem.minimise(other, focal[clear], _REFIT_ITERATIONS)[2]
                                  - problem.minimise(pose, focal[clear], _REFIT_ITERATIONS)[2])
                else:
                    extra = 0.0
                # Worth asking: the frame cannot tell the branches apart, and they lie apart in depth.
                apart = min(1.0, abs(depths[clear, column]) / (APART_SHARE * skeleton.lengths[b]))
                decisions.append(Decision(skeleton.names[b], int(frames[stretch[0]]), int(frames[stretch[-1]]), k,
                                          "nearer" if depths[clear, column] < 0.0 else "farther", extra,
                                          float(np.exp(-max(extra, 0.0) / DOUBT_SCALE) * apart)))
    decisions.sort(key=lambda d: (-d.doubt, d.other_cost, d.frame, d.bone))
    return decisions
