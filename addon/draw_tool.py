"""The draw tool's logic, apart from Blender's events and drawing: which bone the next line is for,
what a press does, and when a chain of joints moves on.

Two modes. **Drag Lines**: press at the bone's head joint and drag to its tail joint. **Click
Joints**: click the joints of a chain one after another (hip, knee, ankle, toe: three lines,
thigh, shin and foot); each click after the first ends a line for the current bone and starts the
next one, for the bone that continues the chain from its tail. In both, a joint line (the
default) moves the bone under Draw For on along the chain, and at its end to the next chain
without lines on the frame (the sample walker's 21 bones are 5 chains: 26 clicks a frame), a press near an endpoint of a line on
the frame starts the new line exactly there (the joint the two lines share), and dragging an
existing endpoint needs Ctrl, so drawing hip, knee and ankle in turn starts new lines instead of
moving the last one. A new frame, or another bone chosen under Draw For, starts the chain again.

No ``bpy`` here: the operator (``ops_features.VAS_OT_draw_feature_line``) turns events into the
calls below and applies the ``AddLine`` / ``Grab`` edits they return to the data model.
"""
import collections
import dataclasses
import math

DRAG_LINES, CLICK_JOINTS = 'DRAG', 'CLICK'

# What a press asks of the data model: add a line for ``bone`` from ``start`` to ``end``
# (normalised clip coordinates), then drag its end when ``drag``; or drag an existing endpoint.
AddLine = collections.namedtuple("AddLine", "bone start end joints drag")
Grab = collections.namedtuple("Grab", "index end")
# The endpoint being dragged: the feature's index, which end, and whether the press made the line.
Drag = collections.namedtuple("Drag", "index end new")


@dataclasses.dataclass(frozen=True)
class ToolState:
    """mode: DRAG_LINES or CLICK_JOINTS; joints: new lines end at joints (else a stretch of the
    limb); frame: the scene frame being drawn on; start_bone: where the chain began (Draw For as
    the user chose it); bone: the bone the next line is for; joint: the last joint clicked in
    Click Joints, normalised (x, y), or None; drag: the endpoint being dragged, or None."""

    mode: str
    joints: bool
    frame: int
    start_bone: str
    bone: str
    joint: tuple | None = None
    drag: Drag | None = None


def begin(mode, bone, frame, joints=True) -> ToolState:
    """The tool's state as it starts drawing for ``bone`` on ``frame``."""
    if mode not in (DRAG_LINES, CLICK_JOINTS):
        raise ValueError(f"unknown draw mode {mode!r}")
    return ToolState(mode, joints, frame, bone, bone)


Chains = collections.namedtuple("Chains", "next starts")


def chains_of(children) -> Chains:
    """The armature's chains from ``children`` ({bone: [its children whose head is at its tail]},
    in the armature's bone order): ``next`` {bone: the bone that continues its chain (its only
    child at its tail), or None where the chain ends}, ``starts`` the first bones of the chains."""
    following = {bone: (kids[0] if len(kids) == 1 else None) for bone, kids in children.items()}
    continued = set(following.values())
    return Chains(following, tuple(bone for bone in children if bone not in continued))


def sync(state, bone, frame, joints) -> ToolState:
    """The state after the scene moved on: another bone under Draw For (chosen by the user or
    followed from the active pose bone) starts a chain there; another frame starts the chain
    again from its first bone; ``joints`` is the current joint-line setting."""
    if bone != state.bone:
        return dataclasses.replace(state, start_bone=bone, bone=bone, joint=None, frame=frame, joints=joints)
    if frame != state.frame:
        return dataclasses.replace(state, bone=state.start_bone, joint=None, frame=frame, drag=None, joints=joints)
    return dataclasses.replace(state, joints=joints) if joints != state.joints else state


def advance(state, chains, drawn=()) -> ToolState:
    """The state after a joint line for ``state.bone`` was made: the next bone of its chain; where
    the chain ends, the first chain with no line on the frame yet (``drawn``: the bones that have
    one), so a whole frame is clicked without choosing a bone; when every chain has lines, the
    first bone of the chain the user chose."""
    following = chains.next.get(state.bone)
    if following is not None:
        return dataclasses.replace(state, bone=following)
    undrawn = [bone for bone in chains.starts if bone not in drawn and bone != state.bone]
    return dataclasses.replace(state, bone=undrawn[0] if undrawn else state.start_bone, joint=None)


def press(state, uv, hit, ctrl, chains, drawn=()):
    """A left press at normalised ``uv``: returns (state, edit), edit an ``AddLine``, a ``Grab``
    or None.

    hit: the endpoint of a line on the frame near the press, (feature index, end, its (x, y)
    normalised), or None; ctrl: the Ctrl key is held; chains: ``chains_of`` the armature;
    drawn: the bones with lines on the frame (``advance``).
    """
    if hit is not None and ctrl:
        index, end, _ = hit
        return dataclasses.replace(state, drag=Drag(index, end, False)), Grab(index, end)
    joints = state.joints or state.mode == CLICK_JOINTS
    # A joint line starts on the endpoint it was pressed near: the joint both lines share.
    point = tuple(hit[2]) if hit is not None and joints else tuple(uv)
    if state.mode == DRAG_LINES:
        return state, AddLine(state.bone, point, point, joints, True)
    if state.joint is None:
        return dataclasses.replace(state, joint=point), None
    if math.dist(point, state.joint) < 1e-6:  # the same joint clicked again makes no line
        return state, None
    edit = AddLine(state.bone, state.joint, point, True, False)
    # The line's tail is the next bone's head, unless the chain ends here.
    joint = point if chains.next.get(state.bone) is not None else None
    return dataclasses.replace(advance(state, chains, set(drawn) | {state.bone}), joint=joint), edit


def dragging(state, index, end=1) -> ToolState:
    """The state once the line an ``AddLine(drag=True)`` asked for is feature ``index``: its
    ``end`` follows the mouse."""
    return dataclasses.replace(state, drag=Drag(index, end, True))


def release(state, kept, chains, drawn=()) -> ToolState:
    """A left release: the drag ends; a new joint line that was ``kept`` (it has a length) moves
    the chain on (``drawn``: the bones with lines on the frame, that one's too)."""
    drag = state.drag
    state = dataclasses.replace(state, drag=None)
    if drag is not None and drag.new and kept and state.joints:
        return advance(state, chains, drawn)
    return state


def cancel(state):
    """A right click or Esc: (state, leave). A chain under way in Click Joints ends first (back
    to its first bone); otherwise the tool leaves."""
    if state.joint is not None:
        return dataclasses.replace(state, bone=state.start_bone, joint=None), False
    return state, True


def status(state) -> str:
    """The status bar's line for ``state``."""
    common = "Ctrl+drag an end: move it  |  X / Delete: remove line  |  Esc: done"
    if state.mode == CLICK_JOINTS:
        where = "head" if state.joint is None else "tail"
        chain = "  |  Right-click: end chain" if state.joint is not None else ""
        return f"Click Joints: click the {where} of '{state.bone}'{chain}  |  {common}"
    kind = "joint line" if state.joints else "stretch of limb"
    return f"Draw '{state.bone}' ({kind}): drag from its head towards its tail  |  {common}"
