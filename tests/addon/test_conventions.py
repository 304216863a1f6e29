"""Blender's conventions through the installed extension: every operator in a menu (so F3 finds
it), shortcuts in the add-on keymap, a reason wherever a button greys out, progress in the status
bar, a bone list whose filter filters, the Solve panel's estimator terms under Advanced, one word
for each solve mode, and tooltips without benchmark figures."""
import ast
import inspect
import re

import bpy
import addon_utils  # noqa: I001 - importable once bpy is
import pytest

from scene_helpers import MODULE, add_feature, add_rig, installed


def _registered_operators():
    return {f"vas.{name}" for name in dir(bpy.ops.vas)}


def _ours(functions):
    return [f for f in functions if getattr(f, "__module__", "").startswith(MODULE)]


def test_every_operator_is_in_a_menu(blender):
    menus = installed("menus")
    listed = {entry[0] for entry in (*menus.CLIP_ENTRIES, *menus.VIEW3D_ENTRIES) if entry is not None}
    # The Sample Walker's own entry is in Add > Armature.
    assert _ours(bpy.types.VIEW3D_MT_armature_add._dyn_ui_initialize())
    listed.add("vas.add_sample_rig")
    # A list row's own buttons act on that row's line (its index): no menu command.
    listed.update(menus.ROW_OPERATORS)
    operators = _registered_operators()
    assert len(operators) >= 12
    assert operators - listed == set(), "operators F3 cannot find: add them to addon/menus.py"
    assert listed - operators == set(), "menu entries of operators that do not exist"
    for host, menu in menus.HOSTS.items():
        appended = getattr(bpy.types, host)._dyn_ui_initialize()
        assert menus.APPENDED[host] in appended, host
        assert getattr(bpy.types, menu.bl_idname).bl_label == "Video Animation"


def test_the_menus_and_keys_go_when_the_extension_is_disabled(installed_extension):
    hosts = [getattr(bpy.types, host) for host in installed("menus").HOSTS]
    keyconfig = bpy.context.window_manager.keyconfigs.addon

    def our_keys():
        return [item.idname for km in keyconfig.keymaps for item in km.keymap_items if item.idname.startswith("vas.")]

    assert our_keys()
    addon_utils.disable(installed_extension, default_set=True)
    try:
        assert not any(_ours(host._dyn_ui_initialize()) for host in hosts)
        assert our_keys() == []
        assert not hasattr(bpy.types, "VAS_MT_clip")
    finally:
        addon_utils.enable(installed_extension, default_set=True)
    assert len(our_keys()) == len(installed("keymaps").KEYS)


def test_the_repeated_tools_have_keys_in_the_addon_keymap(blender):
    keymaps = installed("keymaps")
    keyconfig = bpy.context.window_manager.keyconfigs.addon
    assert keyconfig is not None, "this Blender has an add-on key configuration; the test needs it"
    wanted = {"vas.draw_feature_line", "vas.track_features", "vas.solve", "vas.flip_bone", "vas.jump_to_doubted_line",
              "vas.jump_to_depth_decision"}
    found = set()
    for (name, space), idname, key, modifiers, properties in keymaps.KEYS:
        keymap = keyconfig.keymaps[name]
        assert keymap.space_type == space
        items = [i for i in keymap.keymap_items if i.idname == idname and i.type == key and i.alt == bool(modifiers.get("alt"))]
        assert len(items) == 1, (name, idname, key)
        item = items[0]
        assert (item.ctrl, item.shift, item.alt) == tuple(bool(modifiers.get(m)) for m in ("ctrl", "shift", "alt"))
        assert all(getattr(item.properties, p) == v for p, v in properties.items())
        found.add(idname)
    assert found == wanted
    directions = {i.properties.direction for i in keyconfig.keymaps["Clip Editor"].keymap_items if i.idname == "vas.jump_to_doubted_line"}
    assert directions == {'NEXT', 'PREVIOUS'}


def test_no_addon_keyconfig_adds_no_key_and_does_not_fail(blender, monkeypatch):
    keymaps = installed("keymaps")
    before = list(keymaps._added)
    monkeypatch.setattr(keymaps, "addon_keyconfig", lambda: None)
    keymaps.register()
    assert keymaps._added == before


@pytest.mark.parametrize("operator, reason", [
    ("solve", "Select the armature to solve"),
    ("flip_bone", "Select the armature to solve"),
    ("clear_solve", "Select the armature whose solve to clear"),
    ("draw_feature_line", "Feature lines are drawn in the Clip Editor"),
    ("export_features", "Select the armature the feature lines belong to"),
    ("features_from_tracks", "Select the armature the feature lines belong to"),
    ("jump_to_doubted_line", "Select the armature whose tracked lines to check"),
    ("track_features", "Select the armature whose feature lines to track"),
])
def test_a_greyed_out_button_says_why(blender, operator, reason):
    with pytest.raises(RuntimeError, match=re.escape(reason)):
        getattr(bpy.ops.vas, operator)()


def test_every_operator_that_greys_out_says_why(blender):
    """In an empty scene (no armature, no clip) every operator of the extension whose poll fails
    names the reason, not Blender's 'context is incorrect' (the keypoint import did)."""
    silent, greyed = [], []
    for name in dir(bpy.ops.vas):
        op = getattr(bpy.ops.vas, name)
        if op.poll():
            continue
        greyed.append(name)
        try:
            op()
        except RuntimeError as exc:
            if "context is incorrect" in str(exc):
                silent.append(name)
    assert len(greyed) >= 10 and "import_keypoints" in greyed, greyed
    assert not silent, f"greyed out without a reason: {silent}"


def test_a_solve_without_a_clip_says_to_load_the_video(blender):
    add_rig(bpy)
    with pytest.raises(RuntimeError, match="has no clip: load the video"):
        bpy.ops.vas.solve()


def test_the_sample_walker_greys_out_outside_object_mode_and_says_why(blender):
    add_rig(bpy)
    bpy.ops.object.mode_set(mode='POSE')
    with pytest.raises(RuntimeError, match="Switch to Object Mode"):
        bpy.ops.vas.add_sample_rig()


def test_progress_shows_in_the_status_bar_and_goes(blender):
    from bl_ui.space_statusbar import STATUSBAR_HT_header

    status = installed("status")
    own = STATUSBAR_HT_header.draw
    status.show(bpy.context, "Solving frames 1-72", 0.4)
    assert STATUSBAR_HT_header.draw is not own and STATUSBAR_HT_header.draw.__module__ == status.__name__
    status.clear(bpy.context)
    assert STATUSBAR_HT_header.draw is own
    # Without a window there is no workspace and no status bar: nothing to draw, no error.
    with bpy.context.temp_override(window=None):
        assert bpy.context.workspace is None
        status.show(bpy.context, "Solving", 0.5)
        status.clear(bpy.context)
    assert STATUSBAR_HT_header.draw is own


def test_the_bone_list_filter_finds_bones_by_name(blender):
    panels = installed("panels")
    bones = add_rig(bpy).data.bones
    shown = 1 << 30
    flags, order = panels.bone_filter(bones, "thigh", shown)
    assert [b.name for b, flag in zip(bones, flags) if flag & shown] == ["Thigh.L"]
    flags, _ = panels.bone_filter(bones, "*.L", shown)
    assert [b.name for b, flag in zip(bones, flags) if flag & shown] == ["Thigh.L", "Shin.L"]
    assert panels.bone_filter(bones, "", shown) == ([], [])
    _, order = panels.bone_filter(bones, "", shown, alphabetical=True)
    assert [name for _, name in sorted(zip(order, [b.name for b in bones]))] == sorted(b.name for b in bones)


def _props_drawn(panel_class):
    """The settings a panel's draw shows: the second argument of each ``.prop(...)`` call."""
    tree = ast.parse(inspect.getsource(panel_class.draw).strip().replace("\n    ", "\n"))
    return {node.args[1].value for node in ast.walk(tree)
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "prop" and len(node.args) > 1}


def test_the_solve_panel_leads_with_the_animators_choices_and_keeps_the_estimator_under_advanced(blender):
    panels = installed("panels")
    for prefix in ("CLIP", "VIEW3D"):
        advanced = getattr(bpy.types, f"{prefix}_PT_vas_solve_advanced")
        assert advanced.bl_parent_id == f"{prefix}_PT_vas_solve" and 'DEFAULT_CLOSED' in advanced.bl_options
    estimator = {"prior_strength", "robust_loss", "robust_scale_px", "solve_restarts"}
    main = _props_drawn(panels._SolvePanel)
    assert {"frame_start", "frame_end", "use_ground", "use_smoothing"} <= main
    assert main & estimator == set()
    assert estimator <= _props_drawn(panels._SolveAdvancedPanel)


def test_the_command_line_spells_the_solve_modes_as_the_panel_names_them(blender):
    cli, properties = installed("cli"), installed("properties")
    for identifier, label, _ in properties.SOLVE_MODE_ITEMS:
        assert cli.MODE_CHOICES[label.lower().replace(" ", "_")] == properties.solver_mode(identifier)
    assert set(cli.MODE_CHOICES) == {label.lower().replace(" ", "_") for _, label, _ in properties.SOLVE_MODE_ITEMS}


# A measured figure: millimetres, per cent, milliseconds, seconds, or "N times".
_FIGURE = re.compile(r"\d\s*(mm|%|ms\b|s\b|times\b)|\bfrom \d+(\.\d+)? to \d")


def test_tooltips_carry_no_benchmark_figures(blender):
    texts = []
    for group in ("VAS_PG_actor", "VAS_PG_feature"):
        cls = next(c for c in bpy.types.PropertyGroup.__subclasses__() if c.__name__ == group and c.is_registered)
        for prop in cls.bl_rna.properties:
            texts.append((f"{group}.{prop.identifier}", prop.description))
            for item in getattr(prop, "enum_items", ()):
                texts.append((f"{group}.{prop.identifier}.{item.identifier}", item.description))
    for name in dir(bpy.ops.vas):
        op = getattr(bpy.ops.vas, name)
        texts.append((name, op.get_rna_type().description))
        for prop in op.get_rna_type().properties:
            texts.append((f"{name}.{prop.identifier}", prop.description))
    assert len(texts) > 60
    assert [(where, text) for where, text in texts if _FIGURE.search(text or "")] == []


def test_jump_to_doubted_line_goes_to_the_next_and_previous_frame_with_one(blender):
    feature_store = installed("feature_store")
    rig = add_rig(bpy)
    for frame, confidence in ((3, 0.9), (5, 0.2), (9, 0.3)):
        item = add_feature(rig, frame, "Shin.L", (0.1, 0.1, 0.2, 0.2))
        item.source = 'TRACKED'
        item[feature_store.CONFIDENCE_KEY] = confidence
    scene = bpy.context.scene
    scene.frame_set(1)
    assert bpy.ops.vas.jump_to_doubted_line(direction='NEXT') == {'FINISHED'} and scene.frame_current == 5
    assert bpy.ops.vas.jump_to_doubted_line(direction='NEXT') == {'FINISHED'} and scene.frame_current == 9
    assert bpy.ops.vas.jump_to_doubted_line(direction='NEXT') == {'CANCELLED'} and scene.frame_current == 9
    assert bpy.ops.vas.jump_to_doubted_line(direction='PREVIOUS') == {'FINISHED'} and scene.frame_current == 5


def test_jump_to_depth_decision_goes_to_the_next_and_previous_one_with_its_bone_active(blender):
    """Decisions stored by a solve (two on frame 6, the one with more frames in doubt first): Next
    from frame 1 goes to 6 with that one's bone active, then 12; past the last it stays; Previous
    comes back."""
    from video_animation_studio.solver.depth_review import Decision

    hint_store = installed("hint_store")
    rig = add_rig(bpy)
    listed = [Decision("Shin.L", 1, 8, 6, "nearer", 0.5, 0.4), Decision("Thigh.L", 2, 9, 6, "farther", 0.1, 0.9),
              Decision("Shin.L", 9, 14, 12, "farther", 2.0, 0.1)]
    hint_store.store_decisions(rig, listed, range(1, 15))
    scene = bpy.context.scene
    scene.frame_set(1)
    assert bpy.ops.vas.jump_to_depth_decision(direction='NEXT') == {'FINISHED'}
    assert scene.frame_current == 6 and rig.data.bones.active.name == "Thigh.L"
    assert bpy.ops.vas.jump_to_depth_decision(direction='NEXT') == {'FINISHED'}
    assert scene.frame_current == 12 and rig.data.bones.active.name == "Shin.L"
    assert bpy.ops.vas.jump_to_depth_decision(direction='NEXT') == {'CANCELLED'} and scene.frame_current == 12
    assert bpy.ops.vas.jump_to_depth_decision(direction='PREVIOUS') == {'FINISHED'} and scene.frame_current == 6
