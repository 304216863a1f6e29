"""The data model: settings and feature lines live on the armature object they drive.

A scene can hold two actors tracked in one clip, so nothing here is global: each armature object
carries a ``vas`` property group with its clip, camera, solve settings and feature collection.
Image coordinates are stored normalised like tracking markers (0..1, origin bottom-left), so they
survive a change of proxy or render size; ``addon.coords`` converts them to solver pixels.
"""
import collections

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..sample_rigs.maps import available_maps, load_map
from ..solver import MODES, RESTARTS
from .errors import UserError

# The solver's modes (``solver.MODES``, its default first) as the interface names them. A mode's
# enum identifier, saved in .blend files, is the mode in capitals.
_SOLVE_MODE_TEXT = {
    "articulated": ("Whole Body", "One fit over the whole skeleton (recommended)"),
    "per_bone": ("Per Bone", "Fit each bone alone, then join them to the skeleton (the paper's method)"),
}


# The Bone Map choices: the names and the rig's shape decide, or one of the shipped maps (its
# identifier is the map's name in capitals, ``body.recognised`` reads it back).
BODY_MAP_ITEMS = (('AUTO', "Automatic", "Recognise the bones from their names (any known naming) or the rig's shape"),) + tuple(
    (name.upper(), load_map(name).rig.split(" (")[0], load_map(name).rig) for name in available_maps())


def mode_identifier(mode):
    """The Solve Mode enum identifier ('ARTICULATED') of a solver mode ('articulated')."""
    return mode.upper()


def solver_mode(identifier):
    """The solver mode ('articulated') of a Solve Mode enum identifier ('ARTICULATED')."""
    return identifier.lower()


SOLVE_MODE_ITEMS = tuple((mode_identifier(mode), *_SOLVE_MODE_TEXT[mode]) for mode in MODES)

FEATURE_SOURCES = (
    ('DRAWN', "Drawn", "Drawn in the Clip Editor"),
    ('TRACKS', "Tracking Markers", "Made from two tracking markers"),
    ('ANNOTATION', "Annotation", "Made from an annotation stroke"),
    ('IMPORTED', "Imported", "Imported from a feature file"),
    ('TRACKED', "Tracked", "Propagated from a drawn line by the feature tracker"),
)


class VAS_PG_feature(bpy.types.PropertyGroup):
    """One 2D/3D correspondence on one frame: a feature line or point matched to a bone."""

    frame: IntProperty(name="Frame", description="Scene frame the feature was drawn on")
    bone: StringProperty(name="Bone", description="Bone the feature belongs to")
    kind: EnumProperty(
        name="Kind",
        items=(('LINE', "Line", "A feature line along the bone"), ('POINT', "Point", "A single feature point")),
        default='LINE',
    )
    image: FloatVectorProperty(
        name="Image",
        description="Normalised clip coordinates (0..1, bottom-left origin): start x, y, end x, y",
        size=4,
    )
    use_bone_axis: BoolProperty(
        name="Along Bone",
        description="The model side is the bone's head-to-tail axis (otherwise the explicit model points)",
        default=True,
    )
    model: FloatVectorProperty(
        name="Model",
        description="Explicit bone-local rest coordinates in metres (+Y along the bone): start x, y, z, end x, y, z",
        size=6,
    )
    endpoints_are_joints: BoolProperty(
        name="Endpoints Are Joints",
        description="The line's endpoints are the bone's head and tail themselves, not just points on its axis",
        default=False,
    )
    weight: FloatProperty(name="Weight", default=1.0, min=0.0, soft_max=10.0)
    enabled: BoolProperty(name="Enabled", default=True)
    source: EnumProperty(name="Source", items=FEATURE_SOURCES, default='DRAWN')
    view: IntProperty(
        name="View", description="The view (camera) the feature is drawn in: 0 the armature's Clip and Camera, "
        "1 on its further views in order (``actor_views``)", default=0, min=0,
    )
    residual_px: FloatProperty(
        name="Residual", description="How far the line lies from the solved bone on its frame (pixels); "
        "below zero: its frame was not solved since the line was made", default=-1.0, subtype='PIXEL',
    )


class VAS_PG_depth_hint(bpy.types.PropertyGroup):
    """The user's word on one bone's depth on one frame, which every solve keeps (``hint_store``)."""

    frame: IntProperty(name="Frame", description="Scene frame the hint holds on")
    bone: StringProperty(name="Bone", description="Bone the hint is about")
    tail_nearer: BoolProperty(name="Tail Nearer", description="The bone's tail is nearer the camera than its head "
                              "(off: farther)", default=True)


def _choose_listed_bone(settings, _context):
    bones = settings.id_data.data.bones
    if 0 <= settings.active_bone_index < len(bones):
        settings.active_bone = bones[settings.active_bone_index].name


def _poll_camera(_self, obj):
    return obj.type == 'CAMERA'


class VAS_PG_view(bpy.types.PropertyGroup):
    """A further view of the actor: another clip of the same performance, filmed by another camera."""

    clip: PointerProperty(name="Clip", type=bpy.types.MovieClip, description="Video this view's features are drawn on")
    camera: PointerProperty(
        name="Camera", type=bpy.types.Object, poll=_poll_camera, description="Camera that filmed this view's video"
    )
    frame_offset: IntProperty(
        name="Frame Offset", description="Frames added to this view's frame numbers to bring them onto the first view's "
        "(the scene's)", default=0,
    )
    sub_frame: FloatProperty(
        name="Sub-frame Shift", description="A fraction of a frame added to the frame offset, for a camera that started "
        "between two of the first view's frames: its lines are interpolated onto the first view's frames",
        default=0.0, min=-1.0, max=1.0,
    )


class VAS_PG_actor(bpy.types.PropertyGroup):
    """Video & Animation settings of one armature object."""

    clip: PointerProperty(name="Clip", type=bpy.types.MovieClip, description="Video the features are drawn on")
    camera: PointerProperty(
        name="Camera", type=bpy.types.Object, poll=_poll_camera, description="Camera that filmed the video"
    )
    solve_mode: EnumProperty(name="Solve Mode", items=SOLVE_MODE_ITEMS, default=mode_identifier(MODES[0]))
    prior_strength: FloatProperty(
        name="Prior Strength",
        description="How strongly a bone is held to its motion from the previous frames when features are few",
        default=1.0,
        min=0.0,
        soft_max=10.0,
    )
    robust_loss: EnumProperty(
        name="Robust Loss",
        items=(
            ('NONE', "None", "Plain least squares"),
            ('HUBER', "Huber", "Down-weight features far from the fit"),
            ('TUKEY', "Tukey", "Ignore features far from the fit"),
        ),
        default='HUBER',
    )
    robust_scale_px: FloatProperty(name="Robust Scale", description="Residual, in pixels, beyond which a feature counts as an outlier", default=4.0, min=0.1, subtype='PIXEL')
    use_smoothing: BoolProperty(
        name="Smooth Motion",
        description="After solving frame by frame, refine each run of solved frames together with a "
        "penalty on joint acceleration: far less jitter and a steadier depth, at the cost of a little "
        "image fit and some more time",
        default=True,
    )
    solve_both_ways: BoolProperty(
        name="Solve Both Ways",
        description="When nothing is solved just before the range, solve it from its last frame too and keep "
        "the solve that fits the video and moves most smoothly: a limb's depth taken wrong where the "
        "solve starts is otherwise carried through the range. Twice the work, on a second core for a long range",
        default=True,
    )
    use_depth_pull: BoolProperty(
        name="Depth Pull",
        description="Where one camera cannot tell how far away the body is, prefer the depth at which the limbs "
        "with one line each lie across the view rather than leaning towards or away from the camera. Off for "
        "shots where the limbs swing along the line of sight",
        default=True,
    )
    solve_restarts: IntProperty(
        name="Restarts",
        description="When the solve loses track somewhere, solve the range again, up to this many "
        "times in all, the motion prior damped a little differently each time, and keep the solve "
        "that fits the video and moves most smoothly: over a long range which limb lands on its "
        "mirror pose changes from one solve to the next. Takes up to as many times as long",
        default=1, min=RESTARTS[0], soft_max=5, max=RESTARTS[1],
    )
    body_model: EnumProperty(
        name="Body Model",
        items=(
            ('AUTO', "Automatic", "Recognise the rig's body parts from its bone names and rest pose, and solve with "
             "their anatomy: joint ranges of motion, knees and elbows that bend one way, how far joints usually turn"),
            ('OFF', "Off", "Solve with the rig's own joint limits (IK limits and locks) only"),
        ),
        default='AUTO',
    )
    body_map: EnumProperty(
        name="Bone Map",
        description="Which naming the body model reads the rig's bones by",
        items=BODY_MAP_ITEMS,
        default='AUTO',
    )
    use_ground: BoolProperty(
        name="Feet on Floor",
        description="Walking shots: no foot bone goes below the floor and the lowest one touches it, "
        "which pins the body's distance from the camera that the video alone barely shows",
        default=False,
    )
    ground_bones: StringProperty(
        name="Floor Bones",
        description="Comma-separated bones that touch the floor (their heads and tails); "
        "empty: every bone whose name contains foot, toe or ankle",
        default="",
    )
    ground_height: FloatProperty(name="Floor Height", description="World Z of the floor", default=0.0, subtype='DISTANCE')
    track_method: EnumProperty(
        name="Track With",
        items=(('LINES', "Optical Flow", "Follow the drawn lines through the video, point by point (Lucas-Kanade)"),
               ('POSE_MODEL', "Pose Model", "Find the person's joints on every frame with the bundled pose model "
                "(BlazePose), shown where the person is by the lines drawn on a frame: limb lines from joint to joint")),
        default='LINES',
    )
    track_leave_doubted_out: BoolProperty(
        name="Leave Doubted Lines Out",
        description="Write the tracked lines the Feature Tracking panel lists as doubted (confidence "
        "below 0.5) disabled, so the solve leaves them out until you enable or redraw them: the limbs "
        "those lines cover then follow the motion instead of the video",
        default=False,
    )
    active_bone: StringProperty(name="Bone", description="Bone that new feature lines are drawn for")
    draw_joint_lines: BoolProperty(
        name="Lines End at Joints",
        description="New lines are drawn from the bone's head joint to its tail joint, and Draw For moves on "
        "along the chain after each; off: a stretch of the limb, anywhere along the bone",
        default=True,
    )
    active_bone_index: IntProperty(
        name="Active Bone Index", description="Row of the bone list; choosing a row chooses the bone to draw for",
        default=-1, update=_choose_listed_bone,
    )
    views: CollectionProperty(type=VAS_PG_view, description="The further views (the first is Clip and Camera)")
    shown_view: IntProperty(
        name="Shown View", description="The view (0 the first) whose clip the Clip Editor shows when two views share "
        "a clip, and that the 3D View's bone and line lists count", default=0, min=0,
    )
    features: CollectionProperty(type=VAS_PG_feature)
    active_feature_index: IntProperty(name="Active Feature", default=-1)
    depth_hints: CollectionProperty(type=VAS_PG_depth_hint)
    depth_decisions: StringProperty(name="Depth Decisions", description="The depth decisions of the last solve, as "
                                    "JSON (``hint_store.decisions``)", default="[]")
    foot_ends: StringProperty(name="Foot Ends", description="The solved feet's bone ends on each solved frame and the leg "
                              "bones whose doubt their slide weighs, as JSON (``feature_store.stance_slides``)", default="{}")


def direction_property(what):
    """The Next / Previous choice of an operator that steps to the nearest frame with ``what``."""
    return EnumProperty(
        name="Direction",
        items=(('NEXT', "Next", f"The next frame with {what}"), ('PREVIOUS', "Previous", "The previous frame with one")),
        default='NEXT',
    )


def nearest_frame(frames, frame, direction):
    """Of ``frames``, the nearest after (``'NEXT'``) or before (``'PREVIOUS'``) ``frame``, or None."""
    later = [f for f in frames if (f > frame if direction == 'NEXT' else f < frame)]
    return (min(later) if direction == 'NEXT' else max(later)) if later else None


def active_armature(context):
    """The armature object the operators and panels work on: the active object, when it is an armature."""
    obj = context.active_object
    return obj if obj is not None and obj.type == 'ARMATURE' else None


class ArmatureOperator:
    """An operator on the active armature: greyed out without one, saying ``no_armature``."""

    no_armature = "Select the armature (make it the active object)"

    @classmethod
    def poll(cls, context):
        if active_armature(context) is None:
            cls.poll_message_set(cls.no_armature)
            return False
        return True


ActorView = collections.namedtuple("ActorView", "index clip camera frame_offset")


def view_clock(armature, view):
    """(rate, offset) of ``view`` (an ActorView): its frame j shows the scene's frame rate * j + offset.
    rate: the first view's frame rate over this view's (1 when either clip has none); offset: its
    Frame Offset plus its Sub-frame Shift (0 for the first view)."""
    if view.index == 0:
        return 1.0, 0.0
    settings = armature.vas
    first, own = settings.clip, view.clip
    rate = first.fps / own.fps if first is not None and own is not None and first.fps > 0 and own.fps > 0 else 1.0
    return float(rate), float(view.frame_offset + settings.views[view.index - 1].sub_frame)


def nearest_scene_frame(clock, frame):
    """The scene frame (an int) nearest the one a view's ``frame`` shows, by its ``view_clock``."""
    rate, offset = clock
    return int(round(rate * frame + offset))


def actor_views(armature):
    """The armature's views: [ActorView(index, clip, camera, frame_offset)], the first its Clip and
    Camera (offset 0), then its further views in order (a feature's ``view`` is the index)."""
    settings = armature.vas
    return [ActorView(0, settings.clip, settings.camera, 0)] + [
        ActorView(i + 1, v.clip, v.camera, v.frame_offset) for i, v in enumerate(settings.views)]


def view_shown(armature, clip=None, in_clip_editor=False):
    """The ActorView drawing, tracking, the overlay and the lists work on. In the Clip Editor
    (``in_clip_editor``, showing ``clip``): the armature's Shown View when its clip is that one, else
    the first view with that clip, None when the clip is none of the armature's views; elsewhere its
    Shown View (the first when that is gone)."""
    views = actor_views(armature)
    shown = armature.vas.shown_view
    chosen = views[shown] if shown < len(views) else views[0]
    if not in_clip_editor:
        return chosen
    if clip is None:
        return None
    if chosen.clip == clip:
        return chosen
    return next((v for v in views if v.clip == clip), None)


def context_view(context, armature):
    """``view_shown`` for the editor of ``context`` (the Clip Editor's clip there)."""
    space = getattr(context, "space_data", None)
    in_clip_editor = space is not None and space.type == 'CLIP_EDITOR'
    return view_shown(armature, space.clip if in_clip_editor else None, in_clip_editor)


def view_name(view):
    """The name a view goes by (its camera object's, as the feature file names it), or 'view N'."""
    return view.camera.name if view.camera is not None else f"view {view.index + 1}"


def check_view(armature, view):
    """``view`` (an ActorView) when the solve can use it; UserError naming what is missing and the
    fix: no clip, a clip Blender cannot size (its file gone before it was ever read), no camera, or
    a camera slot holding an object that is not a camera (a script can put one there)."""
    where = f"View {view.index + 1} ('{view_name(view)}') of armature '{armature.name}'"
    if view.clip is None:
        raise UserError(f"{where} has no clip: load its video again (Load Video with its camera) or choose its clip in the "
                        "Video panel")
    if min(view.clip.size) < 1:
        raise UserError(f"{where} has clip '{view.clip.name}', whose file '{view.clip.filepath}' Blender cannot read: put the "
                        "file back or load the video again")
    camera = view.camera
    if camera is None:
        raise UserError(f"{where} has no camera: choose the camera that filmed its video in the Video panel")
    if camera.type != 'CAMERA' or camera.data is None:
        raise UserError(f"{where} is filmed by '{camera.name}', a{'n' if camera.type[0] in 'AEIOU' else ''} "
                        f"{camera.type.lower()} object, not a camera: choose the camera object that filmed the video in "
                        "the Video panel")
    return view


def actor_clip(armature):
    """The armature's clip; UserError when it has none."""
    clip = armature.vas.clip
    if clip is None:
        raise UserError(f"Armature '{armature.name}' has no clip: load the video or choose its clip in the Video panel")
    return clip


classes = (VAS_PG_feature, VAS_PG_depth_hint, VAS_PG_view, VAS_PG_actor)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Object.vas = PointerProperty(type=VAS_PG_actor)


def unregister():
    del bpy.types.Object.vas
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
