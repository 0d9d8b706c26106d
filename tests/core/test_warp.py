"""Object warping (thesis 5.4.2): core.warp.

Ground truth is independent of the warp's own code: the analytic signed
distances of core.objects' cups (per part, so the handle's ends inside the
body's wall count as surface, as they are in the mesh), exact similarity
transforms of a mesh, and the cups' dimensions (ObjectModel.info).
"""

import json

import numpy as np
import pytest

from core.errors import FileFormatError, InvalidInputError
from core.objects import make_object
from core.scanning import read_mesh
from core.warp import (MIN_PAIRS, Correspondences, MeshWarp, check_object_mesh, hidden_vertices,
                       read_correspondences, write_correspondences)
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MESHES = ROOT / "sample_scenes" / "meshes"
PAIRS = ROOT / "sample_scenes" / "correspondences"
CUPS = ("cup_big", "cup_medium", "cup_tiny")


def cup(name):
    return read_mesh(MESHES / f"{name}.ply")


def part_distance(model, points):
    """(N,) unsigned metres to the nearest part's surface (analytic)."""
    return np.min([np.abs(model.signed_distance(points, parts=[p.name])) for p in model.parts], axis=0)


def surface_samples(vertices, faces, count, rng):
    """(count, 3) random points on the mesh's triangles."""
    tri = vertices[faces[rng.integers(0, len(faces), count)]]
    a, b = rng.random((2, count, 1))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    return tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])


def mesh_distance(vertices, faces, points, chunk=64):
    """(N,) unsigned metres from each point to the nearest triangle (brute force, Ericson's regions)."""
    a, b, c = (vertices[faces[:, k]][None] for k in range(3))
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk, None, :]
        ab, ac, ap = b - a, c - a, p - a
        d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
        bp, cp = p - b, p - c
        d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
        d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        with np.errstate(divide="ignore", invalid="ignore"):
            denom = 1.0 / (va + vb + vc)
            v, w = vb * denom, vc * denom
            q = a + v[..., None] * ab + w[..., None] * ac                     # inside the face
            t_ab = np.clip(d1 / (d1 - d3), 0, 1)
            t_ac = np.clip(d2 / (d2 - d6), 0, 1)
            t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
        edges = [a + t_ab[..., None] * ab, a + t_ac[..., None] * ac, b + t_bc[..., None] * (c - b)]
        inside = (va >= 0) & (vb >= 0) & (vc >= 0) & np.isfinite(v) & np.isfinite(w)
        dist = [np.linalg.norm(np.nan_to_num(e) - p, axis=-1) for e in edges]
        dist.append(np.where(inside, np.linalg.norm(np.nan_to_num(q) - p, axis=-1), np.inf))
        out[s:s + chunk] = np.min(np.min(dist, axis=0), axis=1)
    return out


def test_mesh_distance_helper(rng):
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    f = np.array([[0, 1, 2]])
    pts = np.array([[0.2, 0.2, 0.5], [2.0, 0, 0], [-1, -1, 0], [1, 1, 0]])
    assert np.allclose(mesh_distance(v, f, pts), [0.5, 1.0, np.sqrt(2), np.sqrt(0.5)])


@pytest.fixture(scope="module")
def big_to_medium():
    sv, sf = cup("cup_big")
    tv, tf = cup("cup_medium")
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    return MeshWarp.fit(sv, sf, tv, tf, corr)


@pytest.fixture(scope="module")
def similarity():
    """cup_medium onto a copy scaled by 1.2 and moved by (10, -20, 30) mm."""
    sv, sf = cup("cup_medium")
    scale, shift = 1.2, np.array([0.01, -0.02, 0.03])
    corr = read_correspondences(PAIRS / "cup_medium_to_cup_big.json")
    corr = Correspondences(corr.source, corr.source * scale + shift, corr.labels)
    warp = MeshWarp.fit(sv, sf, sv * scale + shift, sf, corr)
    return warp, scale, shift


# -------------------------------------------------------------------------------------
# the sample correspondence files
# -------------------------------------------------------------------------------------
def test_sample_files_cover_every_ordered_pair_of_cups():
    for s in CUPS:
        for t in CUPS:
            if s == t:
                continue
            corr = read_correspondences(PAIRS / f"{s}_to_{t}.json")
            assert len(corr) == 21
            assert "handle top attachment" in corr.labels and "bottom centre" in corr.labels
            # the points were snapped onto the meshes: on the analytic surfaces within 0.2 mm
            assert part_distance(make_object(s), corr.source).max() < 2e-4
            assert part_distance(make_object(t), corr.target).max() < 2e-4


def test_sample_files_handle_points_match_the_cup_dimensions():
    corr = read_correspondences(PAIRS / "cup_big_to_cup_tiny.json")
    i = corr.labels.index("handle outermost point")
    for model, point in ((make_object("cup_big"), corr.source[i]), (make_object("cup_tiny"), corr.target[i])):
        info = model.info
        outer = info["radius"] + info["handle_semi_axes"][0] + info["handle_tube_radius"]
        assert point[0] == pytest.approx(outer, abs=2e-4)
        assert point[2] == pytest.approx(info["handle_centre_z"], abs=2e-4)


# -------------------------------------------------------------------------------------
# identity and similarity
# -------------------------------------------------------------------------------------
def test_warp_onto_itself_is_the_identity(rng):
    v, f = cup("cup_big")
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    corr = Correspondences(corr.source, corr.source, corr.labels)
    warp = MeshWarp.fit(v, f, v, f, corr)
    assert np.abs(warp.offsets).max() < 1e-6
    points = rng.uniform([-0.1, -0.1, -0.05], [0.15, 0.1, 0.15], size=(500, 3))
    points = np.concatenate([points, surface_samples(v, f, 200, rng)])
    assert np.abs(warp.warp_points(points) - points).max() < 1e-6


def test_similarity_copy_on_the_surface(similarity, rng):
    warp, scale, shift = similarity
    sv, sf = warp.source_vertices, warp.source_faces
    model = make_object("cup_medium")
    # the exact transform, vertex by vertex (rounds of smoothing act beyond the pairs' affine map)
    assert np.abs(sv + warp.offsets - (sv * scale + shift)).max() < 1e-6
    # pairs land on their targets
    assert warp.report["pair_residual_mm"].max() < 0.1
    # points on the surface go to the surface of the copy, close to the exact transform
    on = surface_samples(sv, sf, 600, rng)
    on = on[part_distance(model, on) < 1e-4]                # where the analytic shape is the mesh
    out = warp.warp_points(on)
    assert part_distance(model, (out - shift) / scale).max() * scale < 3e-4
    assert np.median(np.linalg.norm(out - (on * scale + shift), axis=1)) < 1e-3


def test_similarity_copy_off_the_surface(similarity, rng):
    warp, scale, shift = similarity
    # 5 .. 60 mm from the cup and farther: within 1.5 mm (median 0.5 mm) of the exact transform
    points = rng.uniform([-0.1, -0.1, -0.05], [0.15, 0.1, 0.15], size=(2000, 3))
    d = part_distance(make_object("cup_medium"), points)
    points = points[d > 0.005]
    err = np.linalg.norm(warp.warp_points(points) - (points * scale + shift), axis=1)
    assert np.median(err) < 5e-4
    assert err.max() < 1.5e-3


# -------------------------------------------------------------------------------------
# cup_big -> cup_medium
# -------------------------------------------------------------------------------------
def test_big_to_medium_vertices_on_the_target(big_to_medium, rng):
    warp = big_to_medium
    sv = warp.source_vertices
    source_model, target_model = make_object("cup_big"), make_object("cup_medium")
    visible = source_model.signed_distance(sv) > -1e-6
    # the hidden vertices (the analytic shapes are not the mesh there) and 300 others on the
    # target mesh: brute-force distance to its triangles, not open3d's
    check = np.concatenate([np.nonzero(~visible)[0], rng.choice(np.nonzero(visible)[0], 300)])
    dist = mesh_distance(warp.target_vertices, warp.target_faces, (sv + warp.offsets)[check])
    assert dist.max() < 5e-4
    # where the analytic cups describe the meshes: every visible warped vertex and random
    # surface points, also through the extrapolating field
    assert part_distance(target_model, (sv + warp.offsets)[visible]).max() < 5e-4
    assert part_distance(target_model, warp.warp_points(sv[visible])).max() < 5e-4
    on = surface_samples(sv, warp.source_faces, 2000, rng)
    on = on[(part_distance(source_model, on) < 2e-4) & (source_model.signed_distance(on) > -2e-4)]
    assert len(on) > 1500
    assert part_distance(target_model, warp.warp_points(on)).max() < 5e-4


def test_big_to_medium_handle_pairs_land_on_their_targets(big_to_medium):
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    handle = [i for i, label in enumerate(corr.labels) if label.startswith("handle")]
    out = big_to_medium.warp_points(corr.source[handle])
    assert np.linalg.norm(out - corr.target[handle], axis=1).max() < 5e-4


def test_big_to_medium_point_outside_the_handle_stays_outside(big_to_medium):
    src, tgt = make_object("cup_big"), make_object("cup_medium")

    def outside(model, gap, height):
        info = model.info
        sx, sz = info["handle_semi_axes"]
        return np.array([info["radius"] + sx + info["handle_tube_radius"] + gap, 0.0,
                         info["handle_centre_z"] + height * sz])

    for height in (-0.3, 0.0, 0.3):
        out = big_to_medium.warp_points(outside(src, 0.005, height)[None])
        gap = tgt.signed_distance(out, parts=["handle"])[0]
        assert gap == pytest.approx(0.005, abs=1e-3)
    # straight outward at mid height: about where the target's handle + 5 mm is
    out = big_to_medium.warp_points(outside(src, 0.005, 0.0)[None])[0]
    assert np.linalg.norm(out - outside(tgt, 0.005, 0.0)) < 1.5e-3


@pytest.mark.parametrize("source, target, wall_mm", [("cup_big", "cup_medium", 1.0),
                                                     ("cup_big", "cup_tiny", 6.0)])
def test_handle_contacts_land_on_the_target_handle(source, target, wall_mm, rng):
    """Contact points on the handle (farther than wall_mm from the wall) stay on the handle."""
    sv, sf = cup(source)
    tv, tf = cup(target)
    warp = MeshWarp.fit(sv, sf, tv, tf, read_correspondences(PAIRS / f"{source}_to_{target}.json"))
    src, tgt = make_object(source), make_object(target)
    on = surface_samples(sv, sf, 4000, rng)
    on = on[(np.abs(src.signed_distance(on, parts=["handle"])) < 2e-4)
            & (src.signed_distance(on, parts=["body"]) > wall_mm * 1e-3)]
    assert len(on) > 1000
    out = warp.warp_points(on)
    assert np.abs(tgt.signed_distance(out, parts=["handle"])).max() < 5e-4


def test_unmerged_vertices_warp_like_the_merged_mesh(big_to_medium):
    """An STL-like mesh (every triangle its own three vertices) gives the same offsets."""
    sv, sf = cup("cup_big")
    tv, tf = cup("cup_medium")
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    loose = MeshWarp.fit(sv[sf].reshape(-1, 3), np.arange(3 * len(sf)).reshape(-1, 3),
                         tv[tf].reshape(-1, 3), np.arange(3 * len(tf)).reshape(-1, 3), corr)
    assert np.abs(loose.offsets - big_to_medium.offsets[sf.ravel()]).max() < 1e-6


def test_open_source_mesh_is_accepted_open_target_is_not():
    sv, sf = cup("cup_big")
    tv, tf = cup("cup_medium")
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    warp = MeshWarp.fit(sv, sf[5:], tv, tf, corr)          # a partial scan as the source
    assert np.isfinite(warp.offsets).all()
    with pytest.raises(InvalidInputError, match="^target mesh: the mesh is not watertight"):
        MeshWarp.fit(sv, sf, tv, tf[5:], corr)


def test_closest_projection_option(rng):
    sv, sf = cup("cup_medium")
    tv, tf = cup("cup_big")
    corr = read_correspondences(PAIRS / "cup_medium_to_cup_big.json")
    warp = MeshWarp.fit(sv, sf, tv, tf, corr, projection="closest")
    visible = ~warp.hidden
    assert part_distance(make_object("cup_big"), (sv + warp.offsets)[visible]).max() < 5e-4
    with pytest.raises(InvalidInputError, match="projection must be 'normal' or 'closest'"):
        MeshWarp.fit(sv, sf, tv, tf, corr, projection="rays")


def test_hidden_vertices_are_those_inside_the_other_part():
    v, f = cup("cup_big")
    hidden = hidden_vertices(v, f)
    model = make_object("cup_big")
    assert hidden.sum() > 0
    n_body = len(model.part("body").vertices)
    # the handle's vertices: hidden exactly where inside the body's wall (analytic body)
    in_body = model.signed_distance(v[n_body:], parts=["body"]) < -1e-7
    assert np.array_equal(hidden[n_body:], in_body)
    # the body's: a few, where the handle's ends cross the wall (within a tube radius of an end)
    ends = model.part("handle").shape[1][[0, -1]]
    near_end = np.min(np.linalg.norm(v[:n_body, None] - ends[None], axis=-1), axis=1)
    assert 0 < hidden[:n_body].sum() < 10
    assert near_end[hidden[:n_body]].max() < model.info["handle_tube_radius"] * 1.01


# -------------------------------------------------------------------------------------
# poses
# -------------------------------------------------------------------------------------
def random_poses(rng, n):
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=1).as_matrix()
    poses[:, :3, 3] = rng.uniform([0.03, -0.04, 0.01], [0.1, 0.04, 0.1], (n, 3))
    return poses


def test_warp_poses_frames_orthonormal_and_lengths_kept(big_to_medium, rng):
    poses = random_poses(rng, 200)
    lengths = rng.uniform(0.015, 0.09, 200)
    out = big_to_medium.warp_poses(poses, lengths)
    r = out[:, :3, :3]
    assert np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max() < 1e-9
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(out[:, 3], [0, 0, 0, 1])
    # the warped centre is the warped point; the end lies L/2 beyond it along +Y
    centre = poses[:, :3, 3] + 0.5 * lengths[:, None] * poses[:, :3, 1]
    warped_centre = out[:, :3, 3] + 0.5 * lengths[:, None] * out[:, :3, 1]
    assert np.allclose(warped_centre, big_to_medium.warp_points(centre), atol=1e-12)
    end = big_to_medium.warp_points(poses[:, :3, 3] + lengths[:, None] * poses[:, :3, 1])
    direction = (end - warped_centre) / np.linalg.norm(end - warped_centre, axis=1, keepdims=True)
    assert np.allclose(direction, out[:, :3, 1], atol=1e-9)


def test_warp_poses_similarity_keeps_rotation(similarity, rng):
    warp, scale, shift = similarity
    poses = random_poses(rng, 100)
    poses[:, :3, 3] += np.array([0.03, 0.0, 0.0])          # 3 cm beside the cup's handle side
    out = warp.warp_poses(poses, 0.03)
    angle = np.arccos(np.clip((np.einsum("nij,nij->n", out[:, :3, :3], poses[:, :3, :3]) - 1) / 2, -1, 1))
    assert np.degrees(angle).max() < 5.0 and np.degrees(np.median(angle)) < 1.5
    centre = poses[:, :3, 3] + 0.015 * poses[:, :3, 1]
    new_centre = out[:, :3, 3] + 0.015 * out[:, :3, 1]
    assert np.median(np.linalg.norm(new_centre - (centre * scale + shift), axis=1)) < 1e-3


# -------------------------------------------------------------------------------------
# bad input
# -------------------------------------------------------------------------------------
def write(tmp_path, data, name="pairs.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def good_pairs():
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    return [{"source": s.tolist(), "target": t.tolist(), "label": label}
            for s, t, label in zip(corr.source, corr.target, corr.labels)]


def doc(pairs, **extra):
    return {"format": "hoi.correspondences", "format_version": 1, "pairs": pairs, **extra}


@pytest.mark.parametrize("content, error, message", [
    ("{not json", FileFormatError, "not JSON"),
    ({"format": "hoi.grasp", "format_version": 1, "pairs": []}, FileFormatError,
     "\"format\" is 'hoi.grasp', expected 'hoi.correspondences'"),
    ({"format": "hoi.correspondences", "format_version": 2, "pairs": []}, FileFormatError,
     "format_version 2; this version of HOI Animator reads version 1"),
    ({"format": "hoi.correspondences", "format_version": 1}, FileFormatError, "\"pairs\" must be a list"),
])
def test_bad_correspondence_files(tmp_path, content, error, message):
    path = write(tmp_path, content)
    with pytest.raises(error) as info:
        read_correspondences(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_bad_pairs_name_the_pair(tmp_path):
    pairs = good_pairs()
    pairs[2]["target"] = [0.07, 0.0]
    with pytest.raises(FileFormatError, match=r"pair 2 \('handle outermost point'\): target must be 3 "
                                              r"numbers .* got shape \(2,\)"):
        read_correspondences(write(tmp_path, doc(pairs)))
    pairs = good_pairs()
    pairs[5]["source"] = [float("nan"), 0.0, 0.05]
    with pytest.raises(FileFormatError, match=r"pair 5 \('handle right side'\): source point .* NaN"):
        read_correspondences(write(tmp_path, doc(pairs)))
    pairs = good_pairs()
    del pairs[1]["target"]
    with pytest.raises(FileFormatError, match=r"pair 1 \('handle bottom attachment'\) has no 'target'"):
        read_correspondences(write(tmp_path, doc(pairs)))
    pairs = good_pairs()
    pairs[4]["source"] = pairs[3]["source"]
    with pytest.raises(InvalidInputError, match=r"pair 3 \('handle inner point'\) and pair 4 "
                                                r"\('handle left side'\) have the same source point"):
        read_correspondences(write(tmp_path, doc(pairs)))


def test_too_few_or_coplanar_pairs(tmp_path):
    pairs = good_pairs()
    with pytest.raises(InvalidInputError, match=f"3 correspondence pair\\(s\\); the warp needs at least "
                                                f"{MIN_PAIRS} pairs"):
        read_correspondences(write(tmp_path, doc(pairs[:3])))
    bottom = [p for p in pairs if p["label"].startswith("bottom")]
    with pytest.raises(InvalidInputError, match="source points all lie in one plane"):
        read_correspondences(write(tmp_path, doc(bottom)))


def test_pair_off_its_mesh(tmp_path):
    pairs = good_pairs()
    pairs[2]["target"] = [0.09, 0.0, 0.055]                 # 19 mm beyond cup_medium's handle
    corr = read_correspondences(write(tmp_path, doc(pairs)))
    sv, sf = cup("cup_big")
    tv, tf = cup("cup_medium")
    with pytest.raises(InvalidInputError, match=r"pair 2 \('handle outermost point'\): the target point "
                                                r".* is 19.0 mm from the target mesh \(at most 8.3 mm "):
        MeshWarp.fit(sv, sf, tv, tf, corr)


def test_write_and_read_back(tmp_path):
    corr = read_correspondences(PAIRS / "cup_tiny_to_cup_big.json")
    write_correspondences(tmp_path / "copy.json", corr)
    again = read_correspondences(tmp_path / "copy.json")
    assert again.labels == corr.labels and np.allclose(again.source, corr.source)


def test_unlabelled_pairs_are_named_by_index(tmp_path):
    pairs = [{"source": p["source"], "target": p["target"]} for p in good_pairs()]
    corr = read_correspondences(write(tmp_path, doc(pairs)))
    assert corr.labels[3] == "pair 3"


@pytest.mark.parametrize("change, message", [
    (lambda v, f: (v[:0], f[:0]), "the mesh is empty (0 vertices, 0 triangles)"),
    (lambda v, f: (v, f[1:]), "the mesh is not watertight (3 open edges)"),
    (lambda v, f: (v * 1000.0, f), "it looks like millimetres: scale it by 0.001 (16.4 cm across); "
                                   "if it was modelled in centimetres, scale it by 0.01 (164 cm across)"),
    (lambda v, f: (v * 10000.0, f), "it looks like millimetres: scale it by 0.001 (164 cm across)"),
    (lambda v, f: (v * 40.0, f), "it looks like centimetres: scale it by 0.01 (6.56 cm across)"),
    (lambda v, f: (v * 1e5, f), "far too large for a hand-held object"),
    (lambda v, f: (v * 1e-3, f), "too small for a hand to grasp"),
    (lambda v, f: (v * [1.0, 1.0, 0.0], f), "the mesh is flat"),
    (lambda v, f: (v, f + len(v)), "face indices must lie in 0.."),
    (lambda v, f: (np.where(np.arange(len(v))[:, None] == 3, np.nan, v), f), "1 vertices are NaN"),
    (lambda v, f: (v, f[:, :2]), "faces must be triangles"),
])
def test_check_object_mesh(change, message):
    v, f = cup("cup_tiny")
    check_object_mesh(v, f, "cup_tiny.ply")                  # the good mesh passes
    bad_v, bad_f = change(v, f)
    with pytest.raises(InvalidInputError) as info:
        check_object_mesh(bad_v, bad_f, "cup_tiny.ply")
    assert str(info.value).startswith("cup_tiny.ply: ") and message in str(info.value)


def test_fit_checks_the_meshes_by_name():
    sv, sf = cup("cup_big")
    corr = read_correspondences(PAIRS / "cup_big_to_cup_medium.json")
    with pytest.raises(InvalidInputError, match="^target.ply: .*millimetres"):
        MeshWarp.fit(sv, sf, sv * 1000.0, sf, corr, target_name="target.ply")


def test_bad_points_and_poses(big_to_medium):
    with pytest.raises(InvalidInputError, match=r"points must be an array \(N, 3\)"):
        big_to_medium.warp_points(np.zeros((4, 2)))
    with pytest.raises(InvalidInputError, match="NaN"):
        big_to_medium.warp_points(np.full((2, 3), np.nan))
    with pytest.raises(InvalidInputError, match=r"lengths must be \(N,\) = \(2,\)"):
        big_to_medium.warp_poses(np.tile(np.eye(4), (2, 1, 1)), np.ones(3) * 0.02)
    with pytest.raises(InvalidInputError, match="lengths must be positive"):
        big_to_medium.warp_poses(np.tile(np.eye(4), (2, 1, 1)), [0.02, 0.0])
    with pytest.raises(InvalidInputError, match=r"poses must be an array \(N, 4, 4\)"):
        big_to_medium.warp_poses(np.eye(4), 0.02)


def test_fit_from_files_names_the_files(tmp_path):
    from core.warp import fit_from_files

    warp = fit_from_files(MESHES / "cup_medium.ply", MESHES / "cup_big.ply",
                          PAIRS / "cup_medium_to_cup_big.json")
    assert warp.offsets.shape == warp.source_vertices.shape
    v, f = cup("cup_big")
    from core.objects import write_ply

    write_ply(tmp_path / "big_mm.ply", v * 1000.0, f)
    with pytest.raises(InvalidInputError, match=r"big_mm.ply: .*millimetres"):
        fit_from_files(MESHES / "cup_medium.ply", tmp_path / "big_mm.ply", PAIRS / "cup_medium_to_cup_big.json")
