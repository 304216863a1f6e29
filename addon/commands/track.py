"""``track SCENE.blend [--armature NAME] [--frames A-B] [--view CAMERA] [--method flow|pose-model] --output OUT.blend``:
track the armature's feature lines through its clips (every view's, or the one view filmed by CAMERA) and save the result."""
from ..errors import UserError
from . import _scene


def run(args):
    from .. import ops_track

    bpy = _scene.open_checked(args.scene, [("--output", args.output)])
    armature = _scene.choose_armature(bpy, args.armature)
    reason = ops_track.tracking_unavailable_reason()
    if reason is not None:
        raise UserError(reason)
    if args.leave_doubted_out:
        armature.vas.track_leave_doubted_out = True
    if args.method:
        armature.vas.track_method = {"flow": 'LINES', "pose-model": 'POSE_MODEL'}[args.method]
    first, last = args.frames or ops_track.tracking_frame_range(bpy.context)
    views = ops_track.views_to_track(armature, args.view or "", every=not args.view)
    _scene.say(f"track: {ops_track.track_armature(bpy.context.scene, armature, first, last, views=views)}")
    _scene.save_scene(bpy, args.output)
    return 0
