"""Observation and occlusion models of the hand tracker (core.observation, thesis 4.3.1-4.3.2)."""

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handpatches import patch_windows, render_full, render_patches, tracker_shapes
from core.kinematics import HandPose, forward_kinematics
from core.observation import (
    DepthObservation, PatchScores, object_occluded_fraction, segment_log_likelihood, unoccluded_fraction,
)
from core.synth import kinect_calibration
from core.transforms import make_transform, rot_x

CAL = kinect_calibration((320, 240))
K = CAL.K
SHAPE = (240, 320)


@pytest.fixture(scope="module")
def shapes():
    return tracker_shapes(default_anatomy())


def hand_segments(distance=0.5, flex_deg=25.0):
    anatomy = default_anatomy()
    angles = np.zeros((15, 3))
    angles[3:, 0] = np.radians(flex_deg)
    palm = make_transform(rot_x(np.pi), [0.0, 0.06, distance])
    return forward_kinematics(anatomy, HandPose(palm, angles))


def sideways(segments, s):
    """Unit camera-frame direction across segment s in the image plane (perpendicular to its axis)."""
    axis = segments[s, :3, 1]
    side = np.cross(axis, segments[s, :3, 3] / np.linalg.norm(segments[s, :3, 3]))
    return side / np.linalg.norm(side)


def shifted(segments, s, offsets):
    """(len(offsets), 4, 4) copies of segment s's pose translated by the (3,) offsets (metres)."""
    poses = np.repeat(segments[s][None], len(offsets), axis=0)
    poses[:, :3, 3] += np.asarray(offsets)
    return poses


def score(obs, shapes, seg, poses, stride=1):
    origins, size = patch_windows(shapes, seg, poses, K, SHAPE, stride=stride)
    depth = render_patches(shapes, seg, poses, K, origins, size, stride=stride)
    return obs.evaluate(depth, origins, stride=stride)


def reference_scores(depth, skin, model, origins, stride=1, self_occ=0.010, obj_tol=0.003):
    """Pixel-by-pixel loops over the rules of core.observation's docstring (slow, small cases)."""
    H, W = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    skin = skin & valid
    sk_rows, sk_cols = np.nonzero(skin)
    Kinv = np.linalg.inv(K)

    def point(u, v, z):
        return Kinv @ np.array([u, v, 1.0]) * z

    out = []
    for m in range(len(model)):
        ds, pixels, n_self, n_obj = [], 0, 0, 0
        for i in range(model.shape[1]):
            for j in range(model.shape[2]):
                zm = model[m, i, j]
                u, v = origins[m, 0] + j * stride, origins[m, 1] + i * stride
                if not (np.isfinite(zm) and zm > 0) or not (0 <= u < W and 0 <= v < H):
                    continue
                pixels += 1
                zd = depth[v, u]
                if skin[v, u] and zd < zm - self_occ:
                    n_self += 1
                elif not skin[v, u] and valid[v, u] and zd < zm - obj_tol:
                    n_obj += 1
                elif len(sk_rows) == 0:
                    continue
                elif skin[v, u]:
                    ds.append(abs(zm - zd))
                else:
                    k = np.argmin((sk_rows - v) ** 2 + (sk_cols - u) ** 2)
                    r, c = sk_rows[k], sk_cols[k]
                    ds.append(np.linalg.norm(point(u, v, zm) - point(c, r, depth[r, c])))
        out.append((np.mean(ds) if ds else 0.0, len(ds), pixels, n_self, n_obj))
    return np.array(out)


def test_the_model_on_its_own_surface_scores_the_noise_and_worse_when_shifted(shapes, rng):
    segments = hand_segments()
    sigma = 0.001
    everything = render_full(shapes, segments, K, SHAPE)
    hand = DepthObservation(everything + rng.normal(0, sigma, SHAPE).astype(np.float32), np.isfinite(everything), K)
    full_image = (np.zeros((1, 2), dtype=np.int64), SHAPE)
    for s in (2, 4, 5, 7, 9, 11, 14):
        offsets = [d * sideways(segments, s) for d in (0.0, 0.002, 0.005, 0.010)]
        poses = shifted(segments, s, offsets)
        # data of this phalanx alone: on it, dhat is the mean absolute noise E|N(0, sigma)| = 0.8 sigma
        alone = render_patches(shapes, [s], segments[s][None], K, *full_image)[0]
        obs = DepthObservation(alone + rng.normal(0, sigma, SHAPE).astype(np.float32), np.isfinite(alone), K)
        sc = score(obs, shapes, np.full(4, s), poses)
        assert 0.7 * sigma < sc.dhat[0] < 0.9 * sigma, (s, sc.dhat)
        assert sc.counted[0] == sc.model_pixels[0]
        assert np.all(np.diff(sc.dhat) > 0), (s, sc.dhat)
        # within the whole hand the neighbours' caps overlap at the joints: a little more on
        # the data, and still growing with the shift
        sc = score(hand, shapes, np.full(4, s), poses)
        assert sc.dhat[0] < 2.5 * sigma, (s, sc.dhat)
        assert np.all(np.diff(sc.dhat) > 0), (s, sc.dhat)
        # (not by as much: 10 mm sideways lands a phalanx half on its neighbour, which is skin too)
        assert sc.dhat[3] > 1.5 * sc.dhat[0]
        assert np.all(sc.counted > 0.6 * sc.model_pixels)   # neighbours in front at the joints


@pytest.fixture(scope="module")
def skinned_capture():
    """The project's skinned synthetic hand (never the tracker's primitives), rendered at a known pose."""
    from core.handmesh import hand_mesh, skin_vertices
    from core.render import Renderer

    anatomy = default_anatomy()
    segments = hand_segments(0.45, flex_deg=20.0)
    mesh = hand_mesh(anatomy)
    out = Renderer(CAL).render(skin_vertices(mesh, anatomy, segments), mesh.faces, (0.8, 0.6, 0.5))
    rng = np.random.default_rng(7)
    # a range camera's noise and millimetre steps (core.sensor's defaults, without dropouts)
    depth = np.round((out.depth + rng.normal(0, 0.001, SHAPE)) * 1000.0) / 1000.0
    return segments, depth.astype(np.float32), out.label == 1, out.color


@pytest.mark.parametrize("labels", ["ground truth", "skin detector"])
def test_the_likelihood_peaks_at_the_true_pose_of_a_synthetic_capture(shapes, skinned_capture, labels):
    from core.skin import SkinDetector

    segments, depth, skin, color = skinned_capture
    if labels == "skin detector":
        skin = SkinDetector().segment(color, depth)
        assert skin.sum() > 4000
    obs = DepthObservation(depth, skin, K)
    sigma_obs = 0.002
    for s in range(1, 16):
        across = sideways(segments, s)
        toward = -segments[s, :3, 3] / np.linalg.norm(segments[s, :3, 3])
        # the thumb's metacarpal lies in the skinned hand's thenar bulge, whose surface is the
        # palm's rather than a capsule's: it is held to the 10 mm shifts only
        shifts = (0.010,) if s == 1 else (0.005, 0.010)
        offsets = [np.zeros(3)] + [d * v for d in shifts for v in (across, -across, toward, -toward)]
        sc = score(obs, shapes, np.full(len(offsets), s), shifted(segments, s, offsets))
        alpha = unoccluded_fraction(sc)[0]            # from the "predicted" (here: true) pose
        assert alpha > 0.9
        logl = segment_log_likelihood(sc.dhat, sc.counted, alpha, sigma_obs)
        assert np.all(np.isfinite(logl)) and sc.counted[0] > 50
        assert np.argmax(logl) == 0 and np.all(logl[1:] < logl[0]), (s, sc.dhat * 1000)
        # the skinned mesh is not the tracker's capsule: a few millimetres of model error
        assert sc.dhat[0] < 0.0035, (s, sc.dhat[0])


def test_self_and_object_occlusion_are_labelled(shapes):
    depth = np.full(SHAPE, 0.8, dtype=np.float32)      # a wall far behind
    skin = np.zeros(SHAPE, dtype=bool)
    # a constant model patch 10 x 12 at 0.5 m over pixels (100..111, 50..59)
    model = np.full((1, 10, 12), 0.5, dtype=np.float32)
    origins = np.array([[100, 50]])
    cols = slice(100, 112)
    depth[50:53, cols], skin[50:53, cols] = 0.48, True     # rows 0-2: skin 20 mm closer: self-occluded
    depth[53:55, cols], skin[53:55, cols] = 0.495, True    # rows 3-4: skin 5 mm closer: compared
    depth[55:57, cols] = 0.49                               # rows 5-6: object 10 mm closer: occluded
    depth[57:58, cols] = 0.499                              # row 7: object at the model's depth: not
    depth[58:59, cols] = np.nan                             # row 8: no data
    # row 9: the far wall (non-skin behind the model)
    obs = DepthObservation(depth, skin, K)
    sc = obs.evaluate(model, origins)
    assert isinstance(sc, PatchScores) and len(sc) == 1
    assert sc.model_pixels[0] == 120
    assert sc.self_occluded[0] == 36
    assert sc.object_occluded[0] == 24
    assert sc.occluded[0] == 60
    assert sc.counted[0] == 60
    ref = reference_scores(depth, skin, model, origins)
    np.testing.assert_allclose(sc.dhat, ref[:, 0], rtol=1e-5)
    # skin rows compare depth: 5 mm; the others are 3D distances to the nearest skin point
    assert sc.dhat[0] > 0.005
    np.testing.assert_allclose(unoccluded_fraction(sc), [0.5])
    np.testing.assert_allclose(object_occluded_fraction(sc), [24 / 120])   # the object rows only


def test_evaluate_agrees_with_a_pixel_by_pixel_reference(shapes, rng):
    segments = hand_segments()
    truth = render_full(shapes, segments, K, SHAPE)
    depth = truth + rng.normal(0, 0.002, SHAPE).astype(np.float32)
    # an object bar in front of the index finger, holes, and a few stray skin pixels
    depth[60:75, 150:200] = 0.44
    skin = np.isfinite(truth)
    skin[60:75, 150:200] = False
    depth[90:95, 140:170] = np.nan
    skin[rng.integers(0, 240, 50), rng.integers(0, 320, 50)] = True
    depth[0, :] = 0.0
    obs = DepthObservation(depth, skin, K)
    seg = np.array([4, 5, 6, 7, 8, 13])
    poses = segments[seg].copy()
    poses[:, :3, 3] += rng.normal(0, 0.004, (len(seg), 3))
    for stride in (1, 2):
        origins, size = patch_windows(shapes, seg, poses, K, SHAPE, stride=stride)
        origins[-1] = (-5, -3)       # one patch across the image corner
        model = render_patches(shapes, seg, poses, K, origins, size, stride=stride)
        sc = obs.evaluate(model, origins, stride=stride)
        ref = reference_scores(depth, skin, model, origins, stride=stride)
        # (ties among equally near skin pixels may pick different points: a loose rtol)
        np.testing.assert_allclose(sc.dhat, ref[:, 0], rtol=1e-2, atol=1e-7)
        np.testing.assert_array_equal(sc.counted, ref[:, 1])
        np.testing.assert_array_equal(sc.model_pixels, ref[:, 2])
        np.testing.assert_array_equal(sc.self_occluded, ref[:, 3])
        np.testing.assert_array_equal(sc.object_occluded, ref[:, 4])
    assert sc.object_occluded[:3].sum() > 0


def test_the_extended_distance_transform_holds_the_nearest_skin_point(rng):
    depth = rng.uniform(0.4, 0.6, SHAPE).astype(np.float32)
    skin = np.zeros(SHAPE, dtype=bool)
    skin[rng.integers(0, 240, 40), rng.integers(0, 320, 40)] = True
    obs = DepthObservation(depth, skin, K)
    rows, cols = np.nonzero(skin)
    for v, u in zip(rng.integers(0, 240, 200), rng.integers(0, 320, 200)):
        d2 = (rows - v) ** 2 + (cols - u) ** 2
        p = obs.nearest_skin[v, u]
        # the point is that of a skin pixel at the least 2D distance (ties: any of them)
        near = np.flatnonzero(d2 == d2.min())
        assert any(np.allclose(p, obs.points[rows[k], cols[k]]) for k in near)
    # back-projection uses the pixel-centre convention of core.render / CameraCalibration
    np.testing.assert_allclose(obs.points, CAL.backproject(depth), rtol=1e-6, atol=1e-7)


def test_a_fully_occluded_segment_has_alpha_zero_and_a_flat_likelihood(shapes):
    segments = hand_segments()
    depth = np.full(SHAPE, 0.30, dtype=np.float32)          # a non-skin board in front of everything
    skin = np.zeros(SHAPE, dtype=bool)
    skin[:10, :10] = True                                     # some skin far away, behind the board's edge
    depth[:10, :10] = 0.6
    obs = DepthObservation(depth, skin, K)
    s = 8
    sc = score(obs, shapes, np.full(5, s), shifted(segments, s, np.random.default_rng(0).normal(0, 0.005, (5, 3))))
    assert np.all(sc.occluded == sc.model_pixels) and np.all(sc.model_pixels > 0)
    assert np.all(sc.counted == 0)
    alpha = unoccluded_fraction(sc)
    np.testing.assert_array_equal(alpha, 0.0)
    logl = segment_log_likelihood(sc.dhat, sc.counted, alpha[0], 0.002)
    np.testing.assert_array_equal(logl, 0.0)
    # alpha 0 flattens any evidence
    np.testing.assert_array_equal(segment_log_likelihood(np.array([0.001, 0.01]), np.array([5, 5]), 0.0, 0.002), 0)


def test_samples_without_evidence_get_the_worst_evidence_of_their_segment():
    dhat = np.array([0.001, 0.0, 0.004, 0.0])
    counted = np.array([10, 0, 20, 0])
    logl = segment_log_likelihood(dhat, counted, 0.5, 0.002)
    np.testing.assert_allclose(logl, -0.5 * np.array([0.5, 2.0, 2.0, 2.0]) ** 2)
    alpha = np.array([1.0, 1.0, 0.5, 0.5])
    np.testing.assert_allclose(segment_log_likelihood(dhat, counted, alpha, 0.002),
                               -alpha * np.array([0.5, 2.0, 2.0, 2.0]) ** 2)
    np.testing.assert_array_equal(segment_log_likelihood(dhat, np.zeros(4, dtype=int), 1.0, 0.002), 0.0)
    assert segment_log_likelihood(np.zeros(0), np.zeros(0, dtype=int), 1.0, 0.002).shape == (0,)
    with pytest.raises(InvalidInputError, match="sigma_obs"):
        segment_log_likelihood(dhat, counted, 1.0, 0.0)
    with pytest.raises(InvalidInputError, match="alpha"):
        segment_log_likelihood(dhat, counted, 1.5, 0.002)
    with pytest.raises(InvalidInputError, match="dhat and counted"):
        segment_log_likelihood(dhat, counted[:2], 1.0, 0.002)


def test_missing_depth_and_no_skin_never_make_nan(shapes, rng):
    segments = hand_segments()
    truth = render_full(shapes, segments, K, SHAPE)
    depth = truth.copy()
    holes = rng.random(SHAPE)
    depth[holes < 0.2] = np.nan
    depth[(holes >= 0.2) & (holes < 0.3)] = np.inf
    depth[(holes >= 0.3) & (holes < 0.4)] = 0.0
    depth[(holes >= 0.4) & (holes < 0.45)] = -np.inf
    skin = np.isfinite(truth) | (holes < 0.45)              # skin claimed where depth is missing too
    seg = np.repeat(np.arange(1, 16), 4)
    poses = segments[seg].copy()
    poses[:, :3, 3] += rng.normal(0, 0.004, (len(seg), 3))
    origins, size = patch_windows(shapes, seg, poses, K, SHAPE)
    model = render_patches(shapes, seg, poses, K, origins, size)
    model[0, :3, :3] = np.nan                                # holes in a model patch too
    for obs in (DepthObservation(depth, skin, K), DepthObservation(depth, np.zeros(SHAPE, bool), K),
                DepthObservation(np.full(SHAPE, np.nan), skin, K)):
        assert not np.isnan(obs.points).any() and not np.isnan(obs.nearest_skin).any()
        assert not (obs.skin & ~obs.valid).any()
        sc = obs.evaluate(model, origins)
        for name in ("dhat", "counted", "model_pixels", "occluded"):
            assert np.all(np.isfinite(getattr(sc, name))), name
        alpha = unoccluded_fraction(sc)
        assert np.all(np.isfinite(alpha)) and np.all((alpha >= 0) & (alpha <= 1))
        for s in range(1, 16):
            logl = segment_log_likelihood(sc.dhat[seg == s], sc.counted[seg == s], alpha[seg == s][0], 0.002)
            assert np.all(np.isfinite(logl))
        if not obs.has_skin:
            assert np.all(sc.counted == 0) and np.all(sc.dhat == 0)


def test_pixels_outside_the_image_are_excluded(shapes):
    segments = hand_segments()
    obs = DepthObservation(render_full(shapes, segments, K, SHAPE), np.ones(SHAPE, bool), K)
    seg = np.array([7])
    origins, size = patch_windows(shapes, seg, segments[seg], K, SHAPE)
    model = render_patches(shapes, seg, segments[seg], K, origins, size)
    inside = obs.evaluate(model, origins)
    # the same model patch placed so that its upper half falls above the image
    moved = np.array([[origins[0, 0], -size[0] // 2]])
    part = obs.evaluate(model, moved)
    rows_in = np.arange(size[0]) + moved[0, 1] >= 0
    assert part.model_pixels[0] == np.isfinite(model[0][rows_in]).sum() < inside.model_pixels[0]
    assert part.occluded[0] + part.counted[0] == part.model_pixels[0]


def test_bad_inputs_are_refused():
    with pytest.raises(InvalidInputError, match="differ in shape"):
        DepthObservation(np.zeros((4, 4)), np.zeros((4, 5), bool), K)
    with pytest.raises(InvalidInputError, match="bool"):
        DepthObservation(np.zeros((4, 4)), np.zeros((4, 4)), K)
    with pytest.raises(InvalidInputError, match="camera matrix"):
        DepthObservation(np.zeros((4, 4)), np.zeros((4, 4), bool), np.eye(3) * 0)
    obs = DepthObservation(np.zeros((4, 4)), np.zeros((4, 4), bool), K)
    with pytest.raises(InvalidInputError, match="model_depth"):
        obs.evaluate(np.zeros((4, 4)), np.zeros((1, 2), int))
    with pytest.raises(InvalidInputError, match="origins"):
        obs.evaluate(np.zeros((2, 4, 4)), np.zeros((1, 2), int))
    with pytest.raises(InvalidInputError, match="stride"):
        obs.evaluate(np.zeros((1, 4, 4)), np.zeros((1, 2), int), stride=0)


def test_the_sparse_path_scores_like_the_dense_patches(shapes, skinned_capture, rng):
    from core.handpatches import render_sparse

    segments, depth, skin, _ = skinned_capture
    depth = depth.copy()
    depth[100:110, :] = 0.40                                     # an object bar across the fingers
    obs = DepthObservation(depth, skin & ~(np.arange(240) // 10 == 10)[:, None], K)
    seg = np.repeat(np.arange(16), 6)
    poses = segments[seg].copy()
    poses[:, :3, 3] += rng.normal(0, 0.004, (len(seg), 3))
    poses[5, 2, 3] = -0.3                                         # one sample behind the camera
    for stride in (1, 2):
        origins, size = patch_windows(shapes, seg, poses, K, SHAPE, stride=stride)
        origins -= origins % stride                               # patches on the sparse path's grid
        model = render_patches(shapes, seg, poses, K, origins, (size[0] + 1, size[1] + 1), stride=stride)
        dense = obs.evaluate(model, origins, stride=stride)
        sparse = obs.evaluate_sparse(*render_sparse(shapes, seg, poses, K, SHAPE, stride=stride), len(seg))
        for name in ("counted", "model_pixels", "occluded", "self_occluded", "object_occluded"):
            np.testing.assert_array_equal(getattr(sparse, name), getattr(dense, name), err_msg=name)
        np.testing.assert_allclose(sparse.dhat, dense.dhat, rtol=1e-5)
        assert dense.object_occluded.sum() > 0 and dense.self_occluded.sum() >= 0
    with pytest.raises(InvalidInputError, match="sample indices"):
        obs.evaluate_sparse(np.array([3]), np.array([0]), np.array([0.5]), 2)
    with pytest.raises(InvalidInputError, match="pixel indices"):
        obs.evaluate_sparse(np.array([0]), np.array([240 * 320]), np.array([0.5]), 1)
    empty = obs.evaluate_sparse(np.zeros(0, int), np.zeros(0, int), np.zeros(0), 3)
    assert np.all(empty.counted == 0) and len(empty) == 3


def test_occluded_model_pixels_follow_the_occlusion_rules():
    """``DepthObservation.occluded``: a model pixel is hidden by skin more than self_occlusion_m
    in front of it, or by anything else in front of it; not by data behind it or by no data."""
    depth = np.full((4, 4), 0.70)
    depth[0, 0] = 0.0                                  # no data
    skin = np.zeros((4, 4), dtype=bool)
    skin[1] = True                                     # row 1 skin, the others an object
    obs = DepthObservation(depth, skin, np.array([[100.0, 0, 2], [0, 100.0, 2], [0, 0, 1]]))
    pixel = np.array([0, 4, 5, 6, 8, 9])               # (0,0) no data; row 1 skin; row 2 object
    model = np.array([0.75, 0.705, 0.72, 0.69, 0.75, 0.69])
    np.testing.assert_array_equal(obs.occluded(pixel, model), [False, False, True, False, True, False])
    with pytest.raises(InvalidInputError, match="inside"):
        obs.occluded(np.array([16]), np.array([0.7]))
