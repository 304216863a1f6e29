"""Which bone plays which part of the body, on real rigs: the CMU walk's skeleton in its own names,
in other rigs' names and nameless, mirrored; the sample walker in other names, rest poses, axes
and units; and rigs that are no body. Nothing but names, parents and rest geometry goes in."""
import glob
import json
import os
import re
import sys

import numpy as np
import pytest

from skeleton_scenes import load_walk
from video_animation_studio.sample_rigs import humanoid, maps
from video_animation_studio.sample_rigs.body_names import name_kind
from video_animation_studio.sample_rigs.body_roles import ROLES, BodyRoles, recognise
from video_animation_studio.solver.geometry import rotation_from_vector

# The CMU skeleton's bones as the body sees them (role, side), in the file's names.
CMU_ROLES = {
    "Hips": ("pelvis", None), "lowerback": ("spine", None), "Chest": ("spine", None), "Chest2": ("chest", None),
    "lowerneck": ("neck", None), "Neck": ("neck", None), "Head": ("head", None),
}
for _s, _side in (("L", "Left"), ("R", "Right")):
    CMU_ROLES.update({
        f"{_s}HipJoint": ("offset", _s), f"{_side}Hip": ("thigh", _s), f"{_side}Knee": ("shin", _s),
        f"{_side}Ankle": ("foot", _s), f"{_side}Toe": ("toe", _s), f"{_side}Collar": ("clavicle", _s),
        f"{_side}Shoulder": ("upper_arm", _s), f"{_side}Elbow": ("forearm", _s), f"{_side}Wrist": ("hand", _s),
        f"{_s.lower()}hand": ("offset", _s), f"{_s}Fingers": (None, None), f"{_s}Thumb": (None, None),
    })

# The CMU skeleton renamed: the cgspeed conversion's names, Mixamo's (a numbered namespace, and
# made-up names where Mixamo has no such bone) and the Unreal mannequin's.
CGSPEED = {"Hips": "Hips", "lowerback": "LowerBack", "Chest": "Spine", "Chest2": "Spine1", "lowerneck": "Neck",
           "Neck": "Neck1", "Head": "Head"}
MIXAMO = {"Hips": "Hips", "lowerback": "Spine", "Chest": "Spine1", "Chest2": "Spine2", "lowerneck": "Neck",
          "Neck": "Neck1", "Head": "Head"}
UNREAL = {"Hips": "pelvis", "lowerback": "spine_01", "Chest": "spine_02", "Chest2": "spine_03", "lowerneck": "neck_01",
          "Neck": "neck_02", "Head": "head"}
for _s, _side in (("L", "Left"), ("R", "Right")):
    _cmu = [f"{_s}HipJoint", f"{_side}Hip", f"{_side}Knee", f"{_side}Ankle", f"{_side}Toe", f"{_side}Collar",
            f"{_side}Shoulder", f"{_side}Elbow", f"{_side}Wrist", f"{_s.lower()}hand", f"{_s}Fingers", f"{_s}Thumb"]
    CGSPEED.update(zip(_cmu, [f"{_s}HipJoint"] + [_side + n for n in (
        "UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm", "ForeArm", "Hand", "FingerBase", "HandIndex1")] + [f"{_s}Thumb"]))
    MIXAMO.update(zip(_cmu, [_side + n for n in ("HipJoint", "UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm",
                                                 "ForeArm", "Hand", "HandBase", "HandMiddle1", "HandThumb1")]))
    UNREAL.update(zip(_cmu, [n + "_" + _s.lower() for n in ("hip_joint", "thigh", "calf", "foot", "ball", "clavicle",
                                                            "upperarm", "lowerarm", "hand", "palm", "middle_01", "thumb_01")]))
MIXAMO = {cmu: "mixamorig1:" + name for cmu, name in MIXAMO.items()}
# Where a map or the names cannot say that CMU's hand base is an offset, it stays outside the body.
NO_HAND_BASE = {**CMU_ROLES, "lhand": (None, None), "rhand": (None, None)}


@pytest.fixture(scope="module")
def cmu():
    """(names, parents, heads, tails) of the CMU walk's skeleton as Blender imports it."""
    skeleton = load_walk(step=10**6).skeleton
    return list(skeleton.names), skeleton.parents, skeleton.heads, skeleton.tails


def walker(names=None):
    """(names, parents, heads, tails) of the sample walker, renamed by ``names`` (walker name -> name)."""
    own, parents, heads, tails, _ = humanoid.rest_arrays()
    return [names[n] if names else n for n in own], parents, heads.copy(), tails.copy()


def _by_name(result: BodyRoles, names):
    return {name: (role, side) for name, role, side in zip(names, result.role, result.side)}


def _mirrored(expected):
    flip = {"L": "R", "R": "L", None: None}
    return {name: (role, flip[side]) for name, (role, side) in expected.items()}


def _walker_expected():
    parts = {"Hips": "pelvis", "Spine": "spine", "Chest": "chest", "Neck": "neck", "Head": "head", "Shoulder": "clavicle",
             "UpperArm": "upper_arm", "LowerArm": "forearm", "Hand": "hand", "Thigh": "thigh", "Shin": "shin",
             "Foot": "foot", "Toe": "toe"}
    return {name: (parts[name.split(".")[0]], name[-1] if "." in name else None) for name in humanoid.NAMES}


def test_cmu_bvh_names_give_every_bone_its_part(cmu):
    names, parents, heads, tails = cmu
    result = recognise(names, parents, heads, tails)
    assert result.humanoid and result.source == "CMU BVH names" and result.reason == ""
    assert _by_name(result, names) == CMU_ROLES
    assert result.names == tuple(names) and set(result.role) <= set(ROLES) | {None}
    assert result.summary() == "Humanoid (CMU BVH names): 27 of 31 bones mapped; not mapped: LFingers, LThumb, RFingers, RThumb"


@pytest.mark.parametrize("renaming, source, expected", [
    (CGSPEED, "CMU BVH names (cgspeed)", CMU_ROLES),
    (MIXAMO, "Mixamo names", NO_HAND_BASE),
    (UNREAL, "naming patterns", NO_HAND_BASE),
    (None, "chain topology", NO_HAND_BASE),
], ids=["cgspeed", "mixamo", "unreal", "topology"])
@pytest.mark.parametrize("mirror", [False, True], ids=["as_filmed", "mirrored"])
def test_cmu_skeleton_in_other_names_or_none_mirrored_or_not(cmu, renaming, source, expected, mirror):
    names, parents, heads, tails = cmu
    renamed = [renaming[n] for n in names] if renaming else ["Bone"] + [f"Bone.{i:03d}" for i in range(1, len(names))]
    if mirror:
        heads, tails = heads * (-1.0, 1.0, 1.0), tails * (-1.0, 1.0, 1.0)
    result = recognise(renamed, parents, heads, tails)
    sides_noted = mirror and renaming is not None
    assert result.source == source + (", sides swapped to match the geometry" if sides_noted else "")
    # The sides follow the geometry: a mirrored Left* bone is on the character's right.
    assert _by_name(result, names) == (_mirrored(expected) if mirror else expected)


def test_unreal_mannequin_extras_stay_outside_the_body(cmu):
    """The mannequin's root at the floor, its IK bones and twist bones are no part of the body."""
    names, parents, heads, tails = cmu
    renamed = [UNREAL[n] for n in names]
    n = len(names)
    extra = {"root": (-1, [0.0, 0.0, 0.0], [0.0, 0.1, 0.0]), "ik_foot_root": (n, [0.0, 0.0, 0.0], [0.0, 0.0, 0.1])}
    for s in "lr":
        thigh, upper = renamed.index(f"thigh_{s}"), renamed.index(f"upperarm_{s}")
        extra[f"ik_foot_{s}"] = (n + 1, heads[renamed.index(f"foot_{s}")], tails[renamed.index(f"foot_{s}")])
        extra[f"thigh_twist_01_{s}"] = (thigh, (heads[thigh] + tails[thigh]) / 2, tails[thigh])
        extra[f"upperarm_twist_01_{s}"] = (upper, (heads[upper] + tails[upper]) / 2, tails[upper])
    parents = np.where(np.asarray(parents) < 0, n, parents)
    all_names = renamed + list(extra)
    all_parents = list(parents) + [p for p, _, _ in extra.values()]
    all_heads = np.vstack([heads] + [h for _, h, _ in extra.values()])
    all_tails = np.vstack([tails] + [t for _, _, t in extra.values()])
    result = recognise(all_names, all_parents, all_heads, all_tails)
    assert result.source == "naming patterns"
    got = _by_name(result, all_names)
    assert {cmu_name: got[name] for cmu_name, name in UNREAL.items()} == NO_HAND_BASE
    assert all(got[name] == (None, None) for name in extra)


@pytest.mark.parametrize("map_name, source", [
    (None, "sample walker names"), ("mixamo", "Mixamo names"), ("rigify_metarig", "Rigify metarig names"),
    ("cmu_bvh", "CMU BVH names"), ("cmu_cgspeed", "CMU BVH names (cgspeed)"),
])
def test_sample_walker_in_its_own_and_the_shipped_maps_names(map_name, source):
    bone_map = maps.load_map(map_name).bones if map_name else None
    names, parents, heads, tails = walker(bone_map)
    result = recognise(names, parents, heads, tails)
    assert result.source == source
    assert _by_name(result, humanoid.NAMES) == _walker_expected()
    assert result.summary() == f"Humanoid ({source}): 21 of 21 bones mapped"


def _arms_rotated(heads, tails, degrees):
    """The walker with its arms swung out sideways by ``degrees`` about the shoulder joints."""
    heads, tails = heads.copy(), tails.copy()
    for side, sign in (("L", 1.0), ("R", -1.0)):
        shoulder = humanoid.NAMES.index(f"UpperArm.{side}")
        turn = rotation_from_vector(np.array([0.0, -sign, 0.0]) * np.radians(degrees))
        joint = heads[shoulder].copy()
        for part in ("UpperArm", "LowerArm", "Hand"):
            i = humanoid.NAMES.index(f"{part}.{side}")
            heads[i], tails[i] = joint + turn @ (heads[i] - joint), joint + turn @ (tails[i] - joint)
    return heads, tails


Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@pytest.mark.parametrize("pose", [0.0, 45.0, 90.0], ids=["arms_down", "a_pose", "t_pose"])
@pytest.mark.parametrize("axes, scale", [(np.eye(3), 1.0), (Y_UP, 100.0)], ids=["z_up_metres", "y_up_centimetres"])
@pytest.mark.parametrize("named", [True, False], ids=["walker_names", "topology"])
def test_sample_walker_in_a_and_t_poses_other_axes_and_units(pose, axes, scale, named):
    names, parents, heads, tails = walker()
    heads, tails = _arms_rotated(heads, tails, pose)
    if pose == 90.0:
        hand = humanoid.NAMES.index("Hand.L")
        assert tails[hand, 0] > 0.75 and abs(tails[hand, 2] - 1.42) < 0.03, "the T-pose holds the arms out level"
    heads, tails = scale * heads @ axes.T, scale * tails @ axes.T
    names = names if named else [f"Bone.{i:03d}" for i in range(len(names))]
    result = recognise(names, parents, heads, tails)
    assert result.source == ("sample walker names" if named else "chain topology")
    assert _by_name(result, humanoid.NAMES) == _walker_expected()


def test_a_single_torso_bone_is_the_chest():
    names, parents, heads, tails = walker()
    keep = [i for i, n in enumerate(names) if n != "Spine"]
    new = {old: k for k, old in enumerate(keep)}
    parents = [new.get(parents[i], 0) if parents[i] >= 0 else -1 for i in keep]
    names = [names[i] for i in keep]
    result = recognise(names, parents, heads[keep], tails[keep])
    assert result.source == "sample walker names" and "spine" not in result.role
    assert _by_name(result, names) == {n: v for n, v in _walker_expected().items() if n != "Spine"}


def test_feet_pointing_down_leave_the_names_sides_and_the_topology_guessing():
    names, parents, heads, tails = walker()
    for side in "LR":
        foot, toe = humanoid.NAMES.index(f"Foot.{side}"), humanoid.NAMES.index(f"Toe.{side}")
        tails[foot] = heads[toe] = heads[foot] - (0.0, 0.0, 0.05)
        tails[toe] = heads[toe] - (0.0, 0.0, 0.02)
    named = recognise(names, parents, heads, tails)
    assert named.source == "sample walker names" and _by_name(named, names) == _walker_expected()
    nameless = recognise([f"Bone.{i:03d}" for i in range(21)], parents, heads, tails)
    assert nameless.source == "chain topology, sides guessed (the feet do not show which way the body faces)"
    # The guess is Blender's and BVH's convention, +X the character's left, which is the walker's.
    assert _by_name(nameless, names) == _walker_expected()


def test_mixamo_rig_with_fingers_and_end_bones_names_what_it_leaves_out():
    mixamo = maps.load_map("mixamo").bones
    names, parents, heads, tails = walker(mixamo)
    parents, heads, tails = list(parents), list(heads), list(tails)

    def add(name, parent, length=(0.0, 0.0, -0.03)):
        i = names.index(parent)
        names.append(name), parents.append(i), heads.append(tails[i]), tails.append(tails[i] + np.array(length))

    add("mixamorig:HeadTop_End", "mixamorig:Head", (0.0, 0.0, 0.05))
    for side in ("Left", "Right"):
        add(f"mixamorig:{side}Toe_End", f"mixamorig:{side}ToeBase", (0.0, -0.03, 0.0))
        for finger in ("Index", "Thumb"):
            parent = f"mixamorig:{side}Hand"
            for k in (1, 2, 3):
                add(f"mixamorig:{side}Hand{finger}{k}", parent)
                parent = names[-1]
    result = recognise(names, parents, np.array(heads), np.array(tails))
    assert result.source == "Mixamo names"
    assert _by_name(result, names) == {**{mixamo[n]: v for n, v in _walker_expected().items()},
                                       **{n: (None, None) for n in names[21:]}}
    assert result.summary() == (
        "Humanoid (Mixamo names): 21 of 36 bones mapped; not mapped: mixamorig:HeadTop_End, mixamorig:LeftToe_End, "
        "mixamorig:LeftHandIndex1, mixamorig:LeftHandIndex2, mixamorig:LeftHandIndex3, mixamorig:LeftHandThumb1, "
        "mixamorig:LeftHandThumb2, mixamorig:LeftHandThumb3, ...")


def test_a_forced_map_is_used_alone():
    mixamo = maps.load_map("mixamo")
    names, parents, heads, tails = walker(mixamo.bones)
    assert recognise(names, parents, heads, tails, bone_map="mixamo").source == "Mixamo names"
    assert recognise(names, parents, heads, tails, bone_map=mixamo.inverse()).source == "Mixamo names"
    wrong = recognise(names, parents, heads, tails, bone_map="rigify_metarig")
    assert not wrong.humanoid and wrong.source == "" and set(wrong.role) == {None}
    assert wrong.reason == "the rigify_metarig map's bone for the head, 'spine.006', is not in the rig, nor are 12 more of its bones"
    with pytest.raises(maps.BoneMapError, match="no such bone map"):
        recognise(names, parents, heads, tails, bone_map="no_such_rig")


def test_a_users_map_file_with_roles_of_its_own(tmp_path):
    """A rig with a hip offset bone of its own that no walker bone maps onto."""
    names, parents, heads, tails = walker({n: "my_" + n.replace(".", "_") for n in humanoid.NAMES})
    hips, thigh = names.index("my_Hips"), names.index("my_Thigh_L")
    names, parents = names + ["my_HipOffset_L"], np.append(parents, hips)
    heads, tails = np.vstack([heads, heads[hips]]), np.vstack([tails, heads[thigh]])
    parents[thigh] = len(names) - 1
    document = {"format": "video_animation_studio.bone_map", "version": 1, "rig": "my rig",
                "bones": {n: "my_" + n.replace(".", "_") for n in humanoid.NAMES}, "roles": {"my_HipOffset_L": "offset"}}
    path = tmp_path / "my_rig.json"
    path.write_text(json.dumps(document))
    result = recognise(names, parents, heads, tails, bone_map=path)
    assert result.source == "names of the 'my_rig' bone map"
    assert _by_name(result, names)["my_HipOffset_L"] == ("offset", "L")
    document["roles"] = {"my_HipOffset_L": "tail"}
    path.write_text(json.dumps(document))
    with pytest.raises(maps.BoneMapError, match=r"roles\['my_HipOffset_L'\]: 'tail' is not a body role"):
        recognise(names, parents, heads, tails, bone_map=path)


_BIPED = {"Hips": "Pelvis", "Shoulder": "Clavicle", "Shin": "Calf", "LowerArm": "Forearm", "Toe": "Toe0"}


def _biped(name):
    """3ds Max Biped's names: 'Bip01 L Calf'."""
    part, _, side = name.partition(".")
    return " ".join(["Bip01"] + ([side] if side else []) + [_BIPED.get(part, part)])


def _left_prefix(name):
    part, _, side = name.partition(".")
    return {"L": "left_", "R": "right_", "": ""}[side] + part.lower()


def _dash_suffix(name):
    part, _, side = name.partition(".")
    return part + ("-" + side.lower() if side else "")


@pytest.mark.parametrize("rename", [_biped, _left_prefix, _dash_suffix], ids=["3ds_max_biped", "left_prefix", "dash_suffix"])
def test_naming_patterns_in_other_conventions(rename):
    names, parents, heads, tails = walker({n: rename(n) for n in humanoid.NAMES})
    result = recognise(names, parents, heads, tails)
    assert result.source == "naming patterns"
    assert _by_name(result, humanoid.NAMES) == _walker_expected()


@pytest.mark.parametrize("name, kind", [
    ("LeftUpLeg", ("thigh", True, "L")), ("RightLeg", ("shin", True, "R")), ("calf_l", ("shin", True, "L")),
    ("LeftKnee", ("shin", False, "L")), ("lowerarm_r", ("forearm", True, "R")), ("Left Elbow", ("forearm", False, "L")),
    ("upper_arm.L", ("upper_arm", True, "L")), ("L_Wrist", ("hand", False, "L")), ("ball_r", ("toe", True, "R")),
    ("mixamorig:LeftHandIndex1", (None, True, "L")), ("mixamorig:HeadTop_End", (None, True, None)),
    ("upperarm_twist_01_l", (None, True, "L")), ("ik_foot_l", (None, True, "L")), ("LHipJoint", ("offset", True, "L")),
    ("Hips", (None, False, None)), ("LeftShoulder", ("shoulder", True, "L")), ("thigh.r", ("thigh", True, "R")),
])
def test_name_patterns(name, kind):
    assert name_kind(name) == kind


def _chain(n):
    heads = np.array([[0.0, 0.0, 0.2 * i] for i in range(n)])
    return [f"Bone.{i:03d}" for i in range(n)], np.arange(n) - 1, heads, heads + (0.0, 0.0, 0.2)


def _quadruped():
    """A four-legged animal: hips with hind legs and a tail, a level spine to a chest with
    forelegs and a neck reaching forward to the head; nameless."""
    bones = [  # name, parent, head, tail
        ("hips", None, (0, 0.5, 1.0), (0, 0.3, 1.0)), ("spine", "hips", (0, 0.3, 1.0), (0, -0.3, 1.0)),
        ("chest", "spine", (0, -0.3, 1.0), (0, -0.5, 1.0)), ("neck", "chest", (0, -0.5, 1.0), (0, -0.8, 1.3)),
        ("head", "neck", (0, -0.8, 1.3), (0, -1.0, 1.3)), ("tail", "hips", (0, 0.5, 1.0), (0, 1.2, 0.8)),
    ]
    for side, x in (("L", 0.15), ("R", -0.15)):
        bones += [(f"hind_upper.{side}", "hips", (x, 0.5, 1.0), (x, 0.55, 0.5)),
                  (f"hind_lower.{side}", f"hind_upper.{side}", (x, 0.55, 0.5), (x, 0.5, 0.05)),
                  (f"hind_foot.{side}", f"hind_lower.{side}", (x, 0.5, 0.05), (x, 0.4, 0.0)),
                  (f"fore_upper.{side}", "chest", (x, -0.5, 1.0), (x, -0.5, 0.5)),
                  (f"fore_lower.{side}", f"fore_upper.{side}", (x, -0.5, 0.5), (x, -0.5, 0.05)),
                  (f"fore_foot.{side}", f"fore_lower.{side}", (x, -0.5, 0.05), (x, -0.6, 0.0))]
    names = [b[0] for b in bones]
    return ([f"Bone.{i:03d}" for i in range(len(bones))], [names.index(b[1]) if b[1] else -1 for b in bones],
            np.array([b[2] for b in bones], dtype=float), np.array([b[3] for b in bones], dtype=float))


@pytest.mark.parametrize("rig, reason", [
    (_chain(5), "the bones form one chain without branches, so there are no two leg chains below the root"),
    (_chain(1), "a single bone is not a body"),
    (_quadruped(), "the legs do not hang below the hips, opposite the head (not an upright body)"),
], ids=["five_bone_chain", "single_bone", "quadruped"])
def test_rigs_that_are_no_body_say_why_and_turn_the_body_model_off(rig, reason):
    result = recognise(*rig)
    assert not result.humanoid and result.source == "" and result.reason == reason
    assert result.role == (None,) * len(rig[0]) and result.side == (None,) * len(rig[0])
    assert result.summary() == f"Not a humanoid: {reason}; the body model is off"


def test_odd_input_gets_a_result_and_no_bones_an_error():
    names, parents, heads, tails = walker()
    cases = {
        "heads (20, 3)": (names, parents, heads[:-1], tails),
        "not all finite": (names, parents, heads, np.where(tails > 1.7, np.nan, tails)),
        "not another of the bones": (names, np.where(parents < 0, 40, parents), heads, tails),
        "loop": (names, np.where(parents < 0, 4, parents), heads, tails),
        "not numbers": (names, ["a"] * len(names), heads, tails),
        "sit at one point": (names, parents, np.zeros_like(heads), np.zeros_like(tails)),
        "nothing rises above the chest": (names, parents, np.where(np.arange(21)[:, None] == 4, heads[0], heads),
                                          np.where(np.arange(21)[:, None] == 4, heads[0], tails)),
    }
    for what, rig in cases.items():
        result = recognise(*rig)
        assert not result.humanoid and what in result.reason, (what, result.reason)
    with pytest.raises(ValueError, match="at least one bone"):
        recognise([], [], np.zeros((0, 3)), np.zeros((0, 3)))


def test_an_upper_body_in_mixamo_names_has_no_legs():
    """Most of the Mixamo map's bones are there, but the reason is the rig's, not its names': its
    chest, carrying two like chains, could be the root of two legs but has no spine above it."""
    names, parents, heads, tails = walker(maps.load_map("mixamo").bones)
    keep = [i for i, n in enumerate(humanoid.NAMES) if not n.startswith(("Thigh", "Shin", "Foot", "Toe"))]
    new = {old: k for k, old in enumerate(keep)}
    result = recognise([names[i] for i in keep], [new.get(parents[i], -1) for i in keep], heads[keep], tails[keep])
    assert not result.humanoid
    assert result.reason == "no two leg chains below the root with a spine rising between them to a chest that carries two arms"


def test_random_trees_never_raise():
    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(1, 40))
        parents = np.array([-1] + [int(rng.integers(0, i)) for i in range(1, n)])
        heads = rng.normal(size=(n, 3)) * rng.choice([0.0, 1e-9, 1.0, 1e3])
        tails = heads + rng.normal(size=(n, 3)) * rng.choice([0.0, 1.0])
        result = recognise([f"b{i}" for i in range(n)], parents, heads, tails)
        assert len(result.role) == len(result.side) == n
        assert result.humanoid or (result.reason and result.summary().startswith("Not a humanoid: "))


def test_cgspeed_map_covers_the_walker_and_fits_the_cmu_skeleton(cmu):
    bone_map = maps.load_map("cmu_cgspeed")
    assert set(bone_map.bones) == set(humanoid.NAMES) and len(set(bone_map.bones.values())) == len(humanoid.NAMES)
    names, parents, _, _ = cmu
    renamed = [CGSPEED[n] for n in names]
    hierarchy = {name: (renamed[p] if p >= 0 else None) for name, p in zip(renamed, parents)}
    assert maps.hierarchy_errors(bone_map, hierarchy) == []
    assert set(bone_map.roles) <= set(renamed)
    assert set(maps.load_map("cmu_bvh").roles) <= set(names)


def _rigify_metarig(relative):
    """(names, parents, heads, tails) of one of the metarigs Rigify ships inside the bpy wheel, read
    from its script's edit_bones lines (the solver tests never import bpy)."""
    found = [path for entry in sys.path for path in glob.glob(
        os.path.join(entry, "bpy", "*", "scripts", "addons_core", "rigify", "metarigs", relative))]
    if not found:
        pytest.skip(f"Rigify's metarigs/{relative} not found: it ships in the bpy wheel (make venvs)")
    names, parent_names, heads, tails = [], [], [], []
    for line in open(found[0], encoding="utf-8"):
        if created := re.search(r"arm\.edit_bones\.new\('([^']+)'\)", line):
            names.append(created.group(1))
            parent_names.append(None)
        elif point := re.search(r"bone\.(head|tail) = (.*)", line):
            (heads if point.group(1) == "head" else tails).append([float(v) for v in point.group(2).split(",")])
        elif parent := re.search(r"bone\.parent = arm\.edit_bones\[bones\['([^']+)'\]\]", line):
            parent_names[-1] = parent.group(1)
    return names, [names.index(p) if p else -1 for p in parent_names], np.array(heads), np.array(tails)


@pytest.mark.parametrize("metarig", ["human.py", "Basic/basic_human.py"])
def test_rigify_human_metarigs_by_their_names_and_nameless_alike(metarig):
    """Blender's own metarigs, face, fingers, heels, breasts and pelvis bones included: the names
    and the chain topology give the same 23 bones of the body."""
    names, parents, heads, tails = _rigify_metarig(metarig)
    by_names = recognise(names, parents, heads, tails)
    nameless = recognise([f"Bone.{i:03d}" for i in range(len(names))], parents, heads, tails)
    assert by_names.source == "Rigify metarig names" and nameless.source == "chain topology"
    expected = {"spine": ("pelvis", None), "spine.001": ("spine", None), "spine.002": ("spine", None),
                "spine.003": ("chest", None), "spine.004": ("neck", None), "spine.005": ("neck", None),
                "spine.006": ("head", None)}
    for s in "LR":
        expected.update({f"{bone}.{s}": (part, s) for bone, part in (
            ("shoulder", "clavicle"), ("upper_arm", "upper_arm"), ("forearm", "forearm"), ("hand", "hand"),
            ("thigh", "thigh"), ("shin", "shin"), ("foot", "foot"), ("toe", "toe"))})
    for result in (by_names, nameless):
        got = _by_name(result, names)
        assert {name: got[name] for name in expected} == expected
        assert sum(role is not None for role in result.role) == len(expected)


@pytest.mark.parametrize("metarig", ["Basic/basic_quadruped.py", "Animals/cat.py", "Animals/horse.py",
                                     "Animals/wolf.py", "Animals/bird.py", "Animals/shark.py"])
def test_rigify_animal_metarigs_are_no_humanoids(metarig):
    names, parents, heads, tails = _rigify_metarig(metarig)
    for named in (names, [f"Bone.{i:03d}" for i in range(len(names))]):
        result = recognise(named, parents, heads, tails)
        assert not result.humanoid and result.reason, metarig
