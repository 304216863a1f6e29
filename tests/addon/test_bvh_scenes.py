"""The BVH scene builder (bvh_scenes.bvh_scene): Blender's importer, the rest-pose actor, the lines;
and that the numpy user rig (tests/solver/user_rigs.py) is the armature Blender's importer makes."""
import os

import numpy as np
import pytest

from bvh_scenes import bvh_scene, write_movie
from scene_helpers import installed
from skeleton_scenes import WALK_BVH, load_walk, walk_camera, walk_features
from user_rigs import cmu_user_rig

FRAMES = 24
NOISE_PX = 1.0
SEED = 2


@pytest.fixture(scope="module")
def hd_movie(tmp_path_factory):
    """A 1920x1080 clip at 40 fps (the tests' image size and the walk's rate at step 3)."""
    return write_movie(tmp_path_factory.mktemp("bvh_video") / "walk_1080p.mp4", FRAMES)


@pytest.fixture
def built(blender, hd_movie):
    if not os.path.exists(WALK_BVH):
        pytest.skip("the CMU walk is not in ../shared/data")
    return blender, bvh_scene(blender, hd_movie, frames=FRAMES, noise_px=NOISE_PX, seed=SEED)


def test_actor_is_the_imported_rig_at_rest_with_no_animation(built):
    bpy, scene = built
    actor, truth = scene.actor, scene.truth
    assert len(actor.data.bones) == 31 and actor.data != truth.data
    assert actor.animation_data is None or actor.animation_data.action is None
    assert truth.animation_data.action is not None
    bpy.context.scene.frame_set(5)
    for bone in actor.pose.bones:
        assert np.allclose(np.array(bone.matrix_basis), np.eye(4)), bone.name
        assert np.allclose(np.array(bone.matrix), np.array(bone.bone.matrix_local), atol=1e-6), bone.name
    assert bpy.context.view_layer.objects.active == actor
    assert actor.vas.clip is not None and actor.vas.camera == scene.camera == bpy.context.scene.camera


def test_numpy_user_rig_is_the_importers_armature(built):
    """Heads, tails and rest frames (so the rolls) of user_rigs.cmu_user_rig are the importer's;
    its joints over the lined frames are the imported animation's."""
    _, scene = built
    user = cmu_user_rig(step=3)
    bones = scene.actor.data.bones
    assert tuple(b.name for b in bones) == user.skeleton.names
    np.testing.assert_allclose([tuple(b.head_local) for b in bones], user.skeleton.heads, atol=1e-6)
    np.testing.assert_allclose([tuple(b.tail_local) for b in bones], user.skeleton.tails, atol=1e-6)
    np.testing.assert_allclose([np.array(b.matrix_local) for b in bones], user.skeleton.rest_matrices, atol=1e-5)
    assert scene.lined == tuple(np.array(user.skeleton.names)[user.lined])
    np.testing.assert_allclose(scene.joints, user.joints[:FRAMES], atol=1e-5)


def test_imported_joints_match_the_walk_rigs_truth(built):
    """Frame 1 (and every lined frame) of the import is skeleton_scenes.walk_rig's truth within 1 mm."""
    _, scene = built
    walk = load_walk(step=3)
    error = np.linalg.norm(scene.joints - walk.joints[:FRAMES], axis=-1)
    assert error[0].max() < 1e-3 and error.max() < 1e-3, error.max()


def test_lines_lie_on_the_truths_projected_joints_within_the_noise(built):
    bpy, scene = built
    coords, feature_store = installed("coords"), installed("feature_store")
    actor, camera_obj = scene.actor, scene.camera
    size = tuple(actor.vas.clip.size)
    assert size == (1920, 1080)
    camera = coords.solver_camera(camera_obj.data, bpy.context.scene.render, size)
    assert camera.focal_px == pytest.approx(1800.0)
    pose, scale = coords.camera_from_armature(camera_obj, actor)
    stored = [feature_store.read(item, size) for item in actor.vas.features]
    assert len(stored) == FRAMES * len(scene.lined)
    assert {f.frame for f in stored} == set(range(1, FRAMES + 1)) and all(f.endpoints_are_joints for f in stored)
    index = {name: i for i, name in enumerate(b.name for b in actor.data.bones)}
    leaves = [b.name for b in actor.data.bones if not b.children]
    offsets = []
    for f in stored:
        J = scene.joints[f.frame - 1]
        bone = actor.data.bones[f.bone]
        if bone.children:  # the line's tail is the child joint at the bone's tail
            tail = next(J[index[c.name]] for c in bone.children if (c.head_local - bone.tail_local).length < 1e-4)
        else:  # a leaf's tail, its end site
            tail = J[len(index) + leaves.index(f.bone)]
        offsets.append(f.image - coords.project(camera, pose, scale, np.array([J[index[f.bone]], tail])))
    offsets = np.array(offsets)
    assert np.abs(offsets).max() < 5.0 * NOISE_PX
    assert 0.9 * NOISE_PX < np.sqrt(np.mean(offsets**2)) < 1.1 * NOISE_PX


def test_lines_are_the_numpy_surveys_lines(built):
    """The same camera, bones and noise draws as walk_features on the user rig (float32 storage apart)."""
    _, scene = built
    user = cmu_user_rig(step=3)
    camera, cfa = walk_camera(user, "three_quarter")
    fs = walk_features(user, camera, cfa, "joints", noise_px=NOISE_PX, seed=SEED)
    feature_store = installed("feature_store")
    stored = [feature_store.read(item, (1920, 1080)) for item in scene.actor.vas.features]
    ours = np.array([f.image for f in stored])
    theirs = fs.image[fs.frame < FRAMES]
    assert [f.frame - 1 for f in stored] == fs.frame[fs.frame < FRAMES].tolist()
    assert [user.skeleton.index[f.bone] for f in stored] == fs.bone[fs.frame < FRAMES].tolist()
    np.testing.assert_allclose(ours, theirs, atol=2e-3)
