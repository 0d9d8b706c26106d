"""Actions on the rig: keyed channels ARE the core's decomposition; read back; previous Actions kept."""

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.blender


@pytest.fixture
def core(addon):
    from hoi_animator.core import anatomy, errors, kinematics, naming, transforms
    from hoi_animator.hoi_addon import actions, rig
    return type("M", (), dict(anatomy=anatomy, errors=errors, kinematics=kinematics, naming=naming,
                              transforms=transforms, actions=actions, rig=rig))


def random_pose(core, frames, seed, offsets=True):
    """Random poses away from gimbal lock (|abduction| < 0.8 rad)."""
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-0.8, 0.8, (frames, 15, 3))
    angles[..., 0] = rng.uniform(-0.5, 1.5, (frames, 15))
    palm = core.transforms.make_transform(
        core.transforms.joint_rotation(rng.uniform(-3.0, 3.0, (frames, 3))),
        rng.uniform(-0.5, 0.5, (frames, 3)))
    root = rng.uniform(-0.003, 0.003, (frames, 5, 3)) if offsets else None
    return core.kinematics.HandPose(palm, angles, root)


def pose_matrices(rig, names):
    return np.array([np.array(rig.pose.bones[n].matrix) for n in names])


@pytest.mark.parametrize("side", ["right", "left"])
def test_frame_set_gives_forward_kinematics(fresh_file, core, side):
    anatomy = core.anatomy.default_anatomy(side)
    rig, _ = core.rig.build_hand(fresh_file, anatomy, location=(0.4, -1.0, 0.2))
    pose = random_pose(core, 6, seed=1 if side == "right" else 2)
    action = core.actions.write_pose_action(rig, pose, frame_start=10)
    assert rig.animation_data.action == action
    expected = core.kinematics.forward_kinematics(anatomy, pose)
    names = core.naming.bone_names("RIGIFY", side)
    for f in range(6):
        fresh_file.scene.frame_set(10 + f)
        assert np.abs(pose_matrices(rig, names) - expected[f]).max() < 1e-5
        # the local channels themselves are the decomposition
        for s in range(1, 16):
            flex, abd, twist = pose.angles[f, s - 1]
            assert tuple(rig.pose.bones[names[s]].rotation_euler) == pytest.approx((flex, twist, abd), abs=1e-6)
        basis = np.array(rig.pose.bones[names[0]].matrix_basis)
        assert np.abs(basis - pose.palm[f]).max() < 1e-5


def test_closed_chain_keys_no_root_locations(fresh_file, core):
    anatomy = core.anatomy.default_anatomy("right")
    rig, _ = core.rig.build_hand(fresh_file, anatomy)
    pose = random_pose(core, 4, seed=3, offsets=False)
    action = core.actions.write_pose_action(rig, pose)
    curves = core.actions._fcurves_of(rig, action)
    # palm: location 3 + quaternion 4; 15 finger bones x 3 Euler channels
    assert len(curves) == 7 + 45
    assert not any(path.endswith(".location") and "hand.R" not in path for path, _ in curves)
    for fc in curves.values():
        assert len(fc.keyframe_points) == 4
        assert [k.co[0] for k in fc.keyframe_points] == [1.0, 2.0, 3.0, 4.0]
        assert all(k.interpolation == 'LINEAR' for k in fc.keyframe_points)
    expected = core.kinematics.forward_kinematics(anatomy, pose)
    names = core.naming.bone_names("RIGIFY", "right")
    fresh_file.scene.frame_set(3)
    assert np.abs(pose_matrices(rig, names) - expected[2]).max() < 1e-5


def test_layered_action_api_on_blender_5(fresh_file, core):
    rig, _ = core.rig.build_hand(fresh_file, core.anatomy.default_anatomy("right"))
    action = core.actions.write_pose_action(rig, random_pose(core, 2, seed=4))
    if bpy.app.version >= (5, 0, 0):
        assert core.actions.uses_layered_actions()
        assert not hasattr(action, "fcurves")
    if core.actions.uses_layered_actions():
        assert rig.animation_data.action_slot == action.slots[0]
        assert len(action.layers) == 1 and len(action.layers[0].strips) == 1
        bag = action.layers[0].strips[0].channelbag(action.slots[0])
        assert {g.name for g in bag.groups} == set(core.naming.bone_names("RIGIFY", "right"))


def test_read_round_trip(fresh_file, core):
    anatomy = core.anatomy.default_anatomy("left", "large")
    rig, _ = core.rig.build_hand(fresh_file, anatomy)
    pose = random_pose(core, 7, seed=5)
    core.actions.write_pose_action(rig, pose, frame_start=-2)
    fresh_file.scene.frame_set(42)
    back = core.actions.read_pose_action(rig)
    assert fresh_file.scene.frame_current == 42  # reading does not change the frame
    assert back.angles.shape == (7, 15, 3)
    assert np.abs(back.angles - pose.angles).max() < 1e-6
    assert np.abs(back.palm - pose.palm).max() < 1e-6
    assert np.abs(back.root_offsets - pose.root_offsets).max() < 1e-7
    # chosen frames, including one between keys (linear interpolation)
    mid = core.actions.read_pose_action(rig, frames=[0.5])
    assert np.abs(mid.angles[0] - 0.5 * (pose.angles[2] + pose.angles[3])).max() < 1e-6


def test_quaternion_sign_continuity(fresh_file, core):
    rig, _ = core.rig.build_hand(fresh_file, core.anatomy.default_anatomy("right"))
    # the palm turns about Z through 180 degrees and beyond: no flip between neighbouring keys
    turn = np.linspace(0.0, 2.0 * np.pi, 13)
    palm = core.transforms.make_transform(core.transforms.rot_z(turn), np.zeros((13, 3)))
    pose = core.kinematics.HandPose(palm, np.zeros((13, 15, 3)))
    action = core.actions.write_pose_action(rig, pose)
    curves = core.actions._fcurves_of(rig, action)
    q = np.array([[curves[('pose.bones["hand.R"].rotation_quaternion', i)].keyframe_points[f].co[1]
                   for i in range(4)] for f in range(13)])
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    back = core.actions.read_pose_action(rig)
    assert np.abs(back.palm - palm).max() < 1e-6


def test_second_write_keeps_first_action_with_fake_user(fresh_file, core):
    rig, _ = core.rig.build_hand(fresh_file, core.anatomy.default_anatomy("right"), name="Keeper")
    first = core.actions.write_pose_action(rig, random_pose(core, 3, seed=6))
    assert first.name == "HOI_Keeper" and not first.use_fake_user
    second = core.actions.write_pose_action(rig, random_pose(core, 5, seed=7), name="HOI_cup_1")
    assert second.name == "HOI_cup_1"
    assert rig.animation_data.action == second
    assert first.name in bpy.data.actions and first.use_fake_user
    assert first != second
    # the first can still be read back, explicitly
    back = core.actions.read_pose_action(rig, action=first)
    assert back.angles.shape[0] == 3


def test_bad_inputs(fresh_file, core):
    rig, _ = core.rig.build_hand(fresh_file, core.anatomy.default_anatomy("right"))
    n_actions = len(bpy.data.actions)
    pose = random_pose(core, 3, seed=8)
    pose.angles[1, 4, 0] = np.nan
    with pytest.raises(core.errors.InvalidInputError, match="NaN"):
        core.actions.write_pose_action(rig, pose)
    empty = core.kinematics.HandPose(np.zeros((0, 4, 4)), np.zeros((0, 15, 3)))
    with pytest.raises(core.errors.InvalidInputError, match="no frames"):
        core.actions.write_pose_action(rig, empty)
    plain = bpy.data.objects.new("Not a hand", bpy.data.armatures.new("Not a hand"))
    fresh_file.scene.collection.objects.link(plain)
    with pytest.raises(core.errors.SceneError, match="Not a hand"):
        core.actions.write_pose_action(plain, random_pose(core, 2, seed=9))
    with pytest.raises(core.errors.SceneError, match="no Action"):
        core.actions.read_pose_action(rig)
    assert len(bpy.data.actions) == n_actions
    # a single pose (no frame axis) is one frame
    one = core.actions.write_pose_action(rig, random_pose(core, 1, seed=10)[0])
    assert core.actions.read_pose_action(rig, one).angles.shape == (1, 15, 3)


def test_free_action_name(fresh_file, core):
    rig, _ = core.rig.build_hand(fresh_file, core.anatomy.default_anatomy("right"))
    assert core.actions.free_action_name("HOI_cup") == "HOI_cup_1"
    core.actions.write_pose_action(rig, random_pose(core, 1, seed=12), name="HOI_cup_1")
    core.actions.write_pose_action(rig, random_pose(core, 1, seed=13), name="HOI_cup_2")
    assert core.actions.free_action_name("HOI_cup") == "HOI_cup_3"
