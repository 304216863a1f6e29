"""Track Feature Lines with the pose model (Track With: Pose Model) on the shipped real clip: her
lines from the footage demo's file kept on frames 1 and 31 only (as a user draws every 30th
frame), the joints found on every frame of 1-41 and scored against the labels on 11, 21 and 41."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import footage_labels as fl
from scene_helpers import installed

HERS = os.path.join(fl.FOOTAGE, "sports2d_walk_features.json")
KEYS = (1, 31)
FRAMES = (1, 41)
# The walker's limb bones and the labels' joints at their ends.
JOINTS = {"Thigh.L": ("hip.L", "knee.L"), "Shin.L": ("knee.L", "ankle.L"), "Shin.R": ("knee.R", "ankle.R"),
          "UpperArm.L": ("shoulder.L", "elbow.L"), "LowerArm.L": ("elbow.L", "wrist.L"), "LowerArm.R": ("elbow.R", "wrist.R")}
LIMBS = {"Thigh.L", "Thigh.R", "Shin.L", "Shin.R", "UpperArm.L", "UpperArm.R", "LowerArm.L", "LowerArm.R"}


def _read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


def _features(armature):
    return [(f.frame, f.bone, f.kind, tuple(f.image), f.source, f.enabled, f.view, f.weight) for f in armature.vas.features]


@pytest.fixture
def walker(blender):
    bpy = blender
    demo, ops_features = installed("demo"), installed("ops_features")
    scene = bpy.context.scene
    her = demo.add_walker(bpy, scene, "Walker")
    assert bpy.ops.vas.load_video(filepath=fl.CLIP_PATH) == {"FINISHED"}
    document = json.loads(_read(HERS))
    document["features"] = [f for f in document["features"] if f["frame"] in KEYS]
    ops_features.import_features(bpy.context, her, json.dumps(document))
    scene.frame_start, scene.frame_end = FRAMES
    her.vas.track_method = 'POSE_MODEL'
    return bpy, her


def _scored(armature):
    """Endpoint errors (clip px) of the tracked lines on the labelled frames between the keys, and
    how many labelled bone-frames with both joints visible had a line of confidence >= 0.5."""
    feature_store = installed("feature_store")
    labels = fl.trimmed(fl.load())
    lines = {(t.frame, t.bone): t for t in feature_store.tracked_lines(armature)}
    size = tuple(armature.vas.clip.size)
    errors, carried, visible = [], 0, 0
    for frame in range(FRAMES[0], FRAMES[1] + 1):
        index = frame - 1  # the clip's 0-based frame (it starts on scene frame 1)
        if frame in KEYS or index not in labels.frames:
            continue
        for bone, (head, tail) in JOINTS.items():
            truth = [labels.frames[index][head], labels.frames[index][tail]]
            if None in truth:
                continue
            visible += 1
            line = lines.get((frame, bone))
            if line is None or line.confidence < feature_store.LOW_CONFIDENCE:
                continue
            carried += 1
            ends = installed("coords").normalised_to_pixels(line.image, size)
            errors.extend(np.linalg.norm(ends - np.array(truth), axis=1))
    return np.array(errors), carried, visible


def test_the_pose_model_places_her_limbs_on_every_frame_between_the_drawn_ones(walker):
    bpy, her = walker
    drawn = _features(her)
    assert bpy.ops.vas.track_features(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    feature_store = installed("feature_store")
    tracked = feature_store.tracked_lines(her)
    # Every frame gets a line per limb bone, from joint to joint, but where the user drew one.
    users = {(f.frame, f.bone) for f in her.vas.features if f.source == 'DRAWN'}
    expected = {(frame, bone) for frame in range(FRAMES[0], FRAMES[1] + 1) for bone in LIMBS} - users
    assert {(t.frame, t.bone) for t in tracked} == expected and len(tracked) == len(expected)
    assert all(f.endpoints_are_joints for f in her.vas.features if f.source == 'TRACKED')
    assert _features(her)[: len(drawn)] == drawn, "the drawn lines are as they were"
    errors, carried, visible = _scored(her)
    print(f"\npose model, shipped clip frames {FRAMES[0]}-{FRAMES[1]}: carried {carried}/{visible}, endpoint error median "
          f"{np.median(errors):.1f} px, p95 {np.percentile(errors, 95):.1f} px (clip pixels; she is about 165 px tall)")
    assert carried >= 0.9 * visible and visible >= 15
    assert np.median(errors) <= 8.0 and np.percentile(errors, 95) <= 20.0


def test_a_second_run_replaces_its_lines_and_keeps_a_line_the_user_moved(walker):
    bpy, her = walker
    feature_store = installed("feature_store")
    assert bpy.ops.vas.track_features(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    count = len(her.vas.features)
    moved = next(f for f in her.vas.features if f.source == 'TRACKED' and f.frame == 15 and f.bone == "Shin.L")
    feature_store.set_end(moved, 1, (0.5, 0.5))
    assert bpy.ops.vas.track_features(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    assert len(her.vas.features) == count, "the same lines again, the moved one not doubled"
    on_15 = [f for f in her.vas.features if f.frame == 15 and f.bone == "Shin.L"]
    assert [(f.source, tuple(f.image)[2:]) for f in on_15] == [('DRAWN', pytest.approx((0.5, 0.5)))]


def test_the_pose_model_needs_the_person_placed_and_changes_nothing_without(walker):
    bpy, her = walker
    her.vas.features.clear()
    with pytest.raises(RuntimeError, match="draw the lines of at least 3 bones"):
        bpy.ops.vas.track_features(frame_start=FRAMES[0], frame_end=FRAMES[1])
    assert len(her.vas.features) == 0


def test_the_pose_model_refuses_an_armature_that_is_no_humanoid(blender):
    bpy = blender
    assert bpy.ops.vas.load_video(filepath=fl.CLIP_PATH) == {"FINISHED"}
    bpy.ops.object.armature_add()
    chain = bpy.context.object
    chain.vas.clip, chain.vas.track_method = bpy.context.scene.active_clip, 'POSE_MODEL'
    installed("feature_store").add_line(chain.vas.features, 1, "Bone", (0.4, 0.4, 0.5, 0.6), 'DRAWN')
    with pytest.raises(RuntimeError, match="not recognised as a humanoid"):
        bpy.ops.vas.track_features(frame_start=1, frame_end=5)
    assert [f.source for f in chain.vas.features] == ['DRAWN']


def test_the_pose_model_in_one_undo_step(walker):
    bpy, her = walker
    count = len(her.vas.features)
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.vas.track_features(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="Track Feature Lines")
    assert len(bpy.data.objects["Walker"].vas.features) > count
    bpy.ops.ed.undo()
    assert len(bpy.data.objects["Walker"].vas.features) == count


def test_the_track_command_takes_the_method(walker, tmp_path):
    bpy, her = walker
    scene_path, out = tmp_path / "keys.blend", tmp_path / "tracked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene_path))
    def track(frames):
        command = [sys.executable, "-m", "video_animation_studio", "track", str(scene_path), "--armature", "Walker",
                   "--frames", frames, "--method", "pose-model", "--output", str(out)]
        return subprocess.run(command, capture_output=True, text=True, timeout=600)

    done = track("25-35")
    assert done.returncode == 0, done.stderr
    assert "with the pose model" in done.stdout and "lines written" in done.stdout
    # Frame 1's lines cover two bones only (she is behind the tree): no place to start from.
    out.unlink()
    refused = track("1-12")
    assert refused.returncode != 0 and "draw the lines of at least 3 bones on one frame of 1-12" in refused.stderr
    assert not out.exists()
