"""The body's key bones from bone names: by a bone map (the shipped ones, the sample walker's own
names, or one the user brings) or by common naming patterns."""
from __future__ import annotations

import os
import re
from functools import lru_cache

from . import humanoid, maps
from .body_rig import ARM, LEG, SIDES, Anchors, NotHumanoid, part_words

__all__ = ["WALKER_MAP", "fitting_maps", "map_anchors", "map_source", "pattern_anchors", "resolve_map"]

WALKER_MAP = maps.BoneMap("sample_walker", "the sample walker", {name: name for name in humanoid.NAMES})
# A map counts for a rig when more than this fraction of its bones are in it.
MAP_FIT = 0.5
_MAP_SOURCES = {"mixamo": "Mixamo names", "cmu_bvh": "CMU BVH names", "cmu_cgspeed": "CMU BVH names (cgspeed)",
                "rigify_metarig": "Rigify metarig names", "sample_walker": "sample walker names"}
_WALKER_PARTS = {"Shoulder": "clavicle", "UpperArm": "upper_arm", "LowerArm": "forearm", "Hand": "hand",
                 "Thigh": "thigh", "Shin": "shin", "Foot": "foot", "Toe": "toe"}


def resolve_map(bone_map) -> maps.BoneMap:
    """A BoneMap (walker -> rig) from a shipped map's name, a map file's path or a BoneMap (read
    the other way round when its targets are the walker's names); raise maps.BoneMapError."""
    if isinstance(bone_map, maps.BoneMap):
        walker = set(humanoid.NAMES)
        if not set(bone_map.bones) <= walker and set(bone_map.bones.values()) <= walker:
            return bone_map.inverse()
        return bone_map
    if bone_map == WALKER_MAP.name:
        return WALKER_MAP
    return maps.load_map(bone_map)


def map_source(bone_map: maps.BoneMap) -> str:
    """What ``BodyRoles.source`` says for a body recognised by this map."""
    return _MAP_SOURCES.get(bone_map.name, f"names of the {bone_map.name!r} bone map")


def fitting_maps(rig) -> list:
    """The walker's names and the shipped maps that count for ``rig``, the best fitting first."""
    lookup = _lookup(rig.names)
    fits = sorted(((_fit(lookup, m), -k, m) for k, m in enumerate(_candidate_maps())), key=lambda f: f[:2], reverse=True)
    return [m for fit, _, m in fits if fit[0] > MAP_FIT]


@lru_cache(maxsize=1)
def _candidate_maps():
    # Read once: the shipped maps do not change while Blender runs.
    return (WALKER_MAP,) + tuple(maps.load_map(name) for name in maps.available_maps())


def map_anchors(rig, bone_map: maps.BoneMap) -> Anchors:
    """The key bones by ``bone_map``: its head and limb bones; raise NotHumanoid naming a
    missing one."""
    lookup = _lookup(rig.names)
    found = {name: lookup.get(name, lookup.get(_key(name))) for name in list(bone_map.bones.values()) + list(bone_map.roles)}
    anchors = Anchors(extra={found[bone]: role for bone, role in bone_map.roles.items() if found[bone] is not None})
    missing = []
    for walker, target in bone_map.bones.items():
        base, _, side = walker.partition(".")
        part = "head" if walker == "Head" else _WALKER_PARTS.get(base)
        if part is None or (found[target] is None and part in ("clavicle", "toe")):
            continue
        if found[target] is None:
            missing.append(("the head" if part == "head" else part_words(side, part), target))
        elif part == "head":
            anchors.head = found[target]
        else:
            anchors.limbs[side][part] = found[target]
    if missing:
        (where, target), more = missing[0], len(missing) - 1
        raise NotHumanoid(f"the {bone_map.name} map's bone for {where}, {target!r}, is not in the rig"
                          + (f", nor are {more} more of its bones" if more else ""), 4)
    return anchors


def _key(name: str) -> str:
    """A name without its namespace (``mixamorig1:Hips`` -> ``Hips``)."""
    return name.rsplit(":", 1)[-1]


def _lookup(names) -> dict:
    """Name -> bone index, by full name and by name without a namespace or a prefix every bone
    shares (``mixamorig_``); the full names win."""
    prefix = os.path.commonprefix(list(names))
    strip = len(prefix) if prefix[-1:] in ("_", ":", "|", " ", "-", ".") and len(names) > 1 else 0
    lookup = {}
    for i, name in enumerate(names):
        for key in (_key(name[strip:]), _key(name)):
            lookup.setdefault(key, i)
    for i, name in enumerate(names):
        lookup[name] = i
    return lookup


def _fit(lookup, bone_map):
    """(fraction of the map's bones in the rig, fraction of its other bones): the second tells
    apart maps that share their bones' names (Mixamo's and cgspeed's limbs)."""
    bones = [_key(t) in lookup for t in bone_map.bones.values()]
    others = [_key(b) in lookup for b in bone_map.roles]
    return sum(bones) / len(bones), sum(others) / max(len(others), 1)


# Name patterns of the key bones, first match wins: (kind, primary, substrings of the name without
# its side). Secondary kinds name a joint rather than a bone (a BVH's LeftKnee is the shin) and
# count only when no bone of the primary kind is there. Torso and neck bones need no pattern: they
# are what lies between the pelvis, the chest and the head.
_WORDS = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")
_NOT_BODY_WORDS = {"ik", "fk", "mch", "end", "nub", "tip", "ctrl", "ctl", "pole"}
_PATTERNS = (
    (None, True, ("twist", "roll", "armature", "index", "middle", "ring", "pinky", "little", "thumb", "finger",
                  "palm", "carpal", "eye", "jaw", "tongue", "teeth", "breast", "heel", "weapon", "prop", "target",
                  "control", "helper", "root")),
    ("offset", True, ("joint", "offset")),
    ("clavicle", True, ("clavicle", "collar")),
    ("shoulder", True, ("shoulder",)),
    ("forearm", True, ("forearm", "lowerarm", "armlower", "radius", "ulna")),
    ("forearm", False, ("elbow",)),
    ("upper_arm", True, ("upperarm", "armupper", "humerus", "arm")),
    ("hand", True, ("hand",)),
    ("hand", False, ("wrist",)),
    ("thigh", True, ("thigh", "upleg", "upperleg", "legupper", "femur")),
    ("shin", True, ("shin", "calf", "lowerleg", "leglower", "tibia", "leg")),
    ("shin", False, ("knee",)),
    ("foot", True, ("foot",)),
    ("foot", False, ("ankle",)),
    ("toe", True, ("toe", "ball")),
    ("thigh", False, ("hip",)),
    ("head", True, ("head",)),
)


def name_kind(name: str):
    """(kind, primary, side) of a bone name: kind one of the patterns' kinds or None, side "L",
    "R" or None."""
    words = [w.lower() for w in _WORDS.findall(_key(name))]
    side = None
    for i, word in enumerate(words):
        for s, spelled in SIDES.items():
            if word in (s.lower(), spelled):
                side = s
            elif i == 0 and word.startswith(spelled):
                side, words[0] = s, word[len(spelled):]
        if side:
            words = [w for w in words if w not in (side.lower(), SIDES[side])]
            break
    if _NOT_BODY_WORDS & set(words):
        return None, True, side
    base = "".join(w for w in words if not w.isdigit())
    for kind, primary, parts in _PATTERNS:
        if any(part in base for part in parts):
            # A hip with no side is the pelvis, not a thigh.
            return (kind if side or kind != "thigh" else None), primary, side
    return None, True, side


def pattern_anchors(rig) -> Anchors:
    """The key bones by name patterns; a shoulder is the collar bone above a bone named as the
    upper arm, else the upper arm. Where several bones fit, the one nearest the root wins."""
    kinds = [name_kind(name) for name in rig.names]
    anchors = Anchors()
    heads = [i for i, (kind, _, side) in enumerate(kinds) if kind == "head" and side is None]
    anchors.head = min(heads, key=lambda i: rig.depth[i]) if heads else None
    for side in SIDES:
        limb = anchors.limbs[side]
        for part in ARM + LEG + ("shoulder",):
            found = [i for i, (kind, _, s) in enumerate(kinds) if kind == part and s == side]
            if found:
                limb[part] = min(found, key=lambda i: (not kinds[i][1], rig.depth[i]))
        shoulder = limb.pop("shoulder", None)
        if shoulder is None:
            continue
        if "upper_arm" in limb and rig.is_below(limb["upper_arm"], shoulder):
            limb.setdefault("clavicle", shoulder)
        elif "upper_arm" not in limb:
            limb["upper_arm"] = shoulder
    return anchors
