"""core.sensor: noise statistics, quantisation, grazing dropout, motion artefacts, presets."""

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from core.errors import InvalidInputError
from core.render import Renderer
from core.sensor import SENSOR_PRESETS, SensorModel, incidence_cos, silhouette_edges

OFF = dict(noise_mm=0.0, quantise_mm=0.0, grazing_deg=None, motion_artefacts=False, range_m=None,
           color_noise=0.0)


def camera(width=160, height=120, f=140.0):
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return SimpleNamespace(K=K, width=width, height=height)


def plane(z, cal=None, half=3.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return Renderer(cal or camera()).render(v, np.array([[0, 1, 2], [0, 2, 3]]), (0.5, 0.5, 0.5))


def square(cal, z=0.7, half=0.05, background=None):
    """A square at z (label 1), optionally in front of a wall (label 2)."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    objects = []
    if background is not None:
        b = np.array([[-3, -3, background], [3, -3, background], [3, 3, background], [-3, 3, background]])
        objects.append((b, f, (0.2, 0.2, 0.2)))
    return Renderer(cal).render(v, f, (0.5, 0.5, 0.5), objects)


@pytest.mark.parametrize("z", [0.7, 1.4])
def test_depth_noise_has_the_set_sigma_growing_with_depth_squared(z):
    rendered = plane(z)
    depth = SensorModel(**{**OFF, "noise_mm": 1.0}).apply(rendered)
    error = (depth - z).astype(np.float64)
    expected = 1e-3 * (z / 0.7) ** 2
    n = error.size
    assert abs(error.mean()) < 4 * expected / np.sqrt(n)
    assert error.std() == pytest.approx(expected, rel=0.03)
    # Gaussian: about 68 % within one sigma
    assert np.mean(np.abs(error) < expected) == pytest.approx(0.6827, abs=0.02)


def test_quantisation_to_one_millimetre():
    rendered = plane(0.7123456)
    depth = SensorModel(**{**OFF, "noise_mm": 2.0, "quantise_mm": 1.0}).apply(rendered)
    mm = depth.astype(np.float64) * 1000
    np.testing.assert_allclose(mm, np.round(mm), atol=2e-3)
    assert len(np.unique(np.round(mm))) > 5       # the noise spans several steps
    clean = SensorModel(**{**OFF, "quantise_mm": 1.0}).apply(rendered)
    np.testing.assert_allclose(clean, 0.712, atol=1e-6)
    coarse = SensorModel(**{**OFF, "quantise_mm": 5.0}).apply(rendered)
    np.testing.assert_allclose(coarse, 0.710, atol=1e-6)


def test_working_range_drops_near_and_far_surfaces():
    assert np.all(np.isnan(SensorModel(**{**OFF, "range_m": (0.3, 4.0)}).apply(plane(0.2))))
    assert np.all(np.isnan(SensorModel(**{**OFF, "range_m": (0.3, 4.0)}).apply(plane(5.0))))
    assert np.all(np.isfinite(SensorModel(**{**OFF, "range_m": (0.3, 4.0)}).apply(plane(1.0))))


def test_grazing_angles_are_dropped_where_expected():
    cal = camera()
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.08)
    rendered = Renderer(cal).render(sphere.vertices + [0, 0, 0.6], sphere.faces, (0.5, 0.5, 0.5))
    cos = incidence_cos(rendered)
    hit = rendered.label == 1
    angle = np.degrees(np.arccos(np.clip(cos, 0, 1)))
    depth = SensorModel(**{**OFF, "grazing_deg": 70.0}).apply(rendered)
    dropped = hit & np.isnan(depth)
    np.testing.assert_array_equal(dropped, hit & (angle > 70.0))
    assert dropped.sum() > 50 and (hit & ~dropped).sum() > 500
    # dropped pixels form the rim: they are farther from the sphere's image centre than kept ones
    rows, cols = np.nonzero(hit)
    r = np.hypot(rows - 59.5, cols - 79.5)
    assert r[dropped[hit]].min() > np.percentile(r[~dropped[hit]], 80)
    # off: nothing dropped
    assert np.all(np.isfinite(SensorModel(**OFF).apply(rendered)[hit]))


def test_silhouette_edges_are_the_border_pixels_of_each_surface():
    cal = camera()
    rendered = square(cal, background=1.2)
    edges = silhouette_edges(rendered.depth, rendered.label)
    square_px = rendered.label == 1
    rows, cols = np.nonzero(square_px)
    border = square_px & ((np.arange(160)[None, :] == cols.min()) | (np.arange(160)[None, :] == cols.max())
                          | (np.arange(120)[:, None] == rows.min()) | (np.arange(120)[:, None] == rows.max()))
    np.testing.assert_array_equal(edges & square_px, border)
    # the wall's pixels next to the square are edges too (another label), its image border is not
    assert edges[~square_px].sum() > 0 and not edges[0].any()


def test_motion_artefacts_only_near_moving_edges_and_off_when_disabled():
    cal = camera()
    rendered = square(cal, background=1.2)
    motion = np.where(rendered.label == 1, 8.0, 0.0).astype(np.float32)   # the square moves 8 px/frame
    model = SensorModel(**{**OFF, "motion_artefacts": True, "motion_band": 0.5, "motion_band_max_px": 6.0})
    clean = SensorModel(**OFF).apply(rendered)
    corrupted = model.apply(rendered, motion, frame=3)
    changed = ~((corrupted == clean) | (np.isnan(corrupted) & np.isnan(clean)))
    assert changed.sum() > 20
    edges = silhouette_edges(rendered.depth, rendered.label) & (rendered.label == 1)
    from scipy.ndimage import distance_transform_edt

    dist = distance_transform_edt(~edges)
    assert dist[changed].max() <= 4.0 + 1e-9           # band = 0.5 * 8 px
    # the moving square's own pixels are dropped or disturbed; the wall gets spurious depths near it
    own = changed & (rendered.label == 1)
    assert np.isnan(corrupted[own]).mean() == pytest.approx(0.6, abs=0.15)
    spill = changed & (rendered.label == 2)
    assert spill.any() and np.all(corrupted[spill] < 0.8)
    # far from the edges nothing changes
    assert not changed[dist > 4.0].any()
    # disabled, without motion, or slower than the threshold: identical to the clean image
    off = SensorModel(**OFF)
    np.testing.assert_array_equal(off.apply(rendered, motion), clean)
    np.testing.assert_array_equal(model.apply(rendered, None), clean)
    np.testing.assert_array_equal(model.apply(rendered, np.where(motion > 0, 1.0, 0.0)), clean)


def test_motion_artefacts_leave_a_static_hand_alone_and_grow_with_speed():
    cal = camera()
    rendered = square(cal)
    model = SensorModel(**{**OFF, "motion_artefacts": True})
    counts = []
    for speed in (0.0, 3.0, 6.0, 12.0):
        motion = np.where(rendered.label == 1, speed, 0.0)
        out = model.apply(rendered, motion, frame=1)
        counts.append(int((np.isnan(out) & (rendered.label == 1)).sum()))
    assert counts[0] == 0 and counts[1] < counts[2] < counts[3]


def test_the_same_seed_and_frame_give_the_same_image_and_steps_draw_independently():
    rendered = square(camera(), background=1.0)
    motion = np.where(rendered.label == 1, 6.0, 0.0)
    a = SensorModel(seed=4).apply(rendered, motion, frame=7)
    b = SensorModel(seed=4).apply(rendered, motion, frame=7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(SensorModel(seed=4).apply(rendered, motion, frame=8)))
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(SensorModel(seed=5).apply(rendered, motion, frame=7)))
    # turning the artefacts off keeps the noise of the untouched pixels
    c = SensorModel(seed=4, motion_artefacts=False).apply(rendered, motion, frame=7)
    both = np.isfinite(a) & np.isfinite(c)
    assert both.sum() > 1000 and np.mean(a[both] != c[both]) < 0.02


def test_color_noise_statistics_and_off():
    color = np.full((120, 160, 3), 100, dtype=np.uint8)
    noisy = SensorModel(color_noise=2.0).apply_color(color, frame=0).astype(float)
    assert noisy.std() == pytest.approx(2.0, rel=0.05) and abs(noisy.mean() - 100) < 0.05
    again = SensorModel(color_noise=2.0).apply_color(color, frame=0)
    np.testing.assert_array_equal(noisy, again)
    assert not np.array_equal(noisy, SensorModel(color_noise=2.0).apply_color(color, frame=1))
    np.testing.assert_array_equal(SensorModel(color_noise=0).apply_color(color), color)
    white = np.full((10, 10, 3), 255, dtype=np.uint8)
    assert SensorModel(color_noise=5).apply_color(white).max() == 255


def test_presets_and_overrides():
    assert SensorModel.from_spec("default") == SensorModel()
    none = SensorModel.from_spec("none")
    assert none.noise_mm == 0 and none.grazing_deg is None and not none.motion_artefacts
    m = SensorModel.from_spec("default,noise_mm=2,motion_artefacts=off,grazing_deg=80,range_m=0.2..3", seed=3)
    assert (m.noise_mm, m.motion_artefacts, m.grazing_deg, m.range_m, m.seed) == (2.0, False, 80.0, (0.2, 3.0), 3)
    assert SensorModel.from_spec("noise_mm=0.5").noise_mm == 0.5      # overrides of the default
    assert SensorModel.from_spec({"grazing_deg": None}).grazing_deg is None
    # describe() round-trips
    assert SensorModel.from_spec(m.describe(), seed=3) == m
    assert set(SENSOR_PRESETS) >= {"default", "none"}


@pytest.mark.parametrize("spec, message", [
    ("loud", "unknown sensor preset 'loud'"),
    ("default,volume=3", "unknown sensor option 'volume'"),
    ("default,noise_mm=abc", "expected a number"),
    ("default,noise_mm=-1", "must be a number >= 0"),
    ("default,motion_artefacts=maybe", "use on or off"),
    ("default,grazing_deg=120", "0..90"),
    ("default,motion_drop=2", "probability"),
    ("default,range_m=3..1", "near < far"),
    ("default,noise_mm", "expected key=value"),
])
def test_bad_sensor_options_are_refused_clearly(spec, message):
    with pytest.raises(InvalidInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        SensorModel.from_spec(spec)


def test_mismatched_motion_image_is_refused():
    rendered = plane(0.7)
    with pytest.raises(InvalidInputError, match="motion image"):
        SensorModel().apply(rendered, np.zeros((3, 3)))


def test_color_noise_can_be_limited_to_a_mask():
    color = np.full((40, 50, 3), 80, dtype=np.uint8)
    mask = np.zeros((40, 50), dtype=bool)
    mask[10:30, 20:40] = True
    noisy = SensorModel(color_noise=3.0).apply_color(color, frame=2, mask=mask)
    np.testing.assert_array_equal(noisy[~mask], 80)
    assert noisy[mask].astype(float).std() == pytest.approx(3.0, rel=0.1)
    with pytest.raises(InvalidInputError, match="mask"):
        SensorModel().apply_color(color, mask=np.ones((4, 4), dtype=bool))


def test_grazing_test_uses_the_pixel_rays_not_the_optical_axis():
    # a plane seen off-axis: its normal is the optical axis but the rays at the image edge are oblique
    cal = camera(160, 120, f=40.0)    # a wide lens: corner rays about 66 degrees off the axis
    rendered = plane(0.7, cal)
    cos = incidence_cos(rendered)
    assert cos[60, 80] == pytest.approx(1.0, abs=1e-3) and cos[0, 0] < 0.5
    depth = SensorModel(**{**OFF, "grazing_deg": 60.0}).apply(rendered)
    assert np.isnan(depth[0, 0]) and np.isfinite(depth[60, 80])
