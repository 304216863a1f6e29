"""The armature's feature lines in Blender's data model: the one module that reads and writes them.

A feature lives as a ``VAS_PG_feature`` in ``armature.vas.features`` (normalised clip coordinates,
bottom-left origin; the kind as the enum items 'LINE' / 'POINT'); everywhere else it is the
solver's ``Feature`` (pixels from the top-left corner, the kinds "line" / "point"), which the
feature file's reader produces and its writer takes. Operators, the tracker's glue, the overlay
and the panels go through the functions here, so the data model's layout is known in one place.
A feature's number is its index in the collection: the solve carries it (``FeatureSet.index``)
and writes each line's residual back (``set_residuals``).
"""
import collections
import functools
import json

import numpy as np

from ..solver.doubt import WINDOW, with_stance
from ..solver.doubt import stance_slides as stance_slides_of
from ..solver.doubt import bone_doubts as doubts_of
from ..solver.features import Feature, FeatureSet, too_short
from . import coords
from .errors import UserError

# The data model's enum items of a feature's kind, and the solver's (and the feature file's) kinds.
KINDS = {'LINE': "line", 'POINT': "point"}
ITEMS = {kind: item for item, kind in KINDS.items()}
# An ID property of a tracked line: the tracker's confidence in it (0..1).
CONFIDENCE_KEY = "confidence"
# Tracked lines below this confidence are the doubted ones (listed for redrawing, and left out
# with Leave Doubted Lines Out).
LOW_CONFIDENCE = 0.5

DoubtedLine = collections.namedtuple("DoubtedLine", "frame bone confidence index")
TrackedLine = collections.namedtuple("TrackedLine", "frame bone image confidence enabled")
# What a tracked line takes from the drawn line it follows (``line_template``).
LineTemplate = collections.namedtuple("LineTemplate", "bone use_bone_axis model endpoints_are_joints weight")


def features_of(armature):
    """The armature's feature collection."""
    return armature.vas.features


def writable(armature):
    """The armature's feature collection, to change; UserError when Blender cannot change it here:
    a linked armature (read-only), or a library override (its feature lines live in the library)."""
    if armature.library is not None:
        raise UserError(f"Armature '{armature.name}' is linked from {armature.library.filepath}: nothing can be written to it here. "
                        "Make a library override (Object > Library Override > Make) or work in its own file")
    if armature.override_library is not None:
        source = armature.override_library.reference
        where = source.library.filepath if source is not None and source.library is not None else "its library"
        raise UserError(f"Armature '{armature.name}' is a library override: its feature lines live in {where}. "
                        "Add or import them there, or make it local (Object > Library Override > Make Local)")
    return features_of(armature)


def read(item, image_size) -> Feature:
    """The ``Feature`` (pixels of ``image_size``) of a VAS_PG_feature."""
    kind = KINDS[item.kind]
    count = 2 if kind == "line" else 1
    image = coords.normalised_to_pixels(np.reshape(item.image[: 2 * count], (count, 2)), image_size)
    model = "bone" if item.use_bone_axis else np.reshape(item.model[: 3 * count], (count, 3))
    return Feature(
        frame=item.frame,
        bone=item.bone,
        kind=kind,
        image=image if count == 2 else image[0],
        model=model if count == 2 or isinstance(model, str) else model[0],
        endpoints_are_joints=item.endpoints_are_joints,
        weight=item.weight,
        enabled=item.enabled,
    )


def add(features, feature: Feature, image_size, source, confidence=None, view=0):
    """Append ``feature`` (pixels of ``image_size``) to the collection ``features``, made by
    ``source`` (an item of ``properties.FEATURE_SOURCES``), with the tracker's ``confidence`` when
    given, in ``view`` (its index in ``properties.actor_views``; 0 the first)."""
    item = features.add()
    write(item, feature, image_size, source)
    item.view = view
    if confidence is not None:
        item[CONFIDENCE_KEY] = float(confidence)
    return item


def source_name(item) -> str:
    """Where the feature came from, as the feature file names it ("drawn", "tracked", ...)."""
    return item.source.lower()


def source_item(name) -> str:
    """The data model's source item ('DRAWN') of a feature file's source name ("drawn")."""
    return name.upper()


def view_of(item) -> int:
    """The index of the view (``properties.actor_views``) the feature is drawn in."""
    return item.view


def views_used(armature) -> set:
    """The view indices the armature's features are drawn in."""
    return {item.view for item in features_of(armature)}


def confidence(item):
    """The tracker's confidence in a line (0..1), or None for a line nobody doubted."""
    value = item.get(CONFIDENCE_KEY)
    return None if value is None else float(value)


def write(item, feature: Feature, image_size, source):
    """Fill a VAS_PG_feature from a ``Feature`` in pixels of ``image_size``."""
    image = coords.pixels_to_normalised(np.reshape(feature.image, (-1, 2)), image_size).ravel()
    model = (0.0, 0.0, 0.0) if isinstance(feature.model, str) else np.ravel(feature.model)
    item.frame = feature.frame
    item.bone = feature.bone
    item.kind = ITEMS[feature.kind]
    # A point repeats its coordinate in the unused second half, so both halves always hold valid values.
    item.image = tuple(image) * (2 if feature.kind == "point" else 1)
    item.use_bone_axis = isinstance(feature.model, str)
    item.model = tuple(model) * (2 if len(model) == 3 else 1)
    item.endpoints_are_joints = feature.endpoints_are_joints
    item.weight = feature.weight
    item.enabled = feature.enabled
    item.source = source


def add_line(features, frame, bone, image, source, endpoints_are_joints=False, view=0):
    """Append a feature line on ``frame`` for ``bone`` in ``view``: image (4,) normalised clip coordinates."""
    item = features.add()
    item.frame, item.bone, item.kind, item.image, item.source = frame, bone, ITEMS["line"], tuple(image), source
    item.endpoints_are_joints, item.view = endpoints_are_joints, view
    return item


def line_template(item) -> LineTemplate:
    """The values a tracked line takes from the drawn line ``item`` it follows, read now (an item's
    reference moves when items before it are removed)."""
    return LineTemplate(item.bone, item.use_bone_axis, tuple(item.model), item.endpoints_are_joints, item.weight)


def add_tracked(features, frame, template: LineTemplate, image, confidence, enabled, view=0):
    """Append the tracker's line on ``frame`` in ``view`` following ``template`` (``line_template``):
    image (4,) normalised; its weight is the template's times the confidence."""
    item = add_line(features, frame, template.bone, image, 'TRACKED', view=view)
    item.use_bone_axis, item.model, item.endpoints_are_joints = template.use_bone_axis, tuple(template.model), template.endpoints_are_joints
    item.weight = template.weight * confidence
    item.enabled = enabled
    item[CONFIDENCE_KEY] = confidence
    return item


def take_over(item) -> bool:
    """Make a tracked line the user changed the user's: drawn, at full confidence and at the weight
    of the drawn line it followed, so the tracker takes it as drawn and no Track replaces it.
    False when the line was the user's already."""
    if item.source != 'TRACKED':
        return False
    tracked_confidence = confidence(item)
    # A tracked line's weight is its drawn line's times the confidence (``add_tracked``).
    if tracked_confidence is not None:
        item.weight = item.weight / tracked_confidence if tracked_confidence > 1e-6 else 1.0
        del item[CONFIDENCE_KEY]
    item.source = 'DRAWN'
    return True


def set_end(item, end, uv):
    """Move endpoint ``end`` (0 or 1) of a line to normalised ``uv`` (the draw tool's drag); a
    tracked line becomes the user's (``take_over``), and used."""
    image = list(item.image)
    image[2 * end : 2 * end + 2] = uv
    item.image = image
    if take_over(item):
        item.enabled = True  # moved into place: the user's line, used (Leave Doubted Lines Out may have left it out)


def set_enabled(item, enabled):
    """Use the feature in the solve or leave it out, as the user chose; a tracked line becomes
    the user's (``take_over``), so the next Track keeps the choice."""
    item.enabled = enabled
    take_over(item)


def remove_on(features, frame_bones, views=False):
    """Remove the features on the (frame, bone) pairs ``frame_bones`` (with ``views``: (frame, bone,
    view index) triples, so one view's features are replaced alone); return how many went."""
    frame_bones = set(frame_bones)
    key = (lambda item: (item.frame, item.bone, item.view)) if views else (lambda item: (item.frame, item.bone))
    indices = [i for i, item in enumerate(features) if key(item) in frame_bones]
    remove(features, indices)
    return len(indices)


def has_no_length(item, image_size) -> bool:
    """A line whose two ends coincide in the image (a click without a drag): the solver refuses it."""
    return KINDS[item.kind] == "line" and bool(too_short(*coords.normalised_to_pixels(np.reshape(item.image, (2, 2)), image_size)))


def has_line(features, frame, bone, image, view=0) -> bool:
    """``features`` hold a line on ``frame`` for ``bone`` at normalised ``image`` (4,) in ``view`` already."""
    return any(f.frame == frame and f.bone == bone and f.view == view and np.allclose(tuple(f.image), image, atol=1e-7)
               for f in features)


def remove(features, indices):
    """Remove the features at ``indices`` (any order)."""
    for index in sorted(indices, reverse=True):
        features.remove(index)


def imported_on(features, pairs):
    """Indices of the imported features on the (frame, bone) ``pairs`` (the ones a re-import replaces)."""
    pairs = set(pairs)
    return [i for i, item in enumerate(features) if item.source == 'IMPORTED' and (item.frame, item.bone) in pairs]


def on_frame(armature, frame, view=0):
    """Indices and (K, 2, 2) normalised endpoints of the armature's features on ``frame`` in ``view``
    (points as zero-length lines)."""
    items = [(i, f) for i, f in enumerate(features_of(armature)) if f.frame == frame and f.view == view]
    if not items:
        return [], np.zeros((0, 2, 2))
    image = np.array([tuple(f.image) for _, f in items]).reshape(-1, 2, 2)
    return [i for i, _ in items], image


def counts_on_frame(armature, frame, view=0) -> dict:
    """{bone name: number of features on ``frame`` in ``view``}."""
    return dict(collections.Counter(f.bone for f in features_of(armature) if f.frame == frame and f.view == view))


def count_in_view(armature, view) -> int:
    """How many of the armature's features are drawn in ``view``."""
    features = features_of(armature)
    views = np.empty(len(features), dtype=np.int32)
    features.foreach_get("view", views)  # in bulk: the Video panel counts on every redraw
    return int(np.count_nonzero(views == view))


def remove_view(armature, view):
    """Remove the features of ``view`` and number the later views' one lower (the view itself goes
    from ``vas.views``); return how many features went."""
    features = features_of(armature)
    gone = [i for i, f in enumerate(features) if f.view == view]
    remove(features, gone)
    for item in features:
        if item.view > view:
            item.view -= 1
    return len(gone)


def _solved_items(armature, view=None):
    """[(collection index, item)] of the features the solve uses: enabled, with weight above 0 (in
    ``view`` only, when given)."""
    return [(i, f) for i, f in enumerate(features_of(armature)) if f.enabled and f.weight > 0.0 and (view is None or f.view == view)]


def solved_frames(armature) -> np.ndarray:
    """Sorted frame numbers of the features the solve uses (``solver_features``')."""
    return np.unique(np.array([f.frame for _, f in _solved_items(armature)], dtype=np.int64))


def solver_features(armature, skeleton, image_size, scale=1.0, view=None) -> FeatureSet | None:
    """The enabled features with weight above 0 (of ``view`` alone, when given: an index of
    ``properties.actor_views``) as a FeatureSet in pixels of ``image_size`` (model points in the
    solver's metres: ``scale`` per armature unit), numbered by their collection indices
    (``FeatureSet.index``); None when there are none. UserError naming a feature whose bone the
    armature does not have, or that the solver cannot use."""
    items = _solved_items(armature, view)
    for i, f in items:
        if f.bone not in skeleton.index:
            raise UserError(
                f"Feature {i + 1} on frame {f.frame} is for bone '{f.bone}', which armature '{armature.name}' "
                "does not have: rename the bone back or delete the feature"
            )
    if not items:
        return None
    try:
        return _feature_set(skeleton, items, image_size, scale)
    except ValueError as exc:  # the solver's own check, e.g. a zero-length line drawn by a script
        raise UserError(f"Armature '{armature.name}' has a feature the solver cannot use ({exc}): fix or delete it") from None


def _feature_set(skeleton, items, image_size, scale):
    image = np.array([tuple(f.image) for _, f in items]).reshape(-1, 2, 2)
    model = np.array([tuple(f.model) for _, f in items]).reshape(-1, 2, 3) * scale
    model[np.array([f.use_bone_axis for _, f in items])] = np.nan  # NaN rows: the bone's own head-to-tail axis
    return FeatureSet.from_arrays(
        skeleton,
        frame=np.array([f.frame for _, f in items], dtype=np.int64),
        bone=[f.bone for _, f in items],
        kind=[KINDS[f.kind] for _, f in items],
        image=coords.normalised_to_pixels(image, image_size),
        model=model,
        endpoints_are_joints=np.array([f.endpoints_are_joints for _, f in items]),
        weight=np.array([f.weight for _, f in items]),
        index=np.array([i for i, _ in items], dtype=np.intp),
    )


def set_residuals(armature, results):
    """Store each solved frame's per-feature residuals (``FrameResult.residuals_px`` by
    ``feature_index``, the collection indices) on the features, for the overlay and the report."""
    features = features_of(armature)
    if not results:
        return
    residuals = np.empty(len(features), dtype=np.float32)
    features.foreach_get("residual_px", residuals)  # in bulk: a long solve writes thousands
    for result in results:
        residuals[result.feature_index] = result.residuals_px
    features.foreach_set("residual_px", residuals)


def _scene_frame_of(armature):
    """item -> the scene frame a line lies on: a further view's frame numbers are its own, and its
    clock puts them on the scene's (the solve's, ``properties.view_clock``)."""
    from .properties import actor_views, nearest_scene_frame, view_clock

    clocks = [view_clock(armature, v) for v in actor_views(armature)]
    return lambda f: nearest_scene_frame(clocks[f.view] if f.view < len(clocks) else (1.0, 0.0), f.frame)


def clear_residuals(armature, first, last) -> int:
    """Forget the residuals a solve left on the lines of scene frames first..last (every view's, each
    on the scene frame its view's clock puts it on): they read as not solved again. Returns how many."""
    scene_frame = _scene_frame_of(armature)
    cleared = 0
    for f in features_of(armature):
        if f.residual_px >= 0.0 and first <= scene_frame(f) <= last:
            f.residual_px = -1.0
            cleared += 1
    return cleared


def residual(item):
    """The residual (px) of the last solve of the feature's frame, or None."""
    return None if item.residual_px < 0.0 else item.residual_px


def bone_doubts(armature, frames):
    """(bone names, (len(frames), B) pixels): each bone's doubt on the scene's ``frames``
    (``solver.doubt``) from the residuals the solves left on the lines the solve uses (every view's,
    each on the scene frame its view's clock puts it on, ``properties.view_clock``), over the frames that have them,
    the legs' weighed by the stiller foot's slide there (``stance_slides``)."""
    frames = np.asarray(frames, dtype=np.int64)
    low, high = (int(frames.min()) - WINDOW, int(frames.max()) + WINDOW) if len(frames) else (0, -1)
    scene_frame = _scene_frame_of(armature)
    items, numbers = [], []
    for _, f in _solved_items(armature):
        frame = scene_frame(f)
        if low <= frame <= high and f.residual_px >= 0.0:
            items.append(f)
            numbers.append(frame)
    names = sorted({f.bone for f in items})
    column = {name: b for b, name in enumerate(names)}
    numbers = np.array(numbers, dtype=np.int64)
    # Frames the window may reach: those with residuals, and the ones asked for.
    reached = np.union1d(numbers, frames)
    doubts = doubts_of(reached, numbers, [column[f.bone] for f in items], [f.residual_px for f in items], len(names))
    slides, legs = stance_slides(armature)
    legs = [column[name] for name in legs if name in column]
    return names, with_stance(doubts[np.searchsorted(reached, frames)], [slides.get(int(k), 0.0) for k in frames], legs)


def stance_slides(armature):
    """({frame: mm a frame}, leg bone names): the stiller foot's slide on each frame a solve stored
    feet on (``solver.doubt.stance_slides`` over all of them, so a re-solve's neighbours count) and
    the bones whose doubt it weighs. A stored value that is not the solve's (edited by hand) counts
    as none."""
    slides, legs = _slides_of(armature.vas.foot_ends or "{}")
    return dict(slides), list(legs)


# What a stored value that is not the solve's (edited by hand) raises when read.
_NOT_STORED = (ValueError, TypeError, AttributeError, KeyError, IndexError)


def _stored_feet(stored):
    """({frame: per foot [[x, y, z], ...]}, leg bone names) of a ``vas.foot_ends`` value."""
    data = json.loads(stored)
    return {int(k): v for k, v in data.get("frames", {}).items()}, [str(name) for name in data.get("legs", [])]


@functools.lru_cache(maxsize=4)
def _slides_of(stored):
    try:
        by_frame, legs = _stored_feet(stored)
        frames = sorted(by_frame)
        feet = len(by_frame[frames[0]]) if frames else 0
        slides = stance_slides_of(frames, [np.array([by_frame[k][i] for k in frames], dtype=float) for i in range(feet)])
    except _NOT_STORED:
        return {}, []
    return dict(zip(frames, (float(v) for v in slides))), legs


def stored_feet_frames(armature) -> list:
    """The frames a solve stored feet on (``vas.foot_ends``); none when the value is not the solve's."""
    try:
        return sorted(_stored_feet(armature.vas.foot_ends or "{}")[0])
    except _NOT_STORED:
        return []


def store_foot_ends(armature, frames, ends, legs):
    """Keep a solve's feet on ``frames`` in place of those stored there, the other frames' kept;
    ends: per foot (F, K, 3) metres in still axes (``solver.doubt.foot_ends``), None: a solve
    without a body model, whose frames then hold none; legs: the leg bone names (kept when None)."""
    try:
        stored, kept_legs = _stored_feet(armature.vas.foot_ends or "{}")
    except _NOT_STORED:
        stored, kept_legs = {}, []
    for i, k in enumerate(frames):
        if ends is None:
            stored.pop(int(k), None)
        else:
            stored[int(k)] = [np.round(e[i], 5).tolist() for e in ends]
    armature.vas.foot_ends = json.dumps({"legs": kept_legs if legs is None else list(legs),
                                         "frames": {str(k): v for k, v in sorted(stored.items())}})


def doubted_lines(armature, threshold=LOW_CONFIDENCE, view=None):
    """Tracked lines whose confidence is below ``threshold`` (in ``view`` only, when given), sorted
    by frame: [DoubtedLine(frame, bone, confidence, index into the features)]."""
    marks = [
        DoubtedLine(item.frame, item.bone, float(item.get(CONFIDENCE_KEY, 1.0)), index)
        for index, item in enumerate(features_of(armature))
        if item.source == 'TRACKED' and item.get(CONFIDENCE_KEY, 1.0) < threshold and (view is None or item.view == view)
    ]
    return sorted(marks, key=lambda mark: (mark.frame, mark.bone))


def tracked_lines(armature, view=None) -> list:
    """The tracker's lines (in ``view`` only, when given): [TrackedLine(frame, bone, (2, 2) normalised
    image, confidence, enabled)]."""
    return [TrackedLine(item.frame, item.bone, np.reshape(tuple(item.image), (2, 2)), float(item.get(CONFIDENCE_KEY, 1.0)), item.enabled)
            for item in features_of(armature) if item.source == 'TRACKED' and (view is None or item.view == view)]


def tracked_on(features, first, last, view=0):
    """Indices of the tracker's lines on frames first..last in ``view`` (the ones a new track replaces)."""
    return [i for i, item in enumerate(features) if item.source == 'TRACKED' and first <= item.frame <= last and item.view == view]


def _line_key(item):
    model = () if item.use_bone_axis else tuple(round(v, 6) for v in item.model)
    return item.bone, model, item.endpoints_are_joints


def left_out_by_user(features, first, last, view=0) -> set:
    """{(frame, line key)} of the lines the user left out (disabled) on frames first..last in
    ``view``: a track writes no line there (``drawn_lines``' track keys, without their number)."""
    return {(item.frame,) + _line_key(item) for item in features
            if item.source != 'TRACKED' and not item.enabled and first <= item.frame <= last and item.view == view}


def drawn_lines(features, first, last, view=0):
    """Group the user's lines on frames first..last in ``view`` into tracks.

    Returns (tracks, drawn): tracks is a list of (key, template feature index) and drawn maps
    (frame, track number) -> feature index.
    """
    tracks, numbers, drawn = [], {}, {}
    seen_on_frame = collections.Counter()
    for index, item in enumerate(features):
        if (KINDS[item.kind] != "line" or item.source == 'TRACKED' or not item.enabled or not first <= item.frame <= last
                or item.view != view):
            continue
        key = _line_key(item)
        ordinal = seen_on_frame[item.frame, key]
        seen_on_frame[item.frame, key] += 1
        track_key = key + (ordinal,)
        if track_key not in numbers:
            numbers[track_key] = len(tracks)
            tracks.append((track_key, index))
        drawn[item.frame, numbers[track_key]] = index
    return tracks, drawn


def image_px(item, image_size) -> np.ndarray:
    """(2, 2) the line's endpoints in pixels of ``image_size``."""
    return coords.normalised_to_pixels(np.reshape(item.image, (2, 2)), image_size)
