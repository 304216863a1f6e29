"""Bulk keyframe writing through the action slot's channelbag, in each bone's rotation mode."""
import numpy as np
import pytest

from scene_helpers import CHAIN, add_rig, installed

MODES = ("QUATERNION", "AXIS_ANGLE", "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def _rotations(rng, shape):
    """Random rotation matrices with angles up to ~170 degrees (past the Euler wrap)."""
    from video_animation_studio.solver.geometry import rotation_from_vector

    w = rng.normal(size=shape + (3,))
    w *= rng.uniform(0.0, 3.0, shape)[..., None] / np.linalg.norm(w, axis=-1, keepdims=True)
    return rotation_from_vector(w)


def _basis(bpy, rig, frame, name):
    bpy.context.scene.frame_set(frame)
    return np.array(rig.pose.bones[name].matrix_basis)


@pytest.mark.parametrize("mode", MODES)
def test_keyed_rotation_is_what_blender_evaluates(blender, mode):
    bpy = blender
    keying = installed("keying")
    rig = add_rig(bpy)
    for bone in rig.pose.bones:
        bone.rotation_mode = mode
    names = [b[0] for b in CHAIN]
    frames = np.array([1, 2, 3, 10])
    R = _rotations(np.random.default_rng(7), (len(frames), len(names)))
    loc = np.random.default_rng(8).normal(size=(len(frames), len(names), 3))
    keying.key_pose(rig, frames, names, R, loc, location_bones={"Hips"}, residual_px=np.array([0.5, 1.0, 2.0, 0.25]))

    for f, frame in enumerate(frames):
        for b, name in enumerate(names):
            M = _basis(bpy, rig, int(frame), name)
            np.testing.assert_allclose(M[:3, :3], R[f, b], atol=2e-6, err_msg=f"{mode} {name} frame {frame}")
            expected_loc = loc[f, b] if name == "Hips" else np.zeros(3)
            np.testing.assert_allclose(M[:3, 3], expected_loc, atol=1e-6)
        assert rig[keying.RESIDUAL_PROPERTY] == pytest.approx([0.5, 1.0, 2.0, 0.25][f])

    anim = rig.animation_data
    bag = anim.action.layers[0].strips[0].channelbag(anim.action_slot)
    channel = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")
    assert bag.fcurves.find(f'pose.bones["Shin.L"].{channel}', index=0) is not None
    assert bag.fcurves.find('pose.bones["Shin.L"].location', index=0) is None, "only root bones get location keys"
    assert bag.fcurves.find(keying.RESIDUAL_PATH).group is None
    assert bag.groups["Shin.L"].channels[0].data_path.startswith('pose.bones["Shin.L"]')


def test_consecutive_frames_stay_continuous(blender):
    bpy = blender
    keying = installed("keying")
    from video_animation_studio.solver.geometry import rotation_from_vector

    # A steady spin past 180 degrees: quaternions must not flip sign, Euler angles must not jump by 360.
    angles = np.linspace(0.0, 1.8 * np.pi, 40)
    R = rotation_from_vector(np.outer(angles, [0.0, 0.0, 1.0]))[:, None]
    for mode, channel, index in (("QUATERNION", "rotation_quaternion", 0), ("XYZ", "rotation_euler", 2)):
        bpy.ops.wm.read_homefile(app_template="")
        rig = add_rig(bpy, CHAIN[:1])
        rig.pose.bones["Hips"].rotation_mode = mode
        keying.key_pose(rig, np.arange(1, 41), ["Hips"], R)
        bag = keying.channelbag(rig)
        co = np.empty(80, dtype=np.float32)
        bag.fcurves.find(f'pose.bones["Hips"].{channel}', index=index).keyframe_points.foreach_get("co", co)
        assert np.abs(np.diff(co[1::2])).max() < 0.2, mode


def test_keys_on_other_frames_are_kept_and_same_frames_replaced(blender):
    bpy = blender
    keying = installed("keying")
    rig = add_rig(bpy)
    hips = rig.pose.bones["Hips"]
    hips.rotation_mode = "XYZ"
    for frame, angle in ((5, 0.1), (10, 0.2)):
        hips.rotation_euler = (angle, 0.0, 0.0)
        hips.keyframe_insert("rotation_euler", frame=frame)
    R = np.tile(np.eye(3), (3, 1, 1, 1))
    keying.key_pose(rig, [4, 5, 6], ["Hips"], R)
    fcurve = keying.channelbag(rig).fcurves.find('pose.bones["Hips"].rotation_euler', index=0)
    keys = [tuple(k.co) for k in fcurve.keyframe_points]
    assert keys == [(4.0, 0.0), (5.0, 0.0), (6.0, 0.0), (10.0, pytest.approx(0.2))]


def test_remove_keys_deletes_only_those_frames(blender):
    bpy = blender
    keying = installed("keying")
    rig = add_rig(bpy)
    names = [b[0] for b in CHAIN]
    R = np.tile(np.eye(3), (4, len(names), 1, 1))
    keying.key_pose(rig, [1, 2, 3, 4], names, R, np.zeros((4, len(names), 3)), {"Hips"}, np.ones(4))
    removed = keying.remove_keys(rig, [2, 3], names)
    # 5 bones x 4 quaternion channels + 3 root location channels + the residual, on 2 frames.
    assert removed == (5 * 4 + 3 + 1) * 2
    fcurve = keying.channelbag(rig).fcurves.find(keying.RESIDUAL_PATH)
    assert [k.co[0] for k in fcurve.keyframe_points] == [1.0, 4.0]


def test_bone_names_with_quotes_backslashes_dots_spaces_and_accents_key_their_own_channels(blender):
    """A name is escaped in every data path: unescaped, 'Arm "L"' keyed a path that resolves to
    nothing, and the bone stayed at rest while the solve reported its residual."""
    bpy = blender
    keying = installed("keying")
    names = ['Hip "root"', 'Back\\Up', "Thigh.L.001", "Left Shin", "Épaule_ß"]
    chain = [(names[0], (0.0, 0.0, 1.0), (0.0, 0.0, 1.2), None), (names[1], (0.0, 0.0, 1.2), (0.0, 0.0, 1.5), names[0]),
             (names[2], (0.1, 0.0, 1.0), (0.1, 0.0, 0.55), names[0]), (names[3], (0.1, 0.0, 0.55), (0.1, 0.0, 0.1), names[2]),
             (names[4], (0.0, 0.0, 1.5), (0.2, 0.0, 1.5), names[1])]
    rig = add_rig(bpy, chain)
    frames = np.array([1, 4])
    R = _rotations(np.random.default_rng(3), (len(frames), len(names)))
    keying.key_pose(rig, frames, names, R, np.zeros((2, len(names), 3)), location_bones={names[0]})
    for f, frame in enumerate(frames):
        for b, name in enumerate(names):
            np.testing.assert_allclose(_basis(bpy, rig, int(frame), name)[:3, :3], R[f, b], atol=2e-6, err_msg=name)
    bag = keying.channelbag(rig)
    assert all(fcurve.is_valid for fcurve in bag.fcurves)
    assert keying.remove_keys(rig, frames, names) == 2 * sum(4 for _ in names) + 2 * 3
    assert len(bag.fcurves) == 0
