"""Procedural object models: closed meshes, sizes, handle openings, articulations, PLY files."""

import numpy as np
import pytest
import trimesh

from core.errors import InvalidInputError
from core.objects import (
    CAMERA_LENS_TRAVEL, CUP_RADIUS, KEY_NAMES, OBJECT_NAMES, PALETTE, PHONE_OPEN, make_object,
    write_sample_meshes,
)


def _trimesh(v, f):
    return trimesh.Trimesh(vertices=v, faces=f, process=False)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_parts_and_states_are_closed_and_outward(name):
    model = make_object(name)
    for part in model.parts:
        mesh = _trimesh(part.vertices, part.faces)
        assert mesh.is_watertight, f"{name}/{part.name} is not watertight"
        assert mesh.is_winding_consistent
        assert mesh.volume > 0, f"{name}/{part.name} is wound inward"
        assert part.color.shape == (3,) and np.all((part.color >= 0) & (part.color <= 1))
    states = model.state_meshes()
    expected = {"phone": {"closed", "open"}, "camera": {"lens_in", "lens_out"}}.get(name, {"rigid"})
    assert set(states) == expected
    for v, f in states.values():
        assert _trimesh(v, f).is_watertight
    v, f, owner = model.mesh()
    assert owner.shape == (len(f),) and owner.max() == len(model.parts) - 1
    assert model.face_colors().shape == (len(f), 3)
    assert model.vertex_colors().shape == (len(v), 3)


@pytest.mark.parametrize("name, lo, hi", [
    # (min, max) extents in mm along x, y, z
    ("cup_big", (110, 75, 90), (125, 85, 100)),
    ("cup_medium", (105, 75, 90), (118, 85, 100)),
    ("cup_tiny", (95, 75, 90), (108, 85, 100)),
    ("phone", (40, 85, 15), (50, 100, 25)),
    ("camera", (90, 40, 55), (110, 55, 70)),
    ("pestle", (30, 30, 130), (40, 40, 170)),
    ("mortar", (100, 100, 55), (130, 130, 80)),
])
def test_plausible_sizes(name, lo, hi):
    model = make_object(name)
    b = model.bounds()
    extent = (b[1] - b[0]) * 1000
    assert np.all(extent >= lo) and np.all(extent <= hi), extent
    assert abs(b[0, 2]) < 1e-9, "the object frame's origin is at the base (z = 0 is the bottom)"
    centre_xy = 0.5 * (b[0, :2] + b[1, :2])
    if name in ("pestle", "mortar"):
        assert np.allclose(centre_xy, 0.0, atol=1e-6)


def _handle_opening(model):
    """Opening of the handle measured on its mesh: (height along the wall, width at mid height)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    part = model.part("handle")
    scene.add_triangles(o3d.core.Tensor(part.vertices.astype(np.float32)),
                        o3d.core.Tensor(part.faces.astype(np.uint32)))

    def contains(points):
        return scene.compute_occupancy(o3d.core.Tensor(points.astype(np.float32))).numpy() > 0.5

    zc = model.info["handle_centre_z"]
    z = np.arange(0.0, 0.1, 0.0002)
    line = np.stack([np.full_like(z, CUP_RADIUS + 0.001), np.zeros_like(z), z], 1)
    inside = contains(line)
    free_z = z[~inside & (np.abs(z - zc) < 0.04)]
    # the free run around the centre
    below = z[inside & (z < zc)].max()
    above = z[inside & (z > zc)].min()
    assert free_z.size
    x = np.arange(CUP_RADIUS, CUP_RADIUS + 0.06, 0.0002)
    across = np.stack([x, np.zeros_like(x), np.full_like(x, zc)], 1)
    hit = x[contains(across)]
    return above - below, hit.min() - CUP_RADIUS


def test_handle_openings_big_medium_tiny():
    sizes = {name: _handle_opening(make_object(name)) for name in ("cup_big", "cup_medium", "cup_tiny")}
    heights = {k: v[0] for k, v in sizes.items()}
    widths = {k: v[1] for k, v in sizes.items()}
    assert heights["cup_big"] > heights["cup_medium"] > heights["cup_tiny"]
    assert widths["cup_big"] > widths["cup_medium"] > widths["cup_tiny"]
    for name, target in (("cup_big", 0.045), ("cup_medium", 0.037), ("cup_tiny", 0.020)):
        assert abs(heights[name] - target) < 0.0015, (name, heights[name])
        assert abs(make_object(name).info["handle_opening_height"] - heights[name]) < 0.0015
    # one finger (about 15-19 mm) fits the tiny handle, two do not
    assert 0.015 < heights["cup_tiny"] < 0.03
    assert heights["cup_big"] > 2 * 0.019


def test_cup_colours():
    for colour in ("red", "green", "blue", "brown"):
        model = make_object("cup_big", color=colour)
        assert all(np.allclose(p.color, PALETTE[colour]) for p in model.parts)
    assert model.info["color"] == "brown"
    with pytest.raises(InvalidInputError, match="colour"):
        make_object("cup_big", color="mauve")


def test_phone_lid_rotates_about_its_hinge():
    phone = make_object("phone")
    art = phone.articulations["lid"]
    assert art.kind == "hinge" and art.limits == (0.0, PHONE_OPEN)
    closed, _ = phone.state_meshes()["closed"]
    opened, _ = phone.state_meshes()["open"]
    assert closed.shape == opened.shape and not np.allclose(closed, opened)
    lid = phone.part("lid").vertices
    posed = phone.mesh({"lid": 1.3})[0][_part_slice(phone, "lid")]

    def axis_distance(p):
        d = p - art.origin
        return np.linalg.norm(d - np.outer(d @ art.axis, art.axis), axis=1)

    assert np.allclose(axis_distance(lid), axis_distance(posed), atol=1e-9)
    assert np.allclose((lid - art.origin) @ art.axis, (posed - art.origin) @ art.axis, atol=1e-9)
    # the lid swings up, over the hinge
    assert opened[:, 2].max() > closed[:, 2].max() + 0.015
    assert opened[:, 1].max() > closed[:, 1].max() + 0.05
    # the body does not move
    body = _part_slice(phone, "body")
    assert np.allclose(closed[body], opened[body])
    # the free edge moves with the lid
    assert phone.feature("lid_edge", {"lid": PHONE_OPEN})[1] > art.origin[1]


def _part_slice(model, name):
    start = 0
    for p in model.parts:
        if p.name == name:
            return slice(start, start + len(p.vertices))
        start += len(p.vertices)
    raise KeyError(name)


def test_phone_keypad():
    phone = make_object("phone")
    assert sum(k in phone.features for k in KEY_NAMES) == 12
    digits = [phone.features[f"key_{d}"] for d in range(10)]
    top = phone.info["body_thickness"]
    for key in KEY_NAMES:
        c = phone.features[key]
        part = phone.part(key)
        assert np.isclose(c[2], part.vertices[:, 2].max()), "a key's centre is on its top face"
        assert np.allclose(c[:2], part.vertices[:, :2].mean(axis=0), atol=1e-6)
        assert c[2] > top
        assert abs(c[0]) < phone.info["size_closed"][0] / 2 and abs(c[1]) < phone.info["size_closed"][1] / 2
    assert len({tuple(np.round(d, 6)) for d in digits}) == 10
    # 1 2 3 in the top row (nearest the hinge), 0 below 8
    assert phone.features["key_1"][1] > phone.features["key_4"][1] > phone.features["key_7"][1]
    assert np.isclose(phone.features["key_0"][0], phone.features["key_8"][0])


def test_camera_lens_travels_along_its_axis():
    camera = make_object("camera")
    lens = camera.articulations["lens"]
    assert lens.kind == "prismatic" and lens.limits == (0.0, CAMERA_LENS_TRAVEL)
    assert 0.015 <= CAMERA_LENS_TRAVEL <= 0.025
    rest = camera.mesh({"lens": 0.0})[0]
    for value in (0.005, CAMERA_LENS_TRAVEL):
        posed = camera.mesh({"lens": value})[0]
        moved = posed - rest
        sl = _part_slice(camera, "lens")
        assert np.allclose(moved[sl], lens.axis * value)
        assert np.allclose(moved[_part_slice(camera, "body")], 0.0)
        assert np.allclose(moved[_part_slice(camera, "button")], 0.0)
    front_in = camera.feature("lens_front", {"lens": 0.0})
    front_out = camera.feature("lens_front", {"lens": CAMERA_LENS_TRAVEL})
    assert np.isclose(np.linalg.norm(front_out - front_in), CAMERA_LENS_TRAVEL)
    # the button is on the top face, where an index finger reaches it
    button = camera.features["button"]
    assert np.isclose(button[2], camera.part("button").vertices[:, 2].max())


def test_bad_input():
    with pytest.raises(InvalidInputError, match="unknown object"):
        make_object("teapot")
    with pytest.raises(InvalidInputError, match="no articulation"):
        make_object("phone").mesh({"lens": 0.01})
    with pytest.raises(InvalidInputError, match="no feature"):
        make_object("camera").feature("key_5")


def test_sample_meshes(tmp_path):
    paths = write_sample_meshes(tmp_path)
    names = {p.name for p in paths}
    assert {"cup_big.ply", "phone_closed.ply", "phone_open.ply", "camera_lens_in.ply",
            "camera_lens_out.ply", "pestle.ply", "mortar.ply"} <= names
    assert sum(p.stat().st_size for p in paths) < 2_000_000
    phone = make_object("phone")
    loaded = trimesh.load(tmp_path / "phone_open.ply", process=False)
    v, f = phone.state_meshes()["open"]
    assert np.allclose(loaded.vertices, v, atol=1e-6)
    assert np.array_equal(loaded.faces, f)
    assert loaded.visual.vertex_colors.shape[0] == len(v)
