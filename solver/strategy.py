"""How one frame is solved: starts, lost track and its recovery, the per-bone mode's order, and
the depth flips; ``solve_frame`` and the add-on's ``flip_bone``.

The solver works in *armature space* (the armature object's own space, ``bone.matrix_local``'s)
seen through a camera in the OpenCV convention (x right, y down, z forward; image pixels from the
top-left corner). The add-on folds the armature object's world matrix, the Blender camera's world
matrix and ``R_cv_from_blender_camera = diag(1, -1, -1)`` into one known extrinsic::

    camera_from_armature = Pose(R, t):   X_cam = R @ X_armature + t
    R, t from  diag(1, -1, -1, 1) @ camera.matrix_world^-1 @ armature.matrix_world

and solves the root bone's transform and every bone's local rotation in pose-bone space, so a
result keys directly: ``pose_bone.rotation_quaternion = result.quaternions[i]`` (w, x, y, z) for
every bone and ``pose_bone.location = result.locations[i]`` for the root(s) (``skeleton``: the
forward kinematics).

A pure line is matched line to line (paper 2.1: distances of the image endpoints from the
projected model line, so any visible stretch of the limb will do); a line whose endpoints are the
joints adds point terms (its two endpoints matched as points, which contains the line-to-line
distance as the across-line component).

Modes. ``"articulated"`` (default; Lowe 1991): one least-squares problem over the root's location
and rotation, 3 rotation parameters per bone (and the focal length when asked) with every feature;
stabilisation rows pull each bone towards a prior pose (the previous frame extrapolated by its
velocity, see ``sequence``; the rest pose when there is none), every non-root bone weakly towards
its rest pose (so a bone's twist, which a line along it cannot see, stays put), and soft joint
limits. When the image stops fitting (rms above ``recover_factor`` sigmas: the prior has dragged
the body off, mostly in depth) the frame is re-solved without the temporal rows. Then the depth
flips (``flip_search``): continuity and limits decide. ``"per_bone"`` (the paper, 2.2):
``per_bone``, seeded by an articulated solve when the frame starts cold.

Results never hold NaN: a frame that cannot be solved keeps its prior (or start) pose, with status
"failed" and a message; a bone no feature sees is "prior".
"""
from __future__ import annotations

import numpy as np

from .blas import single_threaded
from .depth_hints import HintRows, broken, hinted_start
from .features import seen_bones
from .flip_search import _FLIP_ITERATIONS, best_branch, mirrors, mirrors_at
from .flips import mirror_poses
from .frame import Frame, frame_problem, frame_rows
from .geometry import Camera, Pose, rotation_from_vector
from .objective import BodyRows, ImageRows, Problem
from .per_bone import per_bone_problem
from .result import FrameResult, image_rms, report_frame, unsolved
from .settings import SIGMA_RANGE, SolveSettings
from .skeleton import SkeletonPose, Skeleton
from .validation import as_finite_array

__all__ = ["solve_frame", "flip_bone", "solve", "solve_from"]

# Headings tried when a frame has no prior pose (Lowe's iteration converges from within ~90 deg).
_START_HEADINGS_DEG = (0.0, 90.0, 180.0, 270.0)
# A cold frame also tries the headings between, each taken only where it fits this much better
# (objective units): seen side-on the branches they reach differ by less, and noise picks among
# them (docs/decisions/solver.md, "Cold starts between the headings").
_MORE_HEADINGS_DEG = (45.0, 135.0, 225.0, 315.0)
_MORE_HEADINGS_GAIN = 3.0
# Each is fitted this many iterations first, and in full only when it leads (a cold frame in
# about 85 ms, not 140).
_MORE_HEADINGS_ITERATIONS = 10
# A re-solve after lost track must fit this much better (rms ratio) to replace the tracked pose.
_RECOVERY_GAIN = 0.7
# A depth flip that the image and anatomy alone (no temporal rows) prefer by more than this
# (objective units) is taken against continuity: the prior had carried a limb onto a wrong branch.
_FREE_FLIP_GAIN = 5.0


def _placed(frame, pose: SkeletonPose) -> SkeletonPose:
    """``pose`` with its roots translated so the features' model points cover their image points.

    Weak perspective: the depth makes the spread of the projected model points match the spread
    of the image points, and the centroids line up.
    """
    skeleton, view, fs = frame.skeleton, frame.view, frame.features
    use = fs.weight > 0.0
    rows = ImageRows(skeleton, view, fs.select(use), 1.0)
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


def _heading_starts(frame, base: SkeletonPose, headings=_START_HEADINGS_DEG):
    """Cold starts: the base pose turned about the image's vertical axis and placed on the features."""
    skeleton = frame.skeleton
    up = frame.view.R.T @ np.array([0.0, -1.0, 0.0])
    starts = []
    for heading in headings:
        turn = rotation_from_vector(up * np.radians(heading))
        R = base.rotations.copy()
        C = skeleton.offset_rotations[skeleton.roots]
        R[skeleton.roots] = np.swapaxes(C, -1, -2) @ turn @ C @ R[skeleton.roots]
        starts.append(_placed(frame, SkeletonPose(R, base.locations)))
    return starts


def _solve(frame, priors, start, choose_flips, free_flips=False):
    """The frame solved against ``priors`` from ``start`` (None: the prior, or cold starts), its
    depth flips chosen when ``choose_flips``."""
    skeleton, view, settings, mode, number = frame.skeleton, frame.view, frame.settings, frame.mode, frame.number
    base = start if start is not None else priors.target if priors.target is not None else skeleton.rest_pose()
    seen = frame.all_features
    if not np.any(seen.weight > 0.0):
        return unsolved(frame, base, "no_features", f"frame {number} has no features with weight > 0: the pose is held")
    focal = view.camera.focal_px
    cold = start is None and priors.target is None
    problem = Problem(skeleton, view, frame_rows(frame), priors, settings)
    method = np.where(seen_bones(skeleton, seen), "articulated", "prior").astype(object)
    best = (base, focal, np.inf, 0)
    iterations = 0
    recovered = False
    # A per-bone solve from a prior that puts the body behind the camera starts from an
    # articulated recovery, as a cold one starts from an articulated solve.
    behind = mode == "per_bone" and not cold and not np.isfinite(problem.objective(base, focal))
    if mode == "articulated" or cold or behind:
        # A cold per-bone solve takes its rigid fits' initial poses from an articulated solve.
        # Cold, the headings are searched without the hints (the rest pose, turned, breaks them
        # at random and their rows then steered the search elsewhere: 39 -> 83 mm on a frame the
        # hint already held on), then the best is put on the hinted branches and fitted with them.
        # Solid limbs too: the headings' fits from rest pass limbs through each other on the way,
        # and held apart there they stopped in another basin (side view, frame 1: 23 -> 166 mm).
        solid = any(isinstance(r, BodyRows) for r in problem.rows)
        search = Problem(skeleton, view, [r for r in problem.rows if not isinstance(r, (HintRows, BodyRows))], priors, settings) \
            if cold and (frame.hints or solid) else problem
        starts = [(s, 0.0) for s in (_heading_starts(frame, base) if cold else [base])]
        if cold:
            starts += [(s, _MORE_HEADINGS_GAIN) for s in _heading_starts(frame, base, _MORE_HEADINGS_DEG)]
        for s, gain in starts:
            if frame.hints and not cold:
                s = hinted_start(skeleton, s, view.camera_from_armature, frame.hints, settings.limit_sigma_rad)
            trial = search.minimise(s, focal, _MORE_HEADINGS_ITERATIONS if gain else None)
            iterations += trial[3]
            if trial[2] < best[2] - gain:
                if gain:  # fitted briefly: in full now that it leads
                    trial = search.minimise(trial[0], trial[1])
                    iterations += trial[3]
                best = trial
        if search is not problem and np.isfinite(best[2]):
            if frame.hints and broken(skeleton, best[0], view.camera_from_armature, frame.hints).any():
                best = problem.minimise(hinted_start(skeleton, best[0], view.camera_from_armature, frame.hints,
                                                     settings.limit_sigma_rad), best[1])
                iterations += best[3]
            elif solid:
                best = problem.minimise(best[0], best[1])
                iterations += best[3]
            else:
                best = (best[0], best[1], float(problem.objective(best[0], best[1])), best[3])
        if priors.target is not None:
            # A prior that puts part of the body behind the camera (a pose or extrapolation far
            # off, a camera moved) cannot even be scored: recovered like a lost frame, from the
            # features, rather than failed (in a sequence every later frame would be predicted
            # from the same prior and fail too).
            warm = problem
            problem, best, extra = _recovered(frame, problem, best)
            iterations += extra
            recovered = problem is not warm
    if mode == "per_bone":
        seed = best[0] if np.isfinite(best[2]) else base
        # Recovered: the prior it could not use is left out of the per-bone fit too.
        held = frame.priors() if recovered else priors
        problem, rigid = per_bone_problem(frame, held, seed)
        best = problem.minimise(seed, focal)
        iterations += best[3]
        method[rigid] = "rigid"
    pose, focal, objective, _ = best
    if not np.isfinite(objective):
        return unsolved(frame, base, "failed", f"frame {number}: every start puts part of the body behind the camera; give a start pose in front of it")

    pose, focal, objective, flipped, mirrors = best_branch(frame, problem, pose, focal, objective, choose_flips)
    jumped = False
    if free_flips and choose_flips and priors.target is not None and not recovered:
        # The flips judged without the temporal rows: continuity keeps a wrong branch once taken
        # (the CMU walk's side view held a shin on its mirror for 100 frames at 6 times the cost).
        # The pose is first relaxed as far as a flip is re-fitted, so that the flip is not credited
        # with what letting go of the temporal rows gains by itself.
        free = _without_prior(frame, problem)
        relaxed = free.minimise(pose, focal, _FLIP_ITERATIONS)
        # Its mirrors at a re-fitted flip are built only if the flip is taken (most are not).
        alternative = best_branch(frame, free, relaxed[0], relaxed[1], relaxed[2], final_mirrors=False)
        flipped += relaxed[3] + alternative[3]
        if alternative[2] < relaxed[2] - _FREE_FLIP_GAIN:
            pose, focal, objective, _, (candidates, alternatives) = alternative
            if alternatives is None:
                alternatives = mirrors_at(frame, free, pose, focal, candidates, objective)
            mirrors = (candidates, alternatives)
            problem, jumped = free, True
    return report_frame(frame, problem, pose, focal, iterations + flipped, method, mirrors=mirrors, objective=objective,
                        recovered=recovered, jumped=jumped)


def _without_prior(frame, problem):
    """``problem``'s rows held only by the rest pull and the limits: no temporal rows."""
    return Problem(frame.skeleton, frame.view, problem.rows, frame.priors(), frame.settings)


def _recovered(frame, problem, best):
    """Lost track: when the image no longer fits (rms above recover_factor noise sigmas) the prior
    has pulled the pose off (typically the whole body drifting in depth, which the image barely
    sees). Re-solve without the temporal rows from the pose re-placed on the features, and keep it
    if it fits again (rms within recover_factor sigmas) and clearly better; else also from the cold
    starts, and keep the best of all if it fits clearly better. A ``best`` behind the camera (its
    objective inf: the prior put the body there) counts as lost, with an rms of inf. (The cold
    starts are not screened after a few iterations: their order then is not their order at
    convergence.) Returns (problem, best, iterations)."""
    skeleton, settings = frame.skeleton, frame.settings
    rows = problem.rows[: len(frame.views)]  # every view's image rows (``frame_rows``)
    rms = image_rms(rows, best[0], best[1])  # inf when best is behind the camera
    limit = settings.recover_factor * settings.feature_sigma_px
    if not rms > limit:
        return problem, best, 0
    free = _without_prior(frame, problem)
    trials = [free.minimise(_placed(frame, best[0]), best[1])]
    iterations = trials[0][3]
    placed_rms = image_rms(rows, trials[0][0], trials[0][1])
    if not (placed_rms <= limit and placed_rms < _RECOVERY_GAIN * rms):
        cold = [free.minimise(start, best[1]) for start in _heading_starts(frame, skeleton.rest_pose())]
        trials += cold
        iterations += sum(t[3] for t in cold)
    trial_rms = [image_rms(rows, t[0], t[1]) for t in trials]
    k = int(np.argmin(trial_rms))
    if trial_rms[k] < _RECOVERY_GAIN * rms:
        return free, trials[k], iterations
    return problem, best, iterations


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
    hints=(),
) -> FrameResult:
    """Solve one frame.

    features: a FeatureSet or a list of Feature (``frame`` picks one frame when they span more);
    several views: camera, camera_from_armature and features lists, one entry per view, each camera
    or transform one value or a per-frame mapping (``Frame.of``, as ``sequence.solve_sequence``).
    prior: the pose to stabilise towards (the previous frame extrapolated by its velocity, as
    ``sequence`` does), or None: then the rest pose anchors the bones, the root is free, and the
    iteration starts from four headings placed on the features. start: where to start iterating
    (default: the prior), e.g. the frame's last solution while a feature is dragged. prior_scale:
    multiplies the prior's sigmas (frames since the prior was solved). prior_information: (P, P)
    precision of the prior over the skeleton's parameters instead of those sigmas (no caller in
    the package passes one: ``sequence`` explains why it holds every parameter with the sigmas).
    mode: "articulated" or
    "per_bone". hints: ``depth_hints.DepthHint``s, those on this frame held. Raises ValueError for
    invalid input (unknown bones, bad arrays); anything the solve finds is the result's status.
    """
    if not (np.isfinite(prior_scale) and SIGMA_RANGE[0] <= prior_scale <= SIGMA_RANGE[1]):
        raise ValueError(f"prior_scale must be a positive number between {SIGMA_RANGE[0]:g} and {SIGMA_RANGE[1]:g}, got {prior_scale!r}")
    here = Frame.of(skeleton, camera, camera_from_armature, features, frame, mode=mode, settings=settings, hints=hints)
    for name, p in (("prior", prior), ("start", start)):
        if p is not None and (not isinstance(p, SkeletonPose) or p.rotations.shape != (len(skeleton), 3, 3)):
            raise ValueError(f"{name} must be a SkeletonPose of the skeleton's {len(skeleton)} bones")
    P = skeleton.parameter_count
    if prior_information is not None:
        prior_information = as_finite_array("prior_information", prior_information, (P, P))
    return solve(here, prior, prior_scale=prior_scale, start=start, prior_information=prior_information)


def solve(frame: Frame, prior: SkeletonPose | None = None, *, prior_scale: float = 1.0, start: SkeletonPose | None = None,
          prior_information: np.ndarray | None = None, free_flips: bool = False) -> FrameResult:
    """``solve_frame`` on a Frame already checked (``Frame.of``): what ``sequence`` calls per frame.
    free_flips: also judge the depth flips without the temporal rows and take one they prefer by
    more than ``_FREE_FLIP_GAIN`` (``FrameResult.jumped``): the forward pass asks for it, a lone
    frame (a drag, Flip Bone) does not, so a correction never jumps branch under the user's hand."""
    return _solve(frame, frame.priors(prior, prior_scale, prior_information), start, choose_flips=True, free_flips=free_flips)


def solve_from(frame: Frame, pose: SkeletonPose) -> FrameResult:
    """``frame`` solved from ``pose`` held as its prior, without the depth flips: a pose put on a
    branch by hand (a flip, a hint) stays on it (``flip_bone``, ``depth_hints.settled``)."""
    return _solve(frame, frame.priors(pose), pose, choose_flips=False)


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
    mirrors on this frame, see ``flip_search.mirrors``) is the start and the prior, so the other bones stay
    where they were and the iteration keeps the flipped bone on its new branch. Solve the frames
    after it with this result as their prior (``sequence.solve_sequence(initial=...)``) to carry
    the flip through a range. Several views: camera, camera_from_armature and features lists, one
    entry per view, as ``solve_frame`` takes them (the mirrors are the lead view's, ``frame``).
    """
    i = skeleton.bone_index(bone)
    here = Frame.of(skeleton, camera, camera_from_armature, features, result.frame, mode=mode, settings=settings)
    if np.any(here.features.weight > 0.0):
        # Of the bone's mirrors (``flip_search.mirrors``), the one the frame alone (image, rest pull, limits) prefers.
        problem = frame_problem(here, result.pose)
        mirrored = mirrors(here, problem, result.pose, result.camera.focal_px, np.array([i]), reach=np.inf)[0][0]
    else:
        flip = np.zeros((1, len(skeleton)), dtype=bool)
        flip[0, i] = True
        mirrored = mirror_poses(skeleton, result.pose, here.view.camera_from_armature, flip)[0][0]
    return _solve(here, here.priors(mirrored), mirrored, choose_flips=False)
