"""Shortcuts for the tools an animator repeats, in Blender's add-on key configuration (so they show
in Preferences > Keymap and can be changed there). Without that configuration (some headless runs)
no key is added.

The keys are chosen free in Blender's default keymap for those editors (checked against
``keymap_data/blender_default.py`` of 4.5 and 5.2): Ctrl Shift plus a letter, Ctrl Shift Alt T
because Ctrl Shift T tracks markers backwards in the Clip Editor; Ctrl Shift (Alt) PgUp / PgDn step
through the doubted lines (the depth decisions), which Blender leaves free there.
"""
import bpy

_CLIP = ("Clip Editor", 'CLIP_EDITOR')
_POSE = ("Pose", 'EMPTY')
_CTRL_SHIFT = {"ctrl": True, "shift": True}
# (keymap, space), operator, key, modifiers, properties
KEYS = (
    (_CLIP, "vas.draw_feature_line", 'D', _CTRL_SHIFT, {}),
    (_CLIP, "vas.track_features", 'T', {**_CTRL_SHIFT, "alt": True}, {}),
    (_CLIP, "vas.solve", 'E', _CTRL_SHIFT, {}),
    (_CLIP, "vas.flip_bone", 'F', _CTRL_SHIFT, {}),
    (_CLIP, "vas.jump_to_doubted_line", 'PAGE_DOWN', _CTRL_SHIFT, {"direction": 'NEXT'}),
    (_CLIP, "vas.jump_to_doubted_line", 'PAGE_UP', _CTRL_SHIFT, {"direction": 'PREVIOUS'}),
    (_CLIP, "vas.jump_to_depth_decision", 'PAGE_DOWN', {**_CTRL_SHIFT, "alt": True}, {"direction": 'NEXT'}),
    (_CLIP, "vas.jump_to_depth_decision", 'PAGE_UP', {**_CTRL_SHIFT, "alt": True}, {"direction": 'PREVIOUS'}),
    (_POSE, "vas.solve", 'E', _CTRL_SHIFT, {}),
    (_POSE, "vas.flip_bone", 'F', _CTRL_SHIFT, {}),
    (_POSE, "vas.jump_to_depth_decision", 'PAGE_DOWN', {**_CTRL_SHIFT, "alt": True}, {"direction": 'NEXT'}),
    (_POSE, "vas.jump_to_depth_decision", 'PAGE_UP', {**_CTRL_SHIFT, "alt": True}, {"direction": 'PREVIOUS'}),
)

_added = []  # (keymap, item) as added, removed on unregister


def addon_keyconfig():
    """Blender's add-on key configuration, or None where there is none."""
    window_manager = getattr(bpy.context, "window_manager", None)
    return None if window_manager is None else window_manager.keyconfigs.addon


def register():
    keyconfig = addon_keyconfig()
    if keyconfig is None:
        return
    for (name, space), idname, key, modifiers, properties in KEYS:
        keymap = keyconfig.keymaps.new(name=name, space_type=space)
        item = keymap.keymap_items.new(idname, key, 'PRESS', **modifiers)
        for prop, value in properties.items():
            setattr(item.properties, prop, value)
        _added.append((keymap, item))


def unregister():
    for keymap, item in _added:
        keymap.keymap_items.remove(item)
    _added.clear()
