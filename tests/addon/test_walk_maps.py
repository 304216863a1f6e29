"""The sample walker's data without Blender: skeleton, body mesh, procedural walk and bone maps.

The walk is checked through the solver's forward kinematics (``Skeleton.joints``), which
tests/addon/test_sample_rig.py in turn checks against Blender's own.
"""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from video_animation_studio.sample_rigs import body, humanoid, maps
from video_animation_studio.sample_rigs.walk import Gait, walk_cycle
from video_animation_studio.solver.skeleton import SkeletonPose, matrix_from_quaternion

CMU_BVH = Path(__file__).resolve().parents[3] / "shared" / "data" / "cmu_131_01_walk.bvh"
INDEX = {name: i for i, name in enumerate(humanoid.NAMES)}
# 40 fps puts a whole number of frames (44) in the 1.1 s cycle, so periodicity compares frames exactly.
FPS = 40.0
CYCLE_FRAMES = 44


@pytest.fixture(scope="module")
def walk():
    return walk_cycle(3 * CYCLE_FRAMES, FPS)


@pytest.fixture(scope="module")
def posed(walk):
    """Armature-space (W, H) bone frames over the walk, and the skeleton."""
    skel = humanoid.skeleton()
    locations = np.zeros(walk.rotations.shape[:2] + (3,))
    locations[:, INDEX[humanoid.ROOT]] = walk.root_location
    W, H = skel.forward(SkeletonPose(walk.rotations, locations))
    return skel, W, H


def _foot_ground_points(skel, W, H, side):
    """Heel and ball of the foot where they touch the ground at rest: (F, 2, 3)."""
    foot = INDEX[f"Foot.{side}"]
    ankle = humanoid.BONES[foot].head
    rest = np.array([[ankle[0], ankle[1] + 0.05, 0.0], [ankle[0], ankle[1] - 0.13, 0.0]])
    local = (rest - skel.rest_matrices[foot, :3, 3]) @ skel.rest_matrices[foot, :3, :3]
    return skel.bone_points(W, H, np.array([foot, foot]), local)


def test_skeleton_has_the_documented_bones_in_parent_first_order():
    assert len(humanoid.BONES) == 21
    names, parents, heads, tails, rolls = humanoid.rest_arrays()
    assert names[0] == humanoid.ROOT == "Hips" and parents[0] == -1
    assert all(0 <= p < i for i, p in enumerate(parents[1:], start=1)), "a parent comes after its child"
    for side, sign in (("L", 1.0), ("R", -1.0)):
        chain = [f"{b}.{side}" for b in ("Shoulder", "UpperArm", "LowerArm", "Hand")]
        assert [names[parents[INDEX[b]]] for b in chain] == ["Chest"] + chain[:-1]
        chain = [f"{b}.{side}" for b in ("Thigh", "Shin", "Foot", "Toe")]
        assert [names[parents[INDEX[b]]] for b in chain] == ["Hips"] + chain[:-1]
        limb = [INDEX[n] for n in names if n.endswith(side)]
        assert np.all(sign * heads[limb, 0] > 0.0) and np.all(sign * tails[limb, 0] > 0.0)
    # Mirror images: every .R bone is its .L bone with x negated.
    for name in names:
        if name.endswith(".L"):
            left, right = INDEX[name], INDEX[name[:-2] + ".R"]
            np.testing.assert_array_equal(heads[right], heads[left] * (-1, 1, 1))
            np.testing.assert_array_equal(tails[right], tails[left] * (-1, 1, 1))
    assert tails[INDEX["Head"], 2] == pytest.approx(1.76) and np.all(rolls == 0.0)
    # Connected bones start where their parent ends.
    for spec in humanoid.BONES:
        if spec.connected:
            assert spec.head == humanoid.BONES[INDEX[spec.parent]].tail, spec.name


def test_limb_bones_bend_about_their_local_x_which_points_left():
    rest = humanoid.rest_matrices()
    limbs = [n for n in humanoid.NAMES if n.split(".")[0] in ("UpperArm", "LowerArm", "Hand", "Thigh", "Shin", "Foot", "Toe")]
    x_axes = rest[[INDEX[n] for n in limbs], :3, 0]
    assert np.all(x_axes[:, 0] > np.cos(np.radians(5.0))), dict(zip(limbs, x_axes.round(3).tolist()))


def test_body_mesh_covers_every_bone_faces_outward_and_stands_on_the_ground():
    mesh = body.body_mesh()
    assert set(mesh.vertex_bone.tolist()) == set(range(len(humanoid.NAMES)))
    assert len(mesh.faces) == len(mesh.face_part) == len(mesh.face_colours)
    assert mesh.vertices[:, 2].min() == pytest.approx(0.0, abs=0.005)
    # The head's top is a flat cap just under the Head bone's tail.
    assert mesh.vertices[:, 2].max() == pytest.approx(1.75, abs=0.01)
    # Outward: each face's normal points away from its capsule's axis segment.
    for f, face in enumerate(mesh.faces):
        part = humanoid.BODY[mesh.face_part[f]]
        p = mesh.vertices[list(face)]
        centre = p.mean(axis=0)
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        a, b = np.array(part.start), np.array(part.end)
        t = np.clip((centre - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        assert normal @ (centre - (a + t * (b - a))) > 0.0, (part.bone, f)
    # A checker: each limb's faces come in clearly lighter and darker shades of its colour.
    brightness = mesh.face_colours.sum(axis=1)
    for p in range(len(humanoid.BODY)):
        shades = brightness[mesh.face_part == p]
        assert shades.max() > 1.4 * shades.min(), humanoid.BODY[p].bone


def test_body_mesh_is_deterministic():
    a, b = body.body_mesh(), body.body_mesh()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.face_colours, b.face_colours)
    assert a.faces == b.faces


def test_walk_is_deterministic_with_unit_quaternions_matching_the_rotations(walk):
    again = walk_cycle(3 * CYCLE_FRAMES, FPS)
    np.testing.assert_array_equal(walk.rotations, again.rotations)
    np.testing.assert_array_equal(walk.root_location, again.root_location)
    F, N = 3 * CYCLE_FRAMES, len(humanoid.NAMES)
    assert walk.names == humanoid.NAMES
    assert walk.rotations.shape == (F, N, 3, 3) and walk.root_location.shape == (F, 3) and walk.contact.shape == (F, 2)
    q = walk.quaternions
    assert q.shape == (F, N, 4) and np.all(q[..., 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quaternion(q), walk.rotations, atol=1e-9)


def test_walk_repeats_every_cycle_one_stride_further_on(walk, posed):
    np.testing.assert_allclose(walk.rotations[CYCLE_FRAMES:], walk.rotations[:-CYCLE_FRAMES], atol=1e-9)
    _, _, H = posed
    travel = H[CYCLE_FRAMES:] - H[:-CYCLE_FRAMES]
    np.testing.assert_allclose(travel, np.broadcast_to([0.0, -Gait().stride_m, 0.0], travel.shape), atol=1e-9)


def test_pelvis_moves_forward_at_the_walking_speed_and_bobs(walk, posed):
    _, _, H = posed
    pelvis = H[:, INDEX["Hips"]]
    speed = -(pelvis[-1, 1] - pelvis[0, 1]) / (walk.times_s[-1] - walk.times_s[0])
    assert speed == pytest.approx(1.3, rel=1e-9)
    assert np.all(np.diff(pelvis[:, 1]) < 0.0), "the pelvis stops or steps back"
    bob = np.ptp(pelvis[:, 2])
    assert 0.02 < bob < 0.07, bob
    assert 0.01 < np.ptp(pelvis[:, 0]) < 0.06


def test_feet_alternate_with_double_support_and_never_both_in_the_air(walk):
    left, right = walk.contact.T
    assert left.mean() == pytest.approx(0.6, abs=0.03) and right.mean() == pytest.approx(0.6, abs=0.03)
    assert np.all(left | right), "a walk has a foot on the ground at every frame"
    assert np.any(left & right) and np.any(left & ~right) and np.any(right & ~left)
    # Left and right are half a cycle apart.
    half = CYCLE_FRAMES // 2
    np.testing.assert_array_equal(left[half:], right[:-half])


@pytest.mark.parametrize("side", ["L", "R"])
def test_planted_feet_do_not_slide_or_sink(walk, posed, side):
    skel, W, H = posed
    ground = _foot_ground_points(skel, W, H, side)
    on_ground = walk.contact[:, "LR".index(side)]
    assert ground[..., 2].min() > -0.002, "the foot goes through the ground"
    # Whichever of heel and ball is lower is the pivot: it holds still while the foot is down.
    lower = np.argmin(ground[..., 2], axis=1)
    pivot = ground[np.arange(len(ground)), lower]
    assert np.all(np.abs(pivot[on_ground, 2]) < 0.002)
    steady = on_ground[1:] & on_ground[:-1]
    frames = np.arange(len(ground) - 1)
    slide = np.linalg.norm(ground[frames + 1, lower[:-1]] - ground[frames, lower[:-1]], axis=-1)[steady]
    assert slide.max() < 0.003, slide.max()
    # In the swing, the toes clear the ground.
    toe_tips = H[:, INDEX[f"Toe.{side}"]] + W[:, INDEX[f"Toe.{side}"], :, 1] * skel.lengths[INDEX[f"Toe.{side}"]]
    assert toe_tips[~on_ground, 2].min() > 0.0


@pytest.mark.parametrize("side", ["L", "R"])
def test_knees_stay_bent_forward_and_fold_in_the_swing(walk, posed, side):
    _, W, _ = posed
    thigh, shin = W[:, INDEX[f"Thigh.{side}"], :, 1], W[:, INDEX[f"Shin.{side}"], :, 1]
    flexion = np.degrees(np.arccos(np.clip(np.sum(thigh * shin, axis=-1), -1.0, 1.0)))
    # The shin swings back relative to the thigh: the knee points forward, never backward.
    assert np.all(np.cross(thigh, shin)[:, 0] > 0.0)
    assert flexion.min() > 5.0 and 55.0 < flexion.max() < 75.0
    assert flexion[walk.contact[:, "LR".index(side)]].max() < 45.0


def test_arms_swing_against_the_legs(posed):
    _, _, H = posed
    for side, other in (("L", "R"), ("R", "L")):
        hand = H[:, INDEX[f"Hand.{side}"], 1] - H[:, INDEX["Hips"], 1]
        same_leg = H[:, INDEX[f"Foot.{side}"], 1] - H[:, INDEX["Hips"], 1]
        other_leg = H[:, INDEX[f"Foot.{other}"], 1] - H[:, INDEX["Hips"], 1]
        assert np.corrcoef(hand, same_leg)[0, 1] < -0.8
        assert np.corrcoef(hand, other_leg)[0, 1] > 0.8
        assert 0.2 < np.ptp(hand) < 0.6


def test_head_stays_level_and_looks_ahead(posed):
    _, W, _ = posed
    head = W[:, INDEX["Head"]]
    assert np.all(head[:, 2, 1] > np.cos(np.radians(2.0))), "the head tilts"
    assert np.all(head[:, 1, 2] < -np.cos(np.radians(2.0))), "the head turns"


@pytest.mark.parametrize("frames, fps", [(0, 24.0), (10, 0.0)])
def test_walk_refuses_empty_or_timeless_requests(frames, fps):
    with pytest.raises(ValueError, match="at least one frame and a positive fps"):
        walk_cycle(frames, fps)


@pytest.mark.parametrize("name", ["cmu_bvh", "mixamo", "rigify_metarig"])
def test_shipped_maps_cover_every_walker_bone_one_to_one(name):
    bone_map = maps.load_map(name)
    assert name in maps.available_maps()
    assert set(bone_map.bones) == set(humanoid.NAMES)
    assert len(set(bone_map.bones.values())) == len(humanoid.NAMES)
    inverse = bone_map.inverse()
    for bone in humanoid.NAMES:
        assert inverse.translate(bone_map.translate(bone)) == bone


def test_map_translates_names_and_leaves_unmapped_ones_out():
    mixamo = maps.load_map("mixamo")
    assert mixamo.translate("Thigh.L") == "mixamorig:LeftUpLeg"
    assert mixamo.translate("Toe.R") == "mixamorig:RightToeBase"
    assert mixamo.translate("Tail") is None
    assert mixamo.inverse().translate("mixamorig:Spine1") is None
    assert all(target.startswith("mixamorig:") for target in mixamo.bones.values())


def _bvh_hierarchy(path):
    """BVH joint name -> parent joint name (None for the root), from the file's HIERARCHY section."""
    parents, stack, pending = {}, [], None
    for line in path.read_text().splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] in ("ROOT", "JOINT"):
            pending = words[1]
            parents[pending] = stack[-1] if stack else None
        elif words[0] == "End":
            pending = None
        elif words[0] == "{":
            stack.append(pending)
        elif words[0] == "}":
            stack.pop()
        elif words[0] == "MOTION":
            break
    return parents


def test_cmu_map_fits_the_real_cmu_skeleton():
    if not CMU_BVH.is_file():
        pytest.skip(f"the CMU walk is not at {CMU_BVH} (only development checkouts next to ../shared have it)")
    hierarchy = _bvh_hierarchy(CMU_BVH)
    assert len(hierarchy) == 31 and hierarchy["LeftKnee"] == "LeftHip"
    assert maps.hierarchy_errors(maps.load_map("cmu_bvh"), hierarchy) == []


def test_hierarchy_errors_name_missing_bones_and_broken_chains():
    parents = {"root": None, "thigh": "root", "shin": "thigh"}
    bone_map = maps.BoneMap("test", "a leg", {"Hips": "root", "Thigh.L": "shin", "Shin.L": "thigh", "Foot.L": "foot"})
    errors = maps.hierarchy_errors(bone_map, parents)
    assert errors == [
        "test: bones['Shin.L']: 'thigh' is not below 'shin' (the bone of its walker ancestor 'Thigh.L') in the rig",
        "test: bones['Foot.L']: the rig has no bone 'foot'",
    ]


def _write(tmp_path, document, name="bad.json"):
    path = tmp_path / name
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    return path


_GOOD = {"format": "video_animation_studio.bone_map", "version": 1, "rig": "test rig", "bones": {"Hips": "pelvis"}}


@pytest.mark.parametrize("change, message", [
    ({"format": "something.else"}, "'format' must be 'video_animation_studio.bone_map'"),
    ({"version": 2}, "'version' 2 is not supported"),
    ({"rig": ""}, "'rig' must say which rig"),
    ({"bones": {}}, "'bones' must be a non-empty object"),
    ({"bones": {"Pelvis": "pelvis"}}, "bones['Pelvis']: not a sample walker bone"),
    ({"bones": {"Hips": 3}}, "bones['Hips']: the rig's bone name must be a non-empty string, got 3"),
    ({"bones": {"Hips": "pelvis", "Spine": "pelvis"}}, "bones['Spine']: 'pelvis' is already the bone of 'Hips'"),
])
def test_bad_map_files_are_refused_naming_the_file_and_entry(tmp_path, change, message):
    path = _write(tmp_path, {**_GOOD, **change})
    with pytest.raises(maps.BoneMapError, match=re.escape(f"{path}: {message}")):
        maps.load_map(path)


def test_unreadable_or_missing_map_files_are_refused(tmp_path):
    with pytest.raises(maps.BoneMapError, match=r"bad\.json: not a readable JSON file"):
        maps.load_map(_write(tmp_path, "{not json"))
    with pytest.raises(maps.BoneMapError, match=r"no_such_rig\.json: no such bone map \(shipped maps: cmu_bvh, cmu_cgspeed, mixamo, rigify_metarig\)"):
        maps.load_map("no_such_rig")
    assert maps.load_map(_write(tmp_path, _GOOD, "good.json")).translate("Hips") == "pelvis"
