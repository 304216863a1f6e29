"""Which bone of an armature plays which part of the body, from its bone names, parents and rest
geometry alone (never from motion): the first step of giving any humanoid rig an anatomy.

Three ways, tried in this order until one gives a whole body:

1. name maps (``body_names``): the shipped bone maps (``maps``) and the sample walker's own
   names, when most of a map's bones are in the rig (a namespace such as ``mixamorig1:`` aside);
2. naming patterns (``body_names``): ``thigh_l``, ``LeftUpLeg``, ``Bip01 L Calf``, ``upper_arm.R``;
3. chain topology (``body_chains``): two like chains hanging from one bone (the legs) and a chain
   rising from it to a bone that carries two more like chains (the arms) and one going on up.

Each way finds the body's key bones: the head and each limb's bones. The rest follows from the
hierarchy alike for all three (``assemble``): the pelvis is the root of the legs and the head, the
chest the bone the arms hang from, the bones between them spine (offsets where they have no
length), those between the chest and the head neck, and a bone between two key bones an offset.
Left is the character's left, the body facing where its feet point; where names say the opposite
of the rest geometry, the geometry wins and ``source`` says so.
"""
from __future__ import annotations

from contextlib import suppress
from dataclasses import dataclass

import numpy as np

from . import body_chains, body_names
from .body_rig import ARM, LEG, REQUIRED, ROLES, SIDES, UPRIGHT, Anchors, NotHumanoid, Rig, part_words

__all__ = ["ROLES", "BodyRoles", "recognise"]

# How many unmapped bones a summary names before it stops at "...".
_LISTED = 8


@dataclass(frozen=True)
class BodyRoles:
    """What each bone is in the body, in the order the bones were given.

    role: per bone one of ``ROLES``, or None for bones outside the body model (fingers, props, end
    bones); side: per bone "L", "R" or None (the midline, and bones outside the body); source: how
    the body was recognised ("Mixamo names", "naming patterns", "chain topology", ...), "" when the
    rig is not a humanoid; reason: why it is not, in a sentence for the user; names: the bones.
    """

    role: tuple
    side: tuple
    source: str
    humanoid: bool
    reason: str
    names: tuple

    def summary(self) -> str:
        """One line for the user: how the body was recognised and which bones it leaves out, or why
        there is no body."""
        if not self.humanoid:
            return f"Not a humanoid: {self.reason}; the body model is off"
        unmapped = [name for name, role in zip(self.names, self.role) if role is None]
        text = f"Humanoid ({self.source}): {len(self.names) - len(unmapped)} of {len(self.names)} bones mapped"
        if unmapped:
            text += "; not mapped: " + ", ".join(unmapped[:_LISTED]) + (", ..." if len(unmapped) > _LISTED else "")
        return text


def recognise(names, parents, heads, tails, bone_map=None) -> BodyRoles:
    """Each bone's part of the body, from the rig alone.

    names: (N,) bone names; parents: (N,) parent index or -1; heads, tails: (N, 3) rest positions
    in armature space (any units, any up axis, T-pose or A-pose). bone_map: None to recognise the
    rig by the first way that works, or a shipped map's name, a map file's path or a
    ``maps.BoneMap`` to use that map alone. Raises ValueError for no bones and
    ``maps.BoneMapError`` for a map that cannot be read; any rig gets a result, humanoid or not.
    """
    names = tuple(str(name) for name in names)
    if not names:
        raise ValueError("recognise needs at least one bone")
    rig = _checked_rig(names, parents, heads, tails)
    if isinstance(rig, str):
        return _not_humanoid(names, rig)
    if bone_map is not None:
        bone_map = body_names.resolve_map(bone_map)
        try:
            return _body(rig, body_names.map_anchors(rig, bone_map), body_names.map_source(bone_map))
        except NotHumanoid as failure:
            return _not_humanoid(names, str(failure))
    for fitting in body_names.fitting_maps(rig):
        with suppress(NotHumanoid):
            return _body(rig, body_names.map_anchors(rig, fitting), body_names.map_source(fitting))
    with suppress(NotHumanoid):
        return _body(rig, body_names.pattern_anchors(rig), "naming patterns")
    # Only the topology's reasons describe the rig itself rather than its names.
    candidates, closest = body_chains.topology_hypotheses(rig)
    for anchors in candidates:
        try:
            return _body(rig, anchors, "chain topology")
        except NotHumanoid as failure:
            closest = failure if failure.stage > closest.stage else closest
    return _not_humanoid(names, str(closest))


def assemble(rig: Rig, anchors: Anchors):
    """(roles, sides, note): every bone's role and side from the key bones, and what ``source``
    adds ("" or why the sides are not the names'); raise NotHumanoid when they make no body."""
    limbs, head = anchors.limbs, anchors.head
    for side in SIDES:
        for part in REQUIRED:
            if part not in limbs[side]:
                raise NotHumanoid(f"no bone for {part_words(side, part)}", 4)
    if head is None:
        raise NotHumanoid("no bone for the head", 4)
    _check_limbs(rig, limbs)
    pelvis = rig.common_ancestor([limbs["L"]["thigh"], limbs["R"]["thigh"], head])
    chest = rig.common_ancestor([limbs[side].get("clavicle", limbs[side]["upper_arm"]) for side in SIDES])
    if pelvis is None:
        raise NotHumanoid("the legs and the head are not in one hierarchy", 4)
    if chest is None or not rig.is_below(chest, pelvis) or not rig.is_below(head, chest):
        raise NotHumanoid("the arms do not hang from a chest between the hips and the head", 4)
    role, side = [None] * len(rig), [None] * len(rig)
    _place_torso(rig, role, pelvis, chest, head)
    up = rig.up(pelvis, head)
    _check_upright(rig, pelvis, chest, head, [limbs[s]["foot"] for s in SIDES], up)
    left, guessed = rig.left(up, [(limbs[s]["foot"], limbs[s].get("toe")) for s in SIDES])
    swapped = False
    for parts, top in ((ARM, chest), (LEG, pelvis)):
        # A mirrored rig keeps its names: the geometry says which limb is the left one.
        left_of = [_lateral(rig, limbs[s], parts, left) for s in SIDES]
        mirrored = not guessed and left_of[0] < left_of[1] - rig.tolerance
        swapped |= mirrored
        for named in SIDES:
            _place_limb(rig, role, side, top, limbs[named], parts, ("R" if named == "L" else "L") if mirrored else named)
    for bone, extra in anchors.extra.items():
        if role[bone] is None:
            role[bone] = extra
            side[bone] = next((side[a] for a in rig.ancestors(bone) if side[a]), None)
    if swapped and anchors.sides_from == "names":
        return role, side, ", sides swapped to match the geometry"
    if guessed and anchors.sides_from == "geometry":
        return role, side, ", sides guessed (the feet do not show which way the body faces)"
    return role, side, ""


def _body(rig, anchors, source) -> BodyRoles:
    role, side, note = assemble(rig, anchors)
    return BodyRoles(tuple(role), tuple(side), source + note, True, "", rig.names)


def _place_torso(rig, role, pelvis, chest, head):
    """The pelvis, chest and head, the spine between the first two and the neck between the last
    two: bones there without length are offsets, as long as one with length is left."""
    role[pelvis], role[chest], role[head] = "pelvis", "chest", "head"
    for bottom, top, part in ((pelvis, chest, "spine"), (chest, head, "neck")):
        bones = rig.between(bottom, top)
        moving = [bone for bone in bones if not rig.zero_length(bone)] or bones
        for bone in bones:
            role[bone] = part if bone in moving else "offset"
    if "neck" not in role:
        raise NotHumanoid("no neck between the chest and the head", 4)


def _place_limb(rig, role, side, top, limb, parts, placed):
    """One limb's bones on side ``placed``, and offsets for any bone between them or between the
    limb and ``top``, the bone it hangs from."""
    above = top
    for part in (p for p in parts if p in limb):
        for offset in rig.between(above, limb[part]):
            _claim(rig, role, side, offset, "offset", placed)
        _claim(rig, role, side, limb[part], part, placed)
        above = limb[part]


def _claim(rig, role, side, bone, part, placed):
    if role[bone] is not None:
        raise NotHumanoid(f"{rig.names[bone]!r} would be both the {role[bone].replace('_', ' ')} and "
                          f"{part_words(placed, part)}", 4)
    role[bone], side[bone] = part, placed


def _check_limbs(rig, limbs):
    for side in SIDES:
        for parts in (ARM, LEG):
            present = [part for part in parts if part in limbs[side]]
            for upper, lower in zip(present, present[1:]):
                if not rig.is_below(limbs[side][lower], limbs[side][upper]):
                    raise NotHumanoid(f"{part_words(side, lower)} does not hang from the {upper.replace('_', ' ')}", 4)
    for part in ("clavicle", "upper_arm", "thigh"):
        a, b = limbs["L"].get(part), limbs["R"].get(part)
        if a is not None and b is not None and (a == b or rig.is_below(a, b) or rig.is_below(b, a)):
            raise NotHumanoid("the left and right limbs are not separate chains", 4)


def _check_upright(rig, pelvis, chest, head, feet, up):
    for foot in feet:
        down = rig.heads[foot] - rig.heads[pelvis]
        if down @ up > -0.5 * np.linalg.norm(down):
            raise NotHumanoid(UPRIGHT, 5)
    if (rig.heads[head] - rig.heads[chest]) @ up <= 0.0:
        raise NotHumanoid("the head is not above the chest", 5)


def _lateral(rig, limb, parts, left) -> float:
    return float(np.mean([rig.heads[limb[part]] @ left for part in parts if part in limb]))


def _checked_rig(names, parents, heads, tails):
    """A Rig, or why the arrays cannot be one."""
    n = len(names)
    try:
        parents = np.array([-1 if p is None else int(p) for p in parents], dtype=int)
        heads, tails = np.array(heads, dtype=float), np.array(tails, dtype=float)
    except (TypeError, ValueError):
        return "the bone parents or rest positions are not numbers"
    if parents.shape != (n,) or heads.shape != (n, 3) or tails.shape != (n, 3):
        return f"the bone data do not match: {n} names, {parents.size} parents, heads {heads.shape}, tails {tails.shape}"
    if not (np.all(np.isfinite(heads)) and np.all(np.isfinite(tails))):
        return "the rest positions are not all finite numbers"
    if not np.any(np.ptp(np.concatenate([heads, tails]), axis=0) > 0.0):
        return "all the bones sit at one point, so there is no rest geometry to read a body from"
    if np.any((parents < -1) | (parents >= n)) or np.any(parents == np.arange(n)):
        return "a bone's parent is not another of the bones"
    for i in range(n):
        p, steps = parents[i], 0
        while p >= 0 and steps <= n:
            p, steps = parents[p], steps + 1
        if steps > n:
            return f"the bone parents go round in a loop (through {names[i]!r})"
    if n == 1:
        return "a single bone is not a body"
    return Rig(names, parents, heads, tails)


def _not_humanoid(names, reason) -> BodyRoles:
    return BodyRoles((None,) * len(names), (None,) * len(names), "", False, reason, names)
