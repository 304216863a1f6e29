"""Benchmark: the line tracker on real footage, against the walker's joint labels (issue 21 item 2).

Lines are given as a user would draw them on every 30th labelled frame (each bone from its two
labelled joints: thigh hip->knee, shin knee->ankle, foot ankle->toe, upper arm shoulder->elbow,
forearm elbow->wrist, where both joints are visible), the tracker runs through the frames between
(``addon.tracker.LineTracker``, joints shared as the add-on shares them), and on the labelled
frames without a given line each bone is scored:

- carried: the share of the bone-frames whose joints are both visible on which the tracker placed
  the line and did not doubt it (confidence >= ``DOUBTED``, the add-on's doubted threshold);
- endpoint error median / p95 over the carried lines' endpoints, in pixels of the full 1768x994
  frame (the shipped clip's errors are doubled);
- hidden: the share of the bone-frames with a joint labelled occluded on which the tracker left
  the line out or doubted it, rather than placing it.

    .venv/bin/python tests/bench/footage_tracking.py            # the full video in ../shared/data
    .venv/bin/python tests/bench/footage_tracking.py --clip     # the shipped half-size clip

The peer, printed after the table: the given lines interpolated linearly in time between the
keys before and after (``interpolated``), scored the same way: what the video must add.
"""
import argparse
import dataclasses
import os
import sys
import time

import numpy as np

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, TESTS)
import footage_labels as fl  # noqa: E402

from video_animation_studio.addon import tracker  # noqa: E402

# The bones a user draws on her, from their labelled joints; the far thigh and upper arm have
# no labelled hip or shoulder (always behind her torso), so no line can be drawn for them.
BONES = {
    "thigh.L": ("hip.L", "knee.L"), "shin.L": ("knee.L", "ankle.L"), "foot.L": ("ankle.L", "toe.L"),
    "shin.R": ("knee.R", "ankle.R"), "foot.R": ("ankle.R", "toe.R"),
    "upper_arm.L": ("shoulder.L", "elbow.L"), "forearm.L": ("elbow.L", "wrist.L"),
    "forearm.R": ("elbow.R", "wrist.R"),
}
# feature_store.LOW_CONFIDENCE: below it the add-on lists a tracked line as doubted.
DOUBTED = 0.5
KEY_EVERY = 30
TARGETS = {"carried": 0.95, "median_px": 2.0, "p95_px": 6.0, "hidden": 0.90}


@dataclasses.dataclass
class Footage:
    """A video of her walk and the labels in its pixels; ``to_full`` scales its pixels to the full frame."""

    path: str
    labels: fl.Labels
    to_full: float
    frame_start: int = 1  # scene frame of the file's first frame


def shared_footage():
    """The full video in ../shared/data, or None when it is absent."""
    if not os.path.exists(fl.SHARED_VIDEO):
        return None
    return Footage(fl.SHARED_VIDEO, fl.load(), 1.0)


def clip_footage():
    """The shipped half-size clip (its labels scaled and renumbered)."""
    return Footage(fl.CLIP_PATH, fl.trimmed(fl.load()), 1.0 / fl.TRIM["scale"])


def bone_line(joints, bone):
    """(2, 2) line of ``bone`` from a frame's labels, or None unless both joints are placed."""
    head, tail = (joints[name] for name in BONES[bone])
    return None if head is None or tail is None else np.array([head, tail], float)


def joint_groups(bones):
    """Endpoints that are one joint, as ``ops_track.joint_groups`` finds them on the sample walker."""
    names = list(bones)
    groups = []
    for parent, child in (("thigh", "shin"), ("shin", "foot"), ("upper_arm", "forearm")):
        for side in ("L", "R"):
            a, b = f"{parent}.{side}", f"{child}.{side}"
            if a in names and b in names:
                groups.append([(names.index(a), 1), (names.index(b), 0)])
    return groups


def given_lines(labels, first, last, every=KEY_EVERY, bones=tuple(BONES)):
    """(F, L, 2, 2) lines given on every ``every``-th frame of ``first..last`` (0-based file frames,
    labelled ones), NaN elsewhere, and the list of key frames."""
    keys = [f for f in sorted(labels.frames) if first <= f <= last and (f - first) % every == 0]
    drawn = np.full((last - first + 1, len(bones), 2, 2), np.nan)
    for f in keys:
        for number, bone in enumerate(bones):
            line = bone_line(labels.frames[f], bone)
            if line is not None:
                drawn[f - first, number] = line
    return drawn, keys


def track(footage, first, last, every=KEY_EVERY, bones=tuple(BONES), settings=tracker.TrackSettings()):
    """Run the tracker over file frames ``first..last`` from lines every ``every`` labelled frames.
    Returns (TrackResult, key frames)."""
    drawn, keys = given_lines(footage.labels, first, last, every, bones)
    source = tracker.FrameSource(footage.path, frame_start=footage.frame_start)
    try:
        scene = footage.frame_start
        result = tracker.LineTracker(source, first + scene, last + scene, drawn, joints=joint_groups(bones), settings=settings).run()
    finally:
        source.close()
    return result, keys


def interpolated(footage, first, last, every=KEY_EVERY, bones=tuple(BONES)):
    """The peer: each line straight between its given lines on the keys before and after
    (endpoints interpolated linearly in time), confidence 1; between keys NaN where either lacks it."""
    drawn, keys = given_lines(footage.labels, first, last, every, bones)
    ends = np.full(drawn.shape, np.nan)
    for a, b in zip(keys, keys[1:]):
        for i in range(a - first, b - first + 1):
            t = (i - (a - first)) / (b - a)
            ends[i] = (1.0 - t) * drawn[a - first] + t * drawn[b - first]
    given = np.isfinite(drawn).all(axis=(2, 3))
    ends[given] = drawn[given]  # a line given on one key only is still there on it
    confidence = np.where(np.isfinite(ends).all(axis=(2, 3)), 1.0, 0.0)
    return tracker.TrackResult(np.arange(first, last + 1), ends, confidence, np.isfinite(drawn).all(axis=(2, 3))), keys


# A label's joint -> the pose model's keypoint name (``tracker.pose_model.NAMES``).
KEYPOINT = {"hip": "Hip", "knee": "Knee", "ankle": "Ankle", "toe": "BigToe", "shoulder": "Shoulder", "elbow": "Elbow",
            "wrist": "Wrist"}


def detected(footage, first, last, every=KEY_EVERY, bones=tuple(BONES)):
    """The pose model (``tracker.pose_model``) on file frames ``first..last``, its first crop from
    the given lines' box on every key (as the add-on seeds it from the drawn lines); the given
    lines stay on their keys, and between them each bone runs from its head keypoint to its tail
    keypoint, its confidence the lower visibility. Returns (TrackResult, key frames)."""
    from video_animation_studio.addon.tracker import pose_model

    drawn, keys = given_lines(footage.labels, first, last, every, bones)
    seeds = {f: pose_model.box_round(drawn[f - first][np.isfinite(drawn[f - first]).all(axis=(1, 2))]) for f in keys}
    source = tracker.FrameSource(footage.path, frame_start=0, color=True)
    try:
        found = pose_model.detect_frames(source.image, range(first, last + 1), seeds)
    finally:
        source.close()
    index = {name: k for k, name in enumerate(pose_model.NAMES)}

    def keypoint(joint):
        name, side = joint.split(".")
        return index[side + KEYPOINT[name]]

    ends = np.full(drawn.shape, np.nan)
    confidence = np.zeros(drawn.shape[:2])
    for f, detection in found.items():
        if detection is None:
            continue
        for number, bone in enumerate(bones):
            head, tail = (keypoint(joint) for joint in BONES[bone])
            ends[f - first, number] = detection.xy[[head, tail]]
            confidence[f - first, number] = min(detection.visibility[head], detection.visibility[tail])
    given = np.isfinite(drawn).all(axis=(2, 3))
    ends[given], confidence[given] = drawn[given], 1.0
    return tracker.TrackResult(np.arange(first, last + 1), ends, confidence, given), keys


def score(footage, result, first, keys, bones=tuple(BONES)):
    """{bone: counts and errors} over the labelled frames in the result that had no given line."""
    table = {}
    frames = [f for f in sorted(footage.labels.frames) if f not in keys and 0 <= f - first < len(result.frames)]
    for number, bone in enumerate(bones):
        row = {"visible": 0, "carried": 0, "placed": 0, "occluded": 0, "hidden": 0, "errors": [], "placed_errors": []}
        for f in frames:
            joints = footage.labels.frames[f]
            states = [footage.labels.state(f, name) for name in BONES[bone]]
            ends = result.endpoints_px[f - first, number]
            found = np.isfinite(ends).all()
            placed = found and result.confidence[f - first, number] >= DOUBTED
            if states == ["visible", "visible"]:
                row["visible"] += 1
                row["placed"] += found
                if found:
                    row["placed_errors"].extend(np.linalg.norm(ends - bone_line(joints, bone), axis=1) * footage.to_full)
                if placed:
                    row["carried"] += 1
                    truth = bone_line(joints, bone)
                    row["errors"].extend(np.linalg.norm(ends - truth, axis=1) * footage.to_full)
            elif "occluded" in states:
                row["occluded"] += 1
                row["hidden"] += not placed
        table[bone] = row
    table["all"] = {key: sum((row[key] for row in table.values()), [] if key.endswith("errors") else 0) for key in row}
    return table


def summary(row):
    """carried share, median and p95 error (px, full frame), hidden share (NaN where undefined)."""
    errors = np.asarray(row["errors"], float)
    placed = np.asarray(row["placed_errors"], float)
    return {
        "placed_median_px": float(np.median(placed)) if placed.size else np.nan,
        "placed_p95_px": float(np.percentile(placed, 95)) if placed.size else np.nan,
        "carried": row["carried"] / row["visible"] if row["visible"] else np.nan,
        "median_px": float(np.median(errors)) if errors.size else np.nan,
        "p95_px": float(np.percentile(errors, 95)) if errors.size else np.nan,
        "hidden": row["hidden"] / row["occluded"] if row["occluded"] else np.nan,
    }


def format_table(table):
    lines = [f"{'bone':12s} {'carried':>12s} {'median px':>10s} {'p95 px':>8s} {'hidden':>10s} {'placed':>7s} {'its median':>11s} {'p95':>6s}"]
    for bone, row in table.items():
        s = summary(row)
        hidden = f"{row['hidden']}/{row['occluded']}" if row["occluded"] else "-"
        lines.append(f"{bone:12s} {row['carried']:>4d}/{row['visible']:<3d}{100 * s['carried']:4.0f}% {s['median_px']:10.1f} {s['p95_px']:8.1f} {hidden:>10s} {row['placed']:7d} {s['placed_median_px']:11.1f} {s['placed_p95_px']:6.1f}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip", action="store_true", help="track the shipped half-size clip instead of the full video")
    parser.add_argument("--every", type=int, default=KEY_EVERY, help="labelled frames between given lines (default 30)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a TrackSettings field for this run")
    parser.add_argument("--detector", action="store_true", help="also score the pose model (Track With: Pose Model) beside the tracker")
    args = parser.parse_args(argv)
    fields = {f.name: f.type for f in dataclasses.fields(tracker.TrackSettings)}
    overrides = {}
    for item in args.set:
        name, value = item.split("=", 1)
        overrides[name] = value.lower() in ("1", "true") if fields[name] in (bool, "bool") else type(getattr(tracker.TrackSettings(), name))(value)
    settings = tracker.TrackSettings(**overrides)
    footage = clip_footage() if args.clip else shared_footage()
    if footage is None:
        sys.exit(f"{fl.SHARED_VIDEO} is absent: run with --clip for the shipped clip")
    labelled = sorted(footage.labels.frames)
    first, last = labelled[0], labelled[-1]
    start = time.perf_counter()
    result, keys = track(footage, first, last, args.every, settings=settings)
    seconds = time.perf_counter() - start
    table = score(footage, result, first, keys)
    print(f"{os.path.basename(footage.path)}: file frames {first}-{last}, lines given on {keys}, tracked in {seconds:.1f} s")
    print(format_table(table))
    s = summary(table["all"])
    print("targets: carried >= 95 %, median <= 2 px (or 1.5 x the labels' 4.1 px), p95 <= 6 px (or 1.5 x 7.6 px), hidden >= 90 %")
    print(f"all: carried {100 * s['carried']:.1f} %, median {s['median_px']:.2f} px, p95 {s['p95_px']:.2f} px, hidden {100 * s['hidden']:.0f} %")
    peer, _ = interpolated(footage, first, last, args.every)
    peer_table = score(footage, peer, first, keys)
    p = summary(peer_table["all"])
    print("peer: the given lines interpolated linearly between their keys, no video (all bones):")
    print(format_table({"tracker": table["all"], "peer": peer_table["all"]}))
    print(f"peer: carried {100 * p['carried']:.1f} %, median {p['median_px']:.2f} px, p95 {p['p95_px']:.2f} px, hidden {100 * p['hidden']:.0f} %;"
          f" tracker / peer, placed lines' error: median {s['placed_median_px'] / p['placed_median_px']:.2f}, p95 {s['placed_p95_px'] / p['placed_p95_px']:.2f}")
    if args.detector:
        start = time.perf_counter()
        found, _ = detected(footage, first, last, args.every)
        seconds = time.perf_counter() - start
        detector_table = score(footage, found, first, keys)
        d = summary(detector_table["all"])
        print(f"the pose model (Track With: Pose Model), seeded from the given lines' box on the keys, {seconds:.1f} s:")
        print(format_table(detector_table))
        print(f"pose model: carried {100 * d['carried']:.1f} %, median {d['median_px']:.2f} px, p95 {d['p95_px']:.2f} px, "
              f"hidden {100 * d['hidden']:.0f} %")
    return table


if __name__ == "__main__":
    main()
