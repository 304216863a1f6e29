"""Writing a solved pose sequence as keyframes, in bulk, into the solve's own action.

One solve keys thousands of values, so all keys of an F-curve are added at once
(``keyframe_points.add`` + ``foreach_set``) instead of by ``keyframe_insert`` per bone per frame,
which is far slower (docs/decisions/addon.md). Each pose bone is keyed in its own rotation mode, so
the animator's rig settings are kept.

The solve never writes into the animator's action: it keys an action of its own ("<Armature>
Solve", marked ``vas_solve``) played by an NLA strip on the top track, and the animator's active
action, when there is one, is pushed down to a track under it, unchanged (an action holds one layer
on 4.5 and 5.2, so the solve cannot be a layer of the animator's action: docs/decisions/addon.md).
Where the solve's strip runs, its pose is what Blender evaluates; elsewhere the animator's shows.
Clearing deletes keys from the solve's action only, and when it is empty, puts everything back.
"""
import numpy as np

from ..solver import continuous_quaternions, quaternion_from_matrix
from ..solver.geometry import vector_from_rotation
from .errors import UserError

RESIDUAL_PROPERTY = "vas_residual_px"
RESIDUAL_PATH = f'["{RESIDUAL_PROPERTY}"]'
# Each frame's doubt (``solver.doubt``), keyed beside the residual.
DOUBT_PROPERTY = "vas_doubt_px"
DOUBT_PATH = f'["{DOUBT_PROPERTY}"]'
# The solve's own curves that are not a bone's channels.
FRAME_PATHS = (RESIDUAL_PATH, DOUBT_PATH)
_FRAME_PROPERTIES = {
    RESIDUAL_PROPERTY: "Solve residual of this frame (RMS, pixels): high values show where the solve is weak",
    DOUBT_PROPERTY: "Doubt of this frame (pixels): its worst-fitting bone's line residual over the frames around it; "
    "high values show where a line was lost or the pose could not follow it",
}

EULER_ORDERS = ('XYZ', 'XZY', 'YXZ', 'YZX', 'ZXY', 'ZYX')
_KEYED_CHANNELS = ("rotation_euler", "rotation_axis_angle", "rotation_quaternion", "location")


# The custom property that marks an action as a solve's, and the NLA track names the solve makes.
SOLVE_MARK = "vas_solve"
SOLVE_TRACK = "Solve"
PUSHED_TRACK = "Animation"


def solve_strip(obj):
    """The NLA strip that plays ``obj``'s solve action, or None."""
    anim = obj.animation_data
    if anim is None:
        return None
    return next((strip for track in anim.nla_tracks for strip in track.strips
                 if strip.action is not None and strip.action.get(SOLVE_MARK)), None)


def channelbag(obj, create=True):
    """The channelbag the solve keys ``obj`` in (its solve action's), making the action, its slot,
    layer and strip when missing. Returns None when ``create`` is False and there is none."""
    strip = solve_strip(obj)
    if not create and (strip is None or not (strip.action.layers and strip.action.layers[0].strips)):
        return None
    if strip is None:
        import bpy

        check_keyable(obj)

        action = bpy.data.actions.new(f"{obj.name} Solve")
        action[SOLVE_MARK] = True
        slot = action.slots.new(id_type='OBJECT', name=obj.name)
    else:
        action, slot = strip.action, strip.action_slot
    layer = action.layers[0] if action.layers else action.layers.new(SOLVE_TRACK)
    keys = layer.strips[0] if layer.strips else layer.strips.new(type='KEYFRAME')
    bag = keys.channelbag(slot, ensure=create)
    if create:
        _play_on_top(obj, action, slot)
    return bag


def own_channelbag(obj):
    """The channelbag of ``obj``'s own active action and slot, making them when missing: for
    animation that is the rig's own (the Sample Walker's walk), not a solve's."""
    import bpy

    anim = obj.animation_data or obj.animation_data_create()
    if anim.action is None:
        anim.action = bpy.data.actions.new(f"{obj.name}Action")
    action = anim.action
    if anim.action_slot is None:
        suitable = list(anim.action_suitable_slots)
        anim.action_slot = suitable[0] if suitable else action.slots.new(id_type='OBJECT', name=obj.name)
    layer = action.layers[0] if action.layers else action.layers.new("Layer")
    strip = layer.strips[0] if layer.strips else layer.strips.new(type='KEYFRAME')
    return strip.channelbag(anim.action_slot, ensure=True)


def check_keyable(obj):
    """UserError when the solve could not key ``obj`` now: its NLA is in tweak mode."""
    if obj.animation_data is not None and obj.animation_data.use_tweak_mode:
        raise UserError(f"Armature '{obj.name}' is in NLA tweak mode: leave it (Tab in the NLA editor) before solving, "
                        "so the solve keys its own track")


def is_animated(obj):
    """True when ``obj`` has an active action or NLA strips."""
    anim = obj.animation_data
    return anim is not None and (anim.action is not None or any(track.strips for track in anim.nla_tracks))


def _play_on_top(obj, action, slot):
    """Put ``action``'s strip on the top NLA track, the active action (the animator's) pushed down under it."""
    check_keyable(obj)
    anim = obj.animation_data or obj.animation_data_create()
    if anim.action is not None:
        _push_down(obj, anim)
    strip = solve_strip(obj)
    if strip is not None and anim.nla_tracks[-1].strips[:] == [strip]:
        return
    track = anim.nla_tracks.new()
    track.name = SOLVE_TRACK
    # A new strip needs a length: the range is fitted to the keys once they are written (``fit_strip``).
    start = int(action.frame_range[0])
    new = track.strips.new(action.name, start, action)
    new.action_slot = slot
    if strip is not None:
        # A track pushed above the solve's since it was made: the solve goes back on top, as it was.
        new.blend_type, new.influence, new.mute = strip.blend_type, strip.influence, strip.mute
        anim.nla_tracks.remove(next(t for t in anim.nla_tracks if strip in t.strips[:]))
    # Outside the solve's frames the animation under it shows.
    new.extrapolation = 'NOTHING'


def _push_down(obj, anim):
    """Move the active action to a new top NLA track, as Blender's Push Down does, playing it over
    at least the scene's range, so every scene frame evaluates as the active action did."""
    action, scene = anim.action, obj.users_scene[0] if obj.users_scene else None
    first, last = action.frame_range
    if scene is not None:
        first, last = min(first, scene.frame_start), max(last, scene.frame_end)
    track = anim.nla_tracks.new()
    track.name = PUSHED_TRACK
    strip = track.strips.new(action.name, int(action.frame_range[0]), action)
    strip.action_slot = anim.action_slot
    strip.blend_type, strip.influence = anim.action_blend_type, anim.action_influence
    strip.extrapolation = anim.action_extrapolation
    _fit_strip(strip, first, last)
    anim.action = None


def _fit_strip(strip, first, last):
    """Play frames first..last of the strip's action at the same scene frames (scale 1, no repeat)."""
    strip.scale, strip.repeat = 1.0, 1.0
    # Blender keeps each range's start before its end while one value is set: widen, then narrow.
    strip.action_frame_end = max(last, strip.action_frame_end)
    strip.action_frame_start = first
    strip.action_frame_end = last
    strip.frame_end_raw = max(last, strip.frame_end_raw)
    strip.frame_start_raw = first
    strip.frame_end_raw = last


def fit_strip(obj):
    """Fit the solve's strip to its action's keys."""
    strip = solve_strip(obj)
    if strip is not None:
        first, last = strip.action.frame_range
        _fit_strip(strip, first, last)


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


def key_pose(obj, frames, bone_names, rotations, locations=None, location_bones=(), residual_px=None, mask=None, bag=None,
             doubt_px=None):
    """Key a pose sequence on armature ``obj``, in the solve's action (or in channelbag ``bag``).

    frames: (F,) scene frames; bone_names: B pose bones; rotations: (F, B, 3, 3) local rotations
    (``pose_bone.matrix_basis``); locations: (F, B, 3) local locations, keyed only for the bones in
    ``location_bones``; residual_px: (F,) per-frame residual, keyed as the object's custom property
    ``vas_residual_px`` so the Graph Editor shows where the solve is weak; mask: (F, B) bool, key
    bone b on frame f only where True (default: everywhere); doubt_px: (F,) per-frame doubt, keyed
    as ``vas_doubt_px`` beside it.
    """
    frames = np.asarray(frames)
    if len(frames) == 0:
        return
    rotations = np.asarray(rotations, dtype=float)
    mask = np.ones(rotations.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    solve = bag is None
    bag = channelbag(obj) if solve else bag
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
    for name, path, values in ((RESIDUAL_PROPERTY, RESIDUAL_PATH, residual_px), (DOUBT_PROPERTY, DOUBT_PATH, doubt_px)):
        if values is None:
            continue
        if name not in obj:
            obj[name] = 0.0
            obj.id_properties_ui(name).update(min=0.0, description=_FRAME_PROPERTIES[name])
        write_keys(bag, path, 0, frames, values)
    if solve:
        fit_strip(obj)


def remove_keys(obj, frames, bone_names):
    """Delete the keys ``key_pose`` wrote on ``frames`` for ``bone_names`` (and the residual and doubt) from
    the solve's action; return how many. An emptied solve action goes with its strip, and the
    animation pushed down under it is the active action again."""
    bag = channelbag(obj, create=False)
    if bag is None:
        return 0
    prefixes = tuple(bone_path(name) for name in bone_names)
    frames = np.asarray(frames, dtype=np.float32)
    removed = 0
    for fcurve in list(bag.fcurves):
        path = fcurve.data_path
        if path not in FRAME_PATHS and not (path.startswith(prefixes) and path.rsplit(".", 1)[-1] in _KEYED_CHANNELS):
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
    if len(bag.fcurves):
        fit_strip(obj)
    else:
        _remove_solve(obj)
    return removed


def _remove_solve(obj):
    """Remove the empty solve action, its track and the residual and doubt properties, and make the animation
    the solve pushed down the active action again (when nothing took its place)."""
    import bpy

    anim = obj.animation_data
    strip = solve_strip(obj)
    action = strip.action
    anim.nla_tracks.remove(next(t for t in anim.nla_tracks if strip in t.strips[:]))
    bpy.data.actions.remove(action)
    for name in _FRAME_PROPERTIES:
        if name in obj:
            del obj[name]
    top = anim.nla_tracks[-1] if len(anim.nla_tracks) else None
    if anim.action is None and top is not None and top.name == PUSHED_TRACK and len(top.strips) == 1:
        pushed = top.strips[0]
        anim.action, anim.action_slot = pushed.action, pushed.action_slot
        anim.action_blend_type, anim.action_influence = pushed.blend_type, pushed.influence
        anim.action_extrapolation = pushed.extrapolation
        anim.nla_tracks.remove(top)
