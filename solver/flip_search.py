"""The depth-flip search of one frame: which bones' mirror poses are worth trying, and trying them.

A limb seen along one line has two poses that fit its image, mirrored through the plane through
its head that faces the camera (``flips``: the geometry). ``flip_candidates`` are the bones whose
mirror lies far enough away to matter; ``mirrors`` scores each candidate's flip on the frame's
objective; ``best_branch`` re-fits the most promising flips and takes one that costs less:
continuity and limits decide.
"""
from __future__ import annotations

import numpy as np

from .features import bone_equations
from .flips import hinge_axes, mirror_angles, mirror_frames, seat_constants
from .geometry import Pose
from .objective import ImageRows
from .skeleton import SkeletonPose

__all__ = ["FLIP_REFINE_MARGIN", "camera_frames", "flip_candidates", "mirrors", "mirrors_at", "best_branch"]

# Depth flips per frame: rounds of (every bone's mirror, the most promising re-fitted briefly).
_FLIP_ROUNDS = 1
_FLIP_REFINED = 1
_FLIP_ITERATIONS = 5
# A raw mirror worse than this (objective units) is not worth re-fitting.
FLIP_REFINE_MARGIN = 2.0


def camera_frames(frame, problem, pose):
    """``pose``'s bone frames in camera axes, (W, H) of ``Skeleton.forward(pose, (R, t))``: those
    the problem's image rows computed for it (the same numbers), else new ones."""
    for rows in problem.rows:
        if isinstance(rows, ImageRows) and rows.view is frame.view:
            return rows._camera_points(pose)[:2]
    return frame.skeleton.forward(pose, (frame.view.R, frame.view.t))


def flip_candidates(frame, pose, frames=None):
    """Bones with features (in any view) whose mirror in the first view's camera is at least
    flip_min_angle_deg away: smaller flips move a
    bone's tail by less than a quarter of its length and are never reported ambiguous. frames:
    ``camera_frames`` of the pose, when known."""
    skeleton, view = frame.skeleton, frame.view
    angles = np.degrees(mirror_angles(skeleton, pose, Pose(view.R, view.t), frames))
    return np.flatnonzero((bone_equations(skeleton, frame.all_features) > 0) & (angles >= frame.settings.flip_min_angle_deg))


def mirrors(frame, problem, pose, focal, candidates, frames=None, reach=None, only=None, objective=None):
    """Each candidate bone's depth flip: (poses (C,), angles_deg (C,), objectives (C,)); frames:
    ``camera_frames`` of the pose and objective its ``problem.objective``, when known.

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
    second mirror almost never comes within the refine margin (docs/decisions/solver.md)."""
    skeleton, view, settings = frame.skeleton, frame.view, frame.settings
    if len(candidates) == 0:  # a zero-size batch of poses cannot go through the residual reshapes
        return SkeletonPose(np.zeros((0,) + pose.rotations.shape), np.zeros((0,) + pose.locations.shape)), np.zeros(0), np.zeros(0)
    C = len(candidates)
    flip = np.zeros((C, len(skeleton)), dtype=bool)
    flip[np.arange(C), candidates] = True
    camera_from_armature = Pose(view.R, view.t)
    # The mirrors' own bone frames stand in for the forward kinematics of the whole batch; both
    # kinds of mirror are built from the pose's one set of seat constants.
    seats = seat_constants(skeleton, pose, camera_from_armature, frames)
    poses, angles, mirrored = mirror_frames(skeleton, pose, camera_from_armature, flip, settings.limit_sigma_rad, seats=seats)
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
            reach = own + max(FLIP_REFINE_MARGIN, settings.ambiguity_margin)
        # The bones the second mirror may seat otherwise: the turned parent (of a flipped hinge,
        # or the flipped parent of hinges) and everything below it.
        b = candidates[hinged]
        reseated = skeleton.ancestors[:, np.where(hinge[b], skeleton.parents[b], b)].T
        saving = np.sum(problem.priors.bone_costs(poses.rotations, hinged) * reseated, axis=-1)
        hinged = hinged[costs[hinged] - saving < reach]
    if not len(hinged):
        return poses, angles, costs
    turned, _, turned_frames = mirror_frames(skeleton, pose, camera_from_armature, flip[hinged], settings.limit_sigma_rad,
                                             hinges=True, seats=seats)
    turned_objective = problem.objective(turned, focal, frames=turned_frames)
    better = turned_objective < costs[hinged]
    rotations = poses.rotations.copy()
    rotations[hinged[better]] = turned.rotations[better]
    costs[hinged[better]] = turned_objective[better]
    return SkeletonPose(rotations, poses.locations), angles, costs


def mirrors_at(frame, problem, pose, focal, candidates, objective):
    """``mirrors`` of ``candidates`` at ``pose`` (its ``objective`` on ``problem``), its bone frames
    read from the problem's image rows: what ``best_branch`` reports for a pose it switched to."""
    return mirrors(frame, problem, pose, focal, candidates, camera_frames(frame, problem, pose), objective=objective)


def best_branch(frame, problem, pose, focal, objective, choose=True, final_mirrors=True):
    """``pose`` (with its ``objective`` on ``problem``) or, when ``choose`` and a depth flip
    re-fitted briefly costs less, that flip: (pose, focal, objective, iterations spent,
    (candidates, ``mirrors`` at the pose returned)), the mirrors ready for ``report_frame``.
    Without ``final_mirrors`` a switched pose's mirrors are None: a caller that may discard the
    branch computes them only if it keeps it (``mirrors_at`` with the same candidates)."""
    iterations = 0
    frames = camera_frames(frame, problem, pose)
    candidates = flip_candidates(frame, pose, frames)
    alternatives = mirrors(frame, problem, pose, focal, candidates, frames, objective=objective)
    for round_ in range(_FLIP_ROUNDS if choose else 0):
        switched = False
        alt_poses, angles, alt_objective = alternatives
        # The raw mirror is not at its own optimum (the rest of the body adapted to this branch):
        # re-fit the most promising ones before comparing.
        for k in np.argsort(alt_objective)[:_FLIP_REFINED]:
            if not alt_objective[k] < objective + FLIP_REFINE_MARGIN:
                continue
            trial = problem.minimise(alt_poses[k], focal, _FLIP_ITERATIONS)
            iterations += trial[3]
            if trial[2] < objective:
                pose, focal, objective, _ = trial
                switched = True
                break
        if not switched:
            break
        if not final_mirrors and round_ + 1 == _FLIP_ROUNDS:
            alternatives = None
            break
        alternatives = mirrors_at(frame, problem, pose, focal, candidates, objective)
    return pose, focal, objective, iterations, (candidates, alternatives)
