"""Retarget: the motion of a solved armature onto a character rig, through the body roles.

Both rigs' bones are recognised as body parts (``body.recognised``, the Solve panel's Bone Map), and
each character bone copies the world rotation of the actor's bone with the same role and side (a
Copy Rotation constraint, then a Transformation constraint that keeps the character's own roll about
the bone), its pelvis the actor's pelvis location scaled by the two rigs' hip heights (a
Transformation constraint: Copy Location has no scale). Blender's own bake (``nla.bake``, visual keying) then keys what the constraints give into a
new action on the character over the actor's animated frames, and the constraints go.
"""
import math
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from . import body, keying, rig
from .errors import UserError

# The constraints the retarget adds for the bake (and removes after it), by name.
ROTATION_CONSTRAINT, ROLL_CONSTRAINT, LOCATION_CONSTRAINT = "VAS Retarget Rotation", "VAS Retarget Roll", "VAS Retarget Location"
PUSHED_TRACK = "Before Retarget"
# Bones without a joint of their own (zero-length links) follow their parents.
_SKIPPED_ROLES = {None, "offset"}


@dataclass(frozen=True)
class Pairing:
    """pairs: (character bone, actor bone) names, paired by body role, parents first; pelvis: the
    pair of pelvis bones; hip_ratio: the character's hip height over the actor's."""

    pairs: tuple
    pelvis: tuple
    hip_ratio: float


def _roles(armature, what):
    roles = body.recognised(armature, rig.skeleton(armature))
    if not roles.humanoid:
        raise UserError(f"Retarget needs a humanoid {what}: armature '{armature.name}' is not one ({roles.reason}); "
                        "choose its Bone Map in the Solve panel if its bone names mislead the recognition")
    return roles


def role_pairs(source_roles, target_roles):
    """((target bone, source bone), ...) for every body role and side both rigs have, in the
    target's bone order; roles several bones share (spine, neck) are paired in chain order, as far
    as the shorter chain goes."""
    def by_role(roles):
        bones = {}
        for name, role, side in zip(roles.names, roles.role, roles.side):
            if role not in _SKIPPED_ROLES:
                bones.setdefault((role, side), []).append(name)
        return bones

    source = by_role(source_roles)
    pairs = []
    for key, names in by_role(target_roles).items():
        pairs += zip(names, source.get(key, ()))
    order = {name: i for i, name in enumerate(target_roles.names)}
    return tuple(sorted(pairs, key=lambda pair: order[pair[0]]))


def _world_rest(armature, name):
    """(rotation 3x3, head) of bone ``name`` at rest, in world space."""
    bone = armature.data.bones[name]
    matrix = armature.matrix_world @ bone.matrix_local
    return matrix.to_quaternion().to_matrix(), matrix.translation.copy()


def _hip_height(armature, pelvis):
    """World height of the pelvis' head above the rig's lowest rest joint."""
    world = np.array(armature.matrix_world)
    ends = np.array([[tuple(b.head_local), tuple(b.tail_local)] for b in armature.data.bones]).reshape(-1, 3)
    z = ends @ world[2, :3] + world[2, 3]
    return float(np.array(_world_rest(armature, pelvis)[1])[2] - z.min())


def pair(source, target) -> Pairing:
    """How ``target``'s bones follow ``source``'s; UserError when either is not a humanoid."""
    if source == target:
        raise UserError(f"Choose a character other than '{source.name}' to retarget onto")
    source_roles, target_roles = _roles(source, "actor"), _roles(target, "character")
    pairs = role_pairs(source_roles, target_roles)
    pelvis = next(p for p in pairs if target_roles.role[target_roles.names.index(p[0])] == "pelvis")
    source_hips = _hip_height(source, pelvis[1])
    if source_hips <= 0.0:
        raise UserError(f"Armature '{source.name}' has its pelvis at its lowest joint: it cannot give the character's height")
    return Pairing(pairs, pelvis, _hip_height(target, pelvis[0]) / source_hips)


def animated_range(armature, scene):
    """(first, last) frames of ``armature``'s solve strip, else of its active action, else the scene's range."""
    strip = keying.solve_strip(armature)
    if strip is not None:
        return int(round(strip.frame_start)), int(round(strip.frame_end))
    anim = armature.animation_data
    if anim is not None and anim.action is not None:
        first, last = anim.action.frame_range
        return int(round(first)), int(round(last))
    return scene.frame_start, scene.frame_end


def roll_angle(source, target, target_bone, source_bone):
    """Radians the character bone's rest is turned about its own axis (Y) from the actor bone's:
    the twist part of the rest difference (the bone's direction comes from the actor)."""
    difference = (_world_rest(source, source_bone)[0].transposed() @ _world_rest(target, target_bone)[0]).to_quaternion()
    return 2.0 * math.atan2(difference.y, difference.w)


def _constrain(source, target, pairing):
    """Add the constraints that make ``target`` follow ``source``."""
    for target_bone, source_bone in pairing.pairs:
        pose_bone = target.pose.bones[target_bone]
        pose_bone.matrix_basis = Matrix.Identity(4)
        copy = pose_bone.constraints.new('COPY_ROTATION')
        copy.name, copy.target, copy.subtarget = ROTATION_CONSTRAINT, source, source_bone
        copy.target_space = copy.owner_space = 'WORLD'
        # Then the character's own roll about the bone: a constant turn about local Y, after the copy.
        roll = pose_bone.constraints.new('TRANSFORM')
        roll.name, roll.target, roll.subtarget = ROLL_CONSTRAINT, source, source_bone
        roll.target_space = roll.owner_space = 'LOCAL'
        roll.map_from = roll.map_to = 'ROTATION'
        roll.from_min_x_rot, roll.from_max_x_rot = -math.pi, math.pi
        roll.to_min_y_rot = roll.to_max_y_rot = roll_angle(source, target, target_bone, source_bone)
        roll.mix_mode_rot = 'AFTER'
    target_pelvis, source_pelvis = pairing.pelvis
    move = target.pose.bones[target_pelvis].constraints.new('TRANSFORM')
    move.name, move.target, move.subtarget = LOCATION_CONSTRAINT, source, source_pelvis
    move.target_space = move.owner_space = 'WORLD'
    move.map_from = move.map_to = 'LOCATION'
    move.mix_mode = 'REPLACE'
    move.use_motion_extrapolate = True
    source_head, target_head = _world_rest(source, source_pelvis)[1], _world_rest(target, target_pelvis)[1]
    # The actor's pelvis 1 m from its rest place puts the character's hip_ratio m from its own.
    for axis, s, t in zip("xyz", source_head, target_head):
        setattr(move, f"from_min_{axis}", s)
        setattr(move, f"from_max_{axis}", s + 1.0)
        setattr(move, f"to_min_{axis}", t)
        setattr(move, f"to_max_{axis}", t + pairing.hip_ratio)


def _remove_constraints(target, names):
    """Remove the retarget's constraints from the bones ``names``; their poses are the bake's keys now."""
    for name in names:
        pose_bone = target.pose.bones[name]
        for constraint in [c for c in pose_bone.constraints if c.name in (ROTATION_CONSTRAINT, ROLL_CONSTRAINT, LOCATION_CONSTRAINT)]:
            pose_bone.constraints.remove(constraint)
        pose_bone.matrix_basis = Matrix.Identity(4)


def _select_bones(target, names):
    """Select exactly the pose bones ``names`` (the bake keys the selected): on the pose bone on 5.x,
    on the bone on 4.5. Returns ({bone: selected before}, the function giving a pose bone's selection holder)."""
    def holder(pose_bone):
        return pose_bone if "select" in pose_bone.bl_rna.properties else pose_bone.bone

    before = {pb.name: holder(pb).select for pb in target.pose.bones}
    for pose_bone in target.pose.bones:
        holder(pose_bone).select = pose_bone.name in names
    return before, holder


def _push_down(anim, action, slot):
    """The character's own action to an NLA track under the retarget's, as Blender's Push Down does."""
    track = anim.nla_tracks.new()
    track.name = PUSHED_TRACK
    strip = track.strips.new(action.name, int(action.frame_range[0]), action)
    strip.action_slot = slot


@dataclass(frozen=True)
class Retargeted:
    """What a retarget did: the rigs' names, the ``Pairing``, the new action's name and the frames."""

    source: str
    target: str
    pairing: Pairing
    action: str
    frames: tuple

    def message(self) -> str:
        first, last = self.frames
        return (f"Retargeted '{self.source}' onto '{self.target}': {len(self.pairing.pairs)} bones paired by body part, "
                f"frames {first}-{last}, the hips' travel scaled by {self.pairing.hip_ratio:.3f} (the hip heights' ratio), "
                f"keyed in action '{self.action}'")


def retarget(context, source, target, frame_start=None, frame_end=None) -> Retargeted:
    """Key ``target`` with ``source``'s motion over frames ``frame_start``-``frame_end`` (default:
    ``animated_range``) into a new action, "<target> Retarget", its earlier action pushed under it
    on the NLA."""
    if target.library is not None or (target.override_library is not None and not target.override_library.is_system_override):
        raise UserError(f"Armature '{target.name}' is linked from a library: make it local before retargeting onto it")
    anim = target.animation_data
    if anim is not None and anim.use_tweak_mode:
        raise UserError(f"Armature '{target.name}' is in NLA tweak mode: leave it (Tab in the NLA editor) before retargeting")
    pairing = pair(source, target)
    scene = context.scene
    default_first, default_last = animated_range(source, scene)
    first = default_first if frame_start is None else frame_start
    last = default_last if frame_end is None else frame_end
    if last < first:
        raise UserError(f"Frames {first}-{last} end before they start: give a range like {default_first}-{default_last}")
    anim = target.animation_data or target.animation_data_create()
    earlier, earlier_slot, use_nla = anim.action, anim.action_slot, anim.use_nla
    # While baking, only the constraints move the character: its own animation would override them.
    anim.action, anim.use_nla = None, False
    frame = scene.frame_current
    names = [t for t, _ in pairing.pairs]
    selection, holder = _select_bones(target, set(names))
    try:
        _constrain(source, target, pairing)
        bones = [target.pose.bones[name] for name in names]
        with context.temp_override(active_object=target, object=target, selected_objects=[target],
                                   selected_editable_objects=[target], selected_pose_bones=bones):
            # Blender's bake: visual keying keys what the constraints evaluate to, on every frame.
            result = bpy.ops.nla.bake(frame_start=first, frame_end=last, only_selected=True, visual_keying=True,
                                      clear_constraints=False, use_current_action=False, bake_types={'POSE'},
                                      channel_types={'LOCATION', 'ROTATION', 'SCALE'})
        if result != {'FINISHED'}:
            raise UserError(f"Blender's bake keyed nothing on '{target.name}' over frames {first}-{last}")
    except BaseException:
        anim.action, anim.action_slot = earlier, earlier_slot
        raise
    finally:
        _remove_constraints(target, names)
        for name, selected in selection.items():
            holder(target.pose.bones[name]).select = selected
        anim.use_nla = use_nla
        scene.frame_set(frame)
    action = anim.action
    action.name = f"{target.name} Retarget"
    if earlier is not None:
        _push_down(anim, earlier, earlier_slot)
    return Retargeted(source.name, target.name, pairing, action.name, (first, last))
