"""Grasp metrics (issue #5 "Metrics") and the grasp file of shared/spec/grasp.md."""

import json
import os

import numpy as np
import pytest
import trimesh

from core import graspmetrics
from core.anatomy import default_anatomy
from core.errors import ExportError, FileFormatError, InvalidInputError
from core.graspmetrics import ObjectSurface, grasp_metrics, read_grasp, write_grasp
from core.handmesh import hand_mesh, skin_vertices
from core.handmodel import JOINT_NAMES, SEGMENT_NAMES, dof_names
from core.kinematics import HandPose, forward_kinematics, keypoints_from_segments
from core.objects import make_object
from core.scenarios import cup_grasp

KEYS = {"max_penetration_mm", "penetration_volume_cm3", "voxel_mm", "contact_mm",
        "anatomical_violation_deg", "finger_overlap_mm"}


@pytest.fixture(scope="module")
def anatomy():
    return default_anatomy()


@pytest.fixture(scope="module")
def rest_poses(anatomy):
    return forward_kinematics(anatomy, HandPose.rest())


@pytest.fixture(scope="module")
def rest_vertices(anatomy, rest_poses):
    return skin_vertices(hand_mesh(anatomy), anatomy, rest_poses)


@pytest.fixture(scope="module")
def cup():
    return make_object("cup_big")


@pytest.fixture(scope="module")
def cup_surface(cup):
    v, f, _ = cup.mesh()
    return ObjectSurface(v, f, "cup_big")


@pytest.fixture(scope="module")
def grasp_poses(cup, anatomy):
    return forward_kinematics(anatomy, cup_grasp(cup, anatomy).pose)


def box_surface(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    return ObjectSurface(box.vertices + 0.5 * (lo + hi), box.faces, "box")


def box_sdf(p, lo, hi):
    c, h = 0.5 * (np.asarray(lo) + hi), 0.5 * (np.asarray(hi) - lo)
    d = np.abs(p - c) - h
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)


def volume_below(vertices, faces, z0):
    """Volume of a closed mesh below the plane z = z0 (m^3), independently of any voxels.

    Divergence theorem with F = (0, 0, z - z0): F vanishes on the cut, so the
    volume is the integral of (z - z0) n_z over the surface below z0; each
    triangle is clipped to z < z0 (Sutherland-Hodgman) and fanned.
    """
    total = 0.0
    for tri in vertices[faces]:
        if tri[:, 2].min() >= z0:
            continue
        poly = []
        for i in range(3):
            a, b = tri[i], tri[(i + 1) % 3]
            if a[2] < z0:
                poly.append(a)
            if (a[2] < z0) != (b[2] < z0):
                t = (z0 - a[2]) / (b[2] - a[2])
                poly.append(a + t * (b - a))
        for k in range(1, len(poly) - 1):
            p0, p1, p2 = poly[0], poly[k], poly[k + 1]
            nz = 0.5 * np.cross(p1 - p0, p2 - p0)[2]
            total += nz * ((p0[2] + p1[2] + p2[2]) / 3.0 - z0)
    return total


# -- the object's surface ---------------------------------------------------------------
def test_signed_distance_of_a_box_is_the_analytic_one(rng):
    lo, hi = np.array([-0.03, -0.02, 0.0]), np.array([0.05, 0.02, 0.06])
    surface = box_surface(lo, hi)
    p = rng.uniform(lo - 0.03, hi + 0.03, size=(3000, 3))
    d = surface.signed_distance(p)
    assert d.dtype == np.float64 and d.shape == (3000,)
    assert np.abs(d - box_sdf(p, lo, hi)).max() < 1e-6          # float32 inside open3d
    assert (d < 0).sum() > 300                                   # both signs are exercised
    assert np.array_equal(surface.contains(p), box_sdf(p, lo, hi) < 0)
    # closest points lie on the surface, at the unsigned distance
    c = surface.closest_points(p)
    assert np.abs(box_sdf(c, lo, hi)).max() < 1e-6
    assert np.allclose(np.linalg.norm(p - c, axis=1), np.abs(box_sdf(p, lo, hi)), atol=1e-6)
    # nearest vertex (the 8 corners) by brute force
    corners = surface.vertices
    brute = np.linalg.norm(p[:, None] - corners[None], axis=2).min(axis=1)
    assert np.allclose(surface.vertex_distance(p), brute)


def test_signed_distance_of_a_sphere_matches_within_the_faceting(rng):
    r = 0.04
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    surface = ObjectSurface(sphere.vertices, sphere.faces, "sphere")
    p = rng.uniform(-0.07, 0.07, size=(2000, 3))
    exact = np.linalg.norm(p, axis=1) - r
    # an inscribed polyhedron: its faces lie at most r (1 - cos(edge / r)) inside the sphere
    edge = sphere.edges_unique_length.max()
    sag = r * (1 - np.cos(edge / r))
    err = surface.signed_distance(p) - exact
    assert err.min() > -1e-6 and err.max() < sag
    clear = np.abs(exact) > sag
    assert np.array_equal(surface.signed_distance(p)[clear] < 0, exact[clear] < 0)


def test_overlapping_shells_are_a_union():
    """Two closed boxes that overlap (as a cup's handle ends in its wall): the overlap is inside."""
    a = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    b = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    b.apply_translation((0.03, 0.0, 0.0))
    v = np.concatenate([a.vertices, b.vertices])
    f = np.concatenate([a.faces, b.faces + len(a.vertices)])
    surface = ObjectSurface(v, f, "two boxes")
    assert surface.n_components == 2
    p = np.array([[0.015, 0.0, 0.0],      # in both: 5 mm from either box's x face
                  [-0.015, 0.0, 0.0],     # in a only: 5 mm to its -x face
                  [0.06, 0.0, 0.0]])      # outside: 1 cm beyond b's +x face
    d = surface.signed_distance(p)
    assert d[0] < 0 and d[1] == pytest.approx(-0.005, abs=1e-6) and d[2] == pytest.approx(0.01, abs=1e-6)
    # the deeper component's depth (5 mm in both): a lower bound of the union's 20 mm,
    # where one parity test over both shells would say "outside"
    assert d[0] == pytest.approx(-0.005, abs=1e-6)


def test_the_sample_cups_signed_distance_agrees_with_their_analytic_shapes(cup, cup_surface, rng):
    p = rng.uniform(cup_surface.bounds[0] - 0.01, cup_surface.bounds[1] + 0.01, size=(4000, 3))
    exact = cup.signed_distance(p)
    d = cup_surface.signed_distance(p)
    assert np.median(np.abs(d - exact)) < 2e-4
    assert np.abs(d - exact).max() < 1.5e-3      # polygonised revolution and tube (48 sections)
    clear = np.abs(exact) > 1.5e-3
    assert np.array_equal(d[clear] < 0, exact[clear] < 0)


def test_bad_meshes_are_refused_with_the_mesh_named():
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    with pytest.raises(InvalidInputError, match="target.ply: the mesh has no vertices"):
        ObjectSurface(np.zeros((0, 3)), np.zeros((0, 3), int), "target.ply")
    with pytest.raises(InvalidInputError, match="target.ply: the mesh has no triangles"):
        ObjectSurface(box.vertices, np.zeros((0, 3), int), "target.ply")
    with pytest.raises(InvalidInputError, match=r"target.ply: the mesh is not watertight \(3 edges.*close its holes"):
        ObjectSurface(box.vertices, box.faces[1:], "target.ply")
    with pytest.raises(InvalidInputError, match="target.ply: the mesh measures 86.6 across.*metres"):
        ObjectSurface(box.vertices * 1000, box.faces, "target.ply")
    with pytest.raises(InvalidInputError, match="face indices must lie in 0..7"):
        ObjectSurface(box.vertices, box.faces + 1, "target.ply")
    bad = box.vertices.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InvalidInputError, match="NaN or infinite"):
        ObjectSurface(bad, box.faces, "target.ply")
    surface = ObjectSurface(box.vertices, box.faces, "target.ply")
    with pytest.raises(InvalidInputError, match=r"target.ply: signed_distance: expected points of shape \(N, 3\)"):
        surface.signed_distance(np.zeros((4, 2)))


# -- metrics ----------------------------------------------------------------------------
def test_a_hand_away_from_the_cup_has_no_penetration(anatomy, grasp_poses, cup_surface):
    away = grasp_poses.copy()
    away[:, 0, 3] += 0.25
    m = grasp_metrics(anatomy, away, cup_surface, ["index_dp", "thumb_dp"])
    assert set(m) == KEYS
    assert m["max_penetration_mm"] == 0.0 and m["penetration_volume_cm3"] == 0.0
    assert m["voxel_mm"] == 1.0
    assert min(m["contact_mm"].values()) > 100.0           # 25 cm away, minus the handle's reach


@pytest.mark.parametrize("depth", [0.002, 0.005, 0.008])
def test_a_hand_pressed_into_a_box_penetrates_by_the_depth(anatomy, rest_poses, rest_vertices, depth):
    """The flat hand's back sunk ``depth`` into a large box: deepest vertex = depth,
    volume = the hand's volume below the box's top face."""
    z0 = rest_vertices[:, 2].min() + depth
    surface = box_surface((-0.2, -0.2, z0 - 0.1), (0.3, 0.4, z0))
    m = grasp_metrics(anatomy, rest_poses, surface, ["palm", "index_dp"])
    assert m["max_penetration_mm"] == pytest.approx(depth * 1000, abs=0.01)
    truth = volume_below(rest_vertices, hand_mesh(anatomy).faces, z0) * 1e6
    assert truth > 0
    assert m["penetration_volume_cm3"] == pytest.approx(truth, rel=0.05)   # 1 mm voxels: 0.4-3 %
    assert m["contact_mm"]["palm"] == 0.0                   # the palm's back penetrates
    assert m["anatomical_violation_deg"] == 0.0


def test_the_volume_grows_with_the_depth_and_converges_with_the_voxel(anatomy, rest_poses, rest_vertices):
    zmin = rest_vertices[:, 2].min()
    volumes = []
    for depth in (0.002, 0.004, 0.006, 0.01):
        surface = box_surface((-0.2, -0.2, zmin + depth - 0.1), (0.3, 0.4, zmin + depth))
        volumes.append(grasp_metrics(anatomy, rest_poses, surface)["penetration_volume_cm3"])
    assert np.all(np.diff(volumes) > 0), volumes
    z0 = zmin + 0.006
    surface = box_surface((-0.2, -0.2, z0 - 0.1), (0.3, 0.4, z0))
    truth = volume_below(rest_vertices, hand_mesh(anatomy).faces, z0) * 1e6
    fine = grasp_metrics(anatomy, rest_poses, surface, voxel=0.0005)
    assert fine["voxel_mm"] == 0.5
    assert fine["penetration_volume_cm3"] == pytest.approx(truth, rel=0.03)


def test_an_object_edge_piercing_the_skin_between_vertices_is_caught(anatomy, rest_poses, rest_vertices):
    """A thin bar through the middle finger's middle phalanx: the bar's vertices are inside the hand."""
    mesh = hand_mesh(anatomy)
    owner = np.argmax(mesh.weights, axis=1)
    finger = rest_vertices[owner == SEGMENT_NAMES.index("middle_ip")]
    centre = 0.5 * (finger.min(axis=0) + finger.max(axis=0))
    bar = trimesh.creation.box(extents=(0.004, 0.002, 0.002))   # shorter than the finger is wide
    surface = ObjectSurface(bar.vertices + centre, bar.faces, "bar")
    m = grasp_metrics(anatomy, rest_poses, surface, voxel=0.0005)
    assert m["max_penetration_mm"] > 2.0                     # no hand vertex is inside the bar
    assert m["penetration_volume_cm3"] == pytest.approx(0.004 * 0.002 * 0.002 * 1e6, rel=0.3)


def test_the_authored_cup_grasp_holds_the_handle(anatomy, cup, cup_surface, grasp_poses):
    m = grasp_metrics(anatomy, grasp_poses, cup_surface, ["index_dp", "middle_dp", "thumb_dp"])
    print("cup_big authored grasp:", m)
    assert m["max_penetration_mm"] < 2.0
    assert m["penetration_volume_cm3"] < 0.2
    assert m["contact_mm"]["index_dp"] < 3.0 and m["contact_mm"]["thumb_dp"] < 3.0
    # the thumb's IP 2.8 degrees past its hyperextension limit since the grip keeps its fingers
    # apart (core.scenarios; 0 before)
    assert m["anatomical_violation_deg"] < 3.5
    # the hand vertices' depth by the cup's analytic shapes (independent of the mesh)
    verts = skin_vertices(hand_mesh(anatomy), anatomy, grasp_poses)
    analytic = max(0.0, -cup.signed_distance(verts).min()) * 1000
    assert m["max_penetration_mm"] == pytest.approx(analytic, abs=0.3)


def test_anatomical_violation_is_the_excess_over_the_soft_range(anatomy):
    pose = HandPose.rest()
    assert grasp_metrics_angles(anatomy, pose) == pytest.approx(0.0, abs=1e-9)
    angles = pose.angles.copy()
    angles[JOINT_NAMES.index("index_pip"), 0] = np.radians(110 + 20)   # PIP flexes 0..110
    assert grasp_metrics_angles(anatomy, HandPose(pose.palm, angles)) == pytest.approx(20.0, abs=1e-6)
    angles[JOINT_NAMES.index("thumb_tm"), 1] = np.radians(-60 - 25)    # TM abduction -60..10
    assert grasp_metrics_angles(anatomy, HandPose(pose.palm, angles)) == pytest.approx(25.0, abs=1e-6)


def grasp_metrics_angles(anatomy, pose):
    far = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    surface = ObjectSurface(far.vertices + 1.0, far.faces, "far box")
    return grasp_metrics(anatomy, forward_kinematics(anatomy, pose), surface)["anatomical_violation_deg"]


def test_bad_metric_arguments_are_refused(anatomy, rest_poses, cup_surface):
    with pytest.raises(InvalidInputError, match="contact segment 'index_tip' is not a segment"):
        grasp_metrics(anatomy, rest_poses, cup_surface, ["index_tip"])
    with pytest.raises(InvalidInputError, match=r"segment_poses must be \(16, 4, 4\)"):
        grasp_metrics(anatomy, rest_poses[:15], cup_surface)
    with pytest.raises(InvalidInputError, match="voxel must be 0.0001-0.02 metres"):
        grasp_metrics(anatomy, rest_poses, cup_surface, voxel=1.0)
    with pytest.raises(InvalidInputError, match="needs an ObjectSurface"):
        grasp_metrics(anatomy, rest_poses, cup_surface.vertices)


# -- the grasp file ---------------------------------------------------------------------
def test_grasp_file_round_trip(tmp_path, anatomy, cup_surface, grasp_poses):
    metrics = grasp_metrics(anatomy, grasp_poses, cup_surface, ["index_dp", "thumb_dp"])
    path = tmp_path / "grasp.json"
    write_grasp(path, anatomy, grasp_poses, metrics)
    assert os.listdir(tmp_path) == ["grasp.json"]            # no temporary left behind
    raw = json.loads(path.read_text())
    assert raw["format"] == "hoi.grasp" and raw["format_version"] == 1 and raw["hand_side"] == "right"
    assert [s["name"] for s in raw["segments"]] == list(SEGMENT_NAMES)
    assert set(raw["joints"]) == set(dof_names())
    assert set(raw["metrics"]) == KEYS
    assert len(raw["anatomy"]["rest_keypoints"]) == 21 and set(raw["anatomy"]["thickness"]) == set(SEGMENT_NAMES)
    back = read_grasp(path)
    assert np.allclose(back["segment_poses"], grasp_poses, atol=1e-11)
    assert np.allclose(back["keypoints"], keypoints_from_segments(anatomy, grasp_poses), atol=1e-8)
    assert np.allclose(back["anatomy"].rest_keypoints, anatomy.rest_keypoints, atol=1e-8)
    authored = cup_grasp(make_object("cup_big"), anatomy).pose.angles
    has = np.zeros((15, 3), bool)
    for name in dof_names():
        joint, _, dof = name.rpartition("_")
        has[JOINT_NAMES.index(joint), ("flex", "abd", "twist").index(dof)] = True
    assert np.allclose(back["angles"][has], authored[has], atol=1e-9)
    assert back["joints"] == pytest.approx(raw["joints"])
    for key in KEYS - {"contact_mm"}:
        assert back["metrics"][key] == pytest.approx(metrics[key])
    assert back["metrics"]["contact_mm"] == pytest.approx(metrics["contact_mm"])
    # overwriting keeps one complete file
    write_grasp(path, anatomy, grasp_poses, metrics)
    assert os.listdir(tmp_path) == ["grasp.json"]


def test_a_left_hand_grasp_file_says_so(tmp_path, anatomy, rest_poses):
    left = anatomy.mirrored()
    poses = forward_kinematics(left, HandPose.rest())
    metrics = {"max_penetration_mm": 0, "penetration_volume_cm3": 0, "voxel_mm": 1, "contact_mm": {},
               "anatomical_violation_deg": 0}
    write_grasp(tmp_path / "left.json", left, poses, metrics)
    back = read_grasp(tmp_path / "left.json")
    assert back["hand_side"] == "left" and back["anatomy"].side == "left"
    with pytest.raises(InvalidInputError, match="hand_side 'right' differs"):
        write_grasp(tmp_path / "x.json", left, poses, metrics, hand_side="right")


def test_bad_grasp_files_name_the_file(tmp_path, anatomy, rest_poses):
    metrics = {"max_penetration_mm": 0.5, "penetration_volume_cm3": 0.0, "voxel_mm": 1.0,
               "contact_mm": {"index_dp": 0.2}, "anatomical_violation_deg": 0.0}
    good = tmp_path / "good.json"
    write_grasp(good, anatomy, rest_poses, metrics)
    data = json.loads(good.read_text())

    def bad(name, change):
        d = json.loads(json.dumps(data))
        change(d)
        p = tmp_path / name
        p.write_text(json.dumps(d))
        return p

    with pytest.raises(FileFormatError, match="missing.json: grasp file not found"):
        read_grasp(tmp_path / "missing.json")
    (tmp_path / "text.json").write_text("not json")
    with pytest.raises(FileFormatError, match="text.json: not valid JSON"):
        read_grasp(tmp_path / "text.json")
    p = bad("v2.json", lambda d: d.update(format_version=2))
    with pytest.raises(FileFormatError, match="v2.json: format 'hoi.grasp' version 2 is not 'hoi.grasp' version 1"):
        read_grasp(p)
    p = bad("prior.json", lambda d: d.update(format="hoi.prior"))
    with pytest.raises(FileFormatError, match="prior.json: format 'hoi.prior'"):
        read_grasp(p)
    p = bad("short.json", lambda d: d["segments"].pop())
    with pytest.raises(FileFormatError, match="short.json: 'segments' must list the 16 segments"):
        read_grasp(p)
    p = bad("twice.json", lambda d: d["segments"].__setitem__(3, d["segments"][2]))
    with pytest.raises(FileFormatError, match="twice.json: segment 'thumb_pp' appears twice"):
        read_grasp(p)
    p = bad("matrix.json", lambda d: d["segments"][0].update(matrix=[[1, 0, 0]]))
    with pytest.raises(FileFormatError, match="matrix.json: segment 'palm': 'matrix' must be 4x4"):
        read_grasp(p)
    p = bad("joint.json", lambda d: d["joints"].update(index_knuckle_flex=0.1))
    with pytest.raises(FileFormatError, match="joint.json: unknown joint angle 'index_knuckle_flex'"):
        read_grasp(p)
    p = bad("kp.json", lambda d: d["keypoints"].pop())
    with pytest.raises(FileFormatError, match=r"kp.json: keypoints must be 21 finite points"):
        read_grasp(p)
    p = bad("anat.json", lambda d: d["anatomy"].update(rest_keypoints=[[0, 0, 0]]))
    with pytest.raises(FileFormatError, match=r"anat.json: anatomy rest_keypoints must have shape \(21, 3\)"):
        read_grasp(p)
    p = bad("metrics.json", lambda d: d["metrics"].pop("voxel_mm"))
    with pytest.raises(FileFormatError, match="metrics.json: grasp metrics lack voxel_mm"):
        read_grasp(p)
    with pytest.raises(ExportError, match="the folder .* does not exist"):
        write_grasp(tmp_path / "no" / "grasp.json", anatomy, rest_poses, metrics)
    with pytest.raises(InvalidInputError, match="grasp metrics lack"):
        write_grasp(tmp_path / "g.json", anatomy, rest_poses, {"voxel_mm": 1.0})


def test_the_hand_mesh_is_cached_per_anatomy(anatomy):
    first = graspmetrics._hand(anatomy)
    assert graspmetrics._hand(default_anatomy()) is first
    assert graspmetrics._hand(anatomy.scaled(1.1)) is not first


def test_a_left_hand_mirrored_on_a_mirrored_cup_measures_the_same(anatomy, cup, cup_surface):
    from core.kinematics import mirror_pose

    right = grasp_metrics(anatomy, forward_kinematics(anatomy, cup_grasp(cup, anatomy).pose), cup_surface,
                          ["index_dp", "thumb_dp"])
    v, f, _ = cup.mesh()
    mirrored = ObjectSurface(v * np.array([-1.0, 1.0, 1.0]), f[:, ::-1], "mirrored cup")
    left = anatomy.mirrored()
    poses = forward_kinematics(left, mirror_pose(cup_grasp(cup, anatomy).pose))
    m = grasp_metrics(left, poses, mirrored, ["index_dp", "thumb_dp"])
    assert m["max_penetration_mm"] == pytest.approx(right["max_penetration_mm"], abs=0.01)
    assert m["contact_mm"] == pytest.approx(right["contact_mm"], abs=0.01)
    assert m["anatomical_violation_deg"] == pytest.approx(right["anatomical_violation_deg"], abs=1e-6)
    assert m["penetration_volume_cm3"] == pytest.approx(right["penetration_volume_cm3"], abs=0.01)


def test_a_volume_grid_too_fine_for_memory_asks_for_a_larger_voxel(anatomy, rest_poses, rest_vertices,
                                                                   monkeypatch):
    z0 = rest_vertices[:, 2].min() + 0.01
    surface = box_surface((-0.2, -0.2, z0 - 0.1), (0.3, 0.4, z0))
    monkeypatch.setattr(graspmetrics, "MAX_CELLS", 2000)
    with pytest.raises(InvalidInputError, match="choose a larger voxel than 1 mm"):
        grasp_metrics(anatomy, rest_poses, surface, contact_segments=None)


def test_finger_overlap_small_for_a_flat_hand_and_the_depth_of_two_crossed_fingers(anatomy, rest_poses):
    """The fingers' self-intersection (thesis figure 5.16): in the flat rest hand the neighbours'
    spheres only touch (0.5 mm); index and middle abducted into each other overlap by what
    core.grasp.finger_overlap measures, several millimetres."""
    from core.grasp import finger_overlap

    far = ObjectSurface(*_box_far())
    assert grasp_metrics(anatomy, rest_poses, far)["finger_overlap_mm"] < 1.0
    angles = np.zeros((15, 3))
    angles[JOINT_NAMES.index("index_mcp"), 1] = np.radians(-25.0)
    angles[JOINT_NAMES.index("middle_mcp"), 1] = np.radians(25.0)
    crossed = forward_kinematics(anatomy, HandPose(np.eye(4), angles))
    overlap = grasp_metrics(anatomy, crossed, far)["finger_overlap_mm"]
    assert overlap > 3.0
    assert overlap == pytest.approx(finger_overlap(anatomy, crossed[None])[0] * 1000.0, abs=1e-6)


def _box_far():
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    return box.vertices + np.array([0.5, 0.5, 0.5]), box.faces
