"""The body model of an armature: what the solver knows of a humanoid rig from the rig alone.

The rig's bone names, parents and rest positions go to ``sample_rigs.body_roles.recognise`` (which
bone is a thigh, a shin ...); the roles and the rest skeleton go to ``solver.anatomy.body_model``
(anatomical frames, joint ranges, rest sigmas). The armature's Body Model setting switches it
(Automatic / Off) and its Bone Map forces a map; a rig that is not a humanoid solves as before.
"""
from dataclasses import dataclass

from ..sample_rigs.body_roles import BodyRoles, recognise
from ..solver.anatomy import BodyModel, body_model
from . import rig
from .errors import UserError

# The Bone Map setting's choice of no forced map: the names, then the rig's shape decide.
AUTOMATIC_MAP = 'AUTO'


@dataclass(frozen=True)
class RigBody:
    """roles: what was recognised; model: the body model to solve with, or None (off, or not a
    humanoid); summary: the one line the panel and the command line show."""

    roles: BodyRoles | None
    model: BodyModel | None
    summary: str


def recognised(armature, skeleton) -> BodyRoles:
    """The armature's bones recognised as body parts (the Bone Map setting forces a map)."""
    chosen = armature.vas.body_map
    return recognise(skeleton.names, skeleton.parents, skeleton.heads, skeleton.tails,
                     bone_map=None if chosen == AUTOMATIC_MAP else chosen.lower())


_summaries = {}


def summary_of(armature) -> str:
    """The body model's line for the panel, kept until the rig's bones or the settings change."""
    bones = armature.data.bones
    key = (armature.vas.body_model, armature.vas.body_map,
           tuple((b.name, b.parent.name if b.parent else "", tuple(b.head_local), tuple(b.tail_local)) for b in bones))
    if key not in _summaries:
        try:
            _summaries.clear()  # one rig's line at a time is all the panel shows
            _summaries[key] = rig_body(armature, rig.skeleton(armature)).summary
        except UserError as exc:
            _summaries[key] = str(exc)
    return _summaries[key]


def rig_body(armature, skeleton) -> RigBody:
    """The body model of ``armature`` (its solver ``skeleton``, ``rig.skeleton``) under its Body
    Model setting."""
    if armature.vas.body_model == 'OFF':
        return RigBody(None, None, "Body model: off (the rig's own limits only)")
    roles = recognised(armature, skeleton)
    if not roles.humanoid:
        return RigBody(roles, None, roles.summary())
    try:
        model = body_model(skeleton, roles.role, roles.side, user_limits=skeleton.limits)
    except ValueError as exc:  # recognised, but its geometry gives no body axes
        return RigBody(roles, None, f"Body model off: {exc}")
    return RigBody(roles, model, roles.summary())
