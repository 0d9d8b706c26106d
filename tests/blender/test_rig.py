"""The hand rig: bone rest matrices are the anatomy's rest frames; the skinned mesh deforms like the core's LBS."""

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.blender


@pytest.fixture
def modules(addon):
    import hoi_animator.core.anatomy as anatomy
    import hoi_animator.core.handmodel as handmodel
    import hoi_animator.core.kinematics as kinematics
    import hoi_animator.core.naming as naming
    import hoi_animator.core.errors as errors
    import hoi_animator.hoi_addon.actions as actions
    import hoi_animator.hoi_addon.rig as rig
    return type("M", (), dict(anatomy=anatomy, handmodel=handmodel, kinematics=kinematics,
                              naming=naming, errors=errors, rig=rig, actions=actions))


def _rest(rig, names):
    return np.array([np.array(rig.data.bones[n].matrix_local) for n in names])


@pytest.mark.parametrize("side", ["right", "left"])
def test_bone_rest_matrices_equal_anatomy_rest_frames(fresh_file, modules, side):
    anatomy = modules.anatomy.default_anatomy(side, "large", 1.1)
    rig, mesh = modules.rig.build_hand(fresh_file, anatomy, location=(0.3, -0.2, 1.0))
    names = modules.naming.bone_names("RIGIFY", side)
    assert [b.name for b in rig.data.bones] == list(names)
    rest = _rest(rig, names)
    frames = anatomy.rest_frames
    assert np.abs(rest[:, :3, :3] - frames[:, :3, :3]).max() < 1e-6
    kp = anatomy.rest_keypoints
    seg_kp = modules.handmodel.SEGMENT_KEYPOINTS
    heads = np.array([rig.data.bones[n].head_local for n in names])
    tails = np.array([rig.data.bones[n].tail_local for n in names])
    assert np.abs(heads - kp[seg_kp[:, 0]]).max() < 1e-7
    assert np.abs(tails - kp[seg_kp[:, 1]]).max() < 1e-7
    # +Z palmar on every finger bone: flexion is local X everywhere, Z agrees with the palm's
    # normal; the thumb's pad (+Z) is pronated toward the fingers, still on the palmar side
    palm_z = frames[0, :3, 2]
    assert np.all(rest[4:, :3, 2] @ palm_z > 0.9)
    assert np.all(rest[1:4, :3, 2] @ palm_z > 0.4)
    assert tuple(rig.location) == pytest.approx((0.3, -0.2, 1.0))


def test_hierarchy_modes_and_locks(fresh_file, modules):
    anatomy = modules.anatomy.default_anatomy("right")
    rig, mesh = modules.rig.build_hand(fresh_file, anatomy)
    names = modules.naming.bone_names("RIGIFY", "right")
    parent = modules.handmodel.SEGMENT_PARENT
    roots = set(modules.handmodel.ROOT_SEGMENTS.tolist())
    has_dof = modules.handmodel.JOINT_HAS_DOF
    bones, pbones = rig.data.bones, rig.pose.bones
    assert bones[names[0]].parent is None
    assert pbones[names[0]].rotation_mode == 'QUATERNION'
    for s in range(1, 16):
        bone = bones[names[s]]
        assert bone.parent.name == names[parent[s]]
        assert bone.use_connect == (s not in roots)
        assert bone.use_deform
        assert pbones[names[s]].rotation_mode == 'YZX'
        assert pbones[names[s]].lock_rotation[2] == (not has_dof[s - 1, 1])
        assert not pbones[names[s]].lock_rotation[0]
    # thumb IP, index PIP are hinges; the index MCP is not
    assert pbones["thumb.03.R"].lock_rotation[2] and pbones["f_index.02.R"].lock_rotation[2]
    assert not pbones["f_index.01.R"].lock_rotation[2]


def test_collection_mesh_and_properties(fresh_file, modules):
    anatomy = modules.anatomy.default_anatomy("left", "small")
    rig, mesh = modules.rig.build_hand(fresh_file, anatomy, name="Probe")
    collection = rig.users_collection[0]
    assert collection.name.startswith("Probe")
    assert collection.name in fresh_file.scene.collection.children
    assert set(collection.objects) == {rig, mesh}
    assert rig.type == 'ARMATURE' and mesh.type == 'MESH'
    assert mesh.parent == rig
    assert np.allclose(np.array(mesh.matrix_parent_inverse), np.eye(4))
    modifiers = [m for m in mesh.modifiers if m.type == 'ARMATURE']
    assert len(modifiers) == 1 and modifiers[0].object == rig
    assert [g.name for g in mesh.vertex_groups] == list(modules.naming.bone_names("RIGIFY", "left"))
    assert mesh.data.materials[0] is not None
    assert rig["hoi_hand"] == "left"
    stored = modules.anatomy.Anatomy.from_json(rig["hoi_anatomy"])
    assert np.allclose(stored.rest_keypoints, anatomy.rest_keypoints, atol=1e-9)
    back = modules.rig.anatomy_of(rig)
    assert back.side == "left" and np.allclose(back.thickness, anatomy.thickness, atol=1e-9)
    assert modules.rig.is_hoi_hand(rig) and not modules.rig.is_hoi_hand(mesh)
    assert modules.rig.find_hands(fresh_file.scene) == [rig]
    assert fresh_file.view_layer.objects.active == rig
    assert fresh_file.mode == 'OBJECT'
    # a second hand gets its own collection
    rig2, _ = modules.rig.build_hand(fresh_file, anatomy, name="Probe")
    assert rig2.users_collection[0] != collection
    assert modules.rig.find_hands(fresh_file.scene) == sorted([rig, rig2], key=lambda o: o.name)


def test_vertex_weights_match_handmesh(fresh_file, modules):
    handmesh = pytest.importorskip("hoi_animator.core.handmesh")
    anatomy = modules.anatomy.default_anatomy("right")
    rig, mesh = modules.rig.build_hand(fresh_file, anatomy)
    expected = handmesh.hand_mesh(anatomy)
    assert len(mesh.data.vertices) == len(expected.vertices)
    assert len(mesh.data.polygons) == len(expected.faces)
    co = np.empty(3 * len(mesh.data.vertices))
    mesh.data.vertices.foreach_get("co", co)
    assert np.abs(co.reshape(-1, 3) - expected.vertices).max() < 1e-6
    groups = {g.index: s for s, g in enumerate(mesh.vertex_groups)}
    weights = np.zeros_like(np.asarray(expected.weights, dtype=float))
    for v in mesh.data.vertices:
        for g in v.groups:
            weights[v.index, groups[g.group]] = g.weight
    assert np.abs(weights - expected.weights).max() < 1e-6


def _posed(modules, anatomy, frames, seed):
    from hoi_animator.core.transforms import joint_rotation, make_transform

    rng = np.random.default_rng(seed)
    angles = rng.uniform(-0.6, 0.6, (frames, 15, 3))
    palm = make_transform(joint_rotation(rng.uniform(-2.5, 2.5, (frames, 3))),
                          rng.uniform(-0.3, 0.3, (frames, 3)))
    offsets = rng.uniform(-0.002, 0.002, (frames, 5, 3))
    return modules.kinematics.HandPose(palm, angles, offsets)


@pytest.mark.parametrize("side", ["right", "left"])
def test_evaluated_mesh_equals_core_skinning(fresh_file, modules, side):
    handmesh = pytest.importorskip("hoi_animator.core.handmesh")
    anatomy = modules.anatomy.default_anatomy(side)
    rig, mesh = modules.rig.build_hand(fresh_file, anatomy, location=(1.0, 2.0, 0.5))
    pose = _posed(modules, anatomy, 3, seed=11 if side == "right" else 12)
    modules.actions.write_pose_action(rig, pose, frame_start=1)
    data = handmesh.hand_mesh(anatomy)
    expected = handmesh.skin_vertices(data, anatomy, modules.kinematics.forward_kinematics(anatomy, pose))
    scene = fresh_file.scene
    for f in range(3):
        scene.frame_set(1 + f)
        depsgraph = fresh_file.evaluated_depsgraph_get()
        evaluated = mesh.evaluated_get(depsgraph)
        me = evaluated.to_mesh()
        try:
            co = np.empty(3 * len(me.vertices))
            me.vertices.foreach_get("co", co)
        finally:
            evaluated.to_mesh_clear()
        # mesh coordinates are armature space (identity parenting)
        assert np.abs(co.reshape(-1, 3) - expected[f]).max() < 1e-5


def test_anatomy_of_reports_missing_and_malformed(fresh_file, modules):
    SceneError = modules.errors.SceneError
    arm = bpy.data.armatures.new("Plain")
    obj = bpy.data.objects.new("Plain Rig", arm)
    fresh_file.scene.collection.objects.link(obj)
    with pytest.raises(SceneError, match="'Plain Rig'.*hoi_anatomy"):
        modules.rig.anatomy_of(obj)
    assert not modules.rig.is_hoi_hand(obj)
    obj["hoi_hand"] = "right"
    obj["hoi_anatomy"] = "{not json"
    with pytest.raises(SceneError, match="Plain Rig"):
        modules.rig.anatomy_of(obj)
    obj["hoi_anatomy"] = '{"rest_keypoints": [[0, 0, 0]], "thickness": {}}'
    with pytest.raises(SceneError, match="Plain Rig"):
        modules.rig.anatomy_of(obj)
    obj["hoi_anatomy"] = modules.anatomy.default_anatomy("left").to_json()
    with pytest.raises(SceneError, match="'right'.*left"):
        modules.rig.anatomy_of(obj)
    assert modules.rig.find_hands(fresh_file.scene) == [obj]  # it claims to be a hand


def test_build_hand_restores_edit_mode(fresh_file, modules):
    mesh = bpy.data.meshes.new("Box")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    box = bpy.data.objects.new("Box", mesh)
    fresh_file.scene.collection.objects.link(box)
    fresh_file.view_layer.objects.active = box
    bpy.ops.object.mode_set(mode='EDIT')
    assert fresh_file.mode == 'EDIT_MESH'
    try:
        rig, _ = modules.rig.build_hand(fresh_file, modules.anatomy.default_anatomy())
        assert fresh_file.mode == 'EDIT_MESH'
        assert fresh_file.view_layer.objects.active == box
        assert len(rig.data.bones) == 16
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')


def test_failed_build_leaves_nothing_behind(fresh_file, modules, monkeypatch):
    def before():
        return {kind: sorted(b.name for b in getattr(bpy.data, kind))
                for kind in ("objects", "collections", "armatures", "meshes")}

    state = before()

    def broken(*args, **kwargs):
        raise modules.errors.InvalidInputError("mesh generator failed")

    monkeypatch.setattr(modules.rig, "_build_mesh", broken)
    with pytest.raises(modules.errors.InvalidInputError, match="mesh generator failed"):
        modules.rig.build_hand(fresh_file, modules.anatomy.default_anatomy("right"))
    assert before() == state
    assert fresh_file.mode == 'OBJECT'
