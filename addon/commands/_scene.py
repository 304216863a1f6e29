"""What the scene commands share: opening the .blend and finding the objects they name."""
import atexit
import os

from .. import files
from ..errors import UserError
from ..terminal import progress, say  # noqa: F401 - the commands' lines


def ensure_registered():
    """Make sure the extension is registered in this Blender; return ``bpy``."""
    import bpy

    if not hasattr(bpy.types.Object, "vas"):
        # Blender as a Python module has not enabled the extension: register this package itself,
        # and unregister before bpy shuts down (bpy 4.5 crashes at exit with Python classes still
        # registered after a file was opened).
        from ... import register, unregister

        register()
        atexit.register(unregister)
    return bpy


def open_scene(path):
    """Open ``path`` as the current file; return ``bpy``."""
    bpy = ensure_registered()
    if not os.path.isfile(path):
        raise UserError(f"Scene file not found: '{path}'. Give the path of an existing .blend file")
    try:
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
    except RuntimeError as exc:
        message = " ".join(str(exc).split())  # Blender's message runs over several lines
        raise UserError(f"Blender cannot open '{path}' ({message}). Give a .blend file saved by Blender 4.5 or later") from None
    return bpy


def find_object(bpy, name, kind):
    """The object called ``name`` of type ``kind`` ('ARMATURE', 'CAMERA'), made active for the operators."""
    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != kind:
        found = sorted(o.name for o in bpy.data.objects if o.type == kind)
        raise UserError(f"The scene has no {kind.lower()} object '{name}'; {kind.lower()}s in it: {', '.join(found) or 'none'}")
    if kind == 'ARMATURE':
        bpy.context.view_layer.objects.active = obj
        if obj.vas.clip is None and bpy.context.scene.active_clip is not None:
            obj.vas.clip = bpy.context.scene.active_clip
    return obj


def choose_armature(bpy, name, required=True):
    """The armature called ``name``; without a name, the scene's active object when it is an
    armature, else the scene's only armature (None when ``required`` is false and there is no
    single one). Made active for the operators."""
    if name:
        return find_object(bpy, name, 'ARMATURE')
    scene = bpy.context.scene
    active = bpy.context.view_layer.objects.active
    armatures = [o for o in scene.objects if o.type == 'ARMATURE']
    chosen = active if active is not None and active.type == 'ARMATURE' else (armatures[0] if len(armatures) == 1 else None)
    if chosen is None:
        if not required:
            return None
        found = ", ".join(sorted(o.name for o in armatures)) or "none"
        raise UserError(f"Say which armature with --armature: the scene's active object is not an armature, and its armatures "
                        f"are: {found}")
    return find_object(bpy, chosen.name, 'ARMATURE')


def choose_camera(bpy, armature, name):
    """The camera called ``name``; without a name, the armature's Camera setting, else the scene camera."""
    if name:
        return find_object(bpy, name, 'CAMERA')
    camera = armature.vas.camera or bpy.context.scene.camera
    if camera is None or camera.type != 'CAMERA':
        raise UserError(f"Armature '{armature.name}' has no Camera setting and the scene no camera: say which with --camera")
    return camera


def scene_range(bpy):
    """(first, last) of the scene's frame range."""
    scene = bpy.context.scene
    return scene.frame_start, scene.frame_end


def open_checked(path, outputs, inputs=()):
    """Open the scene ``path`` (``open_scene``) and check, before any work, every output
    ((option, path)) against every input: the scene, the files it reads, ``inputs`` and each other
    (``files.check_outputs``). Returns ``bpy``."""
    files.check_outputs(outputs, [("input scene", path), *inputs])  # before opening: no need to read a scene to refuse
    bpy = open_scene(path)
    files.check_outputs(outputs, [*files.scene_files(bpy, path), *inputs])
    return bpy


def save_scene(bpy, path):
    """Save the open file as ``path``, whole or not at all (``files.save_blend``)."""
    files.save_blend(bpy, path, "the scene")


def read_feature_file(path):
    """The text of the feature file at ``path``; UserError when it cannot be read."""
    return files.read_text(path, "feature file", "give the .json file that 'features export' writes")
