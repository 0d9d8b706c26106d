"""core.render: exact depth and labels of known geometry, shading, the hand where its keypoints are."""

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from core.errors import InvalidInputError
from core.render import BACKGROUND_COLOR, Renderer, image_motion, srgb_encode, vertex_normals


def camera(width=80, height=60, f=70.0):
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return SimpleNamespace(K=K, width=width, height=height)


def quad(z=0.7, half=2.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def pixel_rays(cal):
    u, v = np.meshgrid(np.arange(cal.width), np.arange(cal.height))
    K = cal.K
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1)


def test_a_fronto_parallel_plane_gives_its_depth_everywhere():
    cal = camera()
    v, f = quad(0.7)
    out = Renderer(cal).render(v, f, (0.5, 0.5, 0.5))
    assert out.depth.shape == (60, 80) and out.depth.dtype == np.float32
    np.testing.assert_allclose(out.depth, 0.7, rtol=1e-6)
    assert np.all(out.label == 1) and np.all(out.geometry == 0)
    np.testing.assert_allclose(out.normals.reshape(-1, 3), [[0, 0, -1]] * (80 * 60), atol=1e-6)


def test_a_tilted_plane_gives_the_exact_z_of_each_pixel_ray():
    cal = camera()
    # plane through (0, 0, 1) with normal (0.3, -0.2, -1): z along each ray solves n . (t d - p0) = 0
    n = np.array([0.3, -0.2, -1.0])
    p0 = np.array([0.0, 0.0, 1.0])
    e1 = np.cross(n, [0, 1, 0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1); e2 /= np.linalg.norm(e2)
    corners = np.array([p0 + 3 * (a * e1 + b * e2) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    out = Renderer(cal).render(None, None, None, [(corners, np.array([[0, 1, 2], [0, 2, 3]]), (1, 0, 0))])
    d = pixel_rays(cal)
    expected = (n @ p0) / (d @ n)
    np.testing.assert_allclose(out.depth, expected, rtol=2e-6)
    assert np.all(out.label == 2)   # the first object's label
    normal = n / np.linalg.norm(n)   # n already faces the camera (negative z)
    np.testing.assert_allclose(out.normals, np.broadcast_to(normal, out.normals.shape), atol=1e-5)


def test_a_sphere_gives_its_analytic_depth_silhouette_and_normals():
    cal = camera(120, 90, f=100.0)
    centre, radius = np.array([0.02, -0.01, 0.5]), 0.06
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    out = Renderer(cal).render(sphere.vertices + centre, sphere.faces, (0.7, 0.5, 0.4))
    d = pixel_rays(cal)
    d_unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
    b = d_unit @ centre
    disc = b ** 2 - (centre @ centre - radius ** 2)
    inside = disc > 0
    t = b - np.sqrt(np.where(inside, disc, 0))
    z = t * d_unit[..., 2]
    # the polygon lies inside the sphere by at most its sagitta (edge ~ 2 mm at subdivision 5);
    # along a ray meeting the surface at incidence cos > 0.5, twice that in z at most
    edge = np.linalg.norm(sphere.vertices[sphere.edges[:, 0]] - sphere.vertices[sphere.edges[:, 1]], axis=1).max()
    sagitta = radius - np.sqrt(radius ** 2 - edge ** 2 / 3)   # at a face's circumcentre
    hit = out.label == 1
    # away from the rim (grazing rays magnify the sagitta) depth is exact to the tessellation
    core = inside & (disc > 0.3 * radius ** 2)
    assert np.all(hit[core])
    err = out.depth[core] - z[core]
    assert err.min() > -1e-6 and err.max() < sagitta / 0.5
    # the silhouette: every pixel clearly inside the disc is hit, every one clearly outside is not
    angle_px = np.degrees(np.arccos(np.clip(b / np.linalg.norm(centre), -1, 1)))
    rim = np.degrees(np.arcsin(radius / np.linalg.norm(centre)))
    px = np.degrees(np.arctan(1 / 100.0))
    assert np.all(hit[angle_px < rim - 1.5 * px]) and not np.any(hit[angle_px > rim + 1.5 * px])
    assert np.all(out.label[~hit] == 0) and np.all(np.isnan(out.depth[~hit]))
    # smooth normals are the sphere's radial direction
    points = d * out.depth[..., None]
    radial = (points - centre) / radius
    radial /= np.linalg.norm(radial, axis=-1, keepdims=True)
    cos = np.einsum("hwi,hwi->hw", out.normals, radial)
    assert cos[core].min() > 0.999
    np.testing.assert_array_equal(out.normals[~hit], 0.0)


def test_the_nearest_surface_wins_and_labels_follow_the_object_order():
    cal = camera()
    v, f = quad(1.0)
    small = quad(0.8, half=0.1)
    smaller = quad(0.6, half=0.03)
    out = Renderer(cal).render(smaller[0], smaller[1], (1, 1, 1), [(v, f, (0, 0, 1)), (small[0], small[1], (0, 1, 0))])
    assert out.label[30, 40] == 1 and out.depth[30, 40] == pytest.approx(0.6, rel=1e-6)
    # a pixel on the middle quad, off the small one
    r, c = 30, 40 + int(0.06 / 0.8 * 70)
    assert out.label[r, c] == 3 and out.depth[r, c] == pytest.approx(0.8, rel=1e-6)
    assert out.label[2, 2] == 2 and out.depth[2, 2] == pytest.approx(1.0, rel=1e-6)
    assert set(np.unique(out.geometry)) == {0, 1, 2}


def test_vertex_albedo_is_interpolated_with_embree_barycentrics_and_ambient_one_is_flat():
    cal = camera(64, 48, f=50.0)
    v = np.array([[-0.3, -0.3, 1.0], [0.3, -0.3, 1.0], [0.0, 0.3, 1.0]])
    out = Renderer(cal, ambient=1.0).render(v, np.array([[0, 1, 2]]), np.eye(3) * 0.8)
    near = {0: (10, 18), 1: (10, 45), 2: (36, 32)}
    for corner, (r, c) in near.items():
        assert np.argmax(out.color[r, c]) == corner
    # the centroid gets one third of each
    r, c = 14, 32
    u, w = out.barycentric[r, c]
    expected = srgb_encode(0.8 * np.array([1 - u - w, u, w]))
    np.testing.assert_array_equal(out.color[r, c], expected)
    np.testing.assert_array_equal(out.color[0, 0], srgb_encode(np.array(BACKGROUND_COLOR)))


def test_lambert_shading_darkens_surfaces_turned_from_the_light():
    cal = camera()
    renderer = Renderer(cal, ambient=0.2, light_position=(0, 0, 0))
    v, f = quad(0.7)
    facing = renderer.render(v, f, (0.5, 0.5, 0.5)).color[30, 40].astype(int)
    tilt = np.radians(60)
    rot = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    tilted = (v - [0, 0, 0.7]) @ rot.T + [0, 0, 0.7]
    turned = renderer.render(tilted, f, (0.5, 0.5, 0.5)).color[30, 40].astype(int)
    np.testing.assert_array_equal(facing, srgb_encode(np.full(3, 0.5)))  # n . l = 1 at the centre
    np.testing.assert_array_equal(turned, srgb_encode(np.full(3, 0.5 * (0.2 + 0.8 * np.cos(tilt)))))


def test_geometry_partly_behind_the_camera_still_renders_the_visible_part():
    cal = camera()
    v = np.array([[-1.0, -1.0, -0.5], [1.0, -1.0, -0.5], [1.0, 1.0, 2.0], [-1.0, 1.0, 2.0]])
    out = Renderer(cal).render(v, np.array([[0, 1, 2], [0, 2, 3]]), (1, 1, 1))
    d = pixel_rays(cal)
    # plane through y = -1 at z = -0.5 and y = 1 at z = 2: z = 0.75 + 1.25 y
    expected = 0.75 / (1 - 1.25 * d[..., 1])
    hit = out.label == 1
    assert hit.mean() > 0.5
    np.testing.assert_allclose(out.depth[hit], expected[hit], rtol=1e-5)


def test_image_motion_of_a_translated_plane():
    cal = camera()
    v, f = quad(0.7)
    out = Renderer(cal).render(v, f, (1, 1, 1))
    motion = image_motion(cal, out, [v - [0.01, 0.0, 0.0]])
    np.testing.assert_allclose(motion, 70.0 * 0.01 / 0.7, rtol=1e-4)
    assert np.all(image_motion(cal, out, [None]) == 0)
    with pytest.raises(InvalidInputError, match="previous vertices"):
        image_motion(cal, out, [v[:2]])


def test_vertex_normals_of_a_cube_point_outward():
    box = trimesh.creation.box((1, 1, 1))
    n = vertex_normals(box.vertices, box.faces)
    assert np.all(np.einsum("ij,ij->i", n, box.vertices) > 0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)


@pytest.mark.parametrize("vertices, faces, albedo, message", [
    (np.zeros((3, 2)), [[0, 1, 2]], (1, 1, 1), "vertices must be"),
    (np.zeros((3, 3)), [[0, 1, 3]], (1, 1, 1), "does not exist"),
    (np.full((3, 3), np.nan), [[0, 1, 2]], (1, 1, 1), "NaN"),
    (np.zeros((3, 3)), [[0, 1, 2]], np.ones((5, 3)), "albedo must be"),
])
def test_bad_meshes_are_refused(vertices, faces, albedo, message):
    with pytest.raises(InvalidInputError, match=message):
        Renderer(camera()).render(vertices, np.asarray(faces), albedo)


def test_the_skinned_hand_covers_its_projected_bones():
    """Every segment's rendered pixels lie along the projection of its bone (ground-truth keypoints)."""
    from core.anatomy import default_anatomy
    from core.handmesh import hand_mesh, skin_vertices
    from core.handmodel import SEGMENT_KEYPOINTS
    from core.kinematics import HandPose, forward_kinematics, keypoints_from_segments
    from core.transforms import make_transform, rot_x

    anatomy = default_anatomy()
    mesh = hand_mesh(anatomy)
    angles = np.zeros((15, 3))
    angles[3:, 0] = np.radians(25)          # fingers a little flexed
    # the palm frame turned half a turn about x: the hand is seen flat-on, about 0.5 m away
    palm = make_transform(rot_x(np.pi), [0.0, 0.06, 0.5])
    segments = forward_kinematics(anatomy, HandPose(palm, angles))
    keypoints = keypoints_from_segments(anatomy, segments)
    vertices = skin_vertices(mesh, anatomy, segments)
    cal = camera(320, 240, f=262.5)
    out = Renderer(cal).render(vertices, mesh.faces, (0.8, 0.6, 0.5))
    hit = out.label == 1
    assert hit.sum() > 2000
    # segment of each hit pixel: the largest skin weight among its triangle's corners
    corners = mesh.faces[out.triangle[hit]]
    segment = np.argmax(mesh.weights[corners].sum(axis=1), axis=1)
    rows, cols = np.nonzero(hit)
    pixels = np.stack([cols, rows], axis=1).astype(float)
    K = cal.K
    proj = keypoints[:, :2] / keypoints[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    for s in range(1, 16):
        a, b = proj[SEGMENT_KEYPOINTS[s, 0]], proj[SEGMENT_KEYPOINTS[s, 1]]
        p = pixels[segment == s]
        assert len(p) > 10, s
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        dist = np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1)
        # within the finger's half thickness (about 8-11 mm -> <= 6 px at 0.5 m) plus a margin
        assert np.median(dist) < 5.0 and np.percentile(dist, 95) < 9.0, (s, np.median(dist))
    # the rendered surface lies in front of the joints, by less than a finger's thickness
    # (a fingertip keypoint ends its finger: the surface there may be a little behind it)
    seen = 0
    for k in range(21):
        c, r = np.rint(proj[k]).astype(int)
        if hit[r, c]:
            seen += 1
            assert -0.002 < keypoints[k, 2] - out.depth[r, c] < 0.03, k
    assert seen >= 15
