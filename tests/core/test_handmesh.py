"""The synthetic hand mesh: template, adaptation to anatomies, skin weights, skinning."""

import numpy as np
import pytest
import trimesh

from core import handmesh
from core.anatomy import Anatomy, default_anatomy
from core.errors import InvalidInputError
from core.handmodel import FINGER_SEGMENTS, N_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_NAMES, TIP_KEYPOINTS
from core.handmesh import HandMesh, hand_mesh, load_template, skin_vertices
from core.kinematics import HandPose, forward_kinematics
from core.transforms import make_transform, transform_points


def check_closed(mesh: HandMesh, what: str):
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert tm.is_watertight, what
    assert tm.is_winding_consistent, what
    assert tm.volume > 0, what
    assert len(tm.split(only_watertight=False)) == 1, what
    # Euler characteristic of a sphere: no handles
    assert len(tm.vertices) - len(tm.edges_unique) + len(tm.faces) == 2, what
    assert mesh.volume() == pytest.approx(tm.volume, rel=1e-9)


@pytest.fixture(scope="module")
def right():
    return default_anatomy()


@pytest.fixture(scope="module")
def mesh(right):
    return hand_mesh(right)


def test_template_is_a_closed_single_surface_of_the_right_size():
    template = load_template()
    mesh = HandMesh(template["vertices"], template["faces"], template["weights"])
    check_closed(mesh, "template")
    assert 5000 <= len(mesh.vertices) <= 10000
    # a hand's volume is a few hundred cm^3
    assert 2e-4 < mesh.volume() < 5e-4


def test_weights_are_valid_skin_weights(mesh):
    w = mesh.weights
    assert w.shape == (len(mesh.vertices), N_SEGMENTS)
    assert np.all(w >= 0)
    assert np.all(np.count_nonzero(w, axis=1) <= 4)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    groups = mesh.vertex_groups()
    assert list(groups) == list(SEGMENT_NAMES)
    for name, (idx, gw) in groups.items():
        assert len(idx) > 20, name
        assert np.all(gw > 0)
    idx, iw = mesh.influences()
    assert idx.shape == iw.shape == (len(mesh.vertices), 4)
    np.testing.assert_allclose(iw.sum(axis=1), 1.0)


def test_fingertips_belong_to_their_distal_segment(mesh, right):
    for f in range(5):
        tip = right.rest_keypoints[TIP_KEYPOINTS[f]]
        near = np.linalg.norm(mesh.vertices - tip, axis=1) < 0.006
        assert near.sum() >= 5
        dp = FINGER_SEGMENTS[f, 2]
        assert np.all(mesh.weights[near, dp] > 0.95), SEGMENT_NAMES[dp]


def test_weights_do_not_leak_between_fingertips(mesh):
    # the distal half of each finger is bound only to that finger's segments
    for f in range(1, 5):
        dp = FINGER_SEGMENTS[f, 2]
        mine = mesh.weights[:, dp] > 0.5
        others = [s for s in range(1, N_SEGMENTS) if s not in FINGER_SEGMENTS[f]]
        assert np.all(mesh.weights[mine][:, others] == 0)


def test_rest_pose_returns_the_rest_vertices(mesh, right):
    poses = forward_kinematics(right, HandPose.rest())
    np.testing.assert_allclose(skin_vertices(mesh, right, poses), mesh.vertices, atol=1e-12)


def test_rigid_palm_motion_moves_every_vertex_rigidly(mesh, right, rng):
    from scipy.spatial.transform import Rotation

    palms = make_transform(Rotation.random(3, random_state=7).as_matrix(), rng.uniform(-1, 1, (3, 3)))
    poses = forward_kinematics(right, HandPose(palms, np.zeros((3, 15, 3))))
    out = skin_vertices(mesh, right, poses)
    assert out.shape == (3, len(mesh.vertices), 3)
    np.testing.assert_allclose(out, transform_points(palms, mesh.vertices), atol=1e-12)


def test_flexed_finger_keeps_its_distal_skin_rigid(mesh, right):
    angles = np.zeros((15, 3))
    angles[[3, 4, 5], 0] = np.radians([60.0, 80.0, 50.0])  # index MCP, PIP, DIP
    poses = forward_kinematics(right, HandPose(np.eye(4), angles))
    out = skin_vertices(mesh, right, poses)
    dp = 6
    rigid = mesh.weights[:, dp] == 1.0
    assert rigid.sum() > 30
    rest_local = transform_points(np.linalg.inv(right.rest_frames[dp]), mesh.vertices[rigid])
    posed_local = transform_points(np.linalg.inv(poses[dp]), out[rigid])
    np.testing.assert_allclose(posed_local, rest_local, atol=1e-12)
    # the fingertip moved a lot, the little finger not at all
    assert np.linalg.norm(out[rigid] - mesh.vertices[rigid], axis=1).min() > 0.03
    little = mesh.weights[:, 15] == 1.0
    np.testing.assert_allclose(out[little], mesh.vertices[little], atol=1e-12)


def test_skinning_batches_broadcast(mesh, right, random_pose, rng):
    pose = random_pose(rng, 5)
    poses = forward_kinematics(right, pose).reshape(5, 1, 16, 4, 4)
    out = skin_vertices(mesh, right, poses)
    assert out.shape == (5, 1, len(mesh.vertices), 3)
    single = skin_vertices(mesh, right, poses[3, 0])
    np.testing.assert_allclose(out[3, 0], single, atol=1e-12)
    # against the per-segment definition v' = sum_s w_s T_s inv(rest_s) v
    m = poses[3, 0] @ np.linalg.inv(right.rest_frames)
    each = np.stack([transform_points(m[s], mesh.vertices) for s in range(16)], axis=1)
    np.testing.assert_allclose(single, np.einsum("vs,vsi->vi", mesh.weights, each), atol=1e-12)


def test_skinning_rejects_bad_poses(mesh, right):
    with pytest.raises(InvalidInputError):
        skin_vertices(mesh, right, np.zeros((15, 4, 4)))
    bad = forward_kinematics(right, HandPose.rest())
    bad[3, 0, 0] = np.nan
    with pytest.raises(InvalidInputError):
        skin_vertices(mesh, right, bad)
    with pytest.raises(InvalidInputError):
        skin_vertices(mesh, right.mirrored(), forward_kinematics(right, HandPose.rest()))


def test_template_anatomy_gives_the_template(mesh):
    template = load_template()
    np.testing.assert_allclose(mesh.vertices, template["vertices"], atol=1e-12)
    np.testing.assert_array_equal(mesh.faces, template["faces"])


def test_scaled_anatomy_scales_the_mesh(mesh, right):
    big = hand_mesh(right.scaled(1.2))
    np.testing.assert_allclose(big.vertices, 1.2 * mesh.vertices, atol=1e-9)
    np.testing.assert_array_equal(big.faces, mesh.faces)
    np.testing.assert_allclose(big.weights, mesh.weights)


def test_left_mesh_mirrors_the_right_with_outward_normals(mesh, right):
    left_anatomy = right.mirrored()
    left = hand_mesh(left_anatomy)
    assert left.side == "left"
    np.testing.assert_allclose(left.vertices, mesh.vertices * [-1, 1, 1], atol=1e-12)
    check_closed(left, "left")
    assert left.volume() == pytest.approx(mesh.volume())
    # left skinning is the mirror of right skinning for mirrored poses
    from core.kinematics import mirror_pose

    angles = np.zeros((15, 3))
    angles[:, 0] = 0.4
    angles[3, 1] = 0.2
    pose = HandPose(make_transform(np.eye(3), [0.1, 0.0, 0.2]), angles)
    right_out = skin_vertices(mesh, right, forward_kinematics(right, pose))
    left_out = skin_vertices(left, left_anatomy, forward_kinematics(left_anatomy, mirror_pose(pose)))
    np.testing.assert_allclose(left_out, right_out * [-1, 1, 1], atol=1e-12)


def winding_number(mesh: HandMesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of points (1 inside a closed outward surface, 0 outside)."""
    tri = mesh.vertices[mesh.faces][None] - points[:, None, None, :]   # (P, T, 3, 3)
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("ptj,ptj->pt", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("ptj,ptj->pt", a, b) * lc
           + np.einsum("ptj,ptj->pt", b, c) * la + np.einsum("ptj,ptj->pt", c, a) * lb)
    return np.arctan2(det, den).sum(axis=1) / (2 * np.pi)


def template_vertices():
    return load_template()["vertices"]


def longer_fingers(anatomy: Anatomy, factor: float) -> Anatomy:
    """The anatomy with every finger (not the thumb) lengthened from its MCP, 10 % thicker."""
    kp = anatomy.rest_keypoints.copy()
    for f in range(1, 5):
        root = kp[SEGMENT_KEYPOINTS[FINGER_SEGMENTS[f, 0], 0]]
        chain = SEGMENT_KEYPOINTS[FINGER_SEGMENTS[f], 1]
        kp[chain] = root + factor * (kp[chain] - root)
    return Anatomy(kp, anatomy.thickness * 1.1, anatomy.side)


@pytest.mark.parametrize("make", [
    lambda a: default_anatomy(preset="large"),
    lambda a: default_anatomy(preset="small", side="left"),
    lambda a: longer_fingers(a, 1.15),
])
def test_other_anatomies_keep_the_skin_at_their_keypoints(right, make):
    target = make(right)
    mesh = hand_mesh(target)
    check_closed(mesh, "adapted")
    for f in range(5):
        tip = target.rest_keypoints[TIP_KEYPOINTS[f]]
        # the tip keypoint lies on the skin: the nearest vertex is within 2 mm
        assert np.linalg.norm(mesh.vertices - tip, axis=1).min() < 0.002, f
        # the skin bound to the distal phalanx alone is the template's, stretched
        # by the length ratio along the bone and the thickness ratio across (4.2.2)
        dp = FINGER_SEGMENTS[f, 2]
        pure = mesh.weights[:, dp] == 1.0
        assert pure.sum() > 30
        local = transform_points(np.linalg.inv(target.rest_frames[dp]), mesh.vertices[pure])
        source = default_anatomy()
        ref = transform_points(np.linalg.inv(source.rest_frames[dp]), template_vertices()[pure])
        if target.side == "left":
            ref = ref * [-1, 1, 1]
        ratio = np.array([target.thickness[dp] / source.thickness[dp],
                          target.segment_lengths[dp] / source.segment_lengths[dp],
                          target.thickness[dp] / source.thickness[dp]])
        np.testing.assert_allclose(local, ref * ratio, atol=1e-9)
    # the palm's keypoints stay inside the skin
    np.testing.assert_allclose(winding_number(mesh, target.rest_keypoints[[0, 1, 5, 9, 13, 17]]), 1.0,
                               atol=1e-6)


def test_template_regenerates_the_committed_hand():
    """build_template makes the committed template again: the same surface, volume, size and skin
    weights. Not bit for bit: marching cubes, open3d's smoothing and decimation and the remeshing
    round differently on another CPU (the template was built on an Intel Xeon; on an AMD EPYC it
    comes out with 8395 vertices instead of 8381, its surface within 0.01 mm of the committed one
    on average, 0.95 mm at most)."""
    fresh = handmesh.build_template()
    template = load_template()
    v_new, f_new = fresh["vertices"].astype(np.float64), fresh["faces"]
    v_old, f_old = template["vertices"], template["faces"]
    assert abs(len(v_new) - len(v_old)) <= 0.01 * len(v_old)
    from core.graspmetrics import ObjectSurface

    for a, b, faces_b in ((v_new, v_old, f_old), (v_old, v_new, f_new)):
        d = ObjectSurface(b, faces_b, what="hand template").unsigned_distance(a)
        assert d.mean() < 5e-5 and d.max() < 2e-3, (d.mean(), d.max())
    volume = [trimesh.Trimesh(v, f, process=False).volume for v, f in ((v_new, f_new), (v_old, f_old))]
    assert volume[0] == pytest.approx(volume[1], rel=5e-3)
    # every fresh vertex's skin weights against the committed template's nearest vertex
    from scipy.spatial import cKDTree

    idx = fresh["influence_index"].astype(int)
    w = np.zeros((len(idx), 16))
    np.add.at(w, (np.repeat(np.arange(len(idx)), 4), idx.ravel()), fresh["influence_weight"].ravel())
    w /= w.sum(axis=1, keepdims=True)
    _, nearest = cKDTree(v_old).query(v_new)
    l1 = np.abs(w - template["weights"][nearest]).sum(axis=1)
    assert l1.mean() < 0.05 and np.percentile(l1, 99) < 0.4, (l1.mean(), np.percentile(l1, 99))
