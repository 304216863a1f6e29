"""``review SCENE.blend [--armature A] [--frames A-B] [--json FILE]``: the depth decisions of the armature's last solve."""
import json

from .. import files
from ._scene import choose_armature, open_checked, say

COLUMNS = ("bone", "frame", "frame_end", "frame_clear", "taken", "other_cost", "doubt")


def table(decisions):
    """The decisions (dicts of ``COLUMNS``) as text lines: a header, then one row each."""
    rows = [COLUMNS] + [(d["bone"], str(d["frame"]), str(d["frame_end"]), str(d["frame_clear"]), d["taken"],
                         f"{d['other_cost']:.2f}", f"{d['doubt']:.2f}") for d in decisions]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    return ["  ".join(cell.ljust(w) if i == 0 or i == 4 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths)))
            for row in rows]


def run(args):
    bpy = open_checked(args.scene, [("--json", args.json)] if args.json else [])
    from .. import hint_store

    armature = choose_armature(bpy, args.armature)
    listed = [d.as_dict() for d in hint_store.decisions(armature)]
    if args.frames:
        first, last = args.frames
        listed = [d for d in listed if d["frame"] <= last and d["frame_end"] >= first]
    for line in table(listed):
        say(line)
    say(f"review: {len(listed)} depth decisions of armature {armature.name}, most frames in doubt first")
    if args.json:
        files.write_text(args.json, json.dumps(listed, indent=1), "the decision list")
    return 0
