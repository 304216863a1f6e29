"""Video & Animation Studio: turn a video of a person into a keyframed armature animation.

Blender loads this file as the extension's package. It stays tiny and imports nothing heavy:
``register`` pulls in the Blender layer (``addon``) only when Blender enables the extension,
so the pure solver (``video_animation_studio.solver``) imports without ``bpy``.
"""


def register():
    from .addon import register as _register

    _register()


def unregister():
    from .addon import unregister as _unregister

    _unregister()
