"""The feature interchange file (JSON, versions 1 and 2): parsing, strict validation and writing.

No ``bpy`` here: ``parse`` turns text into the solver's ``Feature`` records in pixels (top-left
origin) and refuses the whole file at the first problem, naming the entry, so an import never
half-happens; ``dump`` writes records back. Each feature may say where it came from
(``"source"``, one of ``SOURCES``) and how sure the tracker was of it (``"confidence"``, 0..1):
optional keys of version 1, which ``FeatureFile.origins`` carries beside the features (a file
without them reads as before). Coordinates are written to a thousandth of a pixel: the data model
stores normalised single-precision floats (about 1e-4 px at 1280 px), so rounding there gives
back exactly what was imported. Every number read is held to a plausible range (pixels near the
image, model points near their bone, a focal length for the image's width, a weight up to 1,000),
which single precision, the scene's, holds; a message quotes at most a few values of what it refuses.

Version 2 adds depth hints as entries of the features list: ``{"frame": 12, "bone": "Shin.L",
"kind": "depth", "tail": "nearer"}`` (the bone's tail nearer the camera than its head on that
frame; "farther" the other way), read into ``FeatureFile.hints`` (``solver.depth_hints.DepthHint``).
Each entry is read by the reader of its kind (``_READERS``); a file with no hints and one view
is written as version 1, which reads as before.

Version 2 also has views (several cameras filming one performance): a feature may name the camera
object of its view (``"view": "Camera.001"``; absent: the first view), its pixels then those of
that view's image, and the document may describe each view (``"views": [{"camera": "Camera.001",
"image_size": [W, H], "focal_px": f, "principal_px": [cx, cy], "frame_offset": 0, "sub_frame": 0.0}]``
(``sub_frame`` optional, -1..1), read into ``FeatureFile.views`` as ``ViewInfo``). A feature naming a view the armature lacks is refused
with the name; version 1 files import into the first view.
"""
import json
import math
from dataclasses import dataclass

import numpy as np

from ..solver import FEATURE_KINDS, Camera, Feature
from ..solver.depth_hints import DepthHint
from ..solver.features import too_short
from .errors import UserError

FORMAT = "video_animation_studio.features"
VERSION = 2
# The first version with depth hints (the "depth" kind).
HINTS_VERSION = 2
_DECIMALS = 3
_KEYS = {"frame", "bone", "kind", "image", "model", "endpoints_are_joints", "weight", "enabled", "source", "confidence", "view"}
# The first version with views (the "view" key and the "views" list).
VIEWS_VERSION = 2
_VIEW_KEYS = {"camera", "image_size", "focal_px", "principal_px", "frame_offset", "sub_frame"}
_MAX_FRAME_OFFSET = 100000
_DEPTH_KEYS = {"frame", "bone", "kind", "tail"}
DEPTH_KIND = "depth"
_TAILS = {"nearer": True, "farther": False}
# Where a feature came from: the data model's sources (``properties.FEATURE_SOURCES``) in lower case.
SOURCES = ("drawn", "tracks", "annotation", "imported", "tracked")
_FAR_IMAGES = 10  # image and principal point coordinates this many image sizes off the image are refused
_FAR_MODEL_M = 100.0  # bone-local model coordinates beyond this (metres) are refused: no body part is that far off its bone
_MAX_IMAGE_PX = 65536  # Blender's largest resolution: a larger image_size is a unit or export mistake
# focal_px from this fraction to this multiple of the image width (a 1 mm to 5,000 mm lens on a 36 mm sensor spans 0.03-140).
_FOCAL_RANGE = (0.01, 1000.0)
_MAX_WEIGHT = 1000.0  # a weight beyond this drowns every other line (the panel's soft maximum is 10)
_QUOTED_ITEMS, _QUOTED_CHARS = 4, 120
_FLOAT32_MAX = float(np.finfo(np.float32).max)  # an error message quotes a value's first items, at most this long


@dataclass(frozen=True)
class Origin:
    """Where a feature came from (one of ``SOURCES``, or None: not said) and the tracker's
    confidence in it (0..1, or None: not doubted)."""

    source: str | None = None
    confidence: float | None = None


@dataclass(frozen=True)
class ViewInfo:
    """A view the file describes: its camera object's name, image size (W, H), camera (a ``Camera``
    or None), frame offset (frames added to its frame numbers to bring them onto the first view's)
    and sub-frame shift (a fraction of a frame added to that, -1..1)."""

    camera: str
    image_size: tuple
    lens: Camera | None = None
    frame_offset: int = 0
    sub_frame: float = 0.0


@dataclass(frozen=True)
class FeatureFile:
    """image_size: (W, H) pixels; camera: the file's camera or None; features: ``Feature``s;
    origins: one ``Origin`` per feature, or None when no feature says where it came from; hints:
    the depth hints (``DepthHint``, bones by name); feature_views: per feature the camera name of
    its view (None: the first view), or None when all are in the first view; views: ``ViewInfo``s."""

    image_size: tuple
    camera: Camera | None
    features: tuple
    origins: tuple | None = None
    hints: tuple = ()
    feature_views: tuple | None = None
    views: tuple = ()

    def origin(self, index) -> Origin:
        """The ``Origin`` of feature ``index``."""
        return Origin() if self.origins is None else self.origins[index]

    def view(self, index):
        """The camera name of feature ``index``'s view, None for the first view."""
        return None if self.feature_views is None else self.feature_views[index]

    def image_size_of(self, view):
        """The image size the pixels of a feature in ``view`` (a camera name or None) are in."""
        for info in self.views:
            if info.camera == view:
                return info.image_size
        return self.image_size


class FeatureFileError(UserError):
    """The file is not a valid feature file; nothing was imported."""


def _quoted(value):
    """``value`` as JSON for a message: lists and objects cut to their first few items, the text to
    a line, so a five-million-number array gives a short message."""
    def cut(v, depth=0):
        if isinstance(v, list):
            items = [cut(x, depth + 1) for x in v[:_QUOTED_ITEMS]] if depth < 3 else ["..."]
            return items + ([f"... {len(v)} items"] if len(v) > _QUOTED_ITEMS else [])
        if isinstance(v, dict):
            keys = list(v)[:_QUOTED_ITEMS]
            return {**{str(k): cut(v[k], depth + 1) for k in keys}, **({"...": f"{len(v)} keys"} if len(v) > len(keys) else {})}
        if isinstance(v, str) and len(v) > _QUOTED_CHARS:
            return v[:_QUOTED_CHARS] + "..."
        return v

    text = json.dumps(cut(value))
    return text if len(text) <= _QUOTED_CHARS else text[:_QUOTED_CHARS] + " ..."


def _named(name):
    """A name in quotes for a message, cut to a line."""
    return f"'{name}'" if len(name) <= _QUOTED_CHARS else f"'{name[:_QUOTED_CHARS]}...'"


def _fail(where, problem):
    raise FeatureFileError(f"{where}: {problem}. Nothing was imported; fix the file and import it again")


def _number(where, name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(where, f"'{name}' must be a number, got {_quoted(value)}")
    try:
        number = float(value)
    except OverflowError:  # an integer with hundreds of digits
        number = math.inf
    if not math.isfinite(number):
        _fail(where, f"'{name}' must be a finite number, got {value if isinstance(value, float) else 'an integer too large'}")
    return number


def _near_image(where, name, points, image_size, far=None):
    """Refuse pixel coordinates more than ``far`` (default _FAR_IMAGES) image sizes off the image: a
    unit or export mistake, and numbers the scene (single precision) and the overlay cannot hold."""
    far = _FAR_IMAGES if far is None else far
    for point in points:
        for value, size, axis in zip(point, image_size, "xy"):
            if not -far * size <= value <= (far + 1) * size:
                _fail(where, f"'{name}' {axis} = {value:g} px is far outside the {image_size[0]}x{image_size[1]} image; "
                      "give pixel coordinates of this image_size")


def _vector(where, name, value, size):
    if not isinstance(value, list) or len(value) != size:
        _fail(where, f"'{name}' must be a list of {size} numbers, got {_quoted(value)}")
    return tuple(_number(where, name, v) for v in value)


def _points(where, name, value, count, size):
    """``count`` points of ``size`` numbers: a flat list for one point, a list of lists for several."""
    if count == 1:
        return (_vector(where, name, value, size),)
    if not isinstance(value, list) or len(value) != count:
        _fail(where, f"'{name}' must be a list of {count} points of {size} numbers, got {_quoted(value)}")
    points = tuple(_vector(where, name, v, size) for v in value)
    if too_short(*points):
        _fail(where, f"'{name}' is a zero-length line (both ends at {list(points[0])}); draw it between two different points")
    return points


def _header(data):
    if not isinstance(data, dict):
        _fail("Feature file", "the top level must be a JSON object")
    if data.get("format") != FORMAT:
        _fail("Feature file", f"'format' is {_quoted(data.get('format'))}, expected \"{FORMAT}\"; this is not a feature file")
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        _fail("Feature file", f"'version' must be an integer, got {_quoted(version)}")
    if version > VERSION:
        raise FeatureFileError(
            f"Feature file: version {version} is newer than this add-on reads (version {VERSION}). "
            "Update Video & Animation Studio to import it"
        )
    if version < 1:
        _fail("Feature file", f"'version' {version} does not exist; versions start at 1")
    return _image_size("Feature file", data.get("image_size")), version


def _image_size(where, size):
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= _MAX_IMAGE_PX
                                                              for v in size)):
        _fail(where, f"'image_size' must be two whole numbers of pixels from 1 to {_MAX_IMAGE_PX} [width, height], "
              f"got {_quoted(size)}")
    return tuple(size)


def _camera(data, image_size, where=None):
    """The document's camera (or, with ``where``, a view entry's focal_px and principal_px)."""
    if where is None:
        if "camera" not in data or data["camera"] is None:
            return None
        camera = data["camera"]
        if not isinstance(camera, dict) or "focal_px" not in camera:
            _fail("Feature file camera", "must be an object with 'focal_px' and optionally 'principal_px'")
    else:
        camera = data
    where = where or "Feature file camera"
    focal = _number(where, "focal_px", camera["focal_px"])
    low, high = (f * image_size[0] for f in _FOCAL_RANGE)
    if not low <= focal <= high:
        _fail(where, f"'focal_px' {focal:g} is not a focal length for a {image_size[0]} px wide image "
              f"(from {low:g} to {high:g} px)")
    principal = _vector(where, "principal_px", camera["principal_px"], 2) if "principal_px" in camera else None
    if principal is not None:
        # Within one image size of the image: the camera's shift (Blender's lens shift) stays in range.
        _near_image(where, "principal_px", [principal], image_size, far=1)
    return Camera(focal_px=focal, principal_px=principal, image_size=image_size)


@dataclass(frozen=True)
class _Reading:
    """What every entry is read against: the armature's bone names, the clip's (first, last)
    frames, the image size and the file's version."""

    bones: set
    frames: tuple
    image_size: tuple
    version: int
    # The armature's view names, the first view's first (None: any name is taken), and the file's ViewInfo by camera.
    views: tuple | None = None
    described: dict = None


def _entry_start(index, entry, keys, reading):
    """(where, frame, bone) of an entry, its keys, frame and bone checked (the part every kind shares)."""
    where = f"Feature {index + 1}"
    frame, bone = entry.get("frame"), entry.get("bone")
    if isinstance(frame, int) and not isinstance(frame, bool) and isinstance(bone, str):
        where = f"Feature {index + 1} (frame {frame}, bone {_named(bone)})"
    unknown = sorted(set(entry) - keys)
    if unknown:
        more = f" and {len(unknown) - _QUOTED_ITEMS} more" if len(unknown) > _QUOTED_ITEMS else ""
        _fail(where, f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(_named(k) for k in unknown[:_QUOTED_ITEMS])}{more}")
    if isinstance(frame, bool) or not isinstance(frame, int):
        _fail(where, f"'frame' must be an integer scene frame, got {_quoted(frame)}")
    frames = reading.frames
    if not frames[0] <= frame <= frames[1]:
        _fail(where, f"frame {frame} is outside the clip's frames {frames[0]}-{frames[1]}")
    if not isinstance(bone, str):
        _fail(where, f"'bone' must be a bone name, got {_quoted(bone)}")
    if bone not in reading.bones:
        _fail(where, f"the armature has no bone {_named(bone)}; rename the bone in the file or in the armature")
    return where, frame, bone


def _depth_hint(index, entry, reading):
    """A "depth" entry: a ``DepthHint``."""
    where, frame, bone = _entry_start(index, entry, _DEPTH_KEYS, reading)
    if reading.version < HINTS_VERSION:
        _fail(where, f"depth hints need a version {HINTS_VERSION} file, this one says version {reading.version}")
    tail = entry.get("tail")
    if tail not in _TAILS:
        _fail(where, f"a depth hint's 'tail' must be \"nearer\" or \"farther\", got {_quoted(tail)}")
    return DepthHint(frame, bone, _TAILS[tail])


def _feature(index, entry, reading):
    """A "line" or "point" entry: (``Feature``, ``Origin``)."""
    where, frame, bone = _entry_start(index, entry, _KEYS, reading)
    view = _view_name(where, entry, reading)
    image_size = reading.described[view].image_size if view in (reading.described or {}) else reading.image_size
    kind = entry.get("kind")
    if kind not in FEATURE_KINDS:
        _fail(where, f"'kind' must be \"line\", \"point\" or \"{DEPTH_KIND}\", got {_quoted(kind)}")
    count = 2 if kind == "line" else 1
    if "image" not in entry:
        _fail(where, "'image' is missing: give the feature's pixel coordinates")
    image = _points(where, "image", entry["image"], count, 2)
    _near_image(where, "image", image, image_size)
    model = entry.get("model", "bone")
    if model == "bone":
        if kind == "point":
            _fail(where, "a point needs explicit 'model' coordinates [x, y, z] on the bone, not \"bone\"")
    else:
        model = _points(where, "model", model, count, 3)
        far = [v for point in model for v in point if abs(v) > _FAR_MODEL_M]
        if far:
            _fail(where, f"'model' coordinate {far[0]:g} m is farther than {_FAR_MODEL_M:g} m from its bone; "
                  "give bone-local rest coordinates in metres")
        model = model if count == 2 else model[0]
    flags = {}
    for key, default in (("endpoints_are_joints", False), ("enabled", True)):
        flags[key] = entry.get(key, default)
        if not isinstance(flags[key], bool):
            _fail(where, f"'{key}' must be true or false, got {_quoted(flags[key])}")
    weight = _number(where, "weight", entry.get("weight", 1.0))
    if not 0.0 <= weight <= _MAX_WEIGHT:
        _fail(where, f"'weight' must be from 0 to {_MAX_WEIGHT:g}, got {weight:g}")
    feature = Feature(frame, bone, kind, image if count == 2 else image[0], model, flags["endpoints_are_joints"], weight, flags["enabled"])
    return feature, _origin(where, entry), view


def _view_name(where, entry, reading):
    """The camera name of an entry's view, None for the first view (no "view" key, or the first view's name)."""
    if "view" not in entry:
        return None
    view = entry["view"]
    if reading.version < VIEWS_VERSION:
        _fail(where, f"'view' needs a version {VIEWS_VERSION} file, this one says version {reading.version}")
    if not isinstance(view, str) or not view:
        _fail(where, f"'view' must be the name of a camera object, got {_quoted(view)}")
    if reading.views is not None:
        if view not in reading.views:
            _fail(where, f"the armature has no view filmed by camera {_named(view)} (its views: "
                  f"{', '.join(_named(v) for v in reading.views)}); load that camera's video for the armature first "
                  "(Load Video with that camera)")
        if view == reading.views[0]:
            return None
    return view


def _views(data, image_size, version):
    """The document's "views": {camera name: ViewInfo}."""
    views = data.get("views")
    if views is None:
        return {}
    if version < VIEWS_VERSION:
        _fail("Feature file", f"'views' needs a version {VIEWS_VERSION} file, this one says version {version}")
    if not isinstance(views, list):
        _fail("Feature file", f"'views' must be a list of objects, got {_quoted(views)}")
    read = {}
    for i, entry in enumerate(views):
        where = f"Feature file view {i + 1}"
        if not isinstance(entry, dict):
            _fail(where, f"must be a JSON object, got {_quoted(entry)}")
        unknown = sorted(set(entry) - _VIEW_KEYS)
        if unknown:
            _fail(where, f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(_named(k) for k in unknown[:_QUOTED_ITEMS])}")
        name = entry.get("camera")
        if not isinstance(name, str) or not name:
            _fail(where, f"'camera' must be the name of a camera object, got {_quoted(name)}")
        if name in read:
            _fail(where, f"camera {_named(name)} is described twice")
        size = _image_size(where, entry.get("image_size", list(image_size)))
        lens = _camera(entry, size, where) if "focal_px" in entry else None
        if "principal_px" in entry and lens is None:
            _fail(where, "'principal_px' needs 'focal_px'")
        offset = entry.get("frame_offset", 0)
        if isinstance(offset, bool) or not isinstance(offset, int) or abs(offset) > _MAX_FRAME_OFFSET:
            _fail(where, f"'frame_offset' must be a whole number of frames (up to {_MAX_FRAME_OFFSET} either way), got {_quoted(offset)}")
        sub_frame = _number(where, "sub_frame", entry.get("sub_frame", 0.0))
        if not -1.0 <= sub_frame <= 1.0:
            _fail(where, f"'sub_frame' must be a fraction of a frame between -1 and 1, got {sub_frame:g}")
        read[name] = ViewInfo(name, size, lens, offset, sub_frame)
    return read


def _origin(where, entry):
    source = entry.get("source")
    if source is not None and source not in SOURCES:
        _fail(where, f"'source' must be one of {', '.join(json.dumps(s) for s in SOURCES)}, got {_quoted(source)}")
    confidence = entry.get("confidence")
    if confidence is not None:
        confidence = _number(where, "confidence", confidence)
        if not 0.0 <= confidence <= 1.0:
            _fail(where, f"'confidence' must be between 0 and 1, got {confidence:g}")
    return Origin(source, confidence)


def parse(text, bones, frames, views=None):
    """Parse and validate a feature file.

    text: the file's content; bones: the armature's bone names; frames: (first, last) scene frames
    the features may lie on; views: the armature's view names (camera object names, the first
    view's first), which a feature's "view" must be one of (None: any). Returns a FeatureFile;
    raises FeatureFileError naming the first bad entry.
    """
    try:
        # NaN and Infinity parse to floats so the entry check can name where they are.
        data = json.loads(text, parse_constant=float)
    except json.JSONDecodeError as exc:
        raise FeatureFileError(f"Feature file is not valid JSON ({exc}). Nothing was imported; choose a feature file (.json)") from None
    except RecursionError:
        raise FeatureFileError("Feature file nests its lists or objects too deeply to be a feature file. Nothing was imported; "
                               "choose a feature file (.json)") from None
    image_size, version = _header(data)
    camera = _camera(data, image_size)
    entries = data.get("features")
    if not isinstance(entries, list):
        _fail("Feature file", f"'features' must be a list, got {_quoted(entries)}")
    described = _views(data, image_size, version)
    reading = _Reading(set(bones), tuple(frames), image_size, version, None if views is None else tuple(views), described)
    read = {reader: [] for reader in set(_READERS.values())}
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            _fail(f"Feature {i + 1}", f"must be a JSON object, got {_quoted(entry)}")
        reader = _READERS.get(entry.get("kind"), _feature)  # an unknown kind: the feature reader names it
        read[reader].append(reader(i, entry, reading))
    features = read[_feature]
    origins = tuple(origin for _, origin, _ in features)
    feature_views = tuple(view for _, _, view in features)
    return FeatureFile(image_size, camera, tuple(f for f, _, _ in features), origins if any(o != Origin() for o in origins) else None,
                       tuple(read[_depth_hint]), feature_views if any(v is not None for v in feature_views) else None,
                       tuple(described.values()))


# The reader of each entry kind (the feature reader reads every other kind, and refuses one it does not know).
_READERS = {"line": _feature, "point": _feature, DEPTH_KIND: _depth_hint}


def _rounded(points, decimals):
    """One point ((D,)) as a flat list, several ((K, D)) as a list of lists, as ``parse`` reads them."""
    points = np.asarray(points, dtype=float)
    values = [[round(float(v), decimals) for v in point] for point in points.reshape(-1, points.shape[-1])]
    return values[0] if points.ndim == 1 else values


def dump(feature_file):
    """The JSON text of a FeatureFile; optional fields are written only when they differ from their
    defaults; version 1 unless it has depth hints (written after the features, so a feature's number
    is its place in the list)."""
    several = feature_file.feature_views is not None or bool(feature_file.views)
    version = max(HINTS_VERSION if feature_file.hints else 1, VIEWS_VERSION if several else 1)
    data = {"format": FORMAT, "version": version, "image_size": list(feature_file.image_size)}
    camera = feature_file.camera
    if camera is not None:
        data["camera"] = {"focal_px": round(camera.focal_px, 6), "principal_px": [round(v, 6) for v in camera.principal_px]}
    if feature_file.views:
        data["views"] = []
        for info in feature_file.views:
            entry = {"camera": info.camera, "image_size": list(info.image_size)}
            if info.lens is not None:
                entry["focal_px"] = round(info.lens.focal_px, 6)
                entry["principal_px"] = [round(v, 6) for v in info.lens.principal_px]
            entry["frame_offset"] = int(info.frame_offset)
            if info.sub_frame:
                entry["sub_frame"] = round(float(info.sub_frame), 6)
            data["views"].append(entry)
    entries = []
    for index, f in enumerate(feature_file.features):
        entry = {"frame": f.frame, "bone": f.bone, "kind": f.kind, "image": _rounded(f.image, _DECIMALS)}
        entry["model"] = "bone" if isinstance(f.model, str) else _rounded(f.model, 6)
        if f.kind == "line":
            entry["endpoints_are_joints"] = f.endpoints_are_joints
        if f.weight != 1.0:
            entry["weight"] = round(f.weight, 6)
        if not f.enabled:
            entry["enabled"] = False
        origin = feature_file.origin(index)
        if origin.source is not None:
            entry["source"] = origin.source
        if origin.confidence is not None:
            entry["confidence"] = round(float(origin.confidence), 6)
        if feature_file.view(index) is not None:
            entry["view"] = feature_file.view(index)
        entries.append(entry)
    for hint in feature_file.hints:
        entries.append({"frame": int(hint.frame), "bone": str(hint.bone), "kind": DEPTH_KIND, "tail": "nearer" if hint.tail_nearer else "farther"})
    data["features"] = entries
    return json.dumps(data, indent=1)
