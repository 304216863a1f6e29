"""``retarget SCENE.blend [--armature ACTOR] --target CHARACTER [--frames A-B] --output OUT.blend``: key
the character with the armature's motion (``addon.retarget``) and save the result."""
from ..errors import UserError
from . import _scene


def _character(bpy, name, source):
    target = bpy.data.objects.get(name)
    if target is None or target.type != 'ARMATURE':
        found = sorted(o.name for o in bpy.data.objects if o.type == 'ARMATURE' and o != source)
        raise UserError(f"The scene has no armature object '{name}' to retarget onto; other armatures in it: {', '.join(found) or 'none'}")
    return target


def run(args):
    from .. import retarget

    bpy = _scene.open_checked(args.scene, [("--output", args.output)])
    source = _scene.choose_armature(bpy, args.armature)
    first, last = args.frames or (None, None)
    done = retarget.retarget(bpy.context, source, _character(bpy, args.target, source), first, last)
    _scene.say(f"retarget: {done.message()}")
    _scene.save_scene(bpy, args.output)
    return 0
