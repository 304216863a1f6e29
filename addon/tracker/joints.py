"""Line endpoints that are one joint: the groups of them, and the estimate of a joint that most
of its lines' tracks agree on."""
import collections

import numpy as np

# A joint's winning estimate needs this many times the support of any estimate far from it.
JOINT_VOTE_MARGIN = 1.25


class JointSets:
    """Union-find over hashable endpoints: which of them are one joint."""

    def __init__(self):
        self._parent = {}

    def find(self, node):
        """The endpoint that stands for ``node``'s joint (``node`` itself while it has joined none)."""
        parent = self._parent
        while parent.setdefault(node, node) != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    def join(self, a, b):
        """Make ``a`` and ``b`` (and every endpoint already one joint with either) one joint."""
        self._parent[self.find(a)] = self.find(b)

    def groups(self):
        """[[endpoints of one joint]] over every endpoint seen, in the order they were first seen."""
        merged = collections.defaultdict(list)
        for node in list(self._parent):
            merged[self.find(node)].append(node)
        return list(merged.values())


def as_joint_groups(joints, line_count):
    """Normalise joint groups to a list of ((K,) lines, (K,) ends) int arrays, K >= 2.

    Groups that share an endpoint are one joint and are merged; endpoints in no group with
    another are left out."""
    if joints is None:
        return []
    sets = JointSets()
    for group in joints:
        members = [(int(line), int(end)) for line, end in group]
        for line, end in members:
            if not 0 <= line < line_count or end not in (0, 1):
                raise ValueError(f"a joint is a (line, end) pair with 0 <= line < {line_count} and end 0 or 1, got {(line, end)}")
            sets.join((line, end), members[0])
    groups = []
    for members in sets.groups():
        if len(members) >= 2:
            members = np.array(sorted(members))
            groups.append((members[:, 0], members[:, 1]))
    return sorted(groups, key=lambda group: (group[0][0], group[1][0]))


def joint_consensus(estimates, confidence, age, sigma):
    """The joint the most weight supports, from (N, M, 2) estimates (NaN: none) of N joints.

    Each estimate weighs its confidence over its age (frames since its drawn line, as in the
    blend); the estimate with the most weight within about ``sigma`` pixels of it wins and the
    estimates near it are averaged. Returns the joints (N, 2), their confidences (N,) (the
    agreeing estimates' mean confidence times their share of the weight) and found (N,) bool.
    """
    known = np.isfinite(estimates).all(axis=2)
    weight = np.where(known, confidence / np.maximum(age, 0.1), 0.0)
    estimates = np.nan_to_num(estimates)
    distance = np.linalg.norm(estimates[:, :, None] - estimates[:, None], axis=3)  # (N, M, M)
    kernel = np.where(distance < 3.0 * sigma, np.exp(-0.5 * (distance / sigma) ** 2), 0.0)
    support = np.where(known, (kernel * weight[:, None, :]).sum(axis=2), -1.0)
    best = support.argmax(axis=1)
    agreeing = weight * kernel[np.arange(len(estimates)), best]
    # A vote between far-apart estimates must be clear: when an estimate outside the winner's
    # neighbourhood has nearly its support, the joint is undecided (each line keeps its own
    # track) rather than settled by which line happens to come first.
    rival = np.where(known & (kernel[np.arange(len(estimates)), best] == 0.0), support, 0.0).max(axis=1, initial=0.0)
    decided = support.max(axis=1, initial=0.0) >= JOINT_VOTE_MARGIN * rival
    agreeing = np.where(decided[:, None], agreeing, 0.0)
    total = agreeing.sum(axis=1)
    found = total > 0
    safe = np.where(found, total, 1.0)
    joint = (agreeing[..., None] * estimates).sum(axis=1) / safe[:, None]
    joint_confidence = (agreeing * confidence).sum(axis=1) / safe * total / np.where(found, weight.sum(axis=1), 1.0)
    return joint, joint_confidence, found
