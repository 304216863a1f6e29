"""Two actors in one real clip (issue 21 item 5): the walker and the man doing jumping jacks on the
box behind her, each an armature of its own on the shipped clip, tracked and solved apart.

Her lines are the footage demo's (tests/data/footage/sports2d_walk_features.json); his are
``second_actor_features.json``: joint lines and the head and neck points placed by eye on frames
1, 11 and 21 (tests/data/README.md says how)."""
import json
import os

import numpy as np
import pytest

import footage_labels as fl
from scene_helpers import installed

HIS = os.path.join(fl.FOOTAGE, "second_actor_features.json")
HERS = os.path.join(fl.FOOTAGE, "sports2d_walk_features.json")
FRAMES = (1, 21)


def _features(armature):
    return [(f.frame, f.bone, f.kind, tuple(f.image), f.source, f.enabled, f.view, round(f.residual_px, 6)) for f in armature.vas.features]


def _keys(armature):
    """{(data path, index): [(frame, value)]} of the armature's solve action."""
    bag = installed("keying").channelbag(armature, create=False)
    return {} if bag is None else {(c.data_path, c.array_index): [tuple(k.co) for k in c.keyframe_points] for c in bag.fcurves}


def _read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


@pytest.fixture
def two_actors(blender):
    bpy = blender
    demo, ops_features = installed("demo"), installed("ops_features")
    scene = bpy.context.scene
    her = demo.add_walker(bpy, scene, "Walker")
    assert bpy.ops.vas.load_video(filepath=fl.CLIP_PATH) == {"FINISHED"}
    ops_features.import_features(bpy.context, her, _read(HERS))
    camera = her.vas.camera
    camera.location, camera.rotation_euler = (0.0, -10.0, 1.0), (np.pi / 2, 0.0, 0.0)
    scene.frame_start, scene.frame_end = FRAMES
    assert bpy.ops.vas.solve(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    him = demo.add_walker(bpy, scene, "Man")
    # His armature films from the same clip and camera, as the Video panel's pickers set them; he
    # stands on the box, not on her floor.
    him.vas.clip, him.vas.camera, him.vas.use_ground = her.vas.clip, camera, False
    bpy.context.view_layer.objects.active = him
    return bpy, her, him


def test_his_lines_tracked_and_solved_leave_hers_as_they_were(two_actors):
    bpy, her, him = two_actors
    ops_features, feature_store = installed("ops_features"), installed("feature_store")
    features, keys = _features(her), _keys(her)
    assert keys and len(features) == len(json.loads(_read(HERS))["features"])
    count, _ = ops_features.import_features(bpy.context, him, _read(HIS))
    assert count == 30
    assert bpy.ops.vas.track_features(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    tracked = feature_store.tracked_lines(him)
    assert {f.frame for f in tracked} == set(range(2, 11)) | set(range(12, 21)), "his lines carried between his keys"
    assert bpy.ops.vas.solve(frame_start=FRAMES[0], frame_end=FRAMES[1]) == {"FINISHED"}
    assert _features(her) == features and _keys(her) == keys, "her lines and keys untouched"
    solved = {int(k[0]) for k in _keys(him)[(installed("keying").RESIDUAL_PATH, 0)]}
    assert solved == set(range(FRAMES[0], FRAMES[1] + 1))
    # On his drawn frames the solved rig lies on the joints placed by eye (about 170 px tall).
    drawn = [f for f in him.vas.features if feature_store.source_name(f) == "drawn"]
    residuals = np.array([f.residual_px for f in drawn])
    print(f"\nhis drawn lines' residuals: median {np.median(residuals):.1f} px, max {residuals.max():.1f} px")
    assert np.median(residuals) <= 5.0, residuals
