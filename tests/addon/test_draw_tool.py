"""The draw tool's two modes (Drag Lines, Click Joints) through its hit-testing and state functions
(``addon.draw_tool``, the modal's logic; its events and drawing need Blender's interface), the lines
they make in the data model (``ops_features.apply_edit``), and Draw For following the active bone."""
import numpy as np
import pytest

from scene_helpers import add_rig, installed

# A leg: hip, knee, ankle, toe are the joints; Foot is the chain's last bone.
LEG = (
    ("Hips", (0.0, 0.0, 1.0), (0.0, 0.0, 1.2), None),
    ("Thigh.L", (0.1, 0.0, 1.0), (0.12, -0.05, 0.55), "Hips"),
    ("Shin.L", (0.12, -0.05, 0.55), (0.12, 0.0, 0.1), "Thigh.L"),
    ("Foot.L", (0.12, 0.0, 0.1), (0.12, -0.15, 0.0), "Shin.L"),
    ("Spine", (0.0, 0.0, 1.2), (0.0, 0.05, 1.6), "Hips"),
)
HIP, KNEE, ANKLE, TOE = (0.50, 0.60), (0.52, 0.40), (0.52, 0.20), (0.45, 0.15)


@pytest.fixture
def leg(blender):
    rig = add_rig(blender, LEG)
    return rig, installed("draw_tool"), installed("rig")


@pytest.fixture
def bpy(blender):
    return blender


def _hit(rig, frame, point, radius_px=8.0, size=(1000, 1000)):
    """The draw tool's hit test, with normalised coordinates shown at ``size`` pixels."""
    feature_store, overlay = installed("feature_store"), installed("overlay")
    indices, image = feature_store.on_frame(rig, frame)
    px = image * np.asarray(size)
    hit = overlay.nearest_endpoint(np.asarray(point) * np.asarray(size), px[:, 0], px[:, 1], radius_px)
    return None if hit is None else (indices[hit[0]], hit[1], tuple(image[hit]))


def _drawn(rig, frame):
    return installed("feature_store").counts_on_frame(rig, frame)


def _click(rig, tool, state, chain, uv, ctrl=False, frame=1):
    """A press and release as the modal makes them in Click Joints."""
    ops_features = installed("ops_features")
    state, edit = tool.press(state, uv, _hit(rig, frame, uv), ctrl, chain, _drawn(rig, frame))
    ops_features.apply_edit(rig.vas.features, frame, edit)
    return tool.release(state, True, chain, _drawn(rig, frame)), edit


def _drag(rig, tool, state, chain, start, end, ctrl=False, frame=1):
    """A press at ``start``, the mouse moved to ``end`` and released, as the modal makes them in Drag Lines."""
    feature_store, ops_features = installed("feature_store"), installed("ops_features")
    state, edit = tool.press(state, start, _hit(rig, frame, start), ctrl, chain, _drawn(rig, frame))
    index = ops_features.apply_edit(rig.vas.features, frame, edit)
    if index is not None:
        state = tool.dragging(state, index)
    drag = state.drag
    feature_store.set_end(rig.vas.features[drag.index], drag.end, end)
    kept = not feature_store.has_no_length(rig.vas.features[drag.index], (1000, 1000))
    return tool.release(state, kept, chain, _drawn(rig, frame)), edit


def _lines(rig):
    return [(f.bone, tuple(np.round(f.image, 6)), f.endpoints_are_joints, f.source) for f in rig.vas.features]


def test_the_chain_runs_from_a_bone_through_its_only_child_at_the_tail(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    # The thigh's head is off the hips' tail: the hips go on to the spine only.
    assert chain.next == {"Hips": "Spine", "Thigh.L": "Shin.L", "Shin.L": "Foot.L", "Foot.L": None, "Spine": None}
    assert chain.starts == ("Hips", "Thigh.L")
    two = tool.chains_of({"Chest": ["Neck", "Shoulder.L"], "Neck": [], "Shoulder.L": []})
    assert two == ({"Chest": None, "Neck": None, "Shoulder.L": None}, ("Chest", "Neck", "Shoulder.L")), \
        "two children at the tail: the chain ends there"


def test_click_joints_makes_thigh_shin_and_foot_from_four_clicks(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.CLICK_JOINTS, "Thigh.L", 1)
    assert "head of 'Thigh.L'" in tool.status(state)
    state, edit = _click(rig, tool, state, chain, HIP)
    assert edit is None and len(rig.vas.features) == 0, "the first click is the chain's first joint"
    assert "tail of 'Thigh.L'" in tool.status(state)
    for uv in (KNEE, ANKLE, TOE):
        state, _ = _click(rig, tool, state, chain, uv)
    assert _lines(rig) == [
        ("Thigh.L", HIP + KNEE, True, "DRAWN"),
        ("Shin.L", KNEE + ANKLE, True, "DRAWN"),
        ("Foot.L", ANKLE + TOE, True, "DRAWN"),
    ]
    # The foot ends the chain: the next click starts the chain that has no lines yet, the hips and spine.
    assert (state.bone, state.joint) == ("Hips", None)
    for uv in ((0.5, 0.6), (0.5, 0.7), (0.5, 0.9)):
        state, _ = _click(rig, tool, state, chain, uv)
    assert [line[0] for line in _lines(rig)[3:]] == ["Hips", "Spine"]
    # Every chain has lines: back to the thigh, where the user started.
    assert (state.bone, state.joint) == ("Thigh.L", None)
    state, edit = _click(rig, tool, state, chain, HIP)
    assert edit is None and state.joint == pytest.approx(HIP), "on the thigh's hip, drawn before"


def test_click_joints_start_on_a_drawn_joint_and_ignore_a_second_click_there(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.CLICK_JOINTS, "Thigh.L", 1)
    state, _ = _click(rig, tool, state, chain, HIP)
    state, _ = _click(rig, tool, state, chain, KNEE)
    state, edit = _click(rig, tool, state, chain, (KNEE[0] + 0.003, KNEE[1]))
    assert edit is None and len(rig.vas.features) == 1, "3 px from the knee is the knee: no zero-length shin"
    # A new chain from the shin, started 3 px off the thigh's knee, starts on the knee itself.
    state = tool.sync(state, "Shin.L", 1, True)
    state, _ = _click(rig, tool, state, chain, (KNEE[0] + 0.003, KNEE[1] - 0.002))
    state, _ = _click(rig, tool, state, chain, ANKLE)
    assert _lines(rig)[-1][:2] == ("Shin.L", KNEE + ANKLE)


def test_dragging_hip_knee_ankle_in_turn_draws_new_lines_along_the_chain(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.DRAG_LINES, "Thigh.L", 1)
    state, _ = _drag(rig, tool, state, chain, HIP, KNEE)
    assert state.bone == "Shin.L", "a joint line moves Draw For on along the chain"
    # Pressing at the knee, where the thigh line ends, starts the shin there: it does not move the thigh's end.
    state, edit = _drag(rig, tool, state, chain, (KNEE[0] + 0.004, KNEE[1]), ANKLE)
    assert isinstance(edit, tool.AddLine)
    assert _lines(rig) == [("Thigh.L", HIP + KNEE, True, "DRAWN"), ("Shin.L", KNEE + ANKLE, True, "DRAWN")]
    assert state.bone == "Foot.L"


def test_ctrl_drags_an_existing_end(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.DRAG_LINES, "Thigh.L", 1)
    state, _ = _drag(rig, tool, state, chain, HIP, KNEE)
    moved = (0.56, 0.41)
    state, edit = _drag(rig, tool, state, chain, (KNEE[0] + 0.004, KNEE[1]), moved, ctrl=True)
    assert edit == tool.Grab(0, 1)
    assert _lines(rig) == [("Thigh.L", HIP + moved, True, "DRAWN")]
    assert state.bone == "Shin.L", "moving an end is no new line: Draw For stays"
    # Ctrl away from every end draws as usual.
    state, edit = _drag(rig, tool, state, chain, (0.1, 0.1), (0.2, 0.2), ctrl=True)
    assert isinstance(edit, tool.AddLine) and len(rig.vas.features) == 2


def test_a_stretch_of_limb_is_no_joint_line_and_keeps_the_bone(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.DRAG_LINES, "Thigh.L", 1, joints=False)
    assert "stretch of limb" in tool.status(state)
    state, _ = _drag(rig, tool, state, chain, (0.51, 0.55), (0.515, 0.45))
    state, _ = _drag(rig, tool, state, chain, (0.515, 0.45 - 0.004), (0.52, 0.42))
    assert [(b, j) for b, _, j, _ in _lines(rig)] == [("Thigh.L", False), ("Thigh.L", False)]
    assert _lines(rig)[1][1][:2] == (0.515, 0.446), "no joint to share: the line starts where pressed"


def test_a_click_without_a_drag_leaves_no_line_and_the_chain_stays(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.DRAG_LINES, "Thigh.L", 1)
    state, _ = _drag(rig, tool, state, chain, HIP, HIP)
    installed("feature_store").remove(rig.vas.features, [0])  # what the modal does with a line that has no length
    assert state.bone == "Thigh.L" and state.drag is None


def test_a_new_frame_starts_the_chain_again_and_another_bone_starts_a_new_one(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.CLICK_JOINTS, "Thigh.L", 1)
    state, _ = _click(rig, tool, state, chain, HIP)
    state, _ = _click(rig, tool, state, chain, KNEE)
    assert (state.bone, state.joint) == ("Shin.L", KNEE)
    assert tool.sync(state, "Shin.L", 1, True) is state, "nothing changed"
    again = tool.sync(state, "Shin.L", 2, True)
    assert (again.bone, again.joint, again.frame) == ("Thigh.L", None, 2)
    other = tool.sync(state, "Spine", 1, True)
    assert (other.start_bone, other.bone, other.joint) == ("Spine", "Spine", None)
    assert tool.sync(state, "Shin.L", 1, False).joints is False


def test_right_click_ends_a_chain_then_leaves(leg):
    rig, tool, rig_module = leg
    chain = tool.chains_of(rig_module.children_at_tail(rig))
    state = tool.begin(tool.CLICK_JOINTS, "Thigh.L", 1)
    state, _ = _click(rig, tool, state, chain, HIP)
    state, _ = _click(rig, tool, state, chain, KNEE)
    assert "Right-click: end chain" in tool.status(state)
    state, leave = tool.cancel(state)
    assert not leave and (state.bone, state.joint) == ("Thigh.L", None)
    assert tool.cancel(state)[1]
    with pytest.raises(ValueError, match="unknown draw mode"):
        tool.begin("PAINT", "Thigh.L", 1)


def test_draw_for_follows_the_active_bone_when_it_changes(leg, bpy):
    rig = leg[0]
    ops_features = installed("ops_features")
    rig.data.bones.active = rig.data.bones["Shin.L"]
    bpy.context.view_layer.update()  # the handler on depsgraph updates, as a click on a bone in Pose Mode makes
    assert rig.vas.active_bone == "Shin.L"
    rig.vas.active_bone = "Spine"  # chosen in the panel: kept while the active bone stays
    assert not ops_features.follow_active_bone(rig)
    assert rig.vas.active_bone == "Spine"
    rig.data.bones.active = rig.data.bones["Foot.L"]
    assert ops_features.follow_active_bone(rig) and rig.vas.active_bone == "Foot.L"


def test_drawn_lines_are_joint_lines_by_default(leg, bpy):
    rig = leg[0]
    assert rig.vas.draw_joint_lines is True
    modes = [item.identifier for item in bpy.ops.vas.draw_feature_line.get_rna_type().properties["mode"].enum_items]
    assert modes == ["DRAG", "CLICK"]


def test_the_line_list_says_where_each_line_came_from(leg):
    rig = leg[0]
    feature_store, line_list = installed("feature_store"), installed("line_list")
    drawn = feature_store.add_line(rig.vas.features, 1, "Shin.L", (0.1, 0.2, 0.3, 0.4), 'DRAWN')
    tracked = feature_store.add_tracked(rig.vas.features, 2, feature_store.line_template(drawn), (0.1, 0.2, 0.3, 0.5), 0.25, True)
    assert line_list.line_text(drawn) == "Drawn"
    tracked.residual_px = 3.14
    assert line_list.line_text(tracked) == "Tracked 0.25, 3.1 px"
    assert installed("overlay").pending_joint() is None


def test_a_frame_of_the_sample_walker_takes_26_clicks_and_no_bone_choice(bpy):
    """21 bones in 5 chains (spine to head, two arms, two legs): one click per joint of each chain,
    and each chain's end moves on to the next chain without lines."""
    tool, rig_module, ops_features = installed("draw_tool"), installed("rig"), installed("ops_features")
    assert bpy.ops.vas.add_sample_rig() == {"FINISHED"}
    walker = bpy.context.active_object
    chains = tool.chains_of(rig_module.children_at_tail(walker))
    assert len(chains.starts) == 5
    state = tool.begin(tool.CLICK_JOINTS, "Hips", 1)
    rng = np.random.default_rng(1)
    for clicks in range(1, 100):
        state, _ = _click(walker, tool, state, chains, tuple(rng.uniform(0.1, 0.9, 2)))
        if len(walker.vas.features) == len(walker.data.bones):
            break
    assert clicks == 26
    assert sorted(f.bone for f in walker.vas.features) == sorted(b.name for b in walker.data.bones)
    assert (state.bone, state.joint) == ("Hips", None)
    assert ops_features.apply_edit(walker.vas.features, 1, None) is None
