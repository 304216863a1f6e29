"""``track SCENE.blend --armature NAME --frames A-B --output OUT.blend``: track the armature's feature
lines through its clip and save the result."""
import os

from ..errors import UserError


def _register_if_needed(bpy):
    """Through ``python -m`` nothing has registered the data model yet (inside Blender the enabled
    extension has); returns the ``unregister`` to call when done, or None."""
    if hasattr(bpy.types.Object, "vas"):
        return None
    from ... import register, unregister

    register()
    return unregister


def run(args):
    import bpy

    from .. import ops_track

    if not os.path.isfile(args.scene):
        raise UserError(f"Scene file not found: '{args.scene}'")
    # Unregistered again at the end: bpy 4.5 as a module hangs or crashes on exit with our classes registered.
    unregister = _register_if_needed(bpy)
    try:
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.scene), load_ui=False)
        armature = bpy.data.objects.get(args.armature)
        if armature is None or armature.type != 'ARMATURE':
            names = ", ".join(sorted(obj.name for obj in bpy.data.objects if obj.type == 'ARMATURE')) or "none"
            raise UserError(f"No armature object named '{args.armature}' in '{args.scene}' (armatures: {names})")
        reason = ops_track.tracking_unavailable_reason()
        if reason is not None:
            raise UserError(reason)
        first, last = args.frames
        print(ops_track.track_armature(bpy.context.scene, armature, first, last))
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.output))
    finally:
        if unregister is not None:
            unregister()
    return 0
