"""Place joint labels on video frames by eye: extract a frame, crop and zoom it with a pixel grid,
draw the candidate points as small crosshairs, look, move them, look again.

    python tools/label_footage.py show VIDEO LABELS FRAME --box X0,Y0,X1,Y1 [--zoom Z] [--out PNG]
        A zoomed crop of one frame (0-based index in the file) with a grid in full-frame pixels
        (lines every 50 px, numbered, ticks every 10 px on the edges) and a crosshair on each joint LABELS has on
        that frame (a gap at its centre keeps the joint itself visible).
    python tools/label_footage.py set LABELS FRAME JOINT=X,Y|JOINT=occluded|JOINT=outside|JOINT=- [...]
        Writes joints into LABELS (created with the header of tests/data/sports2d_labels.json's
        format when missing); ``-`` removes a joint.
    python tools/label_footage.py sheet VIDEO LABELS OUT_PNG
        Every labelled frame cropped around her, with the joints joined into bones: a check for
        swapped sides and stray points.
    python tools/label_footage.py compare FIRST SECOND
        Per-joint differences (px) between two labellings on the frames both have.
    python tools/label_footage.py trim VIDEO OUT_DIR
        Writes the shipped clip (the trim and scale of tests/footage_labels.py) to OUT_DIR.

Coordinates are full-frame pixels, x right, y down, origin at the top-left corner of the frame
(the centre of the top-left pixel is (0.5, 0.5)), as the solver's image coordinates are.
"""
import argparse
import json
import os
import sys

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))

import footage_labels  # noqa: E402

_COLOURS = {".L": (0, 0, 255), ".R": (255, 160, 0), "": (0, 255, 0)}  # BGR: left red, right blue, middle green


def read_frame(video, index):
    """The frame ``index`` (0-based) of ``video`` as a BGR image."""
    cap = cv2.VideoCapture(video)
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, image = cap.read()
    finally:
        cap.release()
    if not ok:
        raise SystemExit(f"{video} has no frame {index}")
    return image


def zoomed_crop(image, box, zoom):
    """The crop ``box`` = (x0, y0, x1, y1) (full-frame pixels) of ``image``, scaled by ``zoom``."""
    x0, y0, x1, y1 = box
    crop = image[y0:y1, x0:x1]
    return cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_CUBIC)


def _to_crop(point, box, zoom):
    """A full-frame point -> the zoomed crop's pixel-index coordinates (cv2 draws at pixel centres)."""
    return ((point[0] - box[0]) * zoom - 0.5, (point[1] - box[1]) * zoom - 0.5)


def draw_grid(view, box, zoom):
    """Lines every 50 full-frame px, numbered, and ticks every 10 px along the edges: enough to read
    a position to a pixel or two without hiding the image."""
    x0, y0, x1, y1 = box
    h, w = view.shape[:2]
    for x in range((x0 // 10 + 1) * 10, x1, 10):
        cx = int(round((x - x0) * zoom))
        if x % 50 == 0:
            cv2.line(view, (cx, 0), (cx, h - 1), (200, 200, 200), 1)
            cv2.putText(view, str(x), (cx + 2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        else:
            cv2.line(view, (cx, 0), (cx, 6), (255, 255, 255), 1)
            cv2.line(view, (cx, h - 7), (cx, h - 1), (255, 255, 255), 1)
    for y in range((y0 // 10 + 1) * 10, y1, 10):
        cy = int(round((y - y0) * zoom))
        if y % 50 == 0:
            cv2.line(view, (0, cy), (w - 1, cy), (200, 200, 200), 1)
            cv2.putText(view, str(y), (2, cy - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        else:
            cv2.line(view, (0, cy), (6, cy), (255, 255, 255), 1)
            cv2.line(view, (w - 7, cy), (w - 1, cy), (255, 255, 255), 1)


def draw_crosshair(view, centre, colour, label, arm=9, gap=3):
    """A crosshair with an empty centre, so the pixel under the candidate stays visible."""
    cx, cy = centre
    shift = 4
    s = 1 << shift

    def p(x, y):
        return (int(round(x * s)), int(round(y * s)))

    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        cv2.line(view, p(cx + dx * gap, cy + dy * gap), p(cx + dx * arm, cy + dy * arm), colour, 1, cv2.LINE_AA, shift)
    cv2.putText(view, label, (int(cx) + arm + 1, int(cy) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def _side(joint):
    return ".L" if joint.endswith(".L") else ".R" if joint.endswith(".R") else ""


def show(video, labels_path, frame, box, zoom, out, grid=True):
    image = read_frame(video, frame)
    view = zoomed_crop(image, box, zoom)
    if grid:
        draw_grid(view, box, zoom)
    joints = {}
    if os.path.exists(labels_path):
        # A labelling in progress is not complete yet: read the frame without validating the file.
        entries = footage_labels.read_json(labels_path)["frames"]
        joints = next((footage_labels.entry_points(e) for e in entries if e["index"] == frame), {})
    for name, point in joints.items():
        if point is None:
            continue
        draw_crosshair(view, _to_crop(point, box, zoom), _COLOURS[_side(name)], name)
    cv2.imwrite(out, view)
    print(out, view.shape[1], "x", view.shape[0])


def set_joints(labels_path, frame, assignments):
    data = footage_labels.read_json(labels_path) if os.path.exists(labels_path) else footage_labels.new_document()
    entry = footage_labels.frame_entry(data, frame)
    for item in assignments:
        name, _, value = item.partition("=")
        if name not in footage_labels.JOINTS:
            raise SystemExit(f"unknown joint {name!r}; the joints are {', '.join(footage_labels.JOINTS)}")
        if value == "-":
            entry["joints"].pop(name, None)
        elif value in ("occluded", "outside"):
            entry["joints"][name] = {value: True}
        else:
            x, y = (float(v) for v in value.split(","))
            entry["joints"][name] = {"x": x, "y": y}
    entry["joints"] = {j: entry["joints"][j] for j in footage_labels.JOINTS if j in entry["joints"]}
    footage_labels.write_json(labels_path, data)


_BONES = (
    ("head", "neck"), ("neck", "shoulder.L"), ("neck", "shoulder.R"), ("neck", "hip.L"), ("neck", "hip.R"),
    ("shoulder.L", "elbow.L"), ("elbow.L", "wrist.L"), ("shoulder.R", "elbow.R"), ("elbow.R", "wrist.R"),
    ("hip.L", "knee.L"), ("knee.L", "ankle.L"), ("ankle.L", "toe.L"),
    ("hip.R", "knee.R"), ("knee.R", "ankle.R"), ("ankle.R", "toe.R"),
)


def sheet(video, labels_path, out, zoom=1.5, columns=8):
    """A contact sheet of the labelled frames, each cropped around the visible joints."""
    labels = footage_labels.load(labels_path)
    tiles = []
    half_w, top, bottom = 110, 40, 30
    for index, joints in sorted(labels.frames.items()):
        image = read_frame(video, index)
        pts = np.array([p for p in joints.values() if p is not None])
        cx = int(round(pts[:, 0].mean()))
        x0 = min(max(cx - half_w, 0), image.shape[1] - 2 * half_w)
        box = (x0, int(pts[:, 1].min()) - top, x0 + 2 * half_w, int(pts[:, 1].min()) - top + 440)
        box = (box[0], max(box[1], 0), box[2], min(box[3], image.shape[0]))
        view = zoomed_crop(image, box, zoom)
        for a, b in _BONES:
            if joints[a] is not None and joints[b] is not None:
                colour = _COLOURS[_side(b)]
                pa, pb = _to_crop(joints[a], box, zoom), _to_crop(joints[b], box, zoom)
                cv2.line(view, tuple(int(round(v)) for v in pa), tuple(int(round(v)) for v in pb), colour, 1, cv2.LINE_AA)
        for name, point in joints.items():
            if point is not None:
                cv2.circle(view, tuple(int(round(v)) for v in _to_crop(point, box, zoom)), 2, _COLOURS[_side(name)], -1)
        cv2.putText(view, f"{index}", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        tiles.append(cv2.resize(view, (int(2 * half_w * zoom), int(440 * zoom))))
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    cv2.imwrite(out, np.vstack(rows))
    print(out)


def compare(first_path, second_path):
    first, second = footage_labels.load(first_path), footage_labels.load(second_path)
    table = footage_labels.compare(first, second)
    print(f"frames compared: {sorted(set(first.frames) & set(second.frames))}")
    print(f"{'joint':12s} {'n':>3s} {'median px':>10s} {'max px':>8s}  occlusion disagreements")
    for joint, row in table.items():
        med = "-" if row["n"] == 0 else f"{row['median_px']:.1f}"
        mx = "-" if row["n"] == 0 else f"{row['max_px']:.1f}"
        print(f"{joint:12s} {row['n']:3d} {med:>10s} {mx:>8s}  {row['occlusion_disagreements']}")


def trim(video, out_dir):
    """The shipped clip: frames FIRST..LAST of ``video`` scaled by SCALE, written with cv2."""
    t = footage_labels.TRIM
    cap = cv2.VideoCapture(video)
    fps = cap.get(cv2.CAP_PROP_FPS)
    size = footage_labels.trimmed_size()
    os.makedirs(out_dir, exist_ok=True)
    out = os.path.join(out_dir, footage_labels.CLIP_NAME)
    writer = cv2.VideoWriter(out, cv2.VideoWriter_fourcc(*t["fourcc"]), fps, size)
    if not writer.isOpened():
        raise SystemExit(f"OpenCV cannot write {t['fourcc']} to {out}")
    cap.set(cv2.CAP_PROP_POS_FRAMES, t["first"])
    for _ in range(t["first"], t["last"] + 1):
        ok, image = cap.read()
        if not ok:
            raise SystemExit(f"{video} ended before frame {t['last']}")
        writer.write(footage_labels.scale_image(image))
    writer.release()
    cap.release()
    print(out, os.path.getsize(out), "bytes")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("show")
    p.add_argument("video")
    p.add_argument("labels")
    p.add_argument("frame", type=int)
    p.add_argument("--box", required=True, help="x0,y0,x1,y1 in full-frame pixels")
    p.add_argument("--zoom", type=float, default=3.0)
    p.add_argument("--out", default="/tmp/label_view.png")
    p.add_argument("--no-grid", action="store_true")
    p = sub.add_parser("set")
    p.add_argument("labels")
    p.add_argument("frame", type=int)
    p.add_argument("assignments", nargs="+")
    p = sub.add_parser("sheet")
    p.add_argument("video")
    p.add_argument("labels")
    p.add_argument("out")
    p = sub.add_parser("compare")
    p.add_argument("first")
    p.add_argument("second")
    p = sub.add_parser("trim")
    p.add_argument("video")
    p.add_argument("out_dir")
    args = parser.parse_args(argv)
    if args.command == "show":
        box = tuple(int(v) for v in args.box.split(","))
        show(args.video, args.labels, args.frame, box, args.zoom, args.out, grid=not args.no_grid)
    elif args.command == "set":
        set_joints(args.labels, args.frame, args.assignments)
    elif args.command == "sheet":
        sheet(args.video, args.labels, args.out)
    elif args.command == "compare":
        compare(args.first, args.second)
    else:
        trim(args.video, args.out_dir)


if __name__ == "__main__":
    main()
