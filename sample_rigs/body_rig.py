"""The body's vocabulary and an armature as body recognition sees it: its tree of bones and its rest
geometry (``body_roles`` is the interface; ``body_names`` and ``body_chains`` find the key bones)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..solver.anatomy import ROLES  # the body model's vocabulary, which these roles feed

__all__ = ["ROLES", "ARM", "LEG", "REQUIRED", "SIDES", "UPRIGHT", "NotHumanoid", "Anchors", "Rig", "part_words"]

ARM = ("clavicle", "upper_arm", "forearm", "hand")
LEG = ("thigh", "shin", "foot", "toe")
# Every limb needs these; a clavicle and a toe are optional.
REQUIRED = ("upper_arm", "forearm", "hand", "thigh", "shin", "foot")
SIDES = {"L": "left", "R": "right"}
UPRIGHT = "the legs do not hang below the hips, opposite the head (not an upright body)"
# Joints closer than this fraction of the rig's size are one place.
_SAME_PLACE = 1e-3
# A foot that points down the leg (its part square to the body's up under this fraction of its
# length) does not say which way the body faces.
_MIN_FORWARD = 0.25


def part_words(side: str, part: str) -> str:
    """'the left upper arm', for reasons a user reads."""
    return f"the {SIDES[side]} {part.replace('_', ' ')}"


class NotHumanoid(Exception):
    """Bones that do not make a body; the message is the reason a user reads. ``stage`` says how far
    the search got, so that of the attempts the one that came closest gives the reason: 0 no legs,
    1 no chest with arms, 2 nothing above the chest, 3 limbs too short, 4 the key bones do not fit
    together, 5 the body is not upright."""

    def __init__(self, reason: str, stage: int = 0):
        super().__init__(reason)
        self.stage = stage


@dataclass
class Anchors:
    """The key bones one way of recognising found: the head and, per side ("L", "R"), each limb
    part's bone (``ARM`` and ``LEG`` names -> bone index). ``sides_from`` says whether the sides
    are the names' ("names") or already the geometry's ("geometry"); ``extra`` gives bones other
    than the key ones a role (bone index -> role: a map's ``roles``)."""

    head: int | None = None
    limbs: dict = field(default_factory=lambda: {"L": {}, "R": {}})
    sides_from: str = "names"
    extra: dict = field(default_factory=dict)


class Rig:
    """names (N,), parents (N,) int (-1 for a root), heads and tails (N, 3): a checked armature,
    with the walks down its tree and the directions of its body that recognition needs."""

    def __init__(self, names, parents, heads, tails):
        self.names, self.parents, self.heads, self.tails = names, parents, heads, tails
        n = len(names)
        self.children = [[] for _ in range(n)]
        for i, p in enumerate(parents):
            if p >= 0:
                self.children[p].append(i)
        self.depth = np.zeros(n, dtype=int)
        order = []
        for root in np.flatnonzero(parents < 0):
            stack = [int(root)]
            while stack:
                i = stack.pop()
                order.append(i)
                for c in self.children[i]:
                    self.depth[c] = self.depth[i] + 1
                    stack.append(c)
        self.size = float(np.linalg.norm(np.ptp(np.concatenate([heads, tails]), axis=0))) or 1.0
        self.tolerance = _SAME_PLACE * self.size
        # reach: the longest run of joints from a bone's head down its subtree; next: the child that
        # run goes through (-1 at a leaf), so following it gives the bone's main chain; bones_below:
        # the bone and its descendants.
        self.reach = np.zeros(n)
        self.next = np.full(n, -1)
        self.bones_below = np.ones(n, dtype=int)
        for i in reversed(order):
            self.bones_below[i] += sum(self.bones_below[c] for c in self.children[i])
            if not self.children[i]:
                self.reach[i] = np.linalg.norm(tails[i] - heads[i])
                continue
            runs = [np.linalg.norm(heads[c] - heads[i]) + self.reach[c] for c in self.children[i]]
            best = int(np.argmax(runs))
            self.reach[i], self.next[i] = runs[best], self.children[i][best]

    def __len__(self):
        return len(self.names)

    def ancestors(self, i) -> list:
        """i's parent, its parent's parent, ... up to the root."""
        out, p = [], self.parents[i]
        while p >= 0:
            out.append(int(p))
            p = self.parents[p]
        return out

    def is_below(self, i, ancestor) -> bool:
        return ancestor in self.ancestors(i)

    def between(self, ancestor, i) -> list:
        """The bones strictly between ``ancestor`` and its descendant ``i``, from the top down."""
        line = self.ancestors(i)
        return line[: line.index(ancestor)][::-1]

    def common_ancestor(self, bones):
        """The lowest bone that is each of ``bones`` or one of its ancestors; None across trees."""
        shared = None
        for i in bones:
            line = [int(i)] + self.ancestors(i)
            shared = line if shared is None else [b for b in line if b in shared]
        return shared[0] if shared else None

    def chain(self, i) -> list:
        """``i`` and the bones its longest run of joints goes through, down to a leaf."""
        out = [int(i)]
        while self.next[out[-1]] >= 0:
            out.append(int(self.next[out[-1]]))
        return out

    def span(self, i, following=None):
        """(3,) from the bone's head to the next joint of a chain: ``following``'s head, else its
        own tail (Blender gives a bone whose children start at its head a made-up tail)."""
        return (self.heads[following] if following is not None else self.tails[i]) - self.heads[i]

    def zero_length(self, i) -> bool:
        """Whether the bone's children all start at its head: it moves nothing off its joint."""
        kids = self.children[i]
        return bool(kids) and all(np.linalg.norm(self.heads[c] - self.heads[i]) <= self.tolerance for c in kids)

    def up(self, pelvis, head):
        """(3,) unit vector from the pelvis towards the head."""
        up = self.heads[head] - self.heads[pelvis]
        if np.linalg.norm(up) <= self.tolerance:
            up = self.tails[head] - self.heads[pelvis]
        if np.linalg.norm(up) <= self.tolerance:
            raise NotHumanoid("the head is where the hips are", 5)
        return up / np.linalg.norm(up)

    def left(self, up, feet):
        """(3,) unit vector to the character's left (up x forward, forward where the feet point)
        and whether it is a guess because the feet do not point anywhere. ``feet``: per leg,
        (foot, toe or None)."""
        forward, length = np.zeros(3), 0.0
        for foot, toe in feet:
            vectors = [self.span(foot, toe)] + ([self.span(toe)] if toe is not None else [])
            for v in vectors:
                forward += v - (v @ up) * up
                length += np.linalg.norm(v)
        left = np.cross(up, forward)
        if np.linalg.norm(forward) >= _MIN_FORWARD * max(length, self.tolerance) and np.linalg.norm(left) > 0.0:
            return left / np.linalg.norm(left), False
        # Blender's and BVH's convention alike: +X is the character's left.
        axis = np.eye(3)[0] if abs(up[0]) < 0.9 else np.eye(3)[1]
        left = axis - (axis @ up) * up
        return left / np.linalg.norm(left), True
