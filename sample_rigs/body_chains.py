"""The body's key bones from the shape of the hierarchy and the rest geometry alone, for rigs whose
names say nothing (``Bone``, ``Bone.001``, ...).

A body is a bone (the pelvis) carrying a pair of mirror-image chains (the legs, hanging down) and
a chain rising to a bone (the chest) that carries another pair (the arms) and a chain going on up
(the neck, up to the head: the bone reaching highest, before any face bones). Along a leg, the
thigh and the shin are the two longest joint-to-joint spans in a row that point down, then come
the foot and a toe. Along an arm, the upper arm and the forearm are the two longest spans in a
row that start out from the midline (a collar bone starts near it), then comes the hand; the bone
before the upper arm is the collar bone.
"""
from __future__ import annotations

from itertools import combinations

import numpy as np

from .body_rig import UPRIGHT, Anchors, NotHumanoid

__all__ = ["topology_hypotheses"]

# Two chains are a pair of limbs when the shorter reaches this fraction of the longer's length,
# the smaller holds this fraction of the other's bones (a prop in one hand aside), and their first
# joints lie as far from the bone they hang from, to this fraction.
_PAIR = 0.85
_PAIR_BONES = 0.6
_PAIR_JOINTS = 0.2
# The pairs tried per bone, longest first, so a bone with many children stays quick.
_PAIRS_TRIED = 3
# A thigh or shin points down the body: the cosine of its span with down is at least this.
_DOWN = 0.5
# An upper arm starts out from the midline at least this fraction of the hip joints' distance from it.
_SHOULDER_OUT = 0.75


def topology_hypotheses(rig):
    """(candidates, failure): the key bones of every way the hierarchy makes a body's tree, the
    likeliest first, and the reason of the attempt that came closest to a body."""
    if max(len(kids) for kids in rig.children) <= 1:
        return [], NotHumanoid("the bones form one chain without branches, so there are no two leg chains below the root")
    found, closest = [], NotHumanoid("no two leg chains below the root")
    hubs = sorted((i for i in range(len(rig)) if len(rig.children[i]) >= 3), key=lambda i: (rig.depth[i], i))
    for pelvis in hubs:
        for legs in _pairs(rig, rig.children[pelvis]):
            rest = sorted((c for c in rig.children[pelvis] if c not in legs), key=lambda c: -rig.reach[c])
            for spine in rest:
                try:
                    found.append(_body(rig, pelvis, legs, spine))
                except NotHumanoid as failure:
                    closest = failure if failure.stage > closest.stage else closest
    return found, closest


def _body(rig, pelvis, legs, spine) -> Anchors:
    chest, arms, neck, rising = _chest(rig, pelvis, spine)
    head = max(rig.chain(neck), key=lambda b: rig.tails[b] @ rising)
    up = rig.up(pelvis, head)
    leg_parts = [_leg(rig, rig.chain(c), up) for c in legs]
    left, _ = rig.left(up, [(parts["foot"], parts.get("toe")) for parts in leg_parts])
    hip_out = abs((rig.heads[leg_parts[0]["thigh"]] - rig.heads[leg_parts[1]["thigh"]]) @ left) / 2.0
    midline = (rig.heads[arms[0]] + rig.heads[arms[1]]) / 2.0
    arm_parts = [_arm(rig, rig.chain(c), left, midline, hip_out) for c in arms]
    anchors = Anchors(head=head, sides_from="geometry")
    for pair in (leg_parts, arm_parts):
        lateral = [np.mean([rig.heads[b] @ left for b in parts.values()]) for parts in pair]
        first_left = lateral[0] >= lateral[1]
        anchors.limbs["L"].update(pair[0 if first_left else 1])
        anchors.limbs["R"].update(pair[1 if first_left else 0])
    return anchors


def _pairs(rig, bones) -> list:
    """Pairs of ``bones`` (children of one bone) whose subtrees look like mirror images, the
    longest first."""
    pairs = []
    for a, b in combinations(bones, 2):
        short, long = sorted((rig.reach[a], rig.reach[b]))
        few, many = sorted((rig.bones_below[a], rig.bones_below[b]))
        if long > rig.tolerance and short >= _PAIR * long and few >= _PAIR_BONES * many and _alike_joints(rig, a, b):
            pairs.append((short, (a, b)))
    pairs.sort(key=lambda p: -p[0])
    return [pair for _, pair in pairs[:_PAIRS_TRIED]]


def _alike_joints(rig, a, b) -> bool:
    """Whether the first joints of a's and b's chains lie as far from their parent's head: a
    mirror keeps distances to the midline's points."""
    hub = rig.heads[rig.parents[a]]
    for i, j in zip(rig.chain(a)[:4], rig.chain(b)[:4]):
        near, far = sorted((np.linalg.norm(rig.heads[i] - hub), np.linalg.norm(rig.heads[j] - hub)))
        if far - near > _PAIR_JOINTS * far + rig.tolerance:
            return False
    return True


def _chest(rig, pelvis, spine):
    """(chest, the two arm bones, the neck bone, the way up from the pelvis to the chest): the
    first bone up the chain from ``spine`` that carries a pair of chains and one more that rises."""
    bone = spine
    while bone >= 0:
        kids = rig.children[bone]
        arm_pairs = _pairs(rig, kids) if len(kids) >= 3 else []
        if arm_pairs:
            rising = rig.heads[bone] - rig.heads[pelvis]
            if np.linalg.norm(rising) <= rig.tolerance:
                rising = rig.tails[bone] - rig.heads[pelvis]
            for arms in arm_pairs:
                others = [c for c in kids if c not in arms]
                neck = max(others, key=lambda c: (rig.tails[rig.chain(c)[-1]] - rig.heads[bone]) @ rising)
                if (rig.tails[rig.chain(neck)[-1]] - rig.heads[bone]) @ rising > 0.0:
                    return bone, arms, neck, rising
            raise NotHumanoid("nothing rises above the chest to a neck and a head", 2)
        bone = rig.next[bone]
    raise NotHumanoid("no two leg chains below the root with a spine rising between them to a chest that carries two arms", 1)


def _spans(rig, chain):
    """Per bone of a chain, (3,) from its head to the next joint, and those lengths."""
    spans = np.array([rig.span(b, n) for b, n in zip(chain, chain[1:] + [None])])
    return spans, np.linalg.norm(spans, axis=1)


def _leg(rig, chain, up) -> dict:
    if len(chain) < 3:
        raise NotHumanoid("the leg chains are too short for a thigh, a shin and a foot", 3)
    spans, lengths = _spans(rig, chain)
    down = (spans @ up) < -_DOWN * lengths
    candidates = [k for k in range(len(chain) - 2) if down[k] and down[k + 1]]
    if not candidates:
        raise NotHumanoid(UPRIGHT, 5)
    k = max(candidates, key=lambda k: lengths[k] + lengths[k + 1])
    parts = {"thigh": chain[k], "shin": chain[k + 1], "foot": chain[k + 2]}
    if k + 3 < len(chain):
        parts["toe"] = chain[k + 3]
    return parts


def _arm(rig, chain, left, midline, hip_out) -> dict:
    if len(chain) < 3:
        raise NotHumanoid("the arm chains are too short for an upper arm, a forearm and a hand", 3)
    _, lengths = _spans(rig, chain)
    starts = range(len(chain) - 2)
    out = [k for k in starts if abs((rig.heads[chain[k]] - midline) @ left) >= _SHOULDER_OUT * hip_out]
    k = max(out or starts, key=lambda k: lengths[k] + lengths[k + 1])
    parts = {"upper_arm": chain[k], "forearm": chain[k + 1], "hand": chain[k + 2]}
    if k >= 1 and lengths[k - 1] > rig.tolerance:
        parts["clavicle"] = chain[k - 1]
    return parts
