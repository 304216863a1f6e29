"""The walker's body mesh as arrays (no ``bpy``): one checkered capsule per bone.

``build.py`` only copies these arrays into Blender, so the geometry is tested without Blender and
is identical on every run and every Blender version.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import humanoid

__all__ = ["BodyMesh", "body_mesh"]

SEGMENTS = 16  # around each capsule
CAP_RINGS = 4  # per rounded end
# Rings along the straight section about every 4 cm, so the checker squares stay roughly square
# and a tracker sees texture move along a limb, not only across it.
RING_SPACING_M = 0.04


@dataclass(frozen=True)
class BodyMesh:
    """vertices: (V, 3) rest positions (metres, armature space); faces: tuple of vertex-index
    tuples (quads around each capsule, an n-gon closing each end), outward-facing; vertex_bone:
    (V,) index into ``humanoid.NAMES`` of the one bone each vertex follows (weight 1);
    face_part: (F,) index into ``humanoid.BODY``; face_colours: (F, 3) linear RGB per face (every
    corner of a face gets its face's colour)."""

    vertices: np.ndarray
    faces: tuple
    vertex_bone: np.ndarray
    face_part: np.ndarray
    face_colours: np.ndarray


def _profile(length, cap):
    """Ring offsets along the capsule axis from ``start`` and their radius scales."""
    angles = np.linspace(0.0, 0.5 * np.pi, CAP_RINGS + 1)[1:]
    body = np.linspace(0.0, length, max(2, int(round(length / RING_SPACING_M)) + 1))
    along = np.concatenate([-cap * np.cos(angles[:-1]), body, length + cap * np.cos(angles[::-1][1:])])
    scale = np.concatenate([np.sin(angles[:-1]), np.ones(len(body)), np.sin(angles[::-1][1:])])
    return along, scale


def _capsule(part: humanoid.BodyPart, bone_x):
    """Vertices (R * SEGMENTS, 3), ring count R, for one part; ``bone_x`` is the bone's rest X."""
    start, end = np.asarray(part.start, float), np.asarray(part.end, float)
    axis = end - start
    length = float(np.linalg.norm(axis))
    axis /= length
    u = bone_x - axis * (bone_x @ axis)
    u /= np.linalg.norm(u)
    w = np.cross(u, axis)
    along, scale = _profile(length, min(part.radius_x, part.radius_z))
    t = np.linspace(0.0, 2.0 * np.pi, SEGMENTS, endpoint=False)
    ring = np.cos(t)[:, None] * part.radius_x * u + np.sin(t)[:, None] * part.radius_z * w
    verts = start + along[:, None, None] * axis + scale[:, None, None] * ring[None]
    return verts.reshape(-1, 3), len(along)


def _capsule_faces(first, rings):
    """Faces of a capsule whose vertices start at index ``first``: quads, then the two end caps."""
    def v(r, s):
        return first + r * SEGMENTS + s % SEGMENTS

    quads = [(v(r, s), v(r + 1, s), v(r + 1, s + 1), v(r, s + 1)) for r in range(rings - 1) for s in range(SEGMENTS)]
    # Ring vertices run counter-clockwise seen from beyond the start, so the start cap lists them as
    # they come (facing back along the axis) and the end cap reversed (facing forward).
    caps = [tuple(v(0, s) for s in range(SEGMENTS)), tuple(v(rings - 1, s) for s in reversed(range(SEGMENTS)))]
    return quads, caps


def _checker_colours(base, rings, seed):
    """Face colours: the part's base colour, a light/dark checker and a little fixed noise."""
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(SEGMENTS), indexing="ij")
    checker = np.where((r + s // 2) % 2 == 0, 1.15, 0.7).ravel()
    noise = np.random.default_rng(seed).uniform(0.85, 1.15, checker.size)
    quads = np.clip(np.asarray(base)[None] * (checker * noise)[:, None], 0.0, 1.0)
    return np.vstack([quads, np.tile(base, (2, 1))])


def body_mesh() -> BodyMesh:
    """The walker's body in the rest pose."""
    index = {name: i for i, name in enumerate(humanoid.NAMES)}
    rest = humanoid.rest_matrices()
    verts, faces, owners, parts, colours = [], [], [], [], []
    first = 0
    for p, part in enumerate(humanoid.BODY):
        bone = index[part.bone]
        part_verts, rings = _capsule(part, rest[bone, :3, 0])
        quads, caps = _capsule_faces(first, rings)
        verts.append(part_verts)
        faces += quads + caps
        owners.append(np.full(len(part_verts), bone))
        parts.append(np.full(len(quads) + len(caps), p))
        colours.append(_checker_colours(part.colour, rings, seed=p))
        first += len(part_verts)
    return BodyMesh(np.vstack(verts), tuple(faces), np.concatenate(owners), np.concatenate(parts), np.vstack(colours))
