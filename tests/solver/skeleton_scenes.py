"""Test scenes for the skeleton solver: a tiny BVH reader, the CMU walk as a Blender-style armature,
cameras around it and synthetic feature lines. Test helpers only (the product never reads BVH)."""
from __future__ import annotations

import inspect
import os
from dataclasses import dataclass

import numpy as np
import pytest

from video_animation_studio.solver import Camera, Pose
from video_animation_studio.solver import sequence, smoothing
from video_animation_studio.solver import FeatureSet, SolveSettings
from video_animation_studio.solver.frame import Frame, View, frame_problem
from video_animation_studio.solver.blas import single_threaded
from video_animation_studio.solver.geometry import project_points, rotation_from_vector, vector_from_rotation
from video_animation_studio.solver.skeleton import Skeleton, SkeletonPose, rest_matrices_from_bones

WALK_BVH = os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data", "cmu_131_01_walk.bvh")

# BVH is Y up, Z forward; Blender's importer (axis_forward='-Z', axis_up='Y') maps it to Z up.
BLENDER_FROM_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class Bvh:
    names: list          # joint names
    parents: np.ndarray  # (J,) parent joint index, -1 for the root
    offsets: np.ndarray  # (J, 3) rest offset from the parent joint, BVH units and axes
    channels: list       # per joint, channel names in file order
    end_sites: dict      # joint index -> (3,) end-site offset
    motion: np.ndarray   # (F, C) channel values, degrees for rotations
    frame_time: float


def read_bvh(path) -> Bvh:
    tokens = open(path).read().split()
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack, pos = [], 0
    while tokens[pos] != "MOTION":
        tok = tokens[pos]
        if tok in ("ROOT", "JOINT"):
            names.append(tokens[pos + 1])
            parents.append(stack[-1] if stack else -1)
            pos += 2
        elif tok == "End":
            assert tokens[pos + 1] == "Site" and tokens[pos + 2] == "{" and tokens[pos + 3] == "OFFSET"
            end_sites[stack[-1]] = np.array(tokens[pos + 4 : pos + 7], dtype=float)
            assert tokens[pos + 7] == "}"
            pos += 8
        elif tok == "{":
            stack.append(len(names) - 1)
            pos += 1
        elif tok == "}":
            stack.pop()
            pos += 1
        elif tok == "OFFSET":
            offsets.append(np.array(tokens[pos + 1 : pos + 4], dtype=float))
            pos += 4
        elif tok == "CHANNELS":
            k = int(tokens[pos + 1])
            channels.append(tokens[pos + 2 : pos + 2 + k])
            pos += 2 + k
        elif tok == "HIERARCHY":
            pos += 1
        else:
            raise ValueError(f"unexpected BVH token {tok!r}")
    n_frames = int(tokens[pos + 2])
    frame_time = float(tokens[pos + 5])
    motion = np.array(tokens[pos + 6 :], dtype=float).reshape(n_frames, -1)
    assert motion.shape[1] == sum(len(c) for c in channels)
    return Bvh(names, np.array(parents), np.array(offsets), channels, end_sites, motion, frame_time)


def _axis_rotation(axis, degrees):
    return rotation_from_vector(np.eye(3)[_AXES[axis]] * np.radians(degrees)[..., None])


def bvh_local_transforms(bvh: Bvh):
    """Per frame and joint: rotation (F, J, 3, 3) and translation (F, J, 3) in BVH axes."""
    F, J = bvh.motion.shape[0], len(bvh.names)
    R = np.broadcast_to(np.eye(3), (F, J, 3, 3)).copy()
    T = np.broadcast_to(bvh.offsets, (F, J, 3)).copy()
    col = 0
    for j, chans in enumerate(bvh.channels):
        for c in chans:
            values = bvh.motion[:, col]
            if c.endswith("position"):
                T[:, j, _AXES[c[0]]] += values
            else:
                R[:, j] = R[:, j] @ _axis_rotation(c[0], values)
            col += 1
    return R, T


def bvh_world_joints(bvh: Bvh):
    """Textbook BVH forward kinematics: (F, J, 3) joint positions and (F, J, 3, 3) frames, BVH axes."""
    R, T = bvh_local_transforms(bvh)
    G = np.empty_like(R)
    P = np.empty_like(T)
    for j, p in enumerate(bvh.parents):
        if p < 0:
            G[:, j], P[:, j] = R[:, j], T[:, j]
        else:
            G[:, j] = G[:, p] @ R[:, j]
            P[:, j] = P[:, p] + np.einsum("fij,fj->fi", G[:, p], T[:, j])
    return P, G


@dataclass
class WalkRig:
    skeleton: Skeleton
    lined: np.ndarray        # (N,) bool: bone spans two real joints, so a feature line can be drawn on it
    poses: SkeletonPose      # (F,) ground-truth local poses, Blender convention
    joints: np.ndarray       # (F, J, 3) ground-truth joints (bone heads and leaf tails), armature space
    fps: float


# Joints that carry channels in this BVH but that CMU's skeleton never moves (the pelvis and
# clavicle offsets and the hand bases): locked, as a rigger would lock them in Blender.
FIXED_JOINTS = ("LHipJoint", "RHipJoint", "LeftCollar", "RightCollar", "lhand", "rhand")


# Textbook ranges of motion (degrees) on this rig's bone axes: with Blender's zero-roll frames the
# limbs' X axes point sideways (bending forward and back is about X: the knees bend positive, the
# elbows negative, the hips flex negative), Z bends sideways and Y twists about the bone.
_RANGES = {
    "Hip": ((-125.0, 20.0), (-50.0, 50.0), (-45.0, 45.0)),
    "Knee": ((-5.0, 150.0), (-30.0, 30.0), (-50.0, 50.0)),
    "Ankle": ((-50.0, 35.0), (-30.0, 30.0), (-60.0, 60.0)),
    "Toe": ((-60.0, 60.0), (-20.0, 20.0), (-30.0, 30.0)),
    "lowerback": ((-30.0, 45.0), (-30.0, 30.0), (-30.0, 30.0)),
    "Chest": ((-30.0, 30.0), (-30.0, 30.0), (-30.0, 30.0)),
    # Named on their own: "Chest2" and "lowerneck" do not end in "Chest" or "Neck", and without
    # limits the upper spine (Chest2 has no line of its own) twisted freely: the shoulders' line
    # then came out on its mirror, the torso turned up to 155 degrees over the 300-frame bench walk.
    "Chest2": ((-30.0, 30.0), (-30.0, 30.0), (-30.0, 30.0)),
    "lowerneck": ((-45.0, 60.0), (-60.0, 60.0), (-45.0, 45.0)),
    "Neck": ((-45.0, 60.0), (-60.0, 60.0), (-45.0, 45.0)),
    "Head": ((-45.0, 45.0), (-60.0, 60.0), (-45.0, 45.0)),
    "Elbow": ((-150.0, 5.0), (-90.0, 90.0), (-80.0, 80.0)),
}


# How far each joint usually turns from rest about X, Y, Z (degrees): walking swings the limbs
# forwards and back (X) and turns them little sideways (Z) or about themselves (Y).
_REACH = {
    "Hip": (60.0, 25.0, 15.0),
    "Knee": (90.0, 5.0, 25.0),
    "Ankle": (30.0, 10.0, 30.0),
    "Toe": (30.0, 5.0, 10.0),
    "lowerback": (15.0, 10.0, 10.0),
    "Chest": (15.0, 10.0, 10.0),
    "Chest2": (10.0, 10.0, 10.0),
    "Neck": (20.0, 20.0, 10.0),
    "Head": (20.0, 20.0, 10.0),
    "Shoulder": (45.0, 45.0, 45.0),
    "Elbow": (60.0, 10.0, 40.0),
    "Wrist": (40.0, 30.0, 40.0),
}


def _by_name(names, table, default):
    out = np.full((len(names), 3), default, dtype=float)
    for i, name in enumerate(names):
        for key, values in table.items():
            if name.endswith(key) or name == key:
                out[i] = values
    return out


def walk_rest_sigmas(names):
    """(N, 3) radians from ``_REACH``; bones it does not name (hands, collars) reach one radian."""
    return np.radians(_by_name(names, _REACH, np.degrees(1.0)))


def walk_limits(names):
    """Joint limits a rigger would set: the fixed joints locked, the rest from ``_RANGES``."""
    lower = np.full((len(names), 3), -np.inf)
    upper = np.full((len(names), 3), np.inf)
    for i, name in enumerate(names):
        if name in FIXED_JOINTS:
            lower[i] = upper[i] = 0.0
            continue
        if name.endswith(HINGES):
            lower[i, 1:] = upper[i, 1:] = 0.0
        for key, ranges in _RANGES.items():
            if name.endswith(key) or name == key:
                lower[i, 0], upper[i, 0] = np.radians(ranges[0])
                if not name.endswith(HINGES):
                    lower[i, 1:], upper[i, 1:] = np.radians(np.array(ranges[1:])).T
    return lower, upper


HINGES = ("Knee", "Elbow", "Toe")


def _hinge_rolls(names, C, R_bl):
    """Bone rolls that put each hinge's bend axis on the bone's X, as a rigger sets a knee's roll
    before locking its Y and Z. The axis is the capture's own: CMU's knees, elbows and toes turn
    about one fixed axis, found here as the principal direction of their rotation vectors."""
    rolls = np.zeros(len(names))
    for i, name in enumerate(names):
        if name.endswith(HINGES):
            rv = vector_from_rotation(C[i].T @ R_bl[:, i] @ C[i])
            axis = np.linalg.svd(rv, full_matrices=False)[2][0]
            axis = axis if axis[0] >= 0.0 else -axis
            rolls[i] = np.arctan2(-axis[2], axis[0])
    return rolls


def walk_rig(bvh: Bvh, step: int = 4) -> WalkRig:
    """The BVH as a Blender-style armature (one bone per joint, Z up) and its motion every ``step`` frames.

    A bone's tail is the mean of its children's heads (its end site for a leaf), as Blender's
    importer does; a bone whose children all sit on its head gets a short tail along its parent
    and no feature line.
    """
    bvh = Bvh(bvh.names, bvh.parents, bvh.offsets, bvh.channels, bvh.end_sites, bvh.motion[::step], bvh.frame_time * step)
    J = len(bvh.names)
    rest_bvh = np.zeros((J, 3))
    for j, p in enumerate(bvh.parents):
        rest_bvh[j] = bvh.offsets[j] + (rest_bvh[p] if p >= 0 else 0.0)
    heads = rest_bvh @ BLENDER_FROM_BVH.T
    tails = np.empty_like(heads)
    lined = np.zeros(J, dtype=bool)
    for j in range(J):
        children = np.flatnonzero(bvh.parents == j)
        if children.size:
            tails[j] = heads[children].mean(axis=0)
        else:
            tails[j] = heads[j] + BLENDER_FROM_BVH @ bvh.end_sites[j]
        lined[j] = np.linalg.norm(tails[j] - heads[j]) > 0.02
    for j in range(J):
        if not lined[j]:
            p = bvh.parents[j]
            direction = np.array([0.0, 0.0, 1.0]) if p < 0 else (tails[p] - heads[p]) / np.linalg.norm(tails[p] - heads[p])
            tails[j] = heads[j] + 0.05 * direction
    R_bvh, T_bvh = bvh_local_transforms(bvh)
    R_bl = BLENDER_FROM_BVH @ R_bvh @ BLENDER_FROM_BVH.T
    rolls = _hinge_rolls(bvh.names, rest_matrices_from_bones(heads, tails)[:, :3, :3], R_bl)
    skeleton = Skeleton(bvh.names, bvh.parents, heads, tails, rest_matrices_from_bones(heads, tails, rolls),
                        limits=walk_limits(bvh.names), rest_sigmas=walk_rest_sigmas(bvh.names))
    C = skeleton.rest_matrices[:, :3, :3]
    local = np.swapaxes(C, -1, -2) @ R_bl @ C
    loc = np.zeros(T_bvh.shape)
    root = int(np.flatnonzero(bvh.parents < 0)[0])
    loc[:, root] = (T_bvh[:, root] @ BLENDER_FROM_BVH.T - heads[root]) @ C[root]
    poses = SkeletonPose(local, loc)
    return WalkRig(skeleton, lined, poses, evaluation_joints(skeleton, poses), 1.0 / bvh.frame_time)


def evaluation_joints(skeleton: Skeleton, poses: SkeletonPose) -> np.ndarray:
    """(..., J, 3) the joints errors are measured on: every bone's head and every leaf's tail."""
    H, T = skeleton.joints(poses)
    leaves = np.setdiff1d(np.arange(len(skeleton)), skeleton.parents)
    return np.concatenate([H, T[..., leaves, :]], axis=-2)


def load_walk(step: int = 4) -> WalkRig:
    if not os.path.exists(WALK_BVH):
        pytest.skip(f"CMU walk not found at {os.path.normpath(WALK_BVH)} (shared data is not part of a fresh clone)")
    return walk_rig(read_bvh(WALK_BVH), step)


def look_at_camera(eye, target, up=(0.0, 0.0, 1.0)) -> Pose:
    """camera_from_armature for a camera at ``eye`` looking at ``target`` (OpenCV axes: y down)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return Pose(R, -R @ eye)


def walk_camera(rig: WalkRig, view: str, distance: float = 4.5, focal_px: float = 1800.0, size=(1920, 1080), height: float = 0.55):
    """A camera ``distance`` metres from the middle of the walk, ``height`` above the hips, looking at
    it from the "side" (square to the direction of travel) or at "three_quarter" (45 degrees)."""
    centre = rig.joints[:, 0].mean(axis=0)
    travel = rig.joints[-1, 0] - rig.joints[0, 0]
    travel[2] = 0.0
    travel /= np.linalg.norm(travel)
    side = np.cross([0.0, 0.0, 1.0], travel)
    angle = {"side": np.pi / 2, "three_quarter": np.pi / 4}[view]
    direction = np.cos(angle) * travel + np.sin(angle) * side
    eye = centre + distance * direction + np.array([0.0, 0.0, height])
    return Camera(focal_px=focal_px, image_size=size), look_at_camera(eye, centre)


def project(camera: Camera, camera_from_armature: Pose, X):
    return project_points(camera.focal_px, camera.principal, camera_from_armature.apply(X))


FEATURE_STYLES = ("joints", "lines", "rich")


def walk_features(rig: WalkRig, camera: Camera, camera_from_armature: Pose, style: str, noise_px: float = 1.0, seed: int = 0):
    """Feature lines on every lined bone of every frame, with Gaussian noise on the image endpoints.

    style "joints": one line per bone, endpoints at its joints (marked as such); "lines": one line
    per bone on a random visible stretch of it, matched line to line; "rich": the joint line plus
    two lines along the limb's surface (offset along the bone's X and Z), enough for a rigid fit
    of each bone (the paper's per-bone mode); "two": the joint line and the first of those.
    """
    rng = np.random.default_rng(seed)
    sk = rig.skeleton
    bones = np.flatnonzero(rig.lined)
    L = sk.lengths[bones]
    models, joints = [], []
    axis = np.zeros((len(bones), 2, 3))
    axis[:, 1, 1] = L
    if style == "lines":
        a = rng.uniform(0.05, 0.35, (len(rig.poses.rotations), len(bones)))
        b = rng.uniform(0.65, 0.95, a.shape)
        stretch = np.zeros(a.shape + (2, 3))
        stretch[..., 0, 1], stretch[..., 1, 1] = a * L, b * L
        models.append(stretch)
        joints.append(False)
    else:
        models.append(np.broadcast_to(axis, (len(rig.poses.rotations),) + axis.shape))
        joints.append(True)
    if style in ("rich", "two"):
        radius = np.minimum(0.25 * L, 0.05)
        for offset_axis in (0, 2) if style == "rich" else (0,):
            side = axis.copy()
            side[:, :, offset_axis] = radius[:, None]
            side[:, 0, 1], side[:, 1, 1] = 0.2 * L, 0.8 * L
            models.append(np.broadcast_to(side, (len(rig.poses.rotations),) + side.shape))
            joints.append(False)
    W, H = sk.forward(rig.poses)
    frame, bone, image, model, joint = [], [], [], [], []
    for m, j in zip(models, joints):
        X = H[:, bones, None, :] + np.einsum("fbij,fbkj->fbki", W[:, bones], m)
        uv = project(camera, camera_from_armature, X.reshape(-1, 3)).reshape(X.shape[:-1] + (2,))
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
        F = uv.shape[0]
        frame.append(np.repeat(np.arange(F), len(bones)))
        bone.append(np.tile(bones, F))
        image.append(uv.reshape(-1, 2, 2))
        model.append(m.reshape(-1, 2, 3))
        joint.append(np.full(F * len(bones), j))
    frame = np.concatenate(frame)
    order = np.argsort(frame, kind="stable")
    return FeatureSet.from_arrays(
        sk,
        frame[order],
        np.concatenate(bone)[order],
        np.full(len(frame), "line"),
        np.concatenate(image)[order],
        np.concatenate(model)[order],
        endpoints_are_joints=np.concatenate(joint)[order],
    )


def stick_figure(hinge_knees: bool = True) -> Skeleton:
    """An 11-bone figure in metres, Z up, facing -Y: pelvis (root), spine, head, two two-bone legs
    and two two-bone arms. Thighs and upper arms hang from offsets, not from their parent's tail."""
    names = ["pelvis", "spine", "head", "thigh.L", "shin.L", "thigh.R", "shin.R", "upper.L", "fore.L", "upper.R", "fore.R"]
    parents = [-1, 0, 1, 0, 3, 0, 5, 1, 7, 1, 9]
    heads = np.array([[0, 0, 1.0], [0, 0, 1.1], [0, 0, 1.5], [0.1, 0, 1.0], [0.1, 0, 0.55], [-0.1, 0, 1.0], [-0.1, 0, 0.55],
                      [0.2, 0, 1.45], [0.2, 0, 1.15], [-0.2, 0, 1.45], [-0.2, 0, 1.15]])
    tails = np.array([[0, 0, 1.1], [0, 0, 1.5], [0, 0, 1.7], [0.1, 0, 0.55], [0.1, 0.0, 0.1], [-0.1, 0, 0.55], [-0.1, 0, 0.1],
                      [0.2, 0, 1.15], [0.2, 0, 0.9], [-0.2, 0, 1.15], [-0.2, 0, 0.9]])
    lower = np.full((11, 3), -np.inf)
    upper = np.full((11, 3), np.inf)
    if hinge_knees:
        for i in (4, 6):
            lower[i], upper[i] = [np.radians(-5.0), 0.0, 0.0], [np.radians(150.0), 0.0, 0.0]
    return Skeleton(names, parents, heads, tails, limits=(lower, upper))


def stick_pose(skeleton: Skeleton, rng, spread: float = 0.35) -> SkeletonPose:
    """A random pose: limbs swung by about ``spread`` radians, knees bent forward, root moved."""
    rv = rng.normal(0.0, spread, (len(skeleton), 3))
    for i, name in enumerate(skeleton.names):
        if name.startswith("shin"):
            rv[i] = [abs(rv[i, 0]) + 0.2, 0.0, 0.0]
    loc = np.zeros((len(skeleton), 3))
    loc[0] = rng.normal(0.0, 0.1, 3)
    return SkeletonPose(rotation_from_vector(rv), loc)


def stick_camera(distance: float = 4.0):
    """1280x720, f = 1200 px, looking at the figure from the front-left, a little from above."""
    cfa = look_at_camera([-0.6 * distance, -0.8 * distance, 1.6], [0.0, 0.0, 1.0])
    return Camera(focal_px=1200.0, image_size=(1280, 720)), cfa


def pose_features(skeleton: Skeleton, pose: SkeletonPose, camera: Camera, camera_from_armature: Pose, style: str = "joints",
                  bones=None, noise_px: float = 0.0, seed: int = 0, frame: int = 0) -> FeatureSet:
    """Features of one pose on ``bones`` (default all) in a ``walk_features`` style."""
    rng = np.random.default_rng(seed)
    bones = np.arange(len(skeleton)) if bones is None else np.asarray(bones)
    W, H = skeleton.forward(pose)
    L = skeleton.lengths[bones]
    models, joints = [], []
    axis = np.zeros((len(bones), 2, 3))
    axis[:, 1, 1] = L
    if style == "lines":
        stretch = axis.copy()
        stretch[:, 0, 1], stretch[:, 1, 1] = rng.uniform(0.1, 0.3, len(bones)) * L, rng.uniform(0.7, 0.9, len(bones)) * L
        models.append(stretch)
        joints.append(False)
    else:
        models.append(axis)
        joints.append(True)
    if style == "rich":
        for offset_axis in (0, 2):
            side = axis.copy()
            side[:, :, offset_axis] = np.minimum(0.25 * L, 0.05)[:, None]
            side[:, 0, 1], side[:, 1, 1] = 0.2 * L, 0.8 * L
            models.append(side)
            joints.append(False)
    image, model, joint, owner = [], [], [], []
    for m, j in zip(models, joints):
        X = H[bones, None, :] + np.einsum("bij,bkj->bki", W[bones], m)
        uv = project(camera, camera_from_armature, X.reshape(-1, 3)).reshape(X.shape[:-1] + (2,))
        image.append(uv + rng.normal(0.0, noise_px, uv.shape))
        model.append(m)
        joint.append(np.full(len(bones), j))
        owner.append(bones)
    image = np.concatenate(image)
    return FeatureSet.from_arrays(skeleton, np.full(len(image), frame), np.concatenate(owner), np.full(len(image), "line"),
                                  image, np.concatenate(model), endpoints_are_joints=np.concatenate(joint))


# The oracle's minima are run to convergence (the smoothing pass itself stops after
# smoothing.SMOOTH_ITERATIONS).
ORACLE_ITERATIONS = 50


def smoothing_objective(sk, camera, cfa, fs, frames):
    """(total, minimise) over ``frames``: the smoothing pass's objective (every frame's image rows,
    rest pull and limits, plus the acceleration prior at solve_sequence's default sigmas) of a list
    of poses, one per frame, and its minimisation to convergence from such a list (the poses it
    settles at; ``minimise(poses, iterations)`` stops after that many). The oracle of
    ``accuracy_survey --oracle`` and the walk tests: started from the true poses, it says what the
    objective itself would make of the truth."""
    settings = SolveSettings()
    view = View.of(camera, cfa, False)
    problems = [frame_problem(Frame(sk, settings, "articulated", (view.with_features(fs.select(np.flatnonzero(fs.frame == k))),), k), None)
                for k in frames]
    defaults = inspect.signature(sequence.solve_sequence).parameters
    acceleration = smoothing.Acceleration(sk, defaults["smooth_sigma_rad"].default, defaults["smooth_sigma_m"].default)
    focals = [camera.focal_px] * len(frames)

    # One BLAS thread, as the solver's public calls run: numpy's OpenBLAS threads spin on these
    # small systems (a 60-frame flip search's CPU time was about twice its one-thread time).
    @single_threaded
    def total(poses):
        R, loc = np.stack([p.rotations for p in poses]), np.stack([p.locations for p in poses])
        return sum(float(pr.objective(p, f)) for pr, p, f in zip(problems, poses, focals)) + float(acceleration.cost(R, loc))

    @single_threaded
    def minimise(poses, iterations=ORACLE_ITERATIONS):
        return smoothing.smooth_run(sk, problems, poses, focals, acceleration, iterations, settings.cost_tolerance)

    return total, minimise
