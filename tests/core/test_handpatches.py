"""The tracker's hand primitives and their analytic ray casting (core.handpatches)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handmodel import FINGER_SEGMENTS, SEGMENT_KEYPOINTS
from core.handpatches import (
    BREADTH_TO_DEPTH, TrackerShapes, finger_profile, patch_windows, render_full, render_patches, surface_distance,
    tracker_shapes,
)
from core.kinematics import HandPose, forward_kinematics, keypoints_from_segments
from core.synth import kinect_calibration
from core.transforms import invert_transform, make_transform, rot_x

K320 = kinect_calibration((320, 240)).K


@pytest.fixture(scope="module")
def shapes():
    return tracker_shapes(default_anatomy())


def hand_segments(distance=0.5):
    """A slightly flexed right hand seen flat-on (palm toward the camera) about ``distance`` away."""
    anatomy = default_anatomy()
    angles = np.zeros((15, 3))
    angles[3:, 0] = np.radians(25)
    palm = make_transform(rot_x(np.pi), [0.0, 0.06, distance])
    return forward_kinematics(anatomy, HandPose(palm, angles))


def random_samples(rng, n, distance=(0.35, 0.7)):
    """n random phalanx samples: random segments 1..15, orientations, positions in view."""
    seg = rng.integers(1, 16, n)
    R = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    z = rng.uniform(*distance, n)
    t = np.stack([rng.uniform(-0.1, 0.1, n) * z, rng.uniform(-0.08, 0.08, n) * z, z], axis=1)
    return seg, make_transform(R, t)


def inside(shapes, s, q):
    """Points q (..., 3) in segment s's frame inside its primitive: the union of the tapered
    side (elliptic cross-section scaled linearly from 1 at y0 to ``taper`` at y1) and the two
    end ellipsoids (the far one times ``taper``), written down directly."""
    rx, rz, c, y0, y1, tau = (shapes.radius_x[s], shapes.radius_z[s], shapes.cap[s], shapes.y0[s],
                              shapes.y1[s], shapes.taper[s])
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    f = 1.0 + (tau - 1.0) * (y - y0) / (y1 - y0) if y1 > y0 else np.ones_like(y)
    side = (y >= y0) & (y <= y1) & ((x / (f * rx)) ** 2 + (z / (f * rz)) ** 2 <= 1.0)
    near = (x / rx) ** 2 + ((y - y0) / c) ** 2 + (z / rz) ** 2 <= 1.0
    far = (x / (tau * rx)) ** 2 + ((y - y1) / (tau * c)) ** 2 + (z / (tau * rz)) ** 2 <= 1.0
    return side | near | far


def reference_depth(shapes, s, pose, K, pixels, step=2e-4, near=0.05, far=2.0):
    """Brute force: march each ray in small steps of z, then bisect the first entry (no quadratics).

    pixels : (N, 2) (u, v). Returns (N,) z of the first hit, inf where none.
    """
    u, v = pixels[:, 0].astype(float), pixels[:, 1].astype(float)
    y = (v - K[1, 2]) / K[1, 1]
    d = np.stack([(u - K[0, 2] - K[0, 1] * y) / K[0, 0], y, np.ones_like(y)], axis=1)
    inv = invert_transform(pose)
    # march only over the z range the primitive's bounding sphere can occupy
    centre = pose[:3, :3] @ np.array([0.0, 0.5 * (shapes.y0[s] + shapes.y1[s]), 0.0]) + pose[:3, 3]
    radius = 0.5 * (shapes.y1[s] - shapes.y0[s]) + shapes.cap[s] + max(shapes.radius_x[s], shapes.radius_z[s])
    lo, hi = max(near, centre[2] - radius - 1e-3), min(far, centre[2] + radius + 1e-3)
    ts = np.arange(lo, hi, step)
    pts = d[:, None, :] * ts[None, :, None]                         # (N, T, 3) camera frame
    q = pts @ inv[:3, :3].T + inv[:3, 3]
    ins = inside(shapes, s, q)
    hit = ins.any(axis=1)
    first = np.argmax(ins, axis=1)
    out = np.full(len(u), np.inf)
    for n in np.flatnonzero(hit):
        a, b = ts[max(first[n] - 1, 0)], ts[first[n]]
        for _ in range(30):
            mid = 0.5 * (a + b)
            qm = inv[:3, :3] @ (d[n] * mid) + inv[:3, 3]
            if inside(shapes, s, qm):
                b = mid
            else:
                a = mid
        out[n] = b
    return out


def test_shapes_follow_the_anatomy(shapes):
    anatomy = default_anatomy()
    assert isinstance(shapes, TrackerShapes)
    th, length = anatomy.thickness, anatomy.segment_lengths
    assert not shapes.has_model[0] and shapes.has_model[1:].all()
    distal = FINGER_SEGMENTS[:, 2]
    others = np.setdiff1d(np.arange(1, 16), distal)
    # the radius profile: half the thickness at the proximal joint, half the child's at the
    # next joint, linear between (radius_z is the profile's value where the primitive starts)
    profile = finger_profile(anatomy)
    for s in others:
        child = s + 1
        r_at = lambda y: 0.5 * th[s] * (1.0 - profile[s] * y / length[s])
        assert r_at(length[s]) == pytest.approx(0.5 * th[child])
        assert shapes.radius_z[s] == pytest.approx(r_at(shapes.y0[s]))
        assert shapes.radius_z[s] * shapes.taper[s] == pytest.approx(r_at(shapes.y1[s]))
        assert shapes.y1[s] == pytest.approx(length[s])          # joint to joint
    # fingers narrow toward the tip; every cross-section keeps the breadth-to-depth ratio
    assert np.all(shapes.taper[1:] < 1.0) and np.all(shapes.taper[1:] > 0.8)
    np.testing.assert_allclose(shapes.radius_x[1:], BREADTH_TO_DEPTH * shapes.radius_z[1:])
    # a fingertip starts at its joint and its rounded tip ends exactly at the tip keypoint
    np.testing.assert_allclose(shapes.y0[distal], 0.0)
    np.testing.assert_allclose(shapes.radius_z[distal], 0.5 * th[distal])
    np.testing.assert_allclose(shapes.y1[distal] + shapes.taper[distal] * shapes.cap[distal], length[distal])
    # without the taper: capsules of constant cross-section, as before
    flat = tracker_shapes(anatomy, tapered=False)
    np.testing.assert_allclose(flat.taper, 1.0)
    np.testing.assert_allclose(flat.radius_z[1:], 0.5 * th[1:])
    np.testing.assert_allclose(flat.y1[others], length[others])
    np.testing.assert_allclose(flat.y1[distal] + flat.cap[distal], length[distal])
    thick = tracker_shapes(anatomy, thickness_scale=1.2, broadness_scale=1.5, tapered=False)
    np.testing.assert_allclose(thick.radius_z, 1.2 * 0.5 * th)
    np.testing.assert_allclose(thick.radius_x, 1.5 * 0.5 * th)
    with pytest.raises(InvalidInputError, match="thickness_scale"):
        tracker_shapes(anatomy, thickness_scale=0.0)
    with pytest.raises(InvalidInputError, match="broadness_scale"):
        tracker_shapes(anatomy, broadness_scale=float("nan"))


def strongly_tapered(shapes, taper):
    """The same primitives with every phalanx narrowing to ``taper`` (a cone far steeper than
    a finger's, to test the tapered side's quadratic), the fingertips still ending at L."""
    from dataclasses import replace

    tau = np.full(16, float(taper))
    y1 = np.array(shapes.y1)
    distal = FINGER_SEGMENTS[:, 2]
    y1[distal] = np.maximum(shapes.length[distal] - tau[distal] * shapes.cap[distal], shapes.y0[distal])
    return replace(shapes, taper=tau, y1=y1)


@pytest.mark.parametrize("taper", [None, 0.5, 1.3])
def test_render_matches_a_brute_force_ray_march(shapes, rng, taper):
    if taper is not None:
        shapes = strongly_tapered(shapes, taper)
    seg, poses = random_samples(rng, 12)
    origins, size = patch_windows(shapes, seg, poses, K320, (240, 320), margin_px=2)
    depth = render_patches(shapes, seg, poses, K320, origins, size)
    compared = 0
    for m in range(len(seg)):
        i, j = np.mgrid[0:size[0], 0:size[1]]
        pixels = np.stack([origins[m, 0] + j.ravel(), origins[m, 1] + i.ravel()], axis=1)
        ref = reference_depth(shapes, seg[m], poses[m], K320, pixels).reshape(size)
        ours = depth[m]
        both = np.isfinite(ref) & np.isfinite(ours)
        assert both.sum() > 5, m
        # depths agree to well under a tenth of a millimetre (float32 at 0.7 m is ~0.05 um)
        np.testing.assert_allclose(ours[both], ref[both], atol=2e-5)
        # hit masks agree except for grazing rays whose chord is shorter than the march's step
        assert (np.isfinite(ref) != np.isfinite(ours)).sum() <= 0.03 * both.sum() + 2, m
        compared += both.sum()
    assert compared > 500


def test_side_on_capsule_depth_is_distance_minus_radius(shapes):
    s, distance = 7, 0.4     # middle_pp
    L = shapes.length[s]
    # axis (+Y) along camera +x, +Z (palmar) toward the camera (-z): the pad faces the camera
    X, Y, Z = np.array([0, 1.0, 0]), np.array([1.0, 0, 0]), np.array([0, 0, -1.0])
    assert np.allclose(np.cross(Y, Z), X)
    # the segment's middle on the optical axis
    pose = make_transform(np.stack([X, Y, Z], axis=1), [-0.5 * L, 0.0, distance])
    # a patch around the principal point (159.5, 119.5)
    depth = render_patches(shapes, [s], pose[None], K320, np.array([[150, 110]]), (20, 20))[0]
    u, v = 159 - 150, 119 - 110
    # the ray through (159, 119) passes half a pixel off the axis: the ellipse of semi-axes
    # rx (camera y) and rz (camera z) about (y, z) = (0, D) meets the ray y = yr z where
    # (yr^2 / rx^2 + 1 / rz^2) z^2 - 2 D / rz^2 z + D^2 / rz^2 - 1 = 0
    # The phalanx tapers: its cross-section at segment y is the start's times
    # f(y) = 1 + (taper - 1) (y - y0) / (y1 - y0), and the ray meets it at y = L / 2 + x,
    # x = (159 - cx) / fx * z its camera x at the hit (a fixed point, found by iterating).
    def f(y):
        return 1.0 + (shapes.taper[s] - 1.0) * (y - shapes.y0[s]) / (shapes.y1[s] - shapes.y0[s])

    yr = (119 - K320[1, 2]) / K320[1, 1]
    exact = distance
    for _ in range(6):
        scale = f(0.5 * L + (159 - K320[0, 2]) / K320[0, 0] * exact)
        r, rx = shapes.radius_z[s] * scale, shapes.radius_x[s] * scale
        qa, qb, qc = yr ** 2 / rx ** 2 + 1 / r ** 2, -2 * distance / r ** 2, distance ** 2 / r ** 2 - 1
        exact = (-qb - np.sqrt(qb ** 2 - 4 * qa * qc)) / (2 * qa)
    assert abs(depth[v, u] - exact) < 1e-6
    assert abs(depth[v, u] - (distance - shapes.radius_z[s] * f(0.5 * L))) < 5e-5
    # seen from the side (+X toward the camera) the broadness shows instead
    X2, Z2 = np.array([0, 0, -1.0]), np.array([0, -1.0, 0])
    assert np.allclose(np.cross(Y, Z2), X2)
    pose2 = make_transform(np.stack([X2, Y, Z2], axis=1), [-0.5 * L, 0.0, distance])
    depth2 = render_patches(shapes, [s], pose2[None], K320, np.array([[150, 110]]), (20, 20))[0]
    assert abs(depth2[v, u] - (distance - shapes.radius_x[s] * f(0.5 * L))) < 5e-5
    # the width of the silhouette across the axis (camera y is the segment's X): twice the
    # broadness seen at that distance, in pixels
    rows = np.flatnonzero(np.isfinite(depth[:, u]))
    width_px = 2 * shapes.radius_x[s] * f(0.5 * L) * K320[1, 1] / distance
    assert abs(len(rows) - width_px) <= 2


def test_stride_samples_every_other_pixel(shapes, rng):
    seg, poses = random_samples(rng, 20)
    origins, size = patch_windows(shapes, seg, poses, K320, (240, 320))
    full = render_patches(shapes, seg, poses, K320, origins, size, stride=1)
    h2, w2 = (size[0] + 1) // 2, (size[1] + 1) // 2
    half = render_patches(shapes, seg, poses, K320, origins, (h2, w2), stride=2)
    np.testing.assert_allclose(half, full[:, ::2, ::2], rtol=1e-6)
    # a strided window from patch_windows still covers every hit
    o2, s2 = patch_windows(shapes, seg, poses, K320, (240, 320), stride=2)
    assert s2[0] <= h2 + 1 and s2[1] <= w2 + 1


def test_patches_at_and_beyond_image_borders(shapes):
    segments = hand_segments(0.45)
    seg = np.arange(1, 16)
    # move the whole hand so that it straddles the image's left border
    poses = segments[seg].copy()
    poses[:, 0, 3] -= 0.16
    origins, size = patch_windows(shapes, seg, poses, K320, (240, 320))
    assert origins.min() >= -max(size)
    # the patch equals the same region cut out of a whole-image rendering
    full = render_patches(shapes, seg, poses, K320, np.zeros((15, 2), dtype=np.int64), (240, 320))
    depth = render_patches(shapes, seg, poses, K320, origins, size)
    for m in range(15):
        u0, v0 = origins[m]
        h, w = size
        rows = np.arange(v0, v0 + h)
        cols = np.arange(u0, u0 + w)
        rin = (rows >= 0) & (rows < 240)
        cin = (cols >= 0) & (cols < 320)
        np.testing.assert_allclose(depth[m][np.ix_(rin, cin)], full[m][np.ix_(rows[rin], cols[cin])], rtol=1e-6)
        # every hit of the whole image lies in the window (the window covers the projection)
        assert np.isfinite(full[m]).sum() == np.isfinite(depth[m][np.ix_(rin, cin)]).sum(), m
    # a patch entirely outside the image renders the primitive there all the same (it is analytic)
    off = render_patches(shapes, seg[:1], poses[:1], K320, np.array([[-400, -400]]), (10, 10))
    assert off.shape == (1, 10, 10) and not np.isnan(off).any()


def test_windows_cover_every_sample_of_their_segment(shapes, rng):
    base = hand_segments(0.5)
    seg = np.repeat(np.arange(1, 16), 20)
    poses = base[seg].copy()
    poses[:, :3, 3] += rng.normal(0, 0.004, (len(seg), 3))
    turn = Rotation.from_rotvec(rng.normal(0, 0.15, (len(seg), 3))).as_matrix()
    poses[:, :3, :3] = poses[:, :3, :3] @ turn
    origins, size = patch_windows(shapes, seg, poses, K320, (240, 320), margin_px=1)
    # one window per segment
    for s in range(1, 16):
        assert len(np.unique(origins[seg == s], axis=0)) == 1
    full = render_patches(shapes, seg, poses, K320, np.zeros((len(seg), 2), dtype=np.int64), (240, 320))
    depth = render_patches(shapes, seg, poses, K320, origins, size)
    assert np.array_equal(np.isfinite(full).sum(axis=(1, 2)), np.isfinite(depth).sum(axis=(1, 2)))
    assert size[0] < 120 and size[1] < 120


def test_palm_and_samples_behind_the_camera_render_nothing(shapes):
    segments = hand_segments(0.5)
    origins, size = patch_windows(shapes, np.arange(16), segments, K320, (240, 320))
    depth = render_patches(shapes, np.arange(16), segments, K320, origins, size)
    assert np.isinf(depth[0]).all()
    assert np.isfinite(depth[1:]).any(axis=(1, 2)).all()
    behind = segments.copy()
    behind[:, 2, 3] *= -1.0
    depth = render_patches(shapes, np.arange(16), behind, K320, np.zeros((16, 2), dtype=np.int64), (240, 320))
    assert np.isinf(depth).all()
    empty = render_patches(shapes, np.zeros(0, dtype=int), np.zeros((0, 4, 4)), K320,
                           np.zeros((0, 2), dtype=int), (8, 8))
    assert empty.shape == (0, 8, 8)


def test_full_rendering_lies_along_the_bones(shapes):
    anatomy = default_anatomy()
    segments = hand_segments(0.5)
    depth = render_full(shapes, segments, K320, (240, 320))
    assert depth.shape == (240, 320) and depth.dtype == np.float32
    hit = np.isfinite(depth)
    assert 1500 < hit.sum() < 6000
    kp = keypoints_from_segments(anatomy, segments)
    alone = render_patches(shapes, np.arange(1, 16), segments[1:], K320, np.zeros((15, 2), dtype=np.int64),
                           (240, 320))
    np.testing.assert_array_equal(alone.min(axis=0), depth)
    # each phalanx alone: the ray through its projected mid-axis point meets the surface in front
    # of that point by its radius, divided by the cosine of the axis' tilt out of the image plane
    for s in range(1, 16):
        a, b = kp[SEGMENT_KEYPOINTS[s, 0]], kp[SEGMENT_KEYPOINTS[s, 1]]
        mid = 0.5 * (a + b)
        u, v = (K320 @ (mid / mid[2]))[:2]
        u, v = int(round(u)), int(round(v))
        ray = np.linalg.solve(K320, [u, v, 1.0])
        z_axis = mid[2]         # the axis point on that ray is within half a pixel of mid
        tilt = abs(np.dot((b - a) / np.linalg.norm(b - a), ray / np.linalg.norm(ray)))
        gap = z_axis - alone[s - 1, v, u]
        r_lo, r_hi = min(shapes.radius_x[s], shapes.radius_z[s]), max(shapes.radius_x[s], shapes.radius_z[s])
        assert 0.8 * r_lo < gap < 1.2 * r_hi / np.sqrt(1 - tilt ** 2), s


def test_bad_arguments_are_refused(shapes):
    pose = np.eye(4)[None]
    with pytest.raises(InvalidInputError, match="segments"):
        render_patches(shapes, [1.5], pose, K320, [[0, 0]], (4, 4))
    with pytest.raises(InvalidInputError, match="0..15"):
        render_patches(shapes, [16], pose, K320, [[0, 0]], (4, 4))
    with pytest.raises(InvalidInputError, match="poses"):
        render_patches(shapes, [1, 2], pose, K320, [[0, 0]] * 2, (4, 4))
    with pytest.raises(InvalidInputError, match="origins"):
        render_patches(shapes, [1], pose, K320, [[0.5, 0]], (4, 4))
    with pytest.raises(InvalidInputError, match="stride"):
        render_patches(shapes, [1], pose, K320, [[0, 0]], (4, 4), stride=0)
    with pytest.raises(InvalidInputError, match="camera matrix"):
        render_patches(shapes, [1], pose, np.eye(2), [[0, 0]], (4, 4))
    with pytest.raises(InvalidInputError, match="NaN"):
        render_patches(shapes, [1], pose * np.nan, K320, [[0, 0]], (4, 4))
    with pytest.raises(InvalidInputError, match="TrackerShapes"):
        render_patches(None, [1], pose, K320, [[0, 0]], (4, 4))


def test_sparse_rendering_holds_the_hits_of_the_dense_patches(shapes, rng):
    from core.handpatches import render_sparse

    seg, poses = random_samples(rng, 40)
    seg[:3] = 0                                          # the palm: no pixels
    for stride in (1, 2, 3):
        sample, pixel, depth = render_sparse(shapes, seg, poses, K320, (240, 320), stride=stride)
        assert sample.dtype == np.int64 and pixel.dtype == np.int64 and depth.dtype == np.float32
        assert np.all(np.isfinite(depth)) and not np.isin(sample, [0, 1, 2]).any()
        v, u = np.divmod(pixel, 320)
        assert np.all((u % stride == 0) & (v % stride == 0))
        # the dense rendering of the whole image on the same grid
        size = (-(-240 // stride), -(-320 // stride))
        full = render_patches(shapes, seg, poses, K320, np.zeros((len(seg), 2), dtype=np.int64), size, stride)
        m, i, j = np.nonzero(np.isfinite(full))
        dense = sorted(zip(m.tolist(), (i * stride * 320 + j * stride).tolist()))
        assert sorted(zip(sample.tolist(), pixel.tolist())) == dense
        order = np.lexsort((pixel, sample))
        np.testing.assert_allclose(depth[order], full[m, i, j], rtol=1e-6)


def dense_surface(shapes, s, n=300):
    """(M, 3) points on the surfaces of segment s's three parts (the tapered side and the two end
    ellipsoids), in its frame, sampled by their parameters (no distances involved)."""
    rx, rz, c, y0, y1, tau = (shapes.radius_x[s], shapes.radius_z[s], shapes.cap[s], shapes.y0[s],
                              shapes.y1[s], shapes.taper[s])
    theta = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    y = np.linspace(y0, y1, n)
    f = 1.0 + (tau - 1.0) * (y - y0) / (y1 - y0)
    T, Y = np.meshgrid(theta, y)
    F = np.repeat(f[:, None], n, axis=1)
    side = np.stack([F * rx * np.cos(T), Y, F * rz * np.sin(T)], axis=-1).reshape(-1, 3)
    U, V = np.meshgrid(np.linspace(0.0, np.pi, n), theta)
    cap = np.stack([rx * np.sin(U) * np.cos(V), c * np.cos(U), rz * np.sin(U) * np.sin(V)], axis=-1).reshape(-1, 3)
    return np.concatenate([side, cap + [0.0, y0, 0.0], tau * cap + [0.0, y1, 0.0]])


@pytest.mark.parametrize("taper", [None, 0.5])
def test_surface_distance_matches_a_dense_surface(shapes, rng, taper):
    from scipy.spatial import cKDTree

    if taper is not None:
        shapes = strongly_tapered(shapes, taper)
    for s in (1, 5, 6, 8, 15):
        local = rng.uniform([-0.025, -0.02, -0.025], [0.025, shapes.length[s] + 0.02, 0.025], (1500, 3))
        # the same points seen through two poses of the segment: distances belong to the frame
        poses = make_transform(Rotation.random(2, random_state=s).as_matrix(), [[0.0, 0.0, 0.5], [0.1, -0.05, 0.7]])
        world = np.stack([local @ T[:3, :3].T + T[:3, 3] for T in poses])
        d0 = surface_distance(shapes, s, poses[:1], world[0])[0]
        d1 = surface_distance(shapes, s, poses[1:], world[1])[0]
        np.testing.assert_allclose(d0, d1, atol=1e-7)        # single precision: 0.1 um
        # the sign says inside or out (the test's own inside test)
        np.testing.assert_array_equal(d0 < 0, inside(shapes, s, local))
        reference = cKDTree(dense_surface(shapes, s)).query(local)[0]
        out = d0 > 0
        assert out.sum() > 1000
        # outside: the unsigned distance to the surface within 0.15 mm (the steep cone's slope is
        # ignored by the radial measure; the sampling's spacing is about 0.1 mm)
        tolerance = 1.5e-4 if taper is None else 1e-3
        assert np.max(np.abs(d0[out] - reference[out])) < tolerance, s


def test_surface_distance_refuses_the_palm_and_bad_shapes(shapes):
    with pytest.raises(InvalidInputError, match="without a primitive"):
        surface_distance(shapes, 0, np.eye(4)[None], np.zeros((3, 3)))
    with pytest.raises(InvalidInputError, match=r"\(P, 3\)"):
        surface_distance(shapes, 3, np.eye(4)[None], np.zeros((3, 2)))
    with pytest.raises(InvalidInputError, match=r"\(M, P, 3\)"):
        surface_distance(shapes, 3, np.eye(4)[None], np.zeros((2, 3, 3)))    # two sets, one pose
