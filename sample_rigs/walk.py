"""A procedural walk for the sample walker (NumPy, no ``bpy``): a parametric gait, deterministic.

The gait is built the way a walk is animated by hand, in armature space:

- the pelvis travels forward (-Y) at a constant speed, bobs twice a cycle (highest when the body
  passes over a foot), sways over the standing foot, turns its forward leg's hip forward (yaw)
  and drops on the swinging side (list);
- each foot is planted where the pelvis will pass over it: it strikes with the heel (toes up),
  lies flat, rolls onto the ball with the toes staying flat on the ground, then swings forward
  along a raised arc to the next heel strike;
- hip and knee angles follow from the ankle by two-bone inverse kinematics with the knee bending
  forward, so planted feet do not slide;
- the chest counter-rotates against the pelvis, the head stays level and looks ahead, the arms
  swing against the legs with the elbows bending more on the forward swing.

Each bone's pose is first an armature-space rotation ``A`` of its rest orientation; the local
rotation Blender keys (``pose_bone.matrix_basis``, applied in the bone's rest frame on top of the
parent) is then ``rest_i^T A_parent^T A_i rest_i``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..solver.geometry import rotation_from_vector, vector_from_rotation
from ..solver.skeleton import quaternion_from_matrix
from . import humanoid

__all__ = ["Gait", "Walk", "walk_cycle"]


@dataclass(frozen=True)
class Gait:
    """The walk's parameters. Lengths in metres, angles in degrees, times in seconds."""

    speed_mps: float = 1.3
    cycle_s: float = 1.1  # one stride: left heel strike to the next left heel strike
    stance_fraction: float = 0.6  # of the cycle each foot is on the ground
    pelvis_drop_m: float = 0.01  # mean pelvis height below the rest pose
    bob_m: float = 0.01  # half the pelvis's nominal up-and-down travel (the legs' reach adds more)
    max_leg_extension: float = 0.995  # of the leg's length, hip to ankle: the knees never lock
    sway_m: float = 0.02  # the pelvis's side-to-side travel towards the standing foot
    pelvis_yaw_deg: float = 5.0
    pelvis_list_deg: float = 3.0
    chest_yaw_deg: float = 4.0  # against the pelvis
    lean_deg: float = 4.0  # the torso's forward lean
    arm_swing_deg: float = 16.0  # either side of the mean
    arm_back_deg: float = 3.0  # the mean arm angle behind vertical
    elbow_deg: float = 12.0  # elbow bend with the arm back
    elbow_swing_deg: float = 18.0  # extra bend with the arm forward
    wrist_deg: float = 8.0  # the hands' relaxed forward bend
    step_height_m: float = 0.09  # ankle lift at the top of the swing
    heel_strike_deg: float = 12.0  # toes up when the heel lands
    toe_off_deg: float = 45.0  # heel up when the toes leave the ground

    @property
    def stride_m(self) -> float:
        return self.speed_mps * self.cycle_s


@dataclass(frozen=True)
class Walk:
    """A walk sampled at frames: what ``addon.sample_rig.key_walk`` keys.

    names: N bone names (``humanoid.NAMES``); times_s: (F,) seconds from the first frame;
    rotations: (F, N, 3, 3) local rotations (``pose_bone.matrix_basis``); root_location: (F, 3) the
    root bone's (``Hips``) local location in its pose-bone space (metres); contact: (F, 2) bool,
    left and right foot on the ground; gait: the parameters it was made with.
    """

    names: tuple
    times_s: np.ndarray
    rotations: np.ndarray
    root_location: np.ndarray
    contact: np.ndarray
    gait: Gait = field(default_factory=Gait)

    @property
    def quaternions(self) -> np.ndarray:
        """(F, N, 4) local rotations as (w, x, y, z) for ``pose_bone.rotation_quaternion``, w >= 0."""
        return quaternion_from_matrix(self.rotations)


# Phases of a foot's stance, as fractions of the cycle: the sole is flat from _FOOT_FLAT until
# _HEEL_OFF; the pelvis passes over the ankle at _MID_STANCE.
_FOOT_FLAT = 0.08
_HEEL_OFF = 0.3
_MID_STANCE = 0.25
# Where the foot touches the ground, relative to the ankle: the back of the heel (the body's
# foot reaches 5 cm behind the ankle) and the ball, under the Foot bone's tail.
_FOOT = humanoid.BONES[humanoid.NAMES.index("Foot.L")]
_HEEL = np.array([0.0, 0.05, -_FOOT.head[2]])
_BALL = np.array([0.0, _FOOT.tail[1] - _FOOT.head[1], -_FOOT.head[2]])
_FORWARD = np.array([0.0, -1.0, 0.0])


def _about(axis, angle):
    """(F,) angles (radians) -> (F, 3, 3) rotations about a fixed armature axis."""
    return rotation_from_vector(np.asarray(angle)[:, None] * np.asarray(axis, float))


def _rx(angle):
    return _about((1.0, 0.0, 0.0), angle)


def _ry(angle):
    return _about((0.0, 1.0, 0.0), angle)


def _rz(angle):
    return _about((0.0, 0.0, 1.0), angle)


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _smoother(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (6.0 * s - 15.0))


def _stance_foot(phase, gait):
    """Ankle offset from its flat, planted position (F, 3) and foot pitch (F,) radians during stance.

    The foot rolls about the heel while the toes come down, then about the ball as the heel rises;
    the pitch is positive with the heel up (a rotation about +X).
    """
    strike, toe_off = np.radians(gait.heel_strike_deg), np.radians(gait.toe_off_deg)
    rise = np.clip((phase - _HEEL_OFF) / (gait.stance_fraction - _HEEL_OFF), 0.0, 1.0)
    pitch = np.where(phase < _FOOT_FLAT, -strike * (1.0 - _smooth(phase / _FOOT_FLAT)), toe_off * rise**2)
    pivot = np.where((pitch < 0.0)[:, None], _HEEL, _BALL)
    offset = pivot + np.einsum("fij,fj->fi", _rx(pitch), -pivot)
    return offset, pitch


def _foot(u, gait, plant_offset):
    """Ankle position offset (F, 3), foot pitch, toe pitch (F,) and contact for a foot whose cycle
    position is ``u`` (cycles since its first heel strike, any real number)."""
    step = np.floor(u)
    phase = u - step
    stride = np.array([0.0, -gait.stride_m, 0.0])
    planted = plant_offset + step[:, None] * stride
    on_ground = phase < gait.stance_fraction
    stance_offset, stance_pitch = _stance_foot(phase, gait)
    lift_offset, lift_pitch = _stance_foot(np.full_like(phase, gait.stance_fraction), gait)
    land_offset, land_pitch = _stance_foot(np.zeros_like(phase), gait)
    s = (phase - gait.stance_fraction) / (1.0 - gait.stance_fraction)
    start, end = planted + lift_offset, planted + stride + land_offset
    swing = start + _smoother(s)[:, None] * (end - start)
    # The ankle rises fastest just after the toes leave, as the knee folds: the peak comes early.
    swing[:, 2] += gait.step_height_m * np.sin(np.pi * np.clip(s, 0.0, 1.0) ** 0.7)
    swing_pitch = lift_pitch + (land_pitch - lift_pitch) * _smooth(s / 0.75)
    ankle = np.where(on_ground[:, None], planted + stance_offset, swing)
    pitch = np.where(on_ground, stance_pitch, swing_pitch)
    # The toes stay flat on the ground while the heel rises, and line up with the foot again
    # early in the swing.
    toe_pitch = np.where(on_ground, np.minimum(pitch, 0.0), swing_pitch * _smooth(s / 0.3))
    return ankle, pitch, toe_pitch, on_ground


def _frame(lateral, along):
    """(F, 3, 3) right-handed frames with columns lateral (made orthogonal), along, and their cross."""
    y = along / np.linalg.norm(along, axis=-1, keepdims=True)
    x = lateral - y * np.sum(lateral * y, axis=-1, keepdims=True)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _leg(hip, ankle, thigh_length, shin_length, rest_thigh_dir, rest_shin_dir):
    """Two-bone IK in armature space: (F, 3) hip and ankle -> thigh and shin alignments (F, 3, 3).

    The knee bends forward in the plane through hip, ankle and the walking direction. An
    alignment rotates the bone's rest orientation into its posed one.
    """
    reach = ankle - hip
    distance = np.linalg.norm(reach, axis=-1)
    along = reach / distance[:, None]
    lateral = np.cross(_FORWARD, reach)
    lateral /= np.linalg.norm(lateral, axis=-1, keepdims=True)
    knee_dir = np.cross(along, lateral)
    d = np.clip(distance, abs(thigh_length - shin_length) + 1e-6, thigh_length + shin_length)
    cos_hip = (thigh_length**2 + d**2 - shin_length**2) / (2.0 * thigh_length * d)
    hip_angle = np.arccos(np.clip(cos_hip, -1.0, 1.0))
    knee = hip + thigh_length * (np.cos(hip_angle)[:, None] * along + np.sin(hip_angle)[:, None] * knee_dir)
    x = np.array([1.0, 0.0, 0.0])
    thigh = _frame(lateral, knee - hip) @ _frame(x, rest_thigh_dir).T
    shin = _frame(lateral, ankle - knee) @ _frame(x, rest_shin_dir).T
    return thigh, shin


def _soft_min(values, softness):
    """A smooth minimum of equally shaped arrays, never above the true minimum."""
    stacked = np.stack(values)
    low = stacked.min(axis=0)
    return low - softness * np.log(np.exp(-(stacked - low) / softness).sum(axis=0))


def _pelvis_height(nominal, pelvis_xy, hip_offsets, ankles, leg_length, gait):
    """The nominal pelvis height, lowered where either leg could not reach its ankle otherwise.

    hip_offsets, ankles: per leg (F, 3) hip joint relative to the pelvis, and ankle target. The
    cap keeps both knees a little bent, so planted feet never have to slide to meet the leg.
    """
    reach = gait.max_leg_extension * leg_length
    caps = []
    for offset, ankle in zip(hip_offsets, ankles):
        across = np.linalg.norm(pelvis_xy + offset[:, :2] - ankle[:, :2], axis=-1)
        caps.append(ankle[:, 2] + np.sqrt(np.maximum(reach**2 - across**2, 0.0)) - offset[:, 2])
    # Soft to within a centimetre: a hard minimum would jolt the pelvis where the caps take over.
    return _soft_min([nominal, *caps], 0.01)


def walk_cycle(frames: int, fps: float = 24.0, gait: Gait | None = None) -> Walk:
    """The walk at ``frames`` samples, ``fps`` per second, from a left heel strike with the pelvis
    over the armature origin. Walking is periodic: frame ``i`` and ``i + cycle_s * fps`` differ
    only by one stride of forward travel."""
    gait = gait or Gait()
    if frames < 1 or fps <= 0.0:
        raise ValueError(f"walk_cycle needs at least one frame and a positive fps, got {frames} frames at {fps} fps")
    names, parents, heads, tails, _ = humanoid.rest_arrays()
    index = {name: i for i, name in enumerate(names)}
    rest = humanoid.rest_matrices()[:, :3, :3]
    times = np.arange(frames) / fps
    # Cycles since the first frame, in one division so whole cycles come out exact.
    u = np.arange(frames) / (fps * gait.cycle_s)
    A = np.broadcast_to(np.eye(3), (frames, len(names), 3, 3)).copy()

    def set_(name, alignment):
        A[:, index[name]] = alignment

    # Feet first: where they are planted depends only on time, and the pelvis height on them.
    # Each foot is planted where the pelvis passes over its ankle at mid-stance.
    first_strike = {"L": 0.0, "R": 0.5}
    feet = {}
    for side, offset in first_strike.items():
        plant = heads[index[f"Foot.{side}"]] + np.array([0.0, -gait.stride_m * (offset + _MID_STANCE), 0.0])
        feet[side] = _foot(u - offset, gait, plant)

    # Pelvis: the root's head position and orientation in armature space.
    hips = index[humanoid.ROOT]
    left = 2.0 * np.pi * (u - _MID_STANCE)
    # The forward leg's hip leads: the left hip is forward (-Y) at the left heel strike.
    yaw = -np.radians(gait.pelvis_yaw_deg) * np.cos(2.0 * np.pi * u)
    # The swinging side drops: a rotation about +Y lowers the right hip (at -X) when positive.
    list_ = -np.radians(gait.pelvis_list_deg) * np.cos(left)
    set_("Hips", _rz(yaw) @ _ry(list_))
    pelvis = np.tile(heads[hips], (frames, 1))
    pelvis[:, 1] -= gait.speed_mps * times
    pelvis[:, 0] += gait.sway_m * np.cos(left)
    thighs = [index[f"Thigh.{side}"] for side in first_strike]
    shins = [index[f"Shin.{side}"] for side in first_strike]
    hip_offsets = [np.einsum("fij,j->fi", A[:, hips], heads[t] - heads[hips]) for t in thighs]
    thigh_length = np.linalg.norm(tails[thighs[0]] - heads[thighs[0]])
    shin_length = np.linalg.norm(tails[shins[0]] - heads[shins[0]])
    nominal = heads[hips, 2] - gait.pelvis_drop_m + gait.bob_m * np.cos(2.0 * left)
    ankles = [feet[side][0] for side in first_strike]
    pelvis[:, 2] = _pelvis_height(nominal, pelvis[:, :2], hip_offsets, ankles, thigh_length + shin_length, gait)

    # Torso: counter-rotation and lean (a rotation about +X tips the top forward, towards -Y).
    chest_yaw = np.radians(gait.chest_yaw_deg) * np.cos(2.0 * np.pi * u)
    lean = np.full(frames, np.radians(gait.lean_deg))
    set_("Spine", _rz(0.5 * (yaw + chest_yaw)) @ _rx(0.5 * lean) @ _ry(0.5 * list_))
    set_("Chest", _rz(chest_yaw) @ _rx(lean))
    set_("Neck", _rz(0.5 * chest_yaw) @ _rx(0.5 * lean))
    # The head keeps its rest alignment: level and looking ahead.

    for side, thigh, shin, hip_offset in zip(first_strike, thighs, shins, hip_offsets):
        ankle, pitch, toe_pitch, _ = feet[side]
        A[:, thigh], A[:, shin] = _leg(
            pelvis + hip_offset, ankle, thigh_length, shin_length,
            tails[thigh] - heads[thigh], tails[shin] - heads[shin],
        )
        set_(f"Foot.{side}", _rx(pitch))
        set_(f"Toe.{side}", _rx(toe_pitch))

        # Arms swing against the legs: the left arm is back (positive, hand towards +Y) when the
        # left heel strikes; elbows bend forward (negative) most on the forward swing.
        swing = 2.0 * np.pi * (u - first_strike[side])
        arm = np.radians(gait.arm_back_deg + gait.arm_swing_deg * np.cos(swing))
        elbow = np.radians(gait.elbow_deg + gait.elbow_swing_deg * 0.5 * (1.0 - np.cos(swing)))
        chest = A[:, index["Chest"]]
        upper = chest @ _rx(arm)
        # The elbow is a hinge about the forearm's own X (its roll-0 axis, which the forearm's
        # forward tilt turns off the armature's X): bent about that, the walk stays on the rig's hinge.
        lower = upper @ _about(rest[index[f"LowerArm.{side}"]][:, 0], -elbow)
        set_(f"Shoulder.{side}", chest)
        set_(f"UpperArm.{side}", upper)
        set_(f"LowerArm.{side}", lower)
        set_(f"Hand.{side}", lower @ _rx(np.full(frames, -np.radians(gait.wrist_deg))))

    parent_A = np.where((parents >= 0)[None, :, None, None], A[:, np.maximum(parents, 0)], np.eye(3))
    local = np.swapaxes(rest, -1, -2)[None] @ np.swapaxes(parent_A, -1, -2) @ A @ rest[None]
    root_location = np.einsum("ji,fj->fi", rest[hips], pelvis - heads[hips])
    contact = np.column_stack([feet[side][3] for side in first_strike])
    return Walk(tuple(names), times, local, root_location, contact, gait)
