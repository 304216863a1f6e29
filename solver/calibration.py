"""A second camera calibrated from the person: the skeleton, with its known bone lengths, is the
calibration object.

``calibrate_camera``: with the first view's camera fixed, the second camera's pose (and, when
asked, its focal length) and every chosen frame's pose by one bundle adjustment (Levenberg-
Marquardt over the six camera parameters and all the poses: the frames' blocks eliminated by a
Schur complement, so a step costs one small solve per frame and one 6 x 6 (7 x 7) solve). Its
start: a camera the caller gives (a guess, one solved with Blender's tracker, one placed by
hand), or one found from the two views' own single-view solves: the body the second view solves
in its own camera's frame, aligned with the body the first view solves (over every joint, and over
the torso's alone, which a wrong limb branch leaves alone), each alignment then tried on the joint
solve of the first frames; the poses start from the joint solve with the starting camera. A
calibration is usable when its image rms is within ``max_rms_px``: one that does not fit (a
mirrored or a wrong solution, features of another person) is reported, not used.

``frame_offset``: the whole frames to add to the second view's frame numbers to bring them onto
the first's: the candidate whose joint solve (with the second camera as calibrated) fits the
image best. (The joints' speeds of each view's own single-view solve, aligned as Pose2Sim does,
did not single it out on the walk: docs/decisions/solver.md.) ``calibrate_and_synchronise``
alternates the two.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import lsq
from .blas import single_threaded
from .features import FeatureSet, checked_features
from .frame import View
from .geometry import Camera, Pose, rotation_from_vector
from .objective import ImageRows, Priors
from .sequence import solve_sequence
from .settings import SolveSettings
from .skeleton import Skeleton, SkeletonPose

__all__ = ["CalibrationResult", "calibrate_camera", "calibrate_and_synchronise", "camera_moved", "frame_offset", "aligned_camera"]

# A calibration whose image rms is above this (pixels) does not fit: reported, not used.
MAX_CALIBRATION_RMS_PX = 3.0
# Frames of the joint solve that score each starting alignment.
_TRIAL_FRAMES = 15
_BUNDLE_ITERATIONS = 30
_BUNDLE_ROUNDS = 2
# Frames of the joint solve that score each candidate frame offset.
_OFFSET_FRAMES = 20


@dataclass(frozen=True)
class CalibrationResult:
    """The second camera from the person.

    status: "calibrated" (fits: usable) or "did_not_fit" (rms above max_rms_px: reported, not
    used); message says which and by how much; camera_from_armature: Pose, the second camera's
    armature-to-camera transform; focal_px: its focal length (the given one unless solved);
    rms_px: image rms over both views' features of the frames; view_rms_px: (2,) each view's;
    frames: (F,) frame numbers used; poses: SkeletonPose (F, N) the poses solved with it;
    iterations: bundle-adjustment iterations; start: the camera_from_armature it started from.
    """

    status: str
    message: str
    camera_from_armature: Pose
    focal_px: float
    rms_px: float
    view_rms_px: np.ndarray
    frames: np.ndarray
    poses: SkeletonPose
    iterations: int
    start: Pose

    @property
    def usable(self) -> bool:
        return self.status == "calibrated"


def camera_moved(camera_from_armature: Pose, step) -> Pose:
    """The transform after the camera's own motion ``step`` (6,): camera-frame points become
    ``exp(w) X + s`` (w, then s), the columns ``ImageRows.linearise(camera_columns=True)`` adds."""
    turn = rotation_from_vector(np.asarray(step[:3], dtype=float))
    return Pose(turn @ camera_from_armature.R, turn @ camera_from_armature.t + np.asarray(step[3:6], dtype=float))


def aligned_camera(first_joints, second_joints, weights=None) -> Pose:
    """camera_from_armature (R, t) minimising sum w |R a + t - b|^2 over joints a of the first
    view's body (armature space) and b of the second's (its camera's frame), (K, 3) each (Kabsch)."""
    a, b = np.asarray(first_joints, dtype=float), np.asarray(second_joints, dtype=float)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    ca, cb = w @ a / w.sum(), w @ b / w.sum()
    H = ((a - ca) * w[:, None]).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return Pose(R, cb - R @ ca)


def _joints(skeleton, poses):
    H, T = skeleton.joints(poses)
    return np.concatenate([H, T], axis=-2)


def _solved_joints(skeleton, result):
    return _joints(skeleton, SkeletonPose(np.stack([r.pose.rotations for r in result.results]), result.locations))


def _own_solve(skeleton, camera, cfa, features, frames, settings):
    """A single-view solve of ``frames`` from a cold start, smoothed."""
    return solve_sequence(skeleton, camera, cfa, features, frames, settings=settings, smooth=True)


def _shifted(features: FeatureSet, offset: int) -> FeatureSet:
    return dataclasses.replace(features, frame=features.frame + int(offset))


class _Bundle:
    """The bundle adjustment's objective over (poses (F,), second camera, its focal length)."""

    def __init__(self, skeleton, settings, first: View, camera2: Camera, sets1, sets2, solve_focal):
        self.skeleton = skeleton
        self.settings = settings
        self.camera2 = camera2
        self.sets2 = sets2
        self.solve_focal = solve_focal
        sigma = settings.feature_sigma_px
        self.rows1 = [ImageRows(skeleton, first, fs, sigma) for fs in sets1]
        self.focal1 = first.camera.focal_px
        self.priors = Priors(skeleton, settings, None, 1.0, first)
        self.E = 6 + int(solve_focal)

    def rows2(self, cfa, focal):
        view = View(self.camera2.with_focal(focal), cfa.R, cfa.t, self.solve_focal)
        return [ImageRows(self.skeleton, view.with_features(fs), fs, self.settings.feature_sigma_px) for fs in self.sets2]

    def cost(self, state) -> float:
        poses, cfa, focal, rows2 = state
        if not focal > 0.0:
            return np.inf
        total = 0.0
        for pose, r1, r2 in zip(poses, self.rows1, rows2):
            for rows, f in ((r1, self.focal1), (r2, focal)):
                r, ok = rows.residuals(pose, f)
                if not ok:
                    return np.inf
                total += 0.5 * float(rows.weights @ (r * r))
            total += float(self.priors.cost(pose, self.focal1))
        return total if np.isfinite(total) else np.inf

    def linearise(self, state):
        poses, cfa, focal, rows2 = state
        P = self.skeleton.parameter_count
        D, B, g = [], [], []
        C = np.zeros((self.E, self.E))
        gc = np.zeros(self.E)
        for pose, r1, r2 in zip(poses, self.rows1, rows2):
            A, gk = _normal(r1, pose, self.focal1)
            r, J = r2.linearise(pose, focal, camera_columns=True)
            A2, g2 = lsq.normal_equations(J, r, r2.weights)
            A = A + A2[:P, :P]
            gk = gk + g2[:P]
            self.priors.add(A, gk, pose, self.focal1)
            D.append(A)
            B.append(A2[:P, P:])
            g.append(gk)
            C += A2[P:, P:]
            gc += g2[P:]
        return np.stack(D), np.stack(B), C, np.stack(g), gc

    def step(self, state, system, lam):
        poses, cfa, focal, _ = state
        D, B, C, g, gc = system
        P = D.shape[-1]
        largest = max(float(np.diagonal(D, axis1=1, axis2=2).max()), float(C.diagonal().max()))
        Dd = D.copy()
        Dd[:, np.arange(P), np.arange(P)] += lsq.damping(np.diagonal(D, axis1=1, axis2=2), lam, largest)
        Cd = C + np.diag(lsq.damping(C.diagonal(), lam, largest))
        # Schur complement on the camera: the frames' blocks eliminated.
        DinvB = np.linalg.solve(Dd, B)
        Dinvg = np.linalg.solve(Dd, g[..., None])[..., 0]
        S = Cd - np.einsum("kpi,kpj->ij", B, DinvB)
        hc = np.linalg.solve(S, -(gc - np.einsum("kpi,kp->i", B, Dinvg)))
        hk = -Dinvg - DinvB @ hc
        new_poses = [self.skeleton.apply_step(p, h) for p, h in zip(poses, hk)]
        new_cfa = camera_moved(cfa, hc[:6])
        new_focal = focal + hc[6] if self.solve_focal else focal
        return np.concatenate([hk.ravel(), hc]), (new_poses, new_cfa, new_focal, self.rows2(new_cfa, new_focal))

    def view_rms(self, state):
        """(rms over both views, (2,) each view's), as FrameResult.rms_px weighs features."""
        poses, cfa, focal, rows2 = state
        sums = np.zeros((2, 2))
        for pose, r1, r2 in zip(poses, self.rows1, rows2):
            for v, (rows, f) in enumerate(((r1, self.focal1), (r2, focal))):
                res = rows.feature_rms(rows.residuals(pose, f)[0])
                w = rows.feature_weight * rows.feature_endpoints
                sums[v] += (np.sum(w * res**2), np.sum(w))
        return float(np.sqrt(sums[:, 0].sum() / sums[:, 1].sum())), np.sqrt(sums[:, 0] / sums[:, 1])


def _normal(rows, pose, focal):
    r, J = rows.linearise(pose, focal)
    return lsq.normal_equations(J, r, rows.weights)


def _starts(skeleton, camera, cfa, f1, camera2, f2, frames, settings):
    """Starting second cameras from the two single-view solves: the second body (solved through a
    camera held like the first, so it stands upright) aligned with the first over every joint and
    over the torso's (bones at most two below a root), each frame's and all frames' together."""
    own1 = _own_solve(skeleton, camera, cfa, f1, frames, settings)
    own2 = _own_solve(skeleton, camera2, cfa, f2, frames, settings)
    ok = own1.solved & own2.solved
    a = _solved_joints(skeleton, own1)[ok]
    b = _solved_joints(skeleton, own2)[ok] @ cfa.R.T + cfa.t
    torso = np.concatenate([skeleton.depth <= 2, skeleton.depth <= 2])  # heads, then tails (``_joints``)
    return [aligned_camera(a.reshape(-1, 3), b.reshape(-1, 3)), aligned_camera(a[:, torso].reshape(-1, 3), b[:, torso].reshape(-1, 3))]


@single_threaded
def calibrate_camera(skeleton: Skeleton, camera: Camera, camera_from_armature: Pose, features, camera2: Camera, features2,
                     frames=None, *, start: Pose | None = None, solve_focal: bool = False, settings: SolveSettings | None = None,
                     frame_offset: int = 0, max_rms_px: float = MAX_CALIBRATION_RMS_PX) -> CalibrationResult:
    """The second camera's camera_from_armature (and focal length with ``solve_focal``) from the
    person seen by both views, the first view's camera and transform fixed (one each).

    features, features2: each view's FeatureSet (or list of Feature); frames: the frames to use
    (default every frame both views have features on, after the offset; 30 to 60 frames of
    varied motion do); start: a guess at the second camera (None: found from the single-view
    solves, ``_starts``); camera2: its intrinsics (focal_px the start when solved);
    frame_offset: added to the second view's frame numbers (``frame_offset``). Returns a
    CalibrationResult; its status says whether it fits.
    """
    settings = SolveSettings() if settings is None else settings
    f1 = checked_features(skeleton, features)
    f2 = _shifted(checked_features(skeleton, features2), frame_offset)
    common = np.intersect1d(f1.frames, f2.frames)
    frames = common if frames is None else np.intersect1d(np.asarray(frames, dtype=np.int64), common)
    if len(frames) < 2:
        raise ValueError(f"the two views share {len(frames)} frames with features: calibration needs some of the same frames in both"
                         + (f" (after a frame offset of {frame_offset})" if frame_offset else ""))
    if start is None:
        trial = frames[:_TRIAL_FRAMES]
        scored = []
        for guess in _starts(skeleton, camera, camera_from_armature, f1, camera2, f2, frames, settings):
            joint = solve_sequence(skeleton, [camera, camera2], [camera_from_armature, guess], [f1, f2], trial, settings=settings)
            scored.append((float(np.mean(joint.rms_px)), guess))
        start = min(scored, key=lambda s: s[0])[1]
    first = View.of(camera, camera_from_armature, False)
    bundle = _Bundle(skeleton, settings, first, camera2, [f1.at_frame(int(k)) for k in frames], [f2.at_frame(int(k)) for k in frames],
                     solve_focal)
    cfa, focal, state, cost, iterations = start, camera2.focal_px, None, np.inf, 0
    # Twice: the poses of a joint solve through a camera still off can sit on a limb's wrong
    # branch, which the adjustment cannot leave; solved again through its camera, they are not.
    for _ in range(_BUNDLE_ROUNDS):
        joint = solve_sequence(skeleton, [camera, camera2.with_focal(focal)], [camera_from_armature, cfa], [f1, f2], frames,
                               settings=settings, smooth=True)
        trial = ([r.pose for r in joint.results], cfa, focal, bundle.rows2(cfa, focal))
        trial, trial_cost, used, _ = lsq.levenberg_marquardt(
            trial, bundle.cost(trial), bundle.linearise, bundle.step, bundle.cost,
            lambda h, cost, new_cost: np.abs(h).max() <= settings.step_tolerance or cost - new_cost <= 1e-6 * max(cost, 1.0),
            _BUNDLE_ITERATIONS)
        iterations += used
        if trial_cost < cost:
            state, cost = trial, trial_cost
        _, cfa, focal, _ = state
    poses, cfa, focal, _ = state
    rms, view_rms = bundle.view_rms(state)
    fits = rms <= max_rms_px
    message = (f"second camera calibrated from {len(frames)} frames: rms {rms:.3g} px ({view_rms[0]:.3g}, {view_rms[1]:.3g} per view), "
               f"{iterations} iterations" if fits else
               f"the calibration does not fit: rms {rms:.3g} px over {len(frames)} frames is above {max_rms_px:g} px "
               f"({view_rms[0]:.3g}, {view_rms[1]:.3g} per view); check that both clips show the same take, in step "
               "(the frame offset), and the features' bones (left and right)")
    stacked = SkeletonPose(np.stack([p.rotations for p in poses]), np.stack([p.locations for p in poses]))
    return CalibrationResult("calibrated" if fits else "did_not_fit", message, cfa, float(focal), rms, view_rms, np.asarray(frames),
                             stacked, iterations, start)


@single_threaded
def frame_offset(skeleton: Skeleton, camera: Camera, camera_from_armature: Pose, features, camera2: Camera, camera_from_armature2: Pose,
                 features2, candidates=range(-8, 9), *, window: int = _OFFSET_FRAMES, settings: SolveSettings | None = None):
    """The whole frames to add to the second view's frame numbers to bring them onto the first's,
    with the second camera at ``camera_from_armature2`` (a calibration, even one made out of step:
    ``calibrate_and_synchronise``): (offset, {candidate: the joint solve's mean image rms over the
    first ``window`` frames the views then share}). Candidates that leave fewer than ``window``
    common frames are not scored; ValueError when none is."""
    settings = SolveSettings() if settings is None else settings
    f1, f2 = checked_features(skeleton, features), checked_features(skeleton, features2)
    scores = {}
    for d in candidates:
        moved = _shifted(f2, d)
        common = np.intersect1d(f1.frames, moved.frames)[:window]
        if len(common) < window:
            continue
        joint = solve_sequence(skeleton, [camera, camera2], [camera_from_armature, camera_from_armature2], [f1, moved], common,
                               settings=settings)
        scores[int(d)] = float(np.mean(joint.rms_px))
    if not scores:
        raise ValueError(f"no candidate frame offset leaves the two views {window} common frames with features")
    return min(scores, key=scores.get), scores


def calibrate_and_synchronise(skeleton: Skeleton, camera: Camera, camera_from_armature: Pose, features, camera2: Camera, features2,
                              frames=None, *, start: Pose | None = None, candidates=range(-8, 9), solve_focal: bool = False,
                              settings: SolveSettings | None = None, max_rounds: int = 3):
    """The second camera and the frame offset together: calibrated in step as given (offset 0),
    the offset the joint solve then fits best (``frame_offset``) and, when that is another, the
    calibration again at it, until the offset stays (at most ``max_rounds`` calibrations).
    A 3-frame offset at 40 fps leaves the first calibration a degree or two off (rms ~5 px), close
    enough for the offset's residuals to single it out. Returns (CalibrationResult, offset,
    {candidate: rms} of the last search)."""
    offset, scores = 0, {}
    for _ in range(max_rounds):
        result = calibrate_camera(skeleton, camera, camera_from_armature, features, camera2, features2, frames, start=start,
                                  solve_focal=solve_focal, settings=settings, frame_offset=offset)
        found, scores = frame_offset(skeleton, camera, camera_from_armature, features, camera2.with_focal(result.focal_px),
                                     result.camera_from_armature, features2, candidates, settings=settings)
        if found == offset:
            break
        # The calibration out of step is nearer the camera than the start was.
        offset, start = found, result.camera_from_armature
    return result, offset, scores
