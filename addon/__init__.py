"""The Blender layer: everything that touches ``bpy``.

Nothing is imported here at module level, so the bpy-free parts of this package (the command
line's argument parsing, file formats, video tracking) import without Blender. Modules register
in order and unregister in reverse; each exposes ``register``/``unregister``.
"""
import importlib

_MODULES = ("properties", "ops_video", "ops_features", "ops_keypoints", "ops_solve", "ops_hints", "overlay", "panels", "ops_track", "ops_sample_rig",
            "ops_retarget", "menus", "keymaps", "cli")


def _modules():
    return [importlib.import_module(f".{name}", __name__) for name in _MODULES]


def register():
    for module in _modules():
        module.register()


def unregister():
    for module in reversed(_modules()):
        module.unregister()
