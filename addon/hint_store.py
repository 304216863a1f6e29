"""The armature's depth hints and depth decisions in Blender's data model: the one module that reads and writes them.

A hint lives as a ``VAS_PG_depth_hint`` in ``armature.vas.depth_hints`` (frame, bone, tail_nearer),
at most one per frame and bone; everywhere else it is the solver's ``DepthHint``. The decisions of
the last solve (``solver.depth_review.Decision``) are kept as a JSON list in
``armature.vas.depth_decisions``, in the list's order (most frames in doubt first).
"""
import json

from ..solver.depth_hints import DepthHint
from ..solver.depth_review import Decision, listed as in_order
from .feature_store import writable


def hints_of(armature) -> list:
    """Every hint of the armature as a ``DepthHint`` (bone by name), in frame order."""
    return sorted((DepthHint(h.frame, h.bone, bool(h.tail_nearer)) for h in armature.vas.depth_hints),
                  key=lambda h: (h.frame, h.bone))


def hints_on(armature, frames) -> list:
    """The hints on ``frames`` (scene frame numbers) of bones the armature still has."""
    wanted = {int(f) for f in frames}
    bones = armature.data.bones
    return [h for h in hints_of(armature) if h.frame in wanted and h.bone in bones]


def hint_at(armature, frame, bone):
    """The ``DepthHint`` of ``bone`` on ``frame``, or None."""
    return next((h for h in hints_of(armature) if h.frame == frame and h.bone == bone), None)


def _index(armature, frame, bone):
    return next((i for i, h in enumerate(armature.vas.depth_hints) if h.frame == frame and h.bone == bone), None)


def set_hint(armature, hint: DepthHint):
    """Add ``hint``, replacing the bone's hint on that frame."""
    writable(armature)
    hints = armature.vas.depth_hints
    i = _index(armature, hint.frame, hint.bone)
    item = hints.add() if i is None else hints[i]
    item.frame, item.bone, item.tail_nearer = int(hint.frame), str(hint.bone), bool(hint.tail_nearer)


def remove_hint(armature, frame, bone) -> bool:
    """Remove the bone's hint on ``frame``; False when there was none."""
    i = _index(armature, frame, bone)
    if i is None:
        return False
    writable(armature)
    armature.vas.depth_hints.remove(i)
    return True


def clear_hints(armature, bone=None) -> int:
    """Remove every hint (of ``bone`` when given); how many were removed."""
    writable(armature)
    hints = armature.vas.depth_hints
    doomed = [i for i, h in enumerate(hints) if bone is None or h.bone == bone]
    for i in reversed(doomed):
        hints.remove(i)
    return len(doomed)


def replace_hints(armature, hints, frame_bones=None):
    """Put ``hints`` (DepthHints) on the armature, first removing its hints on the (frame, bone)
    pairs ``frame_bones`` (every hint when None)."""
    writable(armature)
    items = armature.vas.depth_hints
    doomed = [i for i, h in enumerate(items) if frame_bones is None or (h.frame, h.bone) in frame_bones]
    for i in reversed(doomed):
        items.remove(i)
    for hint in hints:
        set_hint(armature, hint)


def decisions(armature) -> list:
    """The stored decisions (``Decision``), in the list's order (most frames in doubt first)."""
    try:
        return [Decision(**d) for d in json.loads(armature.vas.depth_decisions or "[]")]
    except (ValueError, TypeError):  # a hand-edited property: no list rather than a broken panel
        return []


def store_decisions(armature, new, frames):
    """Keep ``new`` (Decisions of a solve of ``frames``) in place of the stored decisions whose
    range overlaps those frames, the others kept; in the list's order."""
    first, last = int(min(frames)), int(max(frames))
    kept = [d for d in decisions(armature) if d.frame_end < first or d.frame > last]
    _write(armature, kept + list(new))


def drop_decisions(armature, first, last) -> int:
    """Forget the stored decisions whose range overlaps frames first..last (their solve was cleared);
    the user's hints stay. Returns how many."""
    listed = decisions(armature)
    kept = [d for d in listed if d.frame_end < first or d.frame > last]
    if len(kept) != len(listed):
        _write(armature, kept)
    return len(listed) - len(kept)


def replace_decision(armature, old: Decision, new: Decision):
    """Put ``new`` in ``old``'s place (a Keep or Flip settles it)."""
    _write(armature, [new if d == old else d for d in decisions(armature)])


def _write(armature, listed):
    armature.vas.depth_decisions = json.dumps([d.as_dict() for d in in_order(listed)])


def is_settled(armature, decision: Decision) -> bool:
    """True when a hint of the decision's bone lies in its range (the user has decided it)."""
    return any(h.bone == decision.bone and decision.frame <= h.frame <= decision.frame_end for h in hints_of(armature))
