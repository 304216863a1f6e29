"""Frames in time: warm starts, the velocity prior, an optional smoothing pass, and jitter.

Each frame is solved with ``articulated.solve_frame`` against a prior pose: the last solved frames
extrapolated by their velocity (each bone's local rotation turned on by its last rotation per
frame, each root moved on by its last displacement, both damped by ``velocity_damping`` so that a
parameter the features cannot see comes to rest instead of drifting). The prior holds every
parameter with the same sigma per frame (``rotation_sigma_rad``, ``location_sigma_m``), times the
gap since the last solved frame. It is deliberately not the last frame's own precision carried
forward (an information filter, which earlier versions used): that is weakest exactly where a
single view sees nothing, a limb's depth near the plane parallel to the image and the body's
distance, so the rest pull and the limits rather than the motion chose the side a limb came out on.
On the CMU walk (12 runs of 60 frames, two views, 1 px, the first frame posed by hand) the
filter tracked at 119 mm mean joint error, the uniform prior at 85 mm with the former sigmas and
at 42 mm with today's (half those: ``SolveSettings``). A frame that fails, or has no features,
does not enter the history: its neighbours are predicted from the solved frames around it, and
the gap widens their prior. A frame recovered without its prior (``FrameResult.recovered``: the
prior no longer let the image fit, or put the body behind the camera) jumped off the motion
before it, so the frame after it is predicted from it at rest, with no velocity across the jump:
carried on, a recovery's jump took the CMU walk's body 1.9 m off over the next 10 frames while the
image still fitted (300 frames at 40 fps, seeds 2-11, two views: 91.9 mm mean joint error with
the jump carried on, 84.0 mm without, at the same time).

Depth flips across frames: a limb seen along one line has two mirror poses that meet where it
swings through the plane parallel to the image (its branch point), and a frame cannot tell a limb
that swings through from one that bounces back. When the wrong one was taken, frames later its
joint limits or its children may stop the image from fitting: such a lost frame (rms above
``recover_factor`` sigmas) looks back over the last ``_BACKTRACK_FRAMES`` solved frames, flips a
bone that came near its branch point there from that frame on (those that carry the most of the
misfit first, at most ``_MAX_TRIALS``), and keeps the flip that lets it fit
(``SequenceResult.corrections``). A wrong branch that never conflicts with the image stays: the
add-on's per-bone flip is for those.

Drift (``track_recover_factor``, off by default): a tracked frame's prior is extrapolated from
solved frames, not true ones, and drifts off (mostly in depth, and in the limbs whose twist no line
shows) before the image stops fitting. Given ``track_recover_factor=1.6``, a frame is recovered
(re-solved without its prior) from 1.6 sigmas of image rms (a frame at its true pose fits at about
1.2 with 1 px noise) instead of ``recover_factor`` (2, which still marks a frame lost for
backtracking and restarts). On the CMU walk's exact joint lines with 1 px Gaussian noise over 300
frames (40 fps, true first pose, two views, noise seeds 2-11 and 12-21) it took the mean joint
error from 82.9 and 78.4 mm to 72.8 and 73.5 mm, for about 1.1 times the CPU time; over 60 frames
it changed nothing (30.7 mm, seeds 2-21). It is not the default because on lines tracked through a
video (the demo's misfit: median 1.0 px, 95th percentile 5.3 px) frames pass 1.6 sigmas because
the lines are off, not because the prior drifted, and their free re-solves jump: the 72-frame demo
walk came out at 107.0 mm against 92.6 mm over four noise draws (worse in all four). Re-solving
only frames whose best 90% of lines still fit worse than 1.4 sigmas kept the gain on the CMU walk
(71.4 mm, seeds 2-11) and not on the demo (125.5, 102.0, 123.2 mm on three draws): its lines are
off broadly, not one at a time. A lone frame (``solve_frame``) should never
take it: given the true history, recovering from 1.6 jumped 11 of 247 side-view frames of the
skeleton tests' per-frame target onto poses that fit the image at 1.0 px but lie up to 434 mm off
(a joint over 100 mm in 4.5% of frames, against 1.6%), where the true history's prior had only
pulled the pose off by damping a fast swing. Weighing each such recovery by how well the next 5
frames tracked on from it fit did not tell those apart (it kept 10 of the 11) and cost half as
much time again.

Smoothing (``smooth=True``) is a second pass over each run of consecutive solved frames: one
least-squares problem over all their poses at once, every frame's image rows plus a prior on the
frame-to-frame acceleration of each local rotation (``smooth_sigma_rad`` per frame squared) and of
the roots' locations (``smooth_sigma_m``). Its normal matrix is block-banded (each frame meets its
two neighbours on either side), so it is solved in time linear in the number of frames. The image
still decides where it is clear and the trajectory where the image is weak (mostly depth), with
information from the frames after as well as before.

Restarts (``restarts=K``): which limb lands on its mirror branch, and when, is chaotic over a long
run (the smallest change to a frame moves it), and a run that took a wrong branch pays for it
later, in frames its image no longer fits (lost track: rms above ``recover_factor`` sigmas). So
when the forward pass loses track (or fails a frame), it is run again, up to K passes in all, at
other velocity damping (``velocity_damping`` and then 0.1 below and above it, 0.2 ..., within
[0, 1] and none twice), and the pass whose poses score lowest under the smoothing pass's objective
(every solved frame's image rows, rest pull and limits, plus the acceleration prior over runs of
consecutive solved frames) is kept, among those that leave the fewest frames unsolved. A first pass
that never lost track is kept as it is (a frame recovered without its prior, which then fits, does
not count as lost: counting those turned the three 300-frame CMU draws below that keep track from
72.4, 63.4, 52.2 mm into 93.1, 82.5, 77.8): passes that fit every frame differ by mirror choices
the image does not show, and there the objective picks at random (the CMU walk's 60-frame tests,
posed first frame, 6 draws: 45.7 mm for the first pass, 57.2 mm for the lowest objective of three).
On the CMU walk over 300 frames (40 fps, noise seeds 2-11, two views), where 17 of the 20 first
passes lose track, three restarts take the mean joint error from 84.0 to 81.6 mm for about 2.8
times the CPU time on average (none more for the 3 that keep track). They gained more (91.9 to 80.5
mm) while a recovered frame's jump was still carried on as velocity (above): most of what they
bought was a run that happened not to do that.

Jitter (``jitter_mm``) is the mean norm of the frame-to-frame joint acceleration
``x[k+1] - 2 x[k] + x[k-1]`` over consecutive solved frames, in millimetres per frame squared.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from . import lsq
from .blas import single_threaded
from .articulated import (
    FeatureSet, FrameResult, SolveSettings, _view, frame_problem, inverse_right_jacobian, report_frame, solve_frame,
)
from .flips import mirror_angles, mirror_poses
from .geometry import Camera, Pose, rotation_from_vector, vector_from_rotation
from .skeleton import Skeleton, SkeletonPose, quaternion_from_matrix

# Gauss-Newton rounds of the smoothing pass: it starts from tracked poses, so a few do nearly all.
_SMOOTH_ITERATIONS = 4
# A frame that loses track looks this many solved frames back for the depth flip that lost it:
# a bone that came within _SUSPECT_ANGLE_DEG of its branch point there is a suspect.
_BACKTRACK_FRAMES = 10
_SUSPECT_ANGLE_DEG = 20.0
# A suspect's flip is taken when the lost frame then fits this much better (rms ratio). Suspects
# are tried by how much of the lost frame's misfit they carry (the weighted squared residuals of
# the features on the bone and below it, so a parent ranks at or above its children), each with a
# short solve; the first that makes the frame fit again ends the search, and so does _MAX_TRIALS
# without one. On the CMU walk the flip that fitted was the first or second so ordered, where
# nearest-its-branch-point-first needed 7 to 15 trials; ranking by the subtree's rms instead (which
# favours the limb over the root) fitted worse (316 against 288 mm summed over the 6 runs that
# backtracked).
_BACKTRACK_GAIN = 0.7
_TRIAL_ITERATIONS = 8
_MAX_TRIALS = 4
# Restarts run at velocity_damping + _RESTART_DAMPING_STEP * (0, -1, +1, -2, +2, ...) (_restart_dampings).
_RESTART_DAMPING_STEP = 0.1
# The range of restarts the add-on offers (its Restarts setting and the command line's --restarts).
RESTARTS = (1, 9)

__all__ = ["RESTARTS", "SequenceResult", "solve_sequence", "extrapolate", "jitter_mm", "continuous_quaternions"]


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
    unsolved frames and then the lowest objective.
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

    @property
    def solved(self) -> np.ndarray:
        """(F,) bool: frames whose status is "solved"."""
        return self.status == "solved"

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


def _banded_solve(D, U1, U2, b):
    """Solve the symmetric positive definite block system with diagonal blocks D (F, P, P), first
    and second superdiagonal blocks U1 (F-1, P, P), U2 (F-2, P, P) and right side b (F, P), by a
    block Cholesky factorisation that keeps the band (cost linear in F)."""
    F = len(D)
    Linv = np.empty_like(D)
    L1 = np.zeros((max(F - 1, 0),) + D.shape[1:])
    L2 = np.zeros((max(F - 2, 0),) + D.shape[1:])
    for k in range(F):
        S = D[k].copy()
        if k >= 1:
            S -= L1[k - 1] @ L1[k - 1].T
        if k >= 2:
            S -= L2[k - 2] @ L2[k - 2].T
        Linv[k] = np.linalg.inv(np.linalg.cholesky(S))
        if k + 1 < F:
            M = U1[k].T - (L2[k - 1] @ L1[k - 1].T if k >= 1 else 0.0)
            L1[k] = M @ Linv[k].T
        if k + 2 < F:
            L2[k] = U2[k].T @ Linv[k].T
    y = np.empty_like(b)
    for k in range(F):
        r = b[k] - (L1[k - 1] @ y[k - 1] if k >= 1 else 0.0) - (L2[k - 2] @ y[k - 2] if k >= 2 else 0.0)
        y[k] = Linv[k] @ r
    x = np.empty_like(b)
    for k in reversed(range(F)):
        r = y[k] - (L1[k].T @ x[k + 1] if k + 1 < F else 0.0) - (L2[k].T @ x[k + 2] if k + 2 < F else 0.0)
        x[k] = Linv[k].T @ r
    return x


class _Acceleration:
    """Second differences of every local rotation (in the tangent space, exact Jacobians) and of
    the roots' locations, weighted 1 / sigma^2: the smoothing pass's prior over a run of frames."""

    def __init__(self, skeleton: Skeleton, sigma_rad: float, sigma_m: float):
        self.skeleton = skeleton
        self.rot_precision = sigma_rad**-2
        self.loc_precision = sigma_m**-2

    def _terms(self, rotations, locations):
        v = vector_from_rotation(np.swapaxes(rotations[:-1], -1, -2) @ rotations[1:])
        a = v[1:] - v[:-1]
        la = locations[2:] - 2.0 * locations[1:-1] + locations[:-2]
        return v, a, la[:, self.skeleton.roots]

    def cost(self, rotations, locations) -> float:
        _, a, la = self._terms(rotations, locations)
        return 0.5 * (self.rot_precision * np.sum(a * a) + self.loc_precision * np.sum(la * la))

    def add(self, D, U1, U2, g, rotations, locations):
        """Add the rows to the banded normal equations (in place)."""
        sk = self.skeleton
        n = len(sk)
        v, a, la = self._terms(rotations, locations)
        Jv = inverse_right_jacobian(v)
        JvT = np.swapaxes(Jv, -1, -2)
        # d a_k / d delta at frames k-1, k, k+1 (a_k = v_k+1 - v_k, v_k = log(R_k-1^T R_k)).
        blocks = (JvT[:-1], -JvT[1:] - Jv[:-1], Jv[1:])
        F = len(D)
        frames = np.arange(F - 2)[:, None, None, None]
        rows = (3 * np.arange(n)[:, None] + np.arange(3))[None, :, :, None]
        cols = np.swapaxes(rows, -1, -2)
        P = self.rot_precision
        for p in range(3):
            for q in range(p, 3):
                # Block (p, q) of a_k's rows lands between frames k-1+p and k-1+q: diagonal or band.
                target = (D, U1, U2)[q - p]
                target[frames + p, rows, cols] += P * np.swapaxes(blocks[p], -1, -2) @ blocks[q]
            g[p : p + F - 2, : 3 * n] += P * np.einsum("knji,knj->kni", blocks[p], a).reshape(F - 2, 3 * n)
        coeff = (1.0, -2.0, 1.0)
        loc = 3 * n + np.arange(3 * len(sk.roots))
        for p in range(3):
            for q in range(p, 3):
                target = (D, U1, U2)[q - p]
                target[p : p + F - 2, loc, loc] += self.loc_precision * coeff[p] * coeff[q]
            g[p : p + F - 2, 3 * n :] += self.loc_precision * coeff[p] * la.reshape(F - 2, -1)


def _smooth_run(skeleton, problems, poses, focals, acceleration, max_iterations, tolerance, anchor=None, tick=None):
    """Gauss-Newton / Levenberg-Marquardt over consecutive frames jointly: every frame's objective
    (image rows, rest pull, limits) plus the acceleration prior. anchor: the pose of the frame just
    before the run, held fixed (a solve continued from a solved or flipped frame), so the run joins
    it smoothly. tick: called after each iteration; True stops the pass. Returns the smoothed
    poses, or None when stopped."""
    P = skeleton.parameter_count
    F = len(poses)
    fixed = 0 if anchor is None else 1
    R = np.stack(([anchor.rotations] if fixed else []) + [p.rotations for p in poses])
    loc = np.stack(([anchor.locations] if fixed else []) + [p.locations for p in poses])

    def total(R, loc):
        frames = sum(float(pr.objective(SkeletonPose(R[fixed + k], loc[fixed + k]), focals[k])) for k, pr in enumerate(problems))
        return frames + acceleration.cost(R, loc)

    cost = total(R, loc)
    lam = lsq.LAMBDA_INITIAL
    for _ in range(max_iterations):
        D = np.zeros((fixed + F, P, P))
        g = np.zeros((fixed + F, P))
        for k, pr in enumerate(problems):
            A, gk = pr.normal_equations(SkeletonPose(R[fixed + k], loc[fixed + k]), focals[k])
            D[fixed + k], g[fixed + k] = A[:P, :P], gk[:P]
        U1 = np.zeros((fixed + F - 1, P, P))
        U2 = np.zeros((fixed + F - 2, P, P))
        acceleration.add(D, U1, U2, g, R, loc)
        # The anchor does not move: its rows and columns leave the system (its acceleration terms
        # stay in the other frames' blocks and gradients).
        D, U1, U2, g = D[fixed:], U1[fixed:], U2[fixed:], g[fixed:]
        diag = np.diagonal(D, axis1=1, axis2=2)
        floor = 1e-9 * diag.max()
        while True:
            damped = D.copy()
            damped[:, np.arange(P), np.arange(P)] += lam * np.maximum(diag, floor)
            h = _banded_solve(damped, U1, U2, -g)
            n = len(skeleton)
            R_new = R.copy()
            R_new[fixed:] = R[fixed:] @ rotation_from_vector(h[:, : 3 * n].reshape(F, n, 3))
            loc_new = loc.copy()
            loc_new[fixed:, skeleton.roots] += h[:, 3 * n :].reshape(F, -1, 3)
            new_cost = total(R_new, loc_new)
            if new_cost <= cost:
                break
            lam *= lsq.LAMBDA_UP
            if lam > lsq.LAMBDA_MAX:
                return [SkeletonPose(R[fixed + k], loc[fixed + k]) for k in range(F)]
        done = cost - new_cost <= tolerance * F
        R, loc, cost = R_new, loc_new, new_cost
        lam = max(lam * lsq.LAMBDA_DOWN, 1e-12)
        if tick is not None and tick():
            return None
        if done:
            break
    return [SkeletonPose(R[fixed + k], loc[fixed + k]) for k in range(F)]


@single_threaded
def solve_sequence(
    skeleton: Skeleton,
    camera: Camera,
    camera_from_armature: Pose,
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
    progress=None,
) -> SequenceResult:
    """Solve frames in order with warm starts and the velocity prior.

    features: FeatureSet or list of Feature over any frames; frames: the frame numbers to solve
    (default: every frame with features), increasing; initial: a pose taken as solved on the frame
    before the first (the armature's current pose, or a frame the user flipped), else the first
    frame starts cold; initial_sigma_scale: how much looser the first frame is held to
    ``initial`` than a frame to a solved one (1 for a solved or flipped frame; a pose set by hand
    to within some degrees per bone wants about 2: on the CMU walk posed within 10 degrees, 42 mm
    mean joint error over 60 frames against 52 mm at 1); backtrack: when a frame loses track (rms
    above ``recover_factor`` sigmas), look back for the limb that crossed its depth branch point
    on the wrong side and flip it there (``SequenceResult.corrections``); restarts: when the
    forward pass loses track, run it again at other velocity damping, up to this many passes,
    and keep the pass the smoothing objective scores lowest (module docstring;
    ``SequenceResult.restarts``), for up to K times the time; track_recover_factor: recover a
    frame (re-solve it without its prior) from this many sigmas of image rms when below
    ``settings.recover_factor``, which still marks it lost (None: from recover_factor; 1.6 suits
    long runs of clean lines, not tracked ones: module docstring, Drift); progress: called as
    progress(done, total) after each frame, and may return True to stop (the frames solved so
    far are returned, without the smoothing pass; during a restart, the best complete pass so
    far); each pass counts as many steps as the frames, and with ``smooth`` the smoothing pass
    counts as many again (total is (passes + 1) times the frames; passes is ``restarts``, or
    fewer when the dampings inside [0, 1] run out, and 1 from the end of a first pass that never
    lost track: the total then shrinks), and True there too returns the frames unsmoothed.
    Returns a SequenceResult.
    """
    settings = SolveSettings() if settings is None else settings
    fs = features if isinstance(features, FeatureSet) else FeatureSet.from_features(skeleton, features)
    frames = fs.frames if frames is None else np.asarray(frames, dtype=np.int64)
    if frames.ndim != 1 or np.any(np.diff(frames) <= 0):
        raise ValueError("frames must be a 1-D array of increasing frame numbers")
    if not 0.0 <= velocity_damping <= 1.0:
        raise ValueError(f"velocity_damping must be in [0, 1], got {velocity_damping!r}")
    if not (smooth_sigma_rad > 0.0 and smooth_sigma_m > 0.0):
        raise ValueError("smooth_sigma_rad and smooth_sigma_m must be positive")
    if not initial_sigma_scale > 0.0:
        raise ValueError(f"initial_sigma_scale must be positive, got {initial_sigma_scale!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"restarts must be a whole number of at least 1, got {restarts!r}")
    if track_recover_factor is not None and not (isinstance(track_recover_factor, (int, float, np.number))
                                                 and not isinstance(track_recover_factor, bool) and track_recover_factor > 0.0):
        raise ValueError(f"track_recover_factor must be a positive number of sigmas or None, got {track_recover_factor!r}")
    # Frames are recovered from track_recover_factor; lost (backtracking, restarts) from recover_factor.
    tracking = settings if track_recover_factor is None else dataclasses.replace(
        settings, recover_factor=min(settings.recover_factor, float(track_recover_factor)))
    by_frame = {int(k): np.flatnonzero(fs.frame == k) for k in frames}

    def solve(k, history, settings=settings, looser=1.0, damping=velocity_damping):
        prior, scale = extrapolate(history, k, damping)
        return solve_frame(
            skeleton, camera, camera_from_armature, fs.select(by_frame[k]), prior,
            frame=k, prior_scale=looser * scale, mode=mode, settings=settings,
        )

    view = _view(camera, camera_from_armature, settings.solve_focal)

    def flipped(result, bone):
        """``result`` with ``bone`` on its other depth branch, every joint's image kept."""
        pose = _flipped_pose(skeleton, result.pose, camera_from_armature, bone, settings)
        sub = fs.select(by_frame[result.frame])
        problem = frame_problem(skeleton, view, sub, mode, settings, pose)
        return report_frame(skeleton, view, sub, result.frame, problem, pose, result.camera.focal_px, result.iterations,
                            result.bone_method, settings, recovered=result.recovered)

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
            if recent and recent[-1].recovered:
                # A recovered frame jumped off the motion before it: no velocity across the jump.
                history = history[-1:]
            # Until a frame is solved, the prior is ``initial`` itself.
            result = solve_damped(k, history, settings=tracking, looser=initial_sigma_scale if start and not recent else 1.0)
            lost = _lost(result, settings)
            # One search per run of lost frames: a run that one search cannot explain by a flip is
            # lost to its features (a bad tracked line), and the search would only repeat itself.
            if backtrack and lost and not searched and len(solved) >= 2:
                past = solved[-_BACKTRACK_FRAMES:]
                # Not back across a recovered frame: the frames before its jump are another motion
                # (and their velocity would come back into the trials' priors).
                jumps = [j for j, i in enumerate(past) if results[i].recovered]
                past = past[jumps[-1]:] if jumps else past
                features = fs.select(by_frame[k])
                fix = _backtracked(skeleton, camera_from_armature, [results[i] for i in past], result, features, solve_damped,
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

    acceleration = _Acceleration(skeleton, smooth_sigma_rad, smooth_sigma_m)
    kept, best, scored, stopped = None, None, [], False
    for r, damping in enumerate(dampings):
        results, corrections, stopped = track(damping, r * len(frames))
        if stopped:
            if kept is None:
                # Stopped in the first pass: the frames solved so far.
                frames, kept = frames[: len(results)], (results, corrections)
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
        objective = _run_objective(skeleton, camera, camera_from_armature, fs, frames, by_frame, results, mode, settings,
                                   acceleration, anchor)
        scored.append((damping, objective))
        # Fewer unsolved frames first: a pass cannot rank higher by leaving a frame out.
        rank = (sum(not x.solved for x in results), objective)
        if best is None or rank < best:
            kept, best = (results, corrections), rank
    results, corrections = kept

    # A stopped solve is wanted back at once: its frames come unsmoothed.
    if smooth and results and not stopped:
        F = len(frames)
        offset = len(dampings) * F
        tick = None if progress is None else (lambda fraction: progress(offset + min(int(F * fraction), F), total))
        smoothed = _smoothed(skeleton, camera, camera_from_armature, fs, frames, by_frame, results, mode, settings,
                             acceleration, start[0] if start else None, tick)
        if smoothed is not None:
            results = smoothed
    return dataclasses.replace(_stacked(frames, results, len(skeleton)), corrections=corrections, restarts=scored)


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


def _run_objective(skeleton, camera, camera_from_armature, fs, frames, by_frame, results, mode, settings, acceleration,
                   anchor=None):
    """The smoothing pass's objective (``_smooth_run``'s) of a forward pass's poses: every solved
    frame's image rows, rest pull and limits, plus the acceleration prior over each run of three or
    more consecutive solved frames (``_smoothed``'s runs), a run that starts right after ``anchor``
    ((frame, pose), ``initial``) joined to it as the pass holds it. Unsolved frames add nothing:
    passes are ranked by how many frames they leave unsolved first (``solve_sequence``)."""
    view = _view(camera, camera_from_armature, False)
    solved = np.array([r.solved for r in results], dtype=bool)
    total = 0.0
    for i, r in enumerate(results):
        if solved[i]:
            sub = fs.select(by_frame[int(frames[i])])
            total += float(frame_problem(skeleton, view, sub, mode, settings, r.pose).objective(r.pose, r.camera.focal_px))
    for run in _runs(frames, solved):
        if len(run) < 3:
            continue
        poses = [results[i].pose for i in run]
        if anchor is not None and int(frames[run[0]]) == anchor[0] + 1:
            poses = [anchor[1]] + poses
        total += float(acceleration.cost(np.stack([p.rotations for p in poses]), np.stack([p.locations for p in poses])))
    return float(total)


def _flipped_pose(skeleton, pose, camera_from_armature, bone, settings):
    """``pose`` with ``bone`` on its other depth branch (``flips.mirror_poses``)."""
    flip = np.zeros((1, len(skeleton)), dtype=bool)
    flip[0, bone] = True
    return mirror_poses(skeleton, pose, camera_from_armature, flip, settings.limit_sigma_rad)[0][0]


def _lost(result: FrameResult, settings: SolveSettings) -> bool:
    """A solved frame whose image no longer fits: rms above recover_factor noise sigmas."""
    return result.solved and result.rms_px > settings.recover_factor * settings.feature_sigma_px


def _backtracked(skeleton, camera_from_armature, past, lost, features, solve, flipped, settings, tracking=None):
    """A lost frame after a wrong depth branch: a limb that swung through the plane parallel to the
    image (its branch point, where its two mirror poses meet) was carried on the wrong side, and
    frames later its joint limits or its children no longer let the image fit.

    past: the last solved FrameResults before ``lost``; features: the lost frame's FeatureSet
    (``lost.residuals_px`` is in its order). Each bone that came within
    _SUSPECT_ANGLE_DEG of its branch point there, and carries some of the misfit, is flipped from
    that frame on (its mirror pose, which keeps the image of every joint) and the lost frame
    re-solved from that history; the suspect that fits clearly best (_BACKTRACK_GAIN) is kept.
    flipped(result, bone): the FrameResult with the bone flipped; tracking: the settings the
    lost frame is re-solved with once a flip is chosen, as the pass solves its frames
    (``solve_sequence``'s, with track_recover_factor; None: ``settings``). Returns (result, the
    flipped past frames, bone) or None."""
    angles = np.degrees(np.stack([mirror_angles(skeleton, r.pose, camera_from_armature) for r in past]))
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
        history = [(r.frame, _flipped_pose(skeleton, r.pose, camera_from_armature, bone, settings) if i >= first else r.pose)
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


def _runs(frames, solved):
    """Index ranges of consecutive solved frames (frame numbers one apart)."""
    runs, start = [], 0
    while start < len(frames):
        if not solved[start]:
            start += 1
            continue
        stop = start
        while stop + 1 < len(frames) and solved[stop + 1] and frames[stop + 1] == frames[stop] + 1:
            stop += 1
        runs.append(range(start, stop + 1))
        start = stop + 1
    return runs


def _smoothed(skeleton, camera, camera_from_armature, fs, frames, by_frame, results, mode, settings, acceleration, anchor=None,
              tick=None):
    """The smoothing pass over each run of three or more consecutive solved frames; FrameResults
    rebuilt at the smoothed poses. anchor: (frame, pose) taken as solved before the first frame
    (``solve_sequence``'s ``initial``): a run starting right after it joins it smoothly. tick:
    called as tick(fraction of the pass done) after each iteration and each rebuilt frame; True
    stops the pass, which then returns None."""
    view = _view(camera, camera_from_armature, False)
    results = list(results)
    runs = [run for run in _runs(frames, np.array([r.solved for r in results])) if len(run) >= 3]
    # Per run, its iterations count as much as rebuilding its frames.
    units = max(sum(2 * len(run) for run in runs), 1)
    done = 0

    def step(amount):
        nonlocal done
        done += amount
        return tick is not None and bool(tick(done / units))

    for run in runs:
        per_iteration = len(run) / _SMOOTH_ITERATIONS
        iterated = 0

        def iteration():
            nonlocal iterated
            iterated += 1
            return step(per_iteration)

        subsets = [fs.select(by_frame[int(frames[i])]) for i in run]
        problems = [frame_problem(skeleton, view, sub, mode, settings, results[i].pose) for sub, i in zip(subsets, run)]
        focals = [results[i].camera.focal_px for i in run]
        held = anchor[1] if anchor is not None and int(frames[run[0]]) == anchor[0] + 1 else None
        poses = _smooth_run(skeleton, problems, [results[i].pose for i in run], focals, acceleration,
                            _SMOOTH_ITERATIONS, settings.cost_tolerance, held, iteration)
        # A run that converged early still counts its iterations in full.
        if poses is None or step((_SMOOTH_ITERATIONS - iterated) * per_iteration):
            return None
        for sub, i, pr, pose, f in zip(subsets, run, problems, poses, focals):
            results[i] = report_frame(skeleton, view, sub, int(frames[i]), pr, pose, f, results[i].iterations,
                                      results[i].bone_method, settings, results[i].bone_status == "ambiguous",
                                      recovered=results[i].recovered)
            if step(1):
                return None
    return results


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
