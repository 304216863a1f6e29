"""The depth decisions of a solve, listed for the user to settle (issue 22's Depth Review).

Where a limb swings through the plane facing the camera its two depth branches meet (its mirror
angle, ``flips.mirror_angles``, falls to a minimum near zero): the solve chose one there and kept
it by continuity until the next such point. Each such stretch of a bone is a ``Decision``: its
branch point, the frame before the next one, the frame of the stretch where the two branches lie
furthest apart (``frame_clear``: where a hint is best placed and a person best sees the
difference), the branch taken there (the tail nearer or farther than the head), what the other
branch costs on that frame against the one taken, both re-fitted briefly (``other_cost``,
objective units; below zero the frame alone would rather have it) and a doubt from that (1 when the frame
cannot tell the branches apart, towards 0 as the other costs more, and as its raw mirror, before any
re-fit, asks more of the anatomy: rest pull and limits). The list is ordered by the
frames in doubt (``Decision.frames_in_doubt``: the doubt times the stretch's frames), what a wrong
branch there would cost. The first frame of a solve is a branch point for every bone: a cold start
decides every limb.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .blas import single_threaded
from .depth_hints import BRANCH_ANGLE_DEG, PROMINENCE_DEG, DepthHint, HintRows, branch_starts
from .features import FeatureSet, bone_equations
from .flip_search import mirrors
from .flips import mirror_angles
from .frame import Frame, frame_problem
from .objective import Problem
from .sequence import frame_views, views
from .settings import SolveSettings
from .skeleton import Skeleton, SkeletonPose

__all__ = ["Decision", "depth_decisions", "listed", "BRANCH_ANGLE_DEG", "DOUBT_SCALE", "ANATOMY_SCALE"]

# The other branch's extra cost (objective units) at which the doubt falls to 1/e.
DOUBT_SCALE = 3.0
# The other branch's raw mirror's extra rest pull and limits (objective units) at which the doubt
# falls by a further 1/e (docs/decisions/solver.md).
ANATOMY_SCALE = 1.0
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

    @property
    def frames_in_doubt(self) -> float:
        """The doubt times the stretch's frames: the list's order (docs/decisions/solver.md)."""
        return self.doubt * (self.frame_end - self.frame + 1)

    def as_dict(self) -> dict:
        return {"bone": self.bone, "frame": self.frame, "frame_end": self.frame_end, "frame_clear": self.frame_clear,
                "taken": self.taken, "other_cost": self.other_cost, "doubt": self.doubt}


@single_threaded
def depth_decisions(skeleton: Skeleton, camera, camera_from_armature, features, frames, poses, *, bones=None,
                    settings: SolveSettings | None = None, focal=None) -> list:
    """The decisions of a solve, in the list's order (``listed``: most frames in doubt first).

    frames: (F,) the solved frame numbers, consecutive runs of them; poses: their solved poses
    (a list of SkeletonPose, or one stacked (F, N) SkeletonPose); camera, camera_from_armature,
    features: as ``solve_sequence`` takes them (one view, or lists with one entry per view; each
    camera and transform one value or a per-frame mapping for a camera or armature that moves):
    each frame's mirrors are its lead view's (``frame``), its costs sum every view that sees it,
    so with several views a mirror mostly costs far more and the doubt falls; bones: the limb
    bones to review (names or indices; default every bone with features of at least a tenth of
    the longest bone's length); focal: (F,) the focal lengths solved (default each frame's lead
    camera's). A stretch breaks at a gap in the frame numbers too.
    """
    settings = SolveSettings() if settings is None else settings
    frames = np.asarray(frames, dtype=np.int64)
    if isinstance(poses, SkeletonPose):
        poses = [SkeletonPose(poses.rotations[i], poses.locations[i]) for i in range(len(frames))]
    if len(poses) != len(frames):
        raise ValueError(f"depth_decisions needs one pose per frame, got {len(poses)} poses for {len(frames)} frames")
    views_at, _ = frame_views(skeleton, settings, camera, camera_from_armature, features, frames)
    leads = [views_at(int(k), True)[0] for k in frames]
    focal = np.array([v.camera.focal_px for v in leads]) if focal is None else np.asarray(focal, dtype=float)
    if bones is None:
        _, _, every = views(camera, camera_from_armature, features)
        seen = sum(bone_equations(skeleton, f if isinstance(f, FeatureSet) else FeatureSet.from_features(skeleton, f))
                   for f in every) > 0
        bones = np.flatnonzero(seen & (skeleton.lengths >= 0.1 * skeleton.lengths.max()) & (skeleton.parents >= 0))
    else:
        bones = np.array([skeleton.bone_index(b) for b in bones], dtype=np.intp)
    if not len(frames) or not len(bones):
        return []
    # Each pose's bone frames in its lead camera's axes, once: the mirror angles and the tails' depths come from them.
    cams = [skeleton.forward(p, (v.R, v.t)) for p, v in zip(poses, leads)]
    angles = np.stack([mirror_angles(skeleton, p, v.camera_from_armature, c)[bones] for p, v, c in zip(poses, leads, cams)])  # (F, B)
    depths = np.stack([W[bones, 2, 1] * skeleton.lengths[bones] for W, _ in cams])  # (F, B): tail z - head z
    runs = np.split(np.arange(len(frames)), np.flatnonzero(np.diff(frames) != 1) + 1)
    limit = np.radians(BRANCH_ANGLE_DEG)
    frames_at = {}  # frame number -> (Frame, its problem, the taken pose's brief re-fit cost, its rest pull and limits)
    decisions = []
    for run in runs:
        for column, b in enumerate(bones):
            starts = branch_starts(angles[run, column], limit, np.radians(PROMINENCE_DEG)) + [len(run)]
            for a, z in zip(starts[:-1], starts[1:]):
                stretch = run[a:z]
                clear = int(stretch[np.argmax(angles[stretch, column])])
                k = int(frames[clear])
                pose = poses[clear]
                if k not in frames_at:
                    frame = Frame(skeleton, settings, "articulated", views_at(k, True), k)
                    frames_at[k] = [frame, frame_problem(frame, pose), None, None]
                entry = frames_at[k]
                frame, problem = entry[0], entry[1]
                if np.any(frame.all_features.weight > 0.0):
                    mirrored = mirrors(frame, problem, pose, focal[clear], np.array([b]), reach=np.inf)[0]
                    other = SkeletonPose(mirrored.rotations[0], mirrored.locations[0])
                    if entry[2] is None:  # the taken pose's re-fit and anatomy are the same for every bone of the frame
                        entry[2] = problem.minimise(pose, focal[clear], _REFIT_ITERATIONS)[2]
                        entry[3] = float(problem.priors.cost(pose, focal[clear]))
                    # What the other branch asks of the joints as mirrored, before any re-fit moves
                    # the rest of the body to suit it.
                    anatomy = float(problem.priors.cost(other, focal[clear])) - entry[3]
                    # Seen by several views, the other branch is re-fitted held on its side (a hint's
                    # row): the other views see the depth, and a free re-fit slides back onto the
                    # branch taken (then both cost the same and every decision looked doubtful).
                    held = problem if len(frame.views) == 1 else Problem(
                        skeleton, frame.view, problem.rows + [HintRows(skeleton, frame.view, [
                            DepthHint(k, int(b), bool(depths[clear, column] >= 0.0))])], problem.priors, settings)
                    # Both re-fitted alike: the smoothed pose is not at its frame's own minimum.
                    extra = float(held.minimise(other, focal[clear], _REFIT_ITERATIONS)[2] - entry[2])
                else:
                    extra = anatomy = 0.0
                decisions.append(Decision(skeleton.names[b], int(frames[stretch[0]]), int(frames[stretch[-1]]), k,
                                          "nearer" if depths[clear, column] < 0.0 else "farther", extra,
                                          float(np.exp(-max(extra, 0.0) / DOUBT_SCALE - max(anatomy, 0.0) / ANATOMY_SCALE))))
    return listed(decisions)


def listed(decisions) -> list:
    """``decisions`` in the list's order: most frames in doubt first, then the most doubtful."""
    return sorted(decisions, key=lambda d: (-d.frames_in_doubt, -d.doubt, d.other_cost, d.frame, d.bone))
