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

    strip = keying.solve_strip(rig)
    bag = strip.action.layers[0].strips[0].channelbag(strip.action_slot)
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


def _hand_keyed(bpy, rig):
    """The animator's own keys on Hips and Shin.L (frames 1, 5, 10, one with Bezier handles moved,
    one constant), and a cyclic curve on Thigh.L; returns their action."""
    for name, keys in (("Hips", ((1, 0.3), (5, 0.1), (10, 0.2))), ("Shin.L", ((5, -0.4), (10, -0.6))), ("Thigh.L", ((1, 0.0), (4, 0.5)))):
        bone = rig.pose.bones[name]
        bone.rotation_mode = "XYZ"
        for frame, angle in keys:
            bone.rotation_euler = (angle, 0.0, 0.0)
            bone.keyframe_insert("rotation_euler", frame=frame)
    action = rig.animation_data.action
    bag = action.layers[0].strips[0].channelbag(rig.animation_data.action_slot)
    hips = bag.fcurves.find('pose.bones["Hips"].rotation_euler', index=0)
    hips.keyframe_points[1].handle_right_type = 'FREE'
    hips.keyframe_points[1].handle_right = (6.0, 0.4)
    hips.keyframe_points[2].interpolation = 'CONSTANT'
    bag.fcurves.find('pose.bones["Thigh.L"].rotation_euler', index=0).modifiers.new('CYCLES')
    return action


def _snapshot(action):
    """Every key of every F-curve of ``action``, bit for bit: (path, index) -> (co, handles, interpolation)."""
    out = {}
    for bag in action.layers[0].strips[0].channelbags:
        for fcurve in bag.fcurves:
            points = fcurve.keyframe_points
            arrays = []
            for attribute in ("co", "handle_left", "handle_right"):
                values = np.empty(2 * len(points), dtype=np.float32)
                points.foreach_get(attribute, values)
                arrays.append(values.tobytes())
            out[fcurve.data_path, fcurve.array_index] = (*arrays, tuple(k.interpolation for k in points),
                                                         tuple(m.type for m in fcurve.modifiers))
    return out


def _evaluated(bpy, rig, frames, names):
    return np.array([[_basis(bpy, rig, frame, name) for name in names] for frame in frames])


def test_the_solve_keys_its_own_action_and_the_animators_keys_survive_it_and_clear_bit_for_bit(blender):
    bpy = blender
    keying = installed("keying")
    rig = add_rig(bpy)
    names = [b[0] for b in CHAIN]
    mine = _hand_keyed(bpy, rig)
    before = _snapshot(mine)
    scene_frames = range(bpy.context.scene.frame_start, bpy.context.scene.frame_end + 1, 7)
    evaluated_before = _evaluated(bpy, rig, scene_frames, names)
    at_four = _evaluated(bpy, rig, [4], names)
    frames = np.array([4, 5, 6])
    R = _rotations(np.random.default_rng(4), (3, len(names)))
    keying.key_pose(rig, frames, names, R, np.zeros((3, len(names), 3)), {"Hips"}, np.ones(3))

    anim = rig.animation_data
    assert anim.action is None and [t.name for t in anim.nla_tracks] == [keying.PUSHED_TRACK, keying.SOLVE_TRACK]
    assert anim.nla_tracks[0].strips[0].action == mine and keying.solve_strip(rig).action.name == "Rig Solve"
    assert _snapshot(mine) == before
    # Where the solve ran, its pose; outside it (frame 1, 10 and the cyclic curve's later turns) the animator's, as before.
    for f, frame in enumerate(frames):
        for b, name in enumerate(names):
            np.testing.assert_allclose(_basis(bpy, rig, int(frame), name)[:3, :3], R[f, b], atol=2e-6)
    outside = [i for i, frame in enumerate(scene_frames) if not 4 <= frame <= 6]
    np.testing.assert_allclose(_evaluated(bpy, rig, scene_frames, names)[outside], evaluated_before[outside], atol=1e-6)

    # A re-solve of 5-7 replaces the solve's keys on 5 and 6 and keeps its 4; the animator's are untouched.
    keying.key_pose(rig, [5, 6, 7], names, np.tile(np.eye(3), (3, len(names), 1, 1)))
    fcurve = keying.channelbag(rig).fcurves.find('pose.bones["Hips"].rotation_euler', index=0)
    assert [k.co[0] for k in fcurve.keyframe_points] == [4.0, 5.0, 6.0, 7.0]
    assert [k.co[1] for k in fcurve.keyframe_points][1:] == [0.0, 0.0, 0.0]
    assert _snapshot(mine) == before and len(anim.nla_tracks) == 2
    strip = keying.solve_strip(rig)
    assert (strip.frame_start, strip.frame_end, strip.action_frame_start, strip.action_frame_end) == (4, 7, 4, 7)
    keying.remove_keys(rig, [4], names)
    assert (strip.frame_start, strip.frame_end, strip.action_frame_start, strip.action_frame_end) == (5, 7, 5, 7)
    np.testing.assert_allclose(_evaluated(bpy, rig, [4], names), at_four, atol=1e-6)

    # Clearing every frame left leaves the scene as it was: the animator's action active, no tracks.
    removed = keying.remove_keys(rig, [5, 6, 7], names)
    assert removed > 0 and keying.solve_strip(rig) is None and "Rig Solve" not in bpy.data.actions
    assert anim.action == mine and len(anim.nla_tracks) == 0 and keying.RESIDUAL_PROPERTY not in rig
    assert _snapshot(mine) == before
    np.testing.assert_allclose(_evaluated(bpy, rig, scene_frames, names), evaluated_before, atol=1e-6)


def test_an_action_the_animator_made_after_the_solve_goes_under_it_on_the_next(blender):
    """Keys set by hand after a solve go to a new active action, on top of the solve; the next solve
    pushes that under its own track too, so the solved frames show the solve."""
    bpy = blender
    keying = installed("keying")
    rig = add_rig(bpy, CHAIN[:1])
    keying.key_pose(rig, [1, 2], ["Hips"], np.tile(np.eye(3), (2, 1, 1, 1)))
    hips = rig.pose.bones["Hips"]
    hips.rotation_mode = "XYZ"
    hips.rotation_euler = (0.5, 0.0, 0.0)
    hips.keyframe_insert("rotation_euler", frame=2)
    later = rig.animation_data.action
    assert later is not None and not later.get(keying.SOLVE_MARK)
    R = _rotations(np.random.default_rng(5), (1, 1))
    keying.key_pose(rig, [2], ["Hips"], R)
    tracks = rig.animation_data.nla_tracks
    assert [t.name for t in tracks] == [keying.PUSHED_TRACK, keying.SOLVE_TRACK] and tracks[0].strips[0].action == later
    np.testing.assert_allclose(_basis(bpy, rig, 2, "Hips")[:3, :3], R[0, 0], atol=2e-6)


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
    assert keying.channelbag(rig, create=False) is None, "every key removed: the solve's action goes"
