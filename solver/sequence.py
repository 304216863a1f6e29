"""Frames in time: warm starts, the velocity prior, backtracking, restarts, smoothing, jitter.

Each frame is solved (``strategy.solve``) against a prior pose: the last solved frames
extrapolated by their velocity (each bone's local rotation turned on by its last rotation per
frame, each root moved on by its last displacement, both damped by ``velocity_damping`` so that a
parameter the features cannot see comes to rest instead of drifting). The prior holds every
parameter with the same sigma per frame (``rotation_sigma_rad``, ``location_sigma_m``), times the
gap since the last solved frame. It is deliberately not the last frame's own precision carried
forward (an information filter): that is weakest exactly where a single view sees nothing, a
limb's depth near the plane parallel to the image and the body's distance, so the rest pull and
the limits rather than the motion chose the side a limb came out on. A frame that fails, or has no
features, does not enter the history: its neighbours are predicted from the solved frames around
it, and the gap widens their prior. A frame recovered without its prior
(``FrameResult.recovered``) jumped off the motion before it, so the frame after it is predicted
from it at rest, with no velocity across the jump (carried on, such a jump took the body far off
while the image still fitted).

Depth flips across frames: a limb seen along one line has two mirror poses that meet where it
swings through the plane parallel to the image (its branch point), and a frame cannot tell a limb
that swings through from one that bounces back. When the wrong one was taken, frames later its
joint limits or its children may stop the image from fitting: such a lost frame (rms above
``recover_factor`` sigmas) looks back over the last ``_BACKTRACK_FRAMES`` solved frames, flips a
bone that came near its branch point there from that frame on (those that carry the most of the
misfit first, at most ``_MAX_TRIALS``), and keeps the flip that lets it fit
(``SequenceResult.corrections``). A wrong branch that never conflicts with the image stays: the
add-on's per-bone flip is for those. Each frame of the pass also judges its flips without the
temporal rows (``strategy.solve(free_flips=True)``): one the image and the anatomy prefer by a
clear margin is taken against the branch the prior carried (``FrameResult.jumped``), and the next
frame is predicted as after a recovered one.

Drift (``track_recover_factor``, off by default): a tracked frame's prior is extrapolated from
solved frames, not true ones, and drifts off before the image stops fitting; re-solving tracked
frames from fewer sigmas of image rms catches it on clean lines, but on lines tracked through a
video frames pass the threshold because the lines are off, and their free re-solves jump.

Smoothing (``smooth=True``): ``smoothing``. Restarts (``restarts=K``): which limb lands on its
mirror branch, and when, is chaotic over a long run, and a run that took a wrong branch pays for it
later, in frames its image no longer fits. So when the forward pass loses track (or fails a
frame), it is run again, up to K passes in all, at other velocity damping (``velocity_damping`` and
then 0.1 below and above it, 0.2 ..., within [0, 1] and none twice), and the pass whose poses
score lowest under the smoothing pass's objective is kept, among those that leave the fewest frames
unsolved. A first pass that never lost track is kept as it is: passes that fit every frame differ
by mirror choices the image does not show, and there the objective picks at random.

The plant pass (with ``GroundContact.plant_sigma_m``): the kept poses, after the restarts and Solve
Both Ways chose them, are smoothed once more with their planted feet held (``foot_lock.planted``).

Jitter (``jitter_mm``) is the mean norm of the frame-to-frame joint acceleration
``x[k+1] - 2 x[k] + x[k-1]`` over consecutive solved frames, in millimetres per frame squared.

The measurements behind these choices: docs/decisions/solver.md.
"""
from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from . import parallel
from .blas import single_threaded
from .depth_hints import DepthHint, broken, checked_hints, hinted_start, settled
from .features import FeatureSet, checked_features, seen_bones
from .flips import hinge_axes, mirror_angles, mirror_poses
from .frame import Frame, View, frame_problem, frame_rows
from .objective import Problem
from .geometry import Camera, Pose, rotation_from_vector, vector_from_rotation
from .objective import contact_points
from .result import FrameResult, report_frame
from .settings import SolveSettings, checked_mode
from .skeleton import Skeleton, SkeletonPose, quaternion_from_matrix
from .foot_lock import FootLock
from .smoothing import Acceleration, run_objective, smooth_run, smoothed
from .strategy import solve as solve_one, solve_from

# A frame that loses track looks this many solved frames back for the depth flip that lost it:
# a bone that came within _SUSPECT_ANGLE_DEG of its branch point there is a suspect.
_BACKTRACK_FRAMES = 10
_SUSPECT_ANGLE_DEG = 20.0
# A suspect's flip is taken when the lost frame then fits this much better (rms ratio). Suspects
# are tried by how much of the lost frame's misfit they carry (the weighted squared residuals of
# the features on the bone and below it, so a parent ranks at or above its children), each with a
# short solve; the first that makes the frame fit again ends the search, and so does _MAX_TRIALS
# without one (the order's evidence: docs/decisions/solver.md).
_BACKTRACK_GAIN = 0.7
_TRIAL_ITERATIONS = 8
_MAX_TRIALS = 4
# Restarts run at velocity_damping + _RESTART_DAMPING_STEP * (0, -1, +1, -2, +2, ...) (_restart_dampings).
_RESTART_DAMPING_STEP = 0.1
# The range of restarts the add-on offers (its Restarts setting and the command line's --restarts).
RESTARTS = (1, 9)
# Solve Both Ways' second pass goes to another process from this many frames: starting it costs
# about 0.3 s, some 20 frames' solve (docs/decisions/solver.md).
SECOND_PROCESS_FRAMES = 30
# How often, waiting for that pass, a stop is looked for (seconds).
_WAIT_S = 0.05

# Smoothing rounds of a stretch put on a hint's branch (``flip_stretch``) when the whole body moves:
# it starts from the solve's poses mirrored, every joint's image kept (docs/decisions/solver.md:
# accuracy against time).
FLIP_ITERATIONS = 2
# Rounds when the hinted limb moves alone (``flip_stretch``'s first try): seen by one view, and by
# several, whose images start further from the raw mirrors.
_LIMB_ITERATIONS = 1
_LIMB_ITERATIONS_VIEWS = 3
# Its Levenberg-Marquardt damping to start from: the mirrored starts are far from the run's minimum,
# and from the usual 1e-3 a long stretch spent three rejected steps to get here.
_FLIP_LAMBDA = 1.0
# Iterations of each mirrored frame's own re-fit before the whole body is smoothed.
_FLIP_REFIT = 5

__all__ = ["RESTARTS", "FLIP_ITERATIONS", "SequenceResult", "solve_sequence", "flip_stretch", "frame_views", "extrapolate",
           "jitter_mm", "continuous_quaternions"]


@dataclass(frozen=True)
class SequenceResult:
    """Per-frame results stacked for keying (F frames, N bones).

    frames: (F,) frame numbers; results: the FrameResults; status: (F,) frame statuses;
    bone_status: (F, N); rms_px: (F,); quaternions: (F, N, 4) (w, x, y, z) with signs chosen so
    consecutive keys interpolate the short way; locations: (F, N, 3); heads, tails: (F, N, 3)
    armature space. Frames that are not "solved" hold their prior pose: key only ``solved``.
    corrections: [(frame, bone, first, last)]: frame lost track until ``bone`` was flipped onto
    its other depth branch on frames first..last (where it had crossed its branch point).
    restarts: [(velocity_damping, objective)] of each forward pass run (``solve_sequence``'s
    ``restarts``; one entry, objective None, without restarts or when the first pass never lost
    track; empty when stopped in the first pass); the pass kept is the one with the fewest
    unsolved frames and then the lowest objective. backward: the frames were solved from the last
    to the first (a cold start solved both ways, ``solve_sequence``'s ``both_ways``). planted: (F, K)
    bool, the floor's contact point k (``objective.contact_points`` of ``settings.ground``) held
    still from the frame before into this one by the plant pass; None when it did not run.
    """

    frames: np.ndarray
    results: list
    status: np.ndarray
    bone_status: np.ndarray
    rms_px: np.ndarray
    quaternions: np.ndarray
    locations: np.ndarray
    heads: np.ndarray
    tails: np.ndarray
    corrections: list = field(default_factory=list)
    restarts: list = field(default_factory=list)
    backward: bool = False
    planted: np.ndarray | None = None

    @property
    def solved(self) -> np.ndarray:
        """(F,) bool: frames whose status is "solved"."""
        return self.status == "solved"

    def view_rms_px(self, view: int = 0) -> np.ndarray:
        """(F,) each frame's rms over the features of one view (camera, by its place in the list
        given), NaN where that view does not see the frame (``FrameResult.view_rms_px``)."""
        return np.array([(r.view_rms_px or {}).get(view, np.nan) for r in self.results], dtype=float)

    def jitter_mm(self) -> float:
        return jitter_mm(np.concatenate([self.heads, self.tails], axis=1), self.frames, self.solved)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """(F, N, 4) quaternions with each sign flipped to agree with the previous frame's."""
    q = np.array(q, dtype=float)
    agree = np.sum(q[1:] * q[:-1], axis=-1) >= 0.0
    sign = np.cumprod(np.where(agree, 1.0, -1.0), axis=0)
    q[1:] *= sign[..., None]
    return q


def extrapolate(history, frame: int, velocity_damping: float = 0.7):
    """Prior for ``frame`` from the last two solved frames: (pose, prior_scale), or (None, 1.0).

    history: [(frame, SkeletonPose), ...] of solved frames in increasing order.
    """
    if not history:
        return None, 1.0
    k2, p2 = history[-1]
    gap = frame - k2
    if gap <= 0:
        raise ValueError(f"frame {frame} does not come after the last solved frame {k2}")
    if len(history) == 1:
        return p2, float(gap)
    k1, p1 = history[-2]
    step = velocity_damping * gap / (k2 - k1)
    turn = vector_from_rotation(np.swapaxes(p1.rotations, -1, -2) @ p2.rotations)
    rotations = p2.rotations @ rotation_from_vector(turn * step)
    locations = p2.locations + (p2.locations - p1.locations) * step
    return SkeletonPose(rotations, locations), float(gap)


def jitter_mm(joints: np.ndarray, frames=None, valid=None) -> float:
    """Mean |x[k+1] - 2 x[k] + x[k-1]| in mm over joints and consecutive valid frames.

    joints: (F, J, 3) metres; frames: (F,) numbers (default 0..F-1); valid: (F,) bool or None.
    """
    joints = np.asarray(joints, dtype=float)
    F = len(joints)
    frames = np.arange(F) if frames is None else np.asarray(frames)
    valid = np.ones(F, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    ok = valid[:-2] & valid[1:-1] & valid[2:] & (np.diff(frames)[:-1] == 1) & (np.diff(frames)[1:] == 1)
    if not ok.any():
        return float("nan")
    acc = joints[2:] - 2.0 * joints[1:-1] + joints[:-2]
    return float(1000.0 * np.mean(np.linalg.norm(acc[ok], axis=-1)))


@single_threaded
def solve_sequence(
    skeleton: Skeleton,
    camera,
    camera_from_armature,
    features,
    frames=None,
    *,
    mode: str = "articulated",
    settings: SolveSettings | None = None,
    initial: SkeletonPose | None = None,
    velocity_damping: float = 0.7,
    smooth: bool = False,
    smooth_sigma_rad: float = 0.05,
    smooth_sigma_m: float = 0.01,
    backtrack: bool = True,
    initial_sigma_scale: float = 1.0,
    restarts: int = 1,
    track_recover_factor: float | None = None,
    both_ways: bool = False,
    hints=(),
    progress=None,
    second_process: bool = False,
) -> SequenceResult:
    """Solve frames in order with warm starts and the velocity prior.

    camera, camera_from_armature: one Camera and one Pose for every frame, or, for a camera or an
    armature that moves (a parent, animation, constraints, an animated lens), each a mapping
    {frame: Camera} / {frame: Pose} with an entry for every frame with features (``by_frame``);
    features: FeatureSet or list of Feature over any frames. Several cameras (views): features a
    list of FeatureSets (or of lists of Feature), one per view, with camera and
    camera_from_armature lists of the same length, each entry one or a per-frame mapping as above
    (``views``): each frame sums the image rows of the views that see it (a frame seen by one
    solves as with that camera alone), the first of those places the body on a cold start,
    proposes the depth mirrors and is the one whose focal length ``settings.solve_focal`` solves
    (the other cameras' focal lengths are held); the results' ``feature_view`` and
    ``view_rms_px`` report each view. frames: the frame numbers to solve
    (default: every frame with features), increasing; initial: a pose taken as solved on the frame
    before the first (the armature's current pose, or a frame the user flipped), else the first
    frame starts cold; initial_sigma_scale: how much looser the first frame is held to
    ``initial`` than a frame to a solved one (1 for a solved or flipped frame; a pose set by hand
    to within some degrees per bone wants about 2); backtrack: when a frame loses track (rms
    above ``recover_factor`` sigmas), look back for the limb that crossed its depth branch point
    on the wrong side and flip it there (``SequenceResult.corrections``); restarts: when the
    forward pass loses track, run it again at other velocity damping, up to this many passes,
    and keep the pass the smoothing objective scores lowest (module docstring;
    ``SequenceResult.restarts``), for up to K times the time; track_recover_factor: recover a
    frame (re-solve it without its prior) from this many sigmas of image rms when below
    ``settings.recover_factor``, which still marks it lost (None: from recover_factor; about 1.6
    suits long runs of clean lines, not tracked ones: module docstring, Drift); both_ways: when the
    first frame starts cold (no ``initial``), solve the frames from the last to the first too, and
    keep the direction the smoothing objective ranks first (fewest unsolved frames, then the lowest
    objective), for twice the time: a limb's depth branch taken wrong at a cold start is carried on
    by continuity, and the other end's cold start may take it right (``SequenceResult.backward``;
    progress then counts both); second_process: solve the frames from the last in another Python
    process meanwhile (``parallel``: the same solve, in about half the time on two cores), on a
    range of at least ``SECOND_PROCESS_FRAMES`` frames, where it can start (else here, after);
    hints: ``depth_hints.DepthHint``s, each held on its frame in every
    the passes run without them, and each hint the kept pass breaks has its bone's stretch (from the
    branch point before it to the next, ``depth_hints.settled``) re-solved on the hinted branch,
    the smoothing pass holding every hint; a hint the pass keeps changes nothing; progress: called as
    progress(done, total) after each frame, and may return True to stop (the frames solved so
    far are returned, without the smoothing pass; during a restart, the best complete pass so
    far); each pass counts as many steps as the frames, and with ``smooth`` the smoothing pass
    counts as many again (total is (passes + 1) times the frames; passes is ``restarts``, or
    fewer when the dampings inside [0, 1] run out, and 1 from the end of a first pass that never
    lost track: the total then shrinks), and True there too returns the frames unsmoothed (True
    during the plant pass, which reports the end of the smoothing again, returns them smoothed,
    without it). Returns a SequenceResult.
    """
    settings = SolveSettings() if settings is None else settings
    checked_mode(mode)
    cameras_in, poses_in, features_in = views(camera, camera_from_armature, features)
    several = len(features_in) > 1
    sets = [f if isinstance(f, FeatureSet) else FeatureSet.from_features(skeleton, f) for f in features_in]
    frames = np.unique(np.concatenate([f.frames for f in sets])) if frames is None else np.asarray(frames, dtype=np.int64)
    if frames.ndim != 1 or np.any(np.diff(frames) <= 0):
        raise ValueError("frames must be a 1-D array of increasing frame numbers")
    if not 0.0 <= velocity_damping <= 1.0:
        raise ValueError(f"velocity_damping must be in [0, 1], got {velocity_damping!r}")
    if not (smooth_sigma_rad > 0.0 and smooth_sigma_m > 0.0):
        raise ValueError("smooth_sigma_rad and smooth_sigma_m must be positive")
    if not initial_sigma_scale > 0.0:
        raise ValueError(f"initial_sigma_scale must be positive, got {initial_sigma_scale!r}")
    if initial is not None and (not isinstance(initial, SkeletonPose) or initial.rotations.shape != (len(skeleton), 3, 3)):
        raise ValueError(f"initial must be a SkeletonPose of the skeleton's {len(skeleton)} bones")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"restarts must be a whole number of at least 1, got {restarts!r}")
    if track_recover_factor is not None and not (isinstance(track_recover_factor, (int, float, np.number))
                                                 and not isinstance(track_recover_factor, bool) and track_recover_factor > 0.0):
        raise ValueError(f"track_recover_factor must be a positive number of sigmas or None, got {track_recover_factor!r}")
    # Frames are recovered from track_recover_factor; lost (backtracking, restarts) from recover_factor.
    tracking = settings if track_recover_factor is None else dataclasses.replace(
        settings, recover_factor=min(settings.recover_factor, float(track_recover_factor)))
    by_view = _by_view(skeleton, settings, cameras_in, poses_in, sets, frames, several)
    frame_views = _frame_views(by_view, several)
    hinted = {}
    for hint in checked_hints(skeleton, hints):
        hinted.setdefault(int(hint.frame), []).append(hint)
    hinted = {k: tuple(v) for k, v in hinted.items() if k in set(int(f) for f in frames)}
    # The passes run without the hints; ``settled`` then puts each broken one's stretch on its branch.
    at = {int(k): Frame(skeleton, settings, mode, frame_views(int(k), False), int(k)) for k in frames}
    # The smoothing pass and the restarts' scores hold the focal length as each frame solved it.
    still = [Frame(skeleton, settings, mode, frame_views(int(k), True), int(k), hinted.get(int(k), ())) for k in frames]
    if both_ways and initial is None and len(frames) >= 3:
        # Each direction is smoothed without the plant pass: the kept one gets it below.
        options = dict(mode=mode, settings=_without_plants(settings), velocity_damping=velocity_damping, smooth=smooth,
                       smooth_sigma_rad=smooth_sigma_rad, smooth_sigma_m=smooth_sigma_m, backtrack=backtrack,
                       initial_sigma_scale=initial_sigma_scale, restarts=restarts,
                       track_recover_factor=track_recover_factor, both_ways=False, hints=hints)
        checked = [fs for *_, fs in by_view]
        acceleration = Acceleration(skeleton, smooth_sigma_rad, smooth_sigma_m)
        last = []  # the last (done, total) reported, and whether it asked to stop

        def watched(done, total):
            stop = bool(progress(done, total))
            last[:] = [done, total, stop]
            return stop

        kept = _either_way(skeleton, cameras_in, poses_in, checked, several, frames, still, acceleration,
                           None if progress is None else watched, options,
                           second_process and len(frames) >= SECOND_PROCESS_FRAMES)
        if not smooth or (last and last[2]) or not _plants_on(settings):
            return kept
        tick = None if not last else (lambda fraction: bool(progress(last[0], last[1])))
        return _planted(skeleton, settings, still, kept, acceleration, None, tick)

    def lead_pose(k):
        """camera_from_armature of frame k's first view: the camera its depth mirrors are in."""
        return at[k].view.camera_from_armature

    def solve(k, history, settings=settings, looser=1.0, damping=velocity_damping, free_flips=False):
        prior, scale = extrapolate(history, k, damping)
        return solve_one(dataclasses.replace(at[k], settings=settings), prior, prior_scale=looser * scale, free_flips=free_flips)

    def flipped(result, bone):
        """``result`` with ``bone`` on its other depth branch, every joint's image kept."""
        pose = _flipped_pose(skeleton, result.pose, lead_pose(result.frame), bone, settings)
        here = at[result.frame]
        problem = frame_problem(here, pose)
        return report_frame(here, problem, pose, result.camera.focal_px, result.iterations, result.bone_method,
                            recovered=result.recovered)

    start = [] if initial is None else [(int(frames[0]) - 1 if len(frames) else -1, initial)]
    dampings = _restart_dampings(velocity_damping, restarts)
    # Each pass, and the smoothing pass, is reported as a stretch as long as the frames (``progress``).
    total = (len(dampings) + (1 if smooth else 0)) * len(frames)

    def track(damping, offset):
        """One forward pass: (results, corrections, stopped); progress counts from ``offset``."""
        solve_damped = functools.partial(solve, damping=damping)
        results = []
        solved = []  # indices into results
        corrections = []
        searched = False  # a search found nothing on the lost frame before this one
        for done, k in enumerate(frames):
            k = int(k)
            recent = [results[i] for i in solved[-2:]]
            history = start[len(start) + len(recent) - 2:] + [(r.frame, r.pose) for r in recent]
            if recent and (recent[-1].recovered or recent[-1].jumped):
                # A recovered frame jumped off the motion before it (a jumped one put a limb on
                # another branch): no velocity across the jump.
                history = history[-1:]
            # Until a frame is solved, the prior is ``initial`` itself.
            result = solve_damped(k, history, settings=tracking, looser=initial_sigma_scale if start and not recent else 1.0,
                                  free_flips=True)
            lost = _lost(result, settings)
            # One search per run of lost frames: a run that one search cannot explain by a flip is
            # lost to its features (a bad tracked line), and the search would only repeat itself.
            if backtrack and lost and not searched and len(solved) >= 2:
                past = solved[-_BACKTRACK_FRAMES:]
                # Not back across a recovered frame: the frames before its jump are another motion
                # (and their velocity would come back into the trials' priors).
                jumps = [j for j, i in enumerate(past) if results[i].recovered]
                past = past[jumps[-1]:] if jumps else past
                features = at[k].all_features
                fix = _backtracked(skeleton, lead_pose, [results[i] for i in past], result, features, solve_damped,
                                   flipped, settings, tracking)
                searched = fix is None
                if fix is not None:
                    result, replaced, bone = fix
                    for i, r in zip(past[len(past) - len(replaced):], replaced):
                        results[i] = r
                    corrections.append((k, skeleton.names[bone], replaced[0].frame, replaced[-1].frame))
            if not lost:
                searched = False
            if result.solved:
                solved.append(len(results))
            results.append(result)
            if progress is not None and progress(offset + done + 1, total):
                return results, corrections, True
        return results, corrections, False

    acceleration = Acceleration(skeleton, smooth_sigma_rad, smooth_sigma_m)
    kept, best, scored, stopped = None, None, [], False
    for r, damping in enumerate(dampings):
        results, corrections, stopped = track(damping, r * len(frames))
        if stopped:
            if kept is None:
                # Stopped in the first pass: the frames solved so far.
                frames, still, kept = frames[: len(results)], still[: len(results)], (results, corrections)
            break
        if len(dampings) == 1 or (r == 0 and not any(_lost(x, settings) or x.status == "failed" for x in results)):
            # Without restarts, or a first pass that never lost track: kept as it is, unscored. Passes
            # that fit every frame differ only by mirror choices the objective cannot judge
            # (module docstring), so no restart runs and the progress total shrinks to match.
            scored.append((damping, None))
            kept = (results, corrections)
            dampings = dampings[:1]
            total = (1 + (1 if smooth else 0)) * len(frames)
            break
        anchor = start[0] if start else None
        objective = run_objective(still, results, acceleration, anchor)
        scored.append((damping, objective))
        # Fewer unsolved frames first: a pass cannot rank higher by leaving a frame out.
        rank = (sum(not x.solved for x in results), objective)
        if best is None or rank < best:
            kept, best = (results, corrections), rank
    results, corrections = kept
    if hinted and not stopped:
        # A hint the pass breaks puts its bone's stretch, from branch point to branch point, on its branch.
        results, _ = settled(skeleton, frames, results, hinted,
                             lambda k, hints, pose: solve_from(dataclasses.replace(at[k], hints=hints), pose), lead_pose)

    # A stopped solve is wanted back at once: its frames come unsmoothed.
    if smooth and results and not stopped:
        F = len(frames)
        offset = len(dampings) * F
        tick = None if progress is None else (lambda fraction: progress(offset + min(int(F * fraction), F), total))
        refined = smoothed(still, results, acceleration, start[0] if start else None, tick)
        if refined is not None:
            results = refined
            # Then the plant pass (off in each direction of ``both_ways``: the kept one gets it).
            if _plants_on(settings):
                sequence = dataclasses.replace(_stacked(frames, results, len(skeleton)), corrections=corrections, restarts=scored)
                return _planted(skeleton, settings, still, sequence, acceleration, start[0] if start else None,
                                tick and (lambda fraction: tick(1.0)))
    return dataclasses.replace(_stacked(frames, results, len(skeleton)), corrections=corrections, restarts=scored)


@single_threaded
def flip_stretch(skeleton: Skeleton, camera, camera_from_armature, features, frames, poses, hint, *, before=None, after=None,
                 hints=(), mode: str = "articulated", settings: SolveSettings | None = None, smooth_sigma_rad: float = 0.05,
                 smooth_sigma_m: float = 0.01, iterations: int = FLIP_ITERATIONS) -> SequenceResult:
    """A solved stretch put on ``hint``'s branch without solving it again: the Depth Review's Flip.

    frames: consecutive frame numbers (a depth decision's ``frame``..``frame_end``); poses: their
    solved poses (SkeletonPoses, or one stacked); hint: a ``DepthHint`` on one of them; camera,
    camera_from_armature, features: as ``solve_sequence`` takes them (one view or several). When
    the hint's frame breaks it, every frame of the stretch that breaks it has the hinted bone put
    on its mirror in its lead camera (every joint's image kept, a hinge's parent turned so it still
    bends in its plane: ``depth_hints.hinted_start``). The stretch is then smoothed as one run with
    the hinted limb alone moving, the mirrored frames held on the hinted side (``_limb_flipped``);
    where that does not hold (or cannot be tried), each mirror is re-fitted briefly held to itself
    (as ``strategy.solve_from`` holds it) and the whole body smoothed (``smoothing.smooth_run``,
    ``iterations`` rounds: each frame's image rows and priors, the acceleration prior, ``hint``
    and ``hints`` on the stretch's frames held as rows). Either way the solved poses of the frames
    just outside it (``before``, ``after``; None: none) are held so it joins them.
    A hint the poses keep changes nothing: the result then has no frames. Returns a
    SequenceResult of the stretch's frames (their depth flips not searched: no bone ambiguous).
    """
    settings = SolveSettings() if settings is None else settings
    checked_mode(mode)
    frames = np.asarray(frames, dtype=np.int64)
    if frames.ndim != 1 or not len(frames) or np.any(np.diff(frames) != 1):
        raise ValueError("flip_stretch needs a stretch of consecutive frame numbers, such as a depth decision's frame..frame_end")
    if isinstance(poses, SkeletonPose):
        poses = [SkeletonPose(poses.rotations[i], poses.locations[i]) for i in range(len(frames))]
    if len(poses) != len(frames):
        raise ValueError(f"flip_stretch needs one pose per frame, got {len(poses)} poses for {len(frames)} frames")
    if not isinstance(hint, DepthHint) or int(hint.frame) not in set(frames.tolist()):
        raise ValueError(f"flip_stretch's hint must be a DepthHint on one of frames {frames[0]}..{frames[-1]}, got {hint!r}")
    hinted = {}
    for h in checked_hints(skeleton, [hint, *hints]):
        if int(h.frame) in set(frames.tolist()):
            hinted.setdefault(int(h.frame), []).append(h)
    bone = skeleton.bone_index(hint.bone)
    views_at, _ = frame_views(skeleton, settings, camera, camera_from_armature, features, frames)
    lead = [views_at(int(k), True)[0].camera_from_armature for k in frames]
    at = int(np.flatnonzero(frames == int(hint.frame))[0])
    if not broken(skeleton, poses[at], lead[at], [hint]).any():
        return _stacked(frames[:0], [], len(skeleton))
    # Only the frames that break the hint are mirrored, as ``depth_hints.settled`` does: mirroring
    # every frame of a long stretch also flipped frames where the truth had already crossed over.
    starts = [hinted_start(skeleton, pose, cfa, [DepthHint(int(k), bone, hint.tail_nearer)], 0.02) for k, pose, cfa in zip(frames, poses, lead)]
    still = [Frame(skeleton, settings, mode, views_at(int(k), True), int(k), tuple(hinted.get(int(k), ()))) for k in frames]
    focals = [frame.view.camera.focal_px for frame in still]
    acceleration = Acceleration(skeleton, smooth_sigma_rad, smooth_sigma_m)
    smooth = len(frames) + (before is not None) + (after is not None) >= 3  # an acceleration to hold
    # Each frame's report gives the rounds of smoothing the stretch took (or its own re-fit's iterations).
    rounds = [0]

    def counted():
        rounds[0] += 1
        return False

    smoothed_poses = _limb_flipped(skeleton, settings, still, poses, starts, focals, bone, hint.tail_nearer, acceleration, before,
                                   after, lead, at, counted) if smooth and mode == "articulated" else None
    if smoothed_poses is not None:
        problems = [frame_problem(frame, pose) for frame, pose in zip(still, smoothed_poses)]
        used = [rounds[0]] * len(frames)
    else:
        # The whole body. Each mirror re-fitted on its own, held to itself as to a prior
        # (``strategy.solve_from``): a raw mirror is not at its minimum, and the joint smoothing
        # from it slid back across.
        starts = [start if start is pose else
                  Problem(skeleton, frame.view, frame_rows(frame), frame.priors(start), settings).minimise(start, focal, _FLIP_REFIT)[0]
                  for frame, start, pose, focal in zip(still, starts, poses, focals)]
        problems = [frame_problem(frame, pose) for frame, pose in zip(still, starts)]
        if smooth:
            lock = FootLock.of(skeleton, settings.ground, np.stack([p.rotations for p in starts]), np.stack([p.locations for p in starts]))
            rounds[0] = 0
            smoothed_poses = smooth_run(skeleton, problems, starts, focals, acceleration, iterations, settings.cost_tolerance, before,
                                        counted, lock, after, _FLIP_LAMBDA)
            used = [rounds[0]] * len(frames)
        else:
            fitted = [problem.minimise(start, focal) for problem, start, focal in zip(problems, starts, focals)]
            smoothed_poses, used = [f[0] for f in fitted], [f[3] for f in fitted]
    # The user chose the branch: the results report no depth-flip alternatives (no bone ambiguous).
    none = (np.zeros(0, dtype=np.intp), (SkeletonPose(np.zeros((0, len(skeleton), 3, 3)), np.zeros((0, len(skeleton), 3))),
                                         np.zeros(0), np.zeros(0)))
    results = []
    for frame, problem, pose, focal, n in zip(still, problems, smoothed_poses, focals, used):
        method = np.where(seen_bones(skeleton, frame.all_features), "articulated", "prior").astype(object)
        results.append(report_frame(frame, problem, pose, focal, n, method, mirrors=none))
    return _stacked(frames, results, len(skeleton))


def _limb_flipped(skeleton: Skeleton, settings, frames, poses, starts, focals, bone, tail_nearer, acceleration, before, after, lead,
                  at, tick=None):
    """``flip_stretch``'s first try: the stretch smoothed with the hinted limb alone moving (``_limb``),
    the rest of the body as solved, from the mirrors ``starts`` (those that are not ``poses`` are
    mirrored), each mirrored frame one view sees holding the hinted side as a hint's row holds it,
    a foot lock on the feet the limb carries. Each frame's rows of the limb's own features are all
    it needs. Returns the smoothed poses, or None where the whole body has to move: a view of a
    frame sees none of the limb, or, on frames one view sees, the hint's frame (``at``) breaks it
    after the smoothing or the smoothing took a mirrored frame back across (its anatomy pulls it
    back against a body held still). tick: called after each round of the smoothing (it counts them)."""
    mirrored = [start is not pose for start, pose in zip(starts, poses)]
    # Seen by several views the images tell the depth and the hint gives way to them, as the user's
    # own does (``depth_hints``): nothing more is held there, and nothing there counts against the try.
    alone = [len(frame.views) == 1 for frame in frames]
    moving, limb = _limb(skeleton, bone, frames)
    if moving is None:
        return None
    # A foot lock holds the planted feet: those the limb carries (where it carries none, the lock
    # holds what does not move, a constant, and is left out).
    lock = FootLock.of(skeleton, settings.ground, np.stack([p.rotations for p in starts]), np.stack([p.locations for p in starts]))
    if lock is not None and not moving[lock.point_bone[lock.pairs[:, 1]]].any():
        lock = None
    side = [DepthHint(frame.number, bone, tail_nearer) for frame in frames]
    held = [dataclasses.replace(frame, hints=frame.hints + (hint,)) if m and a else frame
            for frame, hint, m, a in zip(limb, side, mirrored, alone)]
    problems = [frame_problem(frame, start) for frame, start in zip(held, starts)]
    smoothed = smooth_run(skeleton, problems, starts, focals, acceleration, _LIMB_ITERATIONS if all(alone) else _LIMB_ITERATIONS_VIEWS,
                          settings.cost_tolerance, before, tick, lock, after, _FLIP_LAMBDA, moving)
    # A mirror can fall short of the hinted side near the branch point (the hinge-seated mirror's
    # bone turns as well): only the hint's own frame, and a frame the smoothing took back across,
    # count against it.
    if (alone[at] and broken(skeleton, smoothed[at], lead[at], [side[at]]).any()) or any(
            m and a and not broken(skeleton, start, cfa, [hint]).any() and broken(skeleton, pose, cfa, [hint]).any()
            for start, pose, cfa, hint, m, a in zip(starts, smoothed, lead, side, mirrored, alone)):
        return None
    return smoothed


def _limb(skeleton: Skeleton, bone: int, frames):
    """What a Flip of ``bone`` moves: (its bones (N,) bool, each of ``frames`` with the features
    of the bones they move only), or (None, None) when a view of a frame sees none of them (its
    rows would be none, and without the view the frame's rows would differ: ``frame.plane_bones``).
    The mirror turns the bone (and a hinge's parent, so the hinge still bends in its plane) and
    carries all below it; no other bone's rows change with those parameters."""
    parent = skeleton.parents[bone]
    top = parent if hinge_axes(skeleton)[bone] >= 0 and parent >= 0 else bone
    moving = skeleton.ancestors[:, top]
    limb = []
    for frame in frames:
        views = [v.with_features(v.features.select(moving[v.features.bone])) for v in frame.views]
        if not all(len(v.features) for v in views):
            return None, None
        limb.append(dataclasses.replace(frame, views=tuple(views)))
    return moving, limb


def _plants_on(settings: SolveSettings) -> bool:
    return settings.ground is not None and settings.ground.plant_sigma_m is not None


def _planted(skeleton, settings, still, sequence, acceleration, anchor, tick) -> SequenceResult:
    """``sequence`` (smoothed) after the plant pass (``smoothing.smoothed``'s ``plants``), with its
    ``planted``; as it was when ``tick`` stops the pass."""
    held = []
    planted = smoothed(still, sequence.results, acceleration, anchor, tick, plants=True, held=held)
    if planted is None:
        return sequence
    mask = np.zeros((len(planted), len(contact_points(skeleton, settings.ground)[0])), dtype=bool)
    for run, lock in held:
        if lock is not None:
            # A pair (k, j) holds point j from the run's frame k to k + 1: marked on the later frame.
            mask[np.asarray(run)[lock.pairs[:, 0] + 1], lock.pairs[:, 1]] = True
    return dataclasses.replace(_stacked(sequence.frames, planted, len(skeleton)), corrections=sequence.corrections,
                               restarts=sequence.restarts, backward=sequence.backward, planted=mask)


def _without_plants(settings: SolveSettings) -> SolveSettings:
    """``settings`` with the plant pass off (``GroundContact.plant_sigma_m`` None)."""
    ground = settings.ground
    if ground is None or ground.plant_sigma_m is None:
        return settings
    return dataclasses.replace(settings, ground=dataclasses.replace(ground, plant_sigma_m=None))


def _either_way(skeleton, cameras, poses, sets, several, frames, still, acceleration, progress, options, elsewhere=False):
    """``solve_sequence`` from the first frame and, on the frames' numbers negated (which runs them
    from the last), from the last; the pass with the fewer unsolved frames, then the lower
    smoothing objective. Stopped (``progress``) in either, the forward pass as it stands.
    cameras, poses, sets: per view (``views``); several: given as lists (else the one view's own);
    elsewhere: the backward pass in another process while the forward one runs here (``parallel``;
    here after it where that process cannot be had). Progress counts the forward pass, then the
    backward one, either way."""
    stopped = []

    def half(k):
        def report(done, total):
            stop = bool(progress(k * total + done, 2 * total))
            if stop:
                stopped.append(k)
            return stop
        return None if progress is None else report

    running = parallel.start(_backward, skeleton, cameras, poses, sets, several, frames, options, progress=progress is not None) \
        if elsewhere else None
    backward = None
    try:
        forward = solve_sequence(skeleton, _given(cameras, several), _given(poses, several), _given(sets, several), frames,
                                 progress=half(0), **options)
        if running is not None and not stopped:
            # The backward pass's progress as it comes; a stop is still taken while waiting for it.
            report, seen = half(1), None
            while not running.finished(_WAIT_S):
                if report is not None and running.progress not in (None, seen):
                    seen = running.progress
                    if report(*seen):
                        break
            if not stopped:
                try:
                    backward = running.result()
                except parallel.Unavailable as exc:
                    warnings.warn(f"Solve Both Ways' second pass runs here, after the first: {exc}", RuntimeWarning, stacklevel=2)
                else:
                    if report is not None and running.progress not in (None, seen):
                        report(*running.progress)
    finally:
        if running is not None and (stopped or backward is None):
            running.cancel()
    if stopped:
        return forward
    if backward is None:
        backward = _backward(skeleton, cameras, poses, sets, several, frames, options, half(1))
        if stopped:
            return forward

    def rank(sequence):
        return int(np.sum(~sequence.solved)), run_objective(still, sequence.results, acceleration)

    return forward if rank(forward) <= rank(backward) else backward


def _backward(skeleton, cameras, poses, sets, several, frames, options, progress=None):
    """``_either_way``'s backward pass, in the frames' own numbers and order: solved on their
    numbers negated, from the last (module-level, so that another process can run it)."""
    # The backward pass runs on negated frame numbers: its hints too.
    negated = dict(options, hints=[dataclasses.replace(h, frame=-int(h.frame)) for h in options.get("hints", ())])
    backward = solve_sequence(skeleton, _given([_negated(c) for c in cameras], several), _given([_negated(p) for p in poses], several),
                              _given([dataclasses.replace(fs, frame=-fs.frame) for fs in sets], several), -frames[::-1],
                              progress=progress, **negated)
    return _reversed(backward, len(skeleton))


def _given(values, several):
    """Per-view ``values`` as ``solve_sequence`` takes them: a list with several views, else the one."""
    return list(values) if several else values[0]


def by_frame(value, kind, name, frames):
    """``value`` (one ``kind``, or a mapping {frame: kind} covering ``frames``, the frames with
    features) as a function of the frame number; frames outside the mapping, which have no
    features and so use no camera, take its first entry. ValueError naming what is missing."""
    if not isinstance(value, Mapping):
        return lambda frame: value  # one for every frame (``View.of`` checks it)
    if not value:
        raise ValueError(f"{name} is an empty mapping: give a {kind.__name__} or one per frame with features")
    wrong = [k for k, v in value.items() if not isinstance(v, kind)]
    if wrong:
        raise ValueError(f"{name} of frame {wrong[0]} must be a {kind.__name__}, got {type(value[wrong[0]]).__name__}")
    missing = [int(k) for k in frames if int(k) not in value]
    if missing:
        raise ValueError(f"{name} has no entry for frame {missing[0]} (of {len(missing)} frames with features without one)")
    first = value[min(value)]
    return lambda frame: value.get(frame, first)


def _by_view(skeleton, settings, cameras_in, poses_in, sets, frames, several):
    """Per view: (frame -> View, frame -> View with the focal length held, {frame: its features},
    the view's checked features on ``frames``). ValueError naming a bad camera or feature."""
    by_view = []
    for v, (cam, pose, fs) in enumerate(zip(cameras_in, poses_in, sets)):
        fs = fs.select(np.isin(fs.frame, frames))
        named = (lambda what: f"{what} of view {v}") if several else (lambda what: what)
        cameras = by_frame(cam, Camera, named("camera"), np.unique(fs.frame))
        poses = by_frame(pose, Pose, named("camera_from_armature"), np.unique(fs.frame))
        # Only the first view's focal length is ever solved.
        view = _views(cameras, poses, settings.solve_focal and v == 0, v)
        view(int(frames[0]) if len(frames) else None)  # the camera checked before the features
        # Checked once here, each solved frame's features, not again per frame and pass.
        fs = checked_features(skeleton, fs)
        by_view.append((view, _views(cameras, poses, False, v), {int(k): fs.select(fs.frame == k) for k in frames}, fs))
    return by_view


def _frame_views(by_view, several):
    """frame_views(k, held): frame k's views (held: with the focal length held), those with
    features on it, the ones with some weight first (the first is the lead: ``frame``); none: the
    first view, empty."""

    def frame_views(k, held):
        seeing = [(view, fixed, sub[k]) for view, fixed, sub, _ in by_view if len(sub[k])]
        if not several or not seeing:
            view, fixed, sub, _ = by_view[0]
            seeing = [(view, fixed, sub[k])]
        seeing.sort(key=lambda entry: not np.any(entry[2].weight > 0.0))
        return tuple((fixed if held else view)(k).with_features(f) for view, fixed, f in seeing)
    return frame_views


def frame_views(skeleton, settings, camera, camera_from_armature, features, frames):
    """``solve_sequence``'s cameras, transforms and features (one view or lists, each entry one
    value or a per-frame mapping) as frame_views(k, held) -> the tuple of ``View`` of frame k, the
    lead view first (held: the focal length held, as the smoothing pass holds it), and whether
    there are several views. ValueError naming what does not match."""
    cameras_in, poses_in, features_in = views(camera, camera_from_armature, features)
    several = len(features_in) > 1
    sets = [f if isinstance(f, FeatureSet) else FeatureSet.from_features(skeleton, f) for f in features_in]
    return _frame_views(_by_view(skeleton, settings, cameras_in, poses_in, sets, frames, several), several), several


def views(camera, camera_from_armature, features):
    """``solve_sequence``'s cameras, transforms and features as three lists, one entry per view:
    several when ``features`` is a list of FeatureSets or of lists of Feature (then camera and
    camera_from_armature are lists of the same length), else the one view's. ValueError naming
    what does not match."""
    if not (isinstance(features, (list, tuple)) and len(features)
            and all(isinstance(f, (FeatureSet, list, tuple)) for f in features)):
        return [camera], [camera_from_armature], [features]
    for name, value in (("camera", camera), ("camera_from_armature", camera_from_armature)):
        if not isinstance(value, (list, tuple)) or len(value) != len(features):
            raise ValueError(f"features are given for {len(features)} views: {name} must be a list of {len(features)}, one per view"
                             + (f", got {len(value)}" if isinstance(value, (list, tuple)) else ""))
    return list(camera), list(camera_from_armature), list(features)


def _views(cameras, poses, solve_focal, index=0):
    """frame -> View (the ``index``-th camera), each distinct (camera, pose) checked once."""
    made = {}

    def view(frame):
        camera, pose = cameras(frame), poses(frame)
        key = (id(camera), id(pose))
        if key not in made:
            made[key] = View.of(camera, pose, solve_focal, index=index)
        return made[key]
    return view


def _negated(value):
    """A per-frame mapping on the frames' numbers negated (the backward pass), or one value as it is."""
    return {-k: v for k, v in value.items()} if isinstance(value, Mapping) else value


def _reversed(sequence, n):
    """A pass solved on negated frame numbers, back in the frames' own numbers and order."""
    def renumbered(r):
        # Every frame message starts "frame <number>"; the lazily computed information is passed on as it is.
        return dataclasses.replace(r, frame=-r.frame, message=f"frame {-r.frame}" + r.message[len(f"frame {r.frame}"):],
                                   information=r.__dict__["_information"])

    results = [renumbered(r) for r in reversed(sequence.results)]
    corrections = [(-frame, bone, -last, -first) for frame, bone, first, last in sequence.corrections]
    return dataclasses.replace(_stacked(-sequence.frames[::-1], results, n), corrections=corrections, restarts=sequence.restarts,
                               backward=True)


def _restart_dampings(velocity_damping, restarts):
    """The velocity damping of each pass: velocity_damping, then _RESTART_DAMPING_STEP below and
    above it, twice that ..., each within [0, 1] and none twice (clipping would repeat 0 or 1), so
    fewer than ``restarts`` when the range runs out (at most 11 at the 0.1 step)."""
    out = [velocity_damping]
    step = 1
    while len(out) < restarts and step * _RESTART_DAMPING_STEP <= 1.0:
        for sign in (-1, 1):
            # Rounded so that a pass's damping, passed back as velocity_damping, repeats the pass.
            value = round(velocity_damping + sign * step * _RESTART_DAMPING_STEP, 12)
            if 0.0 <= value <= 1.0 and value not in out and len(out) < restarts:
                out.append(value)
        step += 1
    return out


def _flipped_pose(skeleton, pose, camera_from_armature, bone, settings):
    """``pose`` with ``bone`` on its other depth branch (``flips.mirror_poses``)."""
    flip = np.zeros((1, len(skeleton)), dtype=bool)
    flip[0, bone] = True
    return mirror_poses(skeleton, pose, camera_from_armature, flip, settings.limit_sigma_rad)[0][0]


def _lost(result: FrameResult, settings: SolveSettings) -> bool:
    """A solved frame whose image no longer fits: rms above recover_factor noise sigmas."""
    return result.solved and result.rms_px > settings.recover_factor * settings.feature_sigma_px


def _backtracked(skeleton, poses, past, lost, features, solve, flipped, settings, tracking=None):
    """A lost frame after a wrong depth branch: a limb that swung through the plane parallel to the
    image (its branch point, where its two mirror poses meet) was carried on the wrong side, and
    frames later its joint limits or its children no longer let the image fit.

    poses: frame -> camera_from_armature of its first view; past: the last solved FrameResults before ``lost``; features: the lost frame's FeatureSet
    (``lost.residuals_px`` is in its order). Each bone that came within
    _SUSPECT_ANGLE_DEG of its branch point there, and carries some of the misfit, is flipped from
    that frame on (its mirror pose, which keeps the image of every joint) and the lost frame
    re-solved from that history; the suspect that fits clearly best (_BACKTRACK_GAIN) is kept.
    flipped(result, bone): the FrameResult with the bone flipped; tracking: the settings the
    lost frame is re-solved with once a flip is chosen, as the pass solves its frames
    (``solve_sequence``'s, with track_recover_factor; None: ``settings``). Returns (result, the
    flipped past frames, bone) or None."""
    angles = np.degrees(np.stack([mirror_angles(skeleton, r.pose, poses(r.frame)) for r in past]))
    observed = np.stack([r.bone_status != "prior" for r in past])
    angles = np.where(observed, angles, np.inf)
    trial_settings = dataclasses.replace(settings, recover_factor=np.inf, max_iterations=_TRIAL_ITERATIONS)
    best_rms, best = _BACKTRACK_GAIN * lost.rms_px, None
    nearest = angles.min(axis=0)
    # Misfit a bone carries (weighted as FrameResult.rms_px): a wrong branch leaves its subtree
    # unable to fit.
    weight = features.weight * np.where(features.is_line, 2.0, 1.0)
    carried = (weight * np.asarray(lost.residuals_px) ** 2) @ skeleton.ancestors[features.bone]
    suspects = [b for b in np.lexsort((nearest, -carried)) if nearest[b] < _SUSPECT_ANGLE_DEG and carried[b] > 0.0]
    for bone in suspects[:_MAX_TRIALS]:
        first = int(np.argmin(angles[:, bone]))
        # The prior needs the last two frames only: mirror just those (when they lie past ``first``).
        history = [(r.frame, _flipped_pose(skeleton, r.pose, poses(r.frame), bone, settings) if i >= first else r.pose)
                   for i, r in list(enumerate(past))[-2:]]
        trial = solve(lost.frame, history, trial_settings)
        if trial.solved and trial.rms_px < best_rms:
            best_rms, best = trial.rms_px, (bone, first)
            if not _lost(trial, settings):
                break
    if best is None:
        return None
    bone, first = best
    replaced = [flipped(r, bone) for r in past[first:]]
    kept = past[:first] + replaced
    history = [(r.frame, r.pose) for r in kept[-2:]]
    result = solve(lost.frame, history, settings if tracking is None else tracking)
    # The full solve may still land elsewhere than the short trial (recovery, flips): the frames
    # are only rewritten when it too fits clearly better.
    if not (result.solved and result.rms_px < _BACKTRACK_GAIN * lost.rms_px):
        return None
    return result, replaced, bone


def _stacked(frames, results, n) -> SequenceResult:
    if not results:
        empty = np.zeros((0, n, 3))
        return SequenceResult(np.zeros(0, dtype=np.int64), [], np.zeros(0, dtype=object), np.zeros((0, n), dtype=object),
                              np.zeros(0), np.zeros((0, n, 4)), empty, empty, empty)
    rotations = np.stack([r.pose.rotations for r in results])
    return SequenceResult(
        frames=np.asarray(frames),
        results=results,
        status=np.array([r.status for r in results], dtype=object),
        bone_status=np.stack([r.bone_status for r in results]),
        rms_px=np.array([r.rms_px for r in results]),
        quaternions=continuous_quaternions(quaternion_from_matrix(rotations)),
        locations=np.stack([r.pose.locations for r in results]),
        heads=np.stack([r.heads for r in results]),
        tails=np.stack([r.tails for r in results]),
    )
