"""Writing a solved pose sequence as keyframes, in bulk.

One solve keys thousands of values, so all keys of an F-curve are added at once
(``keyframe_points.add`` + ``foreach_set``) instead of by ``keyframe_insert`` per bone per frame,
which is far slower (docs/decisions/addon.md). F-curves live in the channelbag of the action's slot: ``Action.fcurves`` is
gone in Blender 5.x, and 4.5 already has slotted actions. Each pose bone is keyed in its own
rotation mode, so the animator's rig settings are kept.
"""
import numpy as np

from ..solver import continuous_quaternions, quaternion_from_matrix
from ..solver.geometry import vector_from_rotation

RESIDUAL_PROPERTY = "vas_residual_px"
RESIDUAL_PATH = f'["{RESIDUAL_PROPERTY}"]'

EULER_ORDERS = ('XYZ', 'XZY', 'YXZ', 'YZX', 'ZXY', 'ZYX')
_KEYED_CHANNELS = ("rotation_euler", "rotation_axis_angle", "rotation_quaternion", "location")


def channelbag(obj, create=True):
    """The channelbag of ``obj``'s action slot, making the action, slot, layer and strip when missing.

    Returns None when ``create`` is False and there is none.
    """
    anim = obj.animation_data
    if anim is None or anim.action is None:
        if not create:
            return None
        import bpy

        anim = anim or obj.animation_data_create()
        anim.action = bpy.data.actions.new(f"{obj.name}Action")
    action = anim.action
    if anim.action_slot is None:
        if not create:
            return None
        suitable = list(anim.action_suitable_slots)
        anim.action_slot = suitable[0] if suitable else action.slots.new(id_type='OBJECT', name=obj.name)
    if not create and not (action.layers and action.layers[0].strips):
        return None
    layer = action.layers[0] if action.layers else action.layers.new("Layer")
    strip = layer.strips[0] if layer.strips else layer.strips.new(type='KEYFRAME')
    return strip.channelbag(anim.action_slot, ensure=create)


def _euler(R, order):
    """(..., 3, 3) -> (..., 3) Euler angles of Blender's ``order`` (the first axis is applied first)."""
    i, j, k = ("XYZ".index(a) for a in order)
    # Cyclic orders (XYZ, YZX, ZXY) and anti-cyclic ones differ only in signs.
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    cos_b = np.hypot(R[..., i, i], R[..., j, i])
    b = np.arctan2(-parity * R[..., k, i], cos_b)
    locked = cos_b < 1e-9
    # In gimbal lock only a +- c is defined: put it all in the first angle.
    a = np.where(locked, np.arctan2(-parity * R[..., j, k], R[..., j, j]), np.arctan2(parity * R[..., k, j], R[..., k, k]))
    c = np.where(locked, 0.0, np.arctan2(parity * R[..., j, i], R[..., i, i]))
    angles = np.empty(R.shape[:-1])
    angles[..., i], angles[..., j], angles[..., k] = a, b, c
    return angles


def rotation_channels(rotations, mode):
    """(F, 3, 3) local rotations of one bone over F frames -> (data path suffix, (F, C) values).

    Consecutive frames stay continuous (no quaternion sign flips, no 360-degree Euler jumps), so
    Blender's interpolation between keys takes the short way.
    """
    if mode in EULER_ORDERS:
        return "rotation_euler", np.unwrap(_euler(rotations, mode), axis=0)
    if mode == 'AXIS_ANGLE':
        w = vector_from_rotation(rotations)
        angle = np.linalg.norm(w, axis=-1)
        # The rest pose's axis is Blender's default (0, 1, 0).
        axis = np.where(angle[:, None] > 1e-12, w / np.maximum(angle, 1e-300)[:, None], (0.0, 1.0, 0.0))
        return "rotation_axis_angle", np.column_stack([angle, axis])
    return "rotation_quaternion", continuous_quaternions(quaternion_from_matrix(rotations))


def write_keys(bag, data_path, index, frames, values, group=None):
    """Key ``values`` (F,) at ``frames`` (F,) on one F-curve, replacing keys already on those frames."""
    fcurve = bag.fcurves.find(data_path, index=index) or bag.fcurves.new(data_path, index=index)
    if group is not None and fcurve.group is None:
        fcurve.group = bag.groups.get(group) or bag.groups.new(group)
    points = fcurve.keyframe_points
    old = np.empty(2 * len(points), dtype=np.float32)
    points.foreach_get("co", old)
    old = old.reshape(-1, 2)
    new = np.column_stack([np.asarray(frames, dtype=np.float32), np.asarray(values, dtype=np.float32)])
    # Keys on the frames being written are overwritten in place; the rest are appended.
    order = np.argsort(new[:, 0])
    slot = np.searchsorted(new[order, 0], old[:, 0]).clip(max=len(new) - 1)
    hit = new[order[slot], 0] == old[:, 0]
    old[hit, 1] = new[order[slot[hit]], 1]
    added = np.ones(len(new), dtype=bool)
    added[order[slot[hit]]] = False
    points.add(int(added.sum()))
    points.foreach_set("co", np.concatenate([old, new[added]]).ravel())
    # Sorts the appended keys in and recomputes the handles around every changed key.
    fcurve.update()
    return fcurve


def bone_path(name):
    """The data path prefix of pose bone ``name``'s channels: the name escaped, so a bone called
    'Arm "L"' or 'Back\\Up' keys its own channels and not a path that resolves to nothing."""
    import bpy

    return f'pose.bones["{bpy.utils.escape_identifier(name)}"].'


def key_pose(obj, frames, bone_names, rotations, locations=None, location_bones=(), residual_px=None, mask=None):
    """Key a pose sequence on armature ``obj``.

    frames: (F,) scene frames; bone_names: B pose bones; rotations: (F, B, 3, 3) local rotations
    (``pose_bone.matrix_basis``); locations: (F, B, 3) local locations, keyed only for the bones in
    ``location_bones``; residual_px: (F,) per-frame residual, keyed as the object's custom property
    ``vas_residual_px`` so the Graph Editor shows where the solve is weak; mask: (F, B) bool, key
    bone b on frame f only where True (default: everywhere).
    """
    frames = np.asarray(frames)
    if len(frames) == 0:
        return
    rotations = np.asarray(rotations, dtype=float)
    mask = np.ones(rotations.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    bag = channelbag(obj)
    for b, name in enumerate(bone_names):
        keyed = mask[:, b]
        if not keyed.any():
            continue
        pose_bone = obj.pose.bones[name]
        prefix = bone_path(name)
        # Continuity runs over the keyed frames only: they are the ones that interpolate into each other.
        channel, values = rotation_channels(rotations[keyed, b], pose_bone.rotation_mode)
        for c in range(values.shape[1]):
            write_keys(bag, prefix + channel, c, frames[keyed], values[:, c], group=name)
        if name in location_bones:
            for c in range(3):
                write_keys(bag, prefix + "location", c, frames[keyed], locations[keyed, b, c], group=name)
    if residual_px is not None:
        if RESIDUAL_PROPERTY not in obj:
            obj[RESIDUAL_PROPERTY] = 0.0
            obj.id_properties_ui(RESIDUAL_PROPERTY).update(
                min=0.0, description="Solve residual of this frame (RMS, pixels): high values show where the solve is weak"
            )
        write_keys(bag, RESIDUAL_PATH, 0, frames, residual_px)


def remove_keys(obj, frames, bone_names):
    """Delete the keys ``key_pose`` wrote on ``frames`` for ``bone_names`` (and the residual); return how many."""
    bag = channelbag(obj, create=False)
    if bag is None:
        return 0
    prefixes = tuple(bone_path(name) for name in bone_names)
    frames = np.asarray(frames, dtype=np.float32)
    removed = 0
    for fcurve in list(bag.fcurves):
        path = fcurve.data_path
        if path != RESIDUAL_PATH and not (path.startswith(prefixes) and path.rsplit(".", 1)[-1] in _KEYED_CHANNELS):
            continue
        points = fcurve.keyframe_points
        co = np.empty(2 * len(points), dtype=np.float32)
        points.foreach_get("co", co)
        # Deleting from the end keeps the earlier indices valid.
        for i in np.flatnonzero(np.isin(co[0::2], frames))[::-1]:
            points.remove(points[int(i)], fast=True)
            removed += 1
        if len(points) == 0:
            bag.fcurves.remove(fcurve)
        else:
            fcurve.update()
    return removed

