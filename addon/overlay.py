"""The Clip Editor overlay: feature lines coloured per bone with their names (and each line's
residual once its frame is solved), and after a solve the projected model bones, each coloured by
its doubt (``solver.doubt``).

Coordinates: the Clip Editor's main region keeps a View2D whose view space is the frame in pixels
times the clip's display aspect, origin bottom left (``movieclip_main_area_set_view2d``), so
``region.view2d.view_to_region`` takes view coordinates to the screen. Annotation strokes drawn in
the editor are stored in that same view space. The mapping and hit-testing functions below are
plain arithmetic and tested; only ``_draw`` touches ``gpu``, which raises ``SystemError`` in
background mode, so shaders are made inside the callback and never at import or register time.
"""
import collections
import colorsys
import zlib

import numpy as np

from . import body, coords, feature_store, hint_store, rig
from .errors import UserError

# Residuals below GOOD draw green, above BAD red, yellow between (pixels).
GOOD_RESIDUAL_PX, BAD_RESIDUAL_PX = 2.0, 6.0
HIT_RADIUS_PX = 8.0


def view_size(clip):
    """(width, height) of the clip's frame in Clip Editor view units."""
    return clip.size[0] * clip.display_aspect[0], clip.size[1] * clip.display_aspect[1]


def normalised_to_view(uv, size):
    """(..., 2) normalised clip coordinates -> (..., 2) Clip Editor view coordinates."""
    return np.asarray(uv, dtype=float) * np.asarray(size, dtype=float)


def view_to_normalised(xy, size):
    """Inverse of ``normalised_to_view``."""
    return np.asarray(xy, dtype=float) / np.asarray(size, dtype=float)


def bone_colour(name):
    """A stable, saturated colour per bone name (RGBA), so a bone keeps its colour between sessions."""
    hue = (zlib.crc32(name.encode()) % 360) / 360.0
    return (*colorsys.hsv_to_rgb(hue, 0.75, 1.0), 1.0)


def residual_colour(residual_px):
    """Green -> yellow -> red as the residual grows from GOOD to BAD pixels (RGBA)."""
    t = float(np.clip((residual_px - GOOD_RESIDUAL_PX) / (BAD_RESIDUAL_PX - GOOD_RESIDUAL_PX), 0.0, 1.0))
    return (min(1.0, 2.0 * t), min(1.0, 2.0 * (1.0 - t)), 0.1, 1.0)


def segment_distances(point, starts, ends):
    """Distances (K,) from ``point`` (2,) to the segments starts[k]-ends[k] (K, 2)."""
    starts, ends = np.asarray(starts, dtype=float), np.asarray(ends, dtype=float)
    d = ends - starts
    length2 = np.maximum(np.sum(d * d, axis=-1), 1e-12)
    t = np.clip(np.sum((np.asarray(point) - starts) * d, axis=-1) / length2, 0.0, 1.0)
    return np.linalg.norm(starts + t[:, None] * d - point, axis=-1)


def nearest_endpoint(point, starts, ends, radius=HIT_RADIUS_PX):
    """(feature k, end 0 or 1) of the endpoint nearest ``point`` within ``radius``, or None."""
    if len(starts) == 0:
        return None
    ends_px = np.stack([starts, ends], axis=1)
    dist = np.linalg.norm(ends_px - np.asarray(point, dtype=float), axis=-1)
    k, end = np.unravel_index(int(np.argmin(dist)), dist.shape)
    return (int(k), int(end)) if dist[k, end] <= radius else None


def in_region(point, size) -> bool:
    """``point`` (region pixels) lies in a region of ``size`` (width, height)."""
    return bool(0 <= point[0] < size[0] and 0 <= point[1] < size[1])


def nearest_segment(point, starts, ends, radius=HIT_RADIUS_PX):
    """Index of the segment nearest ``point`` within ``radius``, or None."""
    if len(starts) == 0:
        return None
    dist = segment_distances(point, starts, ends)
    k = int(np.argmin(dist))
    return k if dist[k] <= radius else None


FeatureLabel = collections.namedtuple("FeatureLabel", "index image is_point colour text")

# The joint the draw tool's Click Joints clicked last (normalised), which the next click ends a line at.
_pending_joint = []


def show_pending_joint(uv):
    """Mark the joint the next line starts from (normalised (x, y)), or none (None)."""
    _pending_joint[:] = [] if uv is None else [tuple(uv)]


def pending_joint():
    """The joint ``show_pending_joint`` marks, or None."""
    return _pending_joint[0] if _pending_joint else None


def feature_labels(armature, frame, view=0):
    """What the overlay draws of each feature on ``frame`` in ``view`` (an index of
    ``properties.actor_views``): its (2, 2) normalised ends, whether it is a point, its bone's
    colour, and its label: the bone, and the line's residual in the last solve of the frame."""
    indices, image = feature_store.on_frame(armature, frame, view)
    features = feature_store.features_of(armature)
    labels = []
    for i, ends in zip(indices, image):
        item = features[i]
        residual = feature_store.residual(item)
        text = item.bone if residual is None else f"{item.bone} {residual:.1f} px"
        labels.append(FeatureLabel(i, ends, feature_store.KINDS[item.kind] == "point", bone_colour(item.bone), text))
    return labels


def model_bones(context, armature, view=None):
    """(heads, tails) of the posed bones in normalised clip coordinates of ``view`` (an
    ``properties.ActorView``; default the first: Clip and Camera), or None without a usable camera."""
    from .properties import actor_views

    view = actor_views(armature)[0] if view is None else view
    if view.camera is None or view.camera.type != 'CAMERA' or view.clip is None or min(view.clip.size) < 1:
        return None
    try:
        camera = coords.solver_camera(view.camera.data, context.scene.render, tuple(view.clip.size))
        pose, scale = coords.camera_from_armature(view.camera, armature)
    except UserError:  # a camera the solver cannot use has nothing to overlay; solving says why
        return None
    bones = armature.pose.bones
    heads = np.array([tuple(b.head) for b in bones]).reshape(-1, 3)
    tails = np.array([tuple(b.tail) for b in bones]).reshape(-1, 3)
    size = view.clip.size
    return (
        coords.pixels_to_normalised(coords.project(camera, pose, scale, heads), size),
        coords.pixels_to_normalised(coords.project(camera, pose, scale, tails), size),
    )


# A solved bone with no line on the frames around it: nothing says how well it sits.
UNSEEN_COLOUR = (0.6, 0.6, 0.6, 1.0)


def bone_colours(armature, frame):
    """[RGBA] per pose bone (``model_bones``' order): its doubt on ``frame`` (``feature_store.bone_doubts``)
    from green to red, grey for a bone without lines around it."""
    names, doubts = feature_store.bone_doubts(armature, [frame])
    doubt = dict(zip(names, doubts[0]))
    return [residual_colour(doubt[b.name]) if b.name in doubt else UNSEEN_COLOUR for b in armature.pose.bones]


HintMarker = collections.namedtuple("HintMarker", "image text")


def hint_markers(context, armature, view=None):
    """What the overlay draws of each depth hint on the current frame: its bone's tail in the
    posed armature (normalised clip coordinates of ``view``, default the first) and "N" (tail
    nearer) or "F" (farther)."""
    hints = hint_store.hints_on(armature, [context.scene.frame_current])
    solved = model_bones(context, armature, view) if hints else None
    if solved is None:
        return []
    index = {b.name: i for i, b in enumerate(armature.pose.bones)}
    return [HintMarker(solved[1][index[h.bone]], "N" if h.tail_nearer else "F") for h in hints]


def ghost_limb(context, armature, bone):
    """(heads, tails) (K, 3) armature-space joints of ``bone`` and the bones below it with
    ``bone`` put on its other depth branch (the image of every joint kept), from the armature's
    current pose: the alternative the Depth Review shows. None without a usable camera."""
    from ..solver.flips import mirror_poses

    settings = armature.vas
    if settings.camera is None:
        return None
    try:
        camera_from_armature, scale = coords.camera_from_armature(settings.camera, armature)
    except UserError:
        return None
    rig_skeleton = rig.skeleton(armature, scale)
    model = body.rig_body(armature, rig_skeleton).model
    skel = rig_skeleton if model is None else model.skeleton
    pose = rig.current_pose(armature, rig_skeleton, scale)
    pose = pose if model is None else model.from_rig(pose)
    b = skel.bone_index(bone)
    flips = np.zeros((1, len(skel)), dtype=bool)
    flips[0, b] = True
    mirrored = mirror_poses(skel, pose, camera_from_armature, flips, hinges=True)[0]
    heads, tails = skel.joints(mirrored)
    below = [i for i in range(len(skel)) if _descends(skel.parents, i, b)]
    return heads[0, below] / scale, tails[0, below] / scale


def _descends(parents, i, ancestor):
    while i >= 0:
        if i == ancestor:
            return True
        i = parents[i]
    return False


def _draw():
    import blf
    import bpy
    import gpu
    from gpu_extras.batch import batch_for_shader

    from .keying import RESIDUAL_PROPERTY
    from .properties import active_armature, context_view

    context = bpy.context
    space, region = context.space_data, context.region
    armature = active_armature(context)
    view = None if armature is None or space.clip is None else context_view(context, armature)
    if view is None:  # the clip is none of the armature's views: nothing of it to draw
        return
    size = view_size(space.clip)
    frame = context.scene.frame_current
    to_region = np.vectorize(lambda x, y: region.view2d.view_to_region(x, y, clip=False), otypes=[float, float])

    def region_points(uv):
        x, y = to_region(*normalised_to_view(uv, size).reshape(-1, 2).T)
        return np.column_stack([x, y])

    shader = gpu.shader.from_builtin('POLYLINE_UNIFORM_COLOR')
    shader.uniform_float("viewportSize", (region.width, region.height))
    gpu.state.blend_set('ALPHA')

    def lines(points, colour, width):
        shader.uniform_float("lineWidth", width)
        shader.uniform_float("color", colour)
        batch_for_shader(shader, 'LINES', {"pos": [tuple(p) for p in points]}).draw(shader)

    solved = model_bones(context, armature, view) if RESIDUAL_PROPERTY in armature else None
    if solved is not None:
        heads, tails = solved
        for head, tail, colour in zip(heads, tails, bone_colours(armature, frame)):
            lines(region_points(np.stack([head, tail])), colour[:3] + (0.8,), 3.0)

    for label in feature_labels(armature, frame, view.index):
        ends = region_points(label.image)
        if label.is_point:
            ends = ends[0] + np.array([[-5, -5], [5, 5], [-5, 5], [5, -5]])
        lines(ends, label.colour, 2.0)
        blf.color(0, *label.colour)
        blf.position(0, ends[0, 0] + 6, ends[0, 1] + 6, 0)
        blf.size(0, 12)
        blf.draw(0, label.text)
    for marker in hint_markers(context, armature, view):
        centre = region_points(np.array(marker.image))[0]
        lines(centre + np.array([[-6, -6], [6, 6], [-6, 6], [6, -6]]), (1.0, 1.0, 1.0, 1.0), 2.0)
        blf.color(0, 1.0, 1.0, 1.0, 1.0)
        blf.position(0, centre[0] + 8, centre[1] - 4, 0)
        blf.size(0, 14)
        blf.draw(0, marker.text)
    joint = pending_joint()
    if joint is not None:
        centre = region_points(np.array(joint))[0]
        lines(centre + np.array([[-7, 0], [7, 0], [0, -7], [0, 7]]), (1.0, 1.0, 1.0, 1.0), 2.0)
    gpu.state.blend_set('NONE')


_handle = None


def register():
    import bpy

    global _handle
    _handle = bpy.types.SpaceClipEditor.draw_handler_add(_draw, (), 'WINDOW', 'POST_PIXEL')


def unregister():
    import bpy

    global _handle
    if _handle is not None:
        bpy.types.SpaceClipEditor.draw_handler_remove(_handle, 'WINDOW')
        _handle = None
