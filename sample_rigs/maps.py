"""Bone-name maps between the sample walker and other rigs, so features and settings carry over.

A map is a JSON file (``sample_rigs/maps/<name>.json``)::

    {"format": "video_animation_studio.bone_map", "version": 1,
     "rig": "what the other rig is", "notes": "optional: what has no counterpart and why",
     "bones": {"Thigh.L": "LeftHip", ...},
     "roles": {"LHipJoint": "offset", ...}}

``bones`` maps walker bone names (``humanoid.NAMES``) one-to-one onto the other rig's names; a
walker bone may be left out where the other rig has nothing like it. Each walker bone maps onto
the other rig's bone that spans the same part of the body, and where one rig has more bones along
a chain (spines, necks) the ones in between stay unmapped, so a mapped bone's mapped parent is
always one of its ancestors in the other rig (``hierarchy_errors`` checks this).

``roles`` (optional) gives the body role (``body_roles.ROLES``) of other-rig bones that no walker
bone maps onto but that the body has all the same, such as CMU's pelvis-to-hip offsets.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from . import humanoid
from .body_rig import ROLES

__all__ = ["BoneMap", "BoneMapError", "MAPS_DIR", "available_maps", "load_map", "hierarchy_errors"]

FORMAT = "video_animation_studio.bone_map"
VERSION = 1
MAPS_DIR = Path(__file__).resolve().parent / "maps"


class BoneMapError(ValueError):
    """A bone-map file that cannot be used; the message names the file and the entry."""


@dataclass(frozen=True)
class BoneMap:
    """name: the map's name (its file's stem); rig: what the other rig is; bones: source bone
    name -> target bone name (the walker's names on the source side unless inverted); roles:
    other-rig bone name -> body role, for its bones that no walker bone maps onto."""

    name: str
    rig: str
    bones: dict
    roles: dict = field(default_factory=dict)

    def translate(self, bone: str) -> str | None:
        """The target rig's name for ``bone``, None when the map leaves it out."""
        return self.bones.get(bone)

    def inverse(self) -> "BoneMap":
        """The same map read the other way: target names -> source names."""
        return BoneMap(self.name, self.rig, {target: source for source, target in self.bones.items()}, self.roles)


def available_maps() -> tuple[str, ...]:
    """Names of the maps that ship with the extension, for ``load_map``."""
    return tuple(sorted(path.stem for path in MAPS_DIR.glob("*.json")))


def load_map(name_or_path) -> BoneMap:
    """Load a shipped map by name (``"mixamo"``) or any map file by path; raise BoneMapError."""
    path = Path(name_or_path)
    if path.suffix != ".json":
        path = MAPS_DIR / f"{name_or_path}.json"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BoneMapError(f"{path}: no such bone map (shipped maps: {', '.join(available_maps())})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BoneMapError(f"{path}: not a readable JSON file ({exc})") from None
    return BoneMap(path.stem, *_parse(path, document))


def _parse(path, document):
    def fail(what):
        raise BoneMapError(f"{path}: {what}")

    if not isinstance(document, dict):
        fail("the top level must be a JSON object")
    if document.get("format") != FORMAT:
        fail(f"'format' must be {FORMAT!r}, got {document.get('format')!r}")
    version = document.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version > VERSION or version < 1:
        fail(f"'version' {version!r} is not supported (this version reads up to {VERSION})")
    rig = document.get("rig")
    if not isinstance(rig, str) or not rig.strip():
        fail("'rig' must say which rig the map is for")
    bones = document.get("bones")
    if not isinstance(bones, dict) or not bones:
        fail("'bones' must be a non-empty object of walker bone name -> rig bone name")
    seen = {}
    for source, target in bones.items():
        if source not in humanoid.NAMES:
            fail(f"bones[{source!r}]: not a sample walker bone (those are {', '.join(humanoid.NAMES)})")
        if not isinstance(target, str) or not target.strip():
            fail(f"bones[{source!r}]: the rig's bone name must be a non-empty string, got {target!r}")
        if target in seen:
            fail(f"bones[{source!r}]: {target!r} is already the bone of {seen[target]!r}; a map is one-to-one")
        seen[target] = source
    return rig, dict(bones), _parse_roles(document.get("roles", {}), seen, fail)


def _parse_roles(roles, mapped, fail):
    if not isinstance(roles, dict):
        fail("'roles' must be an object of rig bone name -> body role")
    for bone, role in roles.items():
        if role not in ROLES:
            fail(f"roles[{bone!r}]: {role!r} is not a body role (those are {', '.join(ROLES)})")
        if bone in mapped:
            fail(f"roles[{bone!r}]: the bone of {mapped[bone]!r} takes that walker bone's role")
    return dict(roles)


def hierarchy_errors(bone_map: BoneMap, parents: dict) -> list[str]:
    """What stops ``bone_map`` (walker -> target) from fitting a target rig whose bones and their
    parents are ``parents`` (bone name -> parent name or None). Empty when it fits: every mapped
    bone exists, and each mapped bone's nearest mapped walker ancestor maps onto one of its
    ancestors in the target rig."""
    walker_parent = {b.name: b.parent for b in humanoid.BONES}
    errors = []
    for source, target in bone_map.bones.items():
        if target not in parents:
            errors.append(f"{bone_map.name}: bones[{source!r}]: the rig has no bone {target!r}")
            continue
        ancestor = walker_parent[source]
        while ancestor is not None and ancestor not in bone_map.bones:
            ancestor = walker_parent[ancestor]
        if ancestor is None or bone_map.bones[ancestor] not in parents:
            continue
        target_ancestors, up = set(), parents[target]
        while up is not None and up not in target_ancestors:
            target_ancestors.add(up)
            up = parents.get(up)
        if bone_map.bones[ancestor] not in target_ancestors:
            errors.append(
                f"{bone_map.name}: bones[{source!r}]: {target!r} is not below {bone_map.bones[ancestor]!r} "
                f"(the bone of its walker ancestor {ancestor!r}) in the rig"
            )
    return errors
