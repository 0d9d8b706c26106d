"""Skin colour segmentation (thesis 3.2): Jones & Rehg mixtures, rg table, Bayes without prior, median, ROC."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.stats import norm

from core.errors import InvalidInputError
from core.skin import (JONES_REHG_NONSKIN, JONES_REHG_SKIN, NONSKIN_MIXTURE, SKIN_MIXTURE, ColorMixture, SkinDetector,
                       bayes_without_prior, binary_median, default_thresholds, isolation_image, isolation_pixels, operating_point,
                       rendered_isolation_image, roc, skin_probability_rg, skin_table)

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"


@pytest.fixture(scope="module")
def detector():
    return SkinDetector()


def test_the_published_mixtures_have_16_diagonal_components():
    for table, mixture in ((JONES_REHG_SKIN, SKIN_MIXTURE), (JONES_REHG_NONSKIN, NONSKIN_MIXTURE)):
        assert table.shape == (16, 7)
        assert np.all(table[:, 3:6] > 0) and np.all((table[:, :3] >= 0) & (table[:, :3] <= 255))
        assert abs(table[:, 6].sum() - 1) < 1e-3
        assert mixture.weights.sum() == pytest.approx(1.0)


# non-skin without its white component (RGB sd 1.7-2.3 at s = 762: sd 0.002 in r, g), narrower than
# the rg grid this test integrates on
NONSKIN_BROAD = ColorMixture(NONSKIN_MIXTURE.means[1:], NONSKIN_MIXTURE.variances[1:], NONSKIN_MIXTURE.weights[1:])


@pytest.mark.parametrize("mixture", [SKIN_MIXTURE, NONSKIN_BROAD], ids=["skin", "nonskin"])
def test_the_rg_marginal_integrates_to_the_mass_inside_the_colour_cube(mixture):
    """The s^2 Jacobian: integral of p(r, g) over the triangle = the mixture's mass in [0, 255]^3."""
    n = 160
    centre = (np.arange(n) + 0.5) / n
    r, g = np.meshgrid(centre, centre, indexing="ij")
    inside = r + g < 1 - 1 / n  # whole cells only; the diagonal's half cells are added as halves
    edge = np.abs(r + g - 1) < 1e-9
    density = np.exp(mixture.log_pdf_rg(r, g))
    integral = (density[inside].sum() + 0.5 * density[edge].sum()) / n**2
    sigma = np.sqrt(mixture.variances)
    mass = (mixture.weights * np.prod(norm.cdf((255 - mixture.means) / sigma) - norm.cdf(-mixture.means / sigma),
                                      axis=1)).sum()
    assert integral == pytest.approx(mass, rel=0.02)


def test_table_lookups_equal_direct_evaluation_within_the_table_resolution(detector):
    rng = np.random.default_rng(5)
    colors = rng.integers(0, 256, size=(400, 3)).astype(np.uint8)
    colors = colors[colors.astype(int).sum(axis=1) >= 24]
    looked_up = detector.lookup(colors)
    rgb = colors.astype(float)
    r, g = rgb[:, 0] / rgb.sum(axis=1), rgb[:, 1] / rgb.sum(axis=1)
    direct = skin_probability_rg(r, g)
    # the table's resolution: how much p changes to the neighbouring cells
    table, n = skin_table(), detector.table_size
    i, j = np.minimum((r * n).astype(int), n - 1), np.minimum((g * n).astype(int), n - 1)
    neighbours = np.stack([table[np.clip(i + di, 0, n - 1), np.clip(j + dj, 0, n - 1)]
                           for di in (-1, 0, 1) for dj in (-1, 0, 1)])
    reachable = neighbours > 0  # cells beyond r + g = 1 hold 0
    step = np.max(np.where(reachable, np.abs(neighbours - looked_up), 0), axis=0)
    assert np.all(np.abs(looked_up - direct) <= step + 2e-3)
    assert np.median(np.abs(looked_up - direct)) < 0.01
    # at a cell's centre the table is the direct evaluation
    assert table[100, 80] == pytest.approx(float(skin_probability_rg(100.5 / 256, 80.5 / 256)), abs=1e-12)


def test_bayes_without_the_prior_is_symmetric_and_survives_underflow():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-800, 5, 100), rng.uniform(-800, 5, 100)
    np.testing.assert_allclose(bayes_without_prior(a, b) + bayes_without_prior(b, a), 1.0, atol=1e-12)
    np.testing.assert_allclose(bayes_without_prior(a, a), 0.5)
    # p(c|skin) / (p(c|skin) + p(c|not skin)) with likelihoods far below float range
    assert bayes_without_prior(-1000.0, -1000.0 - np.log(3)) == pytest.approx(0.75)
    assert bayes_without_prior(-np.inf, -np.inf) == 0.5
    assert bayes_without_prior(-np.inf, -3.0) == 0.0
    # the same rule on the rg table: swapping the two models gives 1 - p
    swapped = bayes_without_prior(NONSKIN_MIXTURE.log_pdf_rg(0.45, 0.31), SKIN_MIXTURE.log_pdf_rg(0.45, 0.31))
    assert swapped == pytest.approx(1 - float(skin_probability_rg(0.45, 0.31)), abs=1e-12)


def test_skin_colours_score_high_blue_green_grey_low_and_black_zero(detector):
    skin_like = np.array([[[200, 150, 120], [120, 80, 60], [230, 190, 160]]], np.uint8)
    others = np.array([[[40, 60, 160], [50, 140, 60], [128, 128, 128], [3, 4, 2]]], np.uint8)
    assert detector.probability(skin_like).min() > 0.5
    p = detector.probability(others)
    assert p[0, :3].max() < 0.05 and p[0, 3] == 0.0


def test_the_median_filter_removes_isolated_pixels(detector):
    color = np.zeros((40, 40, 3), np.uint8)
    color[:] = (40, 60, 160)                   # a blue object
    color[10:21, 10:21] = (200, 150, 120)      # a patch of skin
    isolated = [(3, 30), (30, 5), (35, 35), (25, 30)]
    for y, x in isolated:
        color[y, x] = (200, 150, 120)
    color[15, 15] = (40, 60, 160)              # a hole in the skin patch
    raw = SkinDetector(median=1).segment(color)
    assert all(raw[y, x] for y, x in isolated) and not raw[15, 15]
    filtered = detector.segment(color)
    assert not any(filtered[y, x] for y, x in isolated)
    assert filtered[15, 15] and filtered[12:19, 12:19].all()
    assert filtered.sum() <= 11 * 11


@pytest.mark.parametrize("size", [3, 5, 7])
def test_the_binary_median_equals_scipys_median_filter(size):
    labels = np.random.default_rng(size).random((60, 80)) < 0.45
    expected = ndimage.median_filter(labels.astype(np.uint8), size=size, mode="nearest") > 0
    np.testing.assert_array_equal(binary_median(labels, size), expected)


def test_segment_with_depth_never_labels_pixels_without_depth(detector):
    color = np.full((20, 20, 3), (200, 150, 120), np.uint8)
    depth = np.full((20, 20), 0.8)
    depth[:, :5] = np.nan
    depth[:3, :] = 0.0
    labels = detector.segment(color, depth)
    assert not labels[:, :5].any() and not labels[:3].any() and labels[5:, 8:].all()


def rendered_pixels(subject, images, seed):
    parts = []
    for i in range(images):
        color, mask = rendered_isolation_image(subject, seed=seed * 1000 + i, monk=i % 10 + 1)
        parts.append(color[mask])
    return np.concatenate(parts)


@pytest.mark.parametrize("source", ["simple", "rendered"])
@pytest.mark.parametrize("name", ["blue", "green"])
def test_skin_against_blue_and_green_objects_reaches_95_percent_at_5_percent_false_positives(detector, name,
                                                                                             source):
    """The issue's goal, on synthetic isolation images; the mixtures are published, not fitted to them."""
    pixels = isolation_pixels if source == "simple" else rendered_pixels
    skin = pixels("hand", 10, seed=11)       # one hand per Monk tone
    objects = pixels(name, 3, seed=12)
    thresholds = default_thresholds()
    tpr, fpr = roc(detector, skin, objects, thresholds)
    best_tpr, best_fpr, theta = operating_point(tpr, fpr, thresholds, 0.05)
    assert best_fpr <= 0.05 and best_tpr >= 0.95, (best_tpr, best_fpr, theta)


def test_rendered_isolation_images_label_the_subject():
    color, mask = rendered_isolation_image("hand", seed=2, monk=7)
    assert color.shape == (240, 320, 3) and color.dtype == np.uint8 and 500 < mask.sum() < 0.5 * mask.size
    background = color[~mask]
    assert np.all(background == background[0])     # an empty void: no noise off the subject
    assert color[mask].astype(int).std() > 2        # shading and noise on it
    again, _ = rendered_isolation_image("hand", seed=2, monk=7)
    np.testing.assert_array_equal(color, again)
    candle, candle_mask = rendered_isolation_image("red", seed=2)
    assert candle_mask.sum() > 500 and np.median(candle[candle_mask], axis=0).argmax() == 0


def test_the_roc_is_monotone_and_spans_the_thresholds(detector):
    skin = isolation_pixels("hand", 4, seed=3)
    objects = isolation_pixels("red", 2, seed=4)
    thresholds = default_thresholds(51)
    tpr, fpr = roc(detector, skin, objects, thresholds)
    assert np.all(np.diff(tpr) >= 0) and np.all(np.diff(fpr) >= 0)
    assert tpr[0] == 0 and fpr[0] == 0                # theta = 1: nothing is skin
    p = detector.lookup(skin)
    assert tpr[-1] == pytest.approx(np.mean(p > 0))  # theta = 0: all but p = 0 (almost black) pixels
    # the rates are the fractions above theta
    assert tpr[25] == pytest.approx(np.mean(p > thresholds[25]))


def test_red_and_brown_objects_are_the_hard_ones(detector):
    """As the thesis observes: colours between red and brown are typically detected as skin."""
    skin = isolation_pixels("hand", 10, seed=21)
    thresholds = default_thresholds()
    rates = {}
    for name in ("red", "brown", "blue"):
        tpr, fpr = roc(detector, skin, isolation_pixels(name, 2, seed=22), thresholds)
        rates[name] = operating_point(tpr, fpr, thresholds, 0.05)[0]
    assert rates["red"] < 0.8 and rates["brown"] < 0.8 and rates["blue"] > 0.95


def test_isolation_images_are_reproducible():
    a, ma = isolation_image("hand", seed=4, monk=6)
    b, mb = isolation_image("hand", seed=4, monk=6)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.shape == (120, 96, 3) and ma.mean() > 0.5


def hoi(*args):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True)


def test_hoi_skin_roc_refuses_a_bad_output_in_one_line(tmp_path):
    result = hoi("skin-roc", "-o", tmp_path / "missing" / "roc.png", "--hands", 1, "--images", 1)
    assert result.returncode == 2 and "does not exist" in result.stderr and "Traceback" not in result.stderr
    result = hoi("skin-roc", "-o", tmp_path / "roc.jpg")
    assert result.returncode == 2 and "choose a .png file name" in result.stderr


@pytest.mark.parametrize("call, message", [
    (lambda d: d.probability(np.zeros((4, 4), np.uint8)), "color: expected shape (H, W, 3), got (4, 4)"),
    (lambda d: d.probability(np.zeros((4, 4, 3), np.float32)), "color: expected dtype uint8 (8-bit RGB), got float32"),
    (lambda d: d.probability([[1, 2, 3]]), "color: expected a numpy array (H, W, 3) uint8, got list"),
    (lambda d: d.segment(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5))), "depth: shape (4, 5) differs"),
    (lambda d: SkinDetector(theta=1.5), "theta: theta_skin must lie in 0..1, got 1.5"),
    (lambda d: SkinDetector(theta=-0.1), "theta: theta_skin must lie in 0..1, got -0.1"),
    (lambda d: SkinDetector(theta="high"), "theta: expected a number in 0..1, got 'high'"),
    (lambda d: SkinDetector(median=4), "median filter's size must be an odd integer >= 1, got 4"),
    (lambda d: SkinDetector(table_size=8), "table_size: expected an integer 16..1024, got 8"),
    (lambda d: SkinDetector(dark="dim"), "dark: expected a sum R + G + B in 0..765, got 'dim'"),
    (lambda d: SkinDetector(theta=float("nan")), "theta: theta_skin must lie in 0..1, got nan"),
    (lambda d: roc(d, np.zeros((5, 3), np.uint8), np.zeros((5, 3), np.uint8), [0.5, 1.2]),
     "thresholds: theta_skin must lie in 0..1"),
    (lambda d: roc(d, np.zeros((5, 3)), np.zeros((5, 3), np.uint8)), "skin_pixels: expected uint8 colours"),
    (lambda d: isolation_image("purple"), "subject: expected 'hand' or one of"),
])
def test_bad_input_gives_a_clear_message(detector, call, message):
    with pytest.raises(InvalidInputError) as info:
        call(detector)
    assert message in str(info.value)


def write_scene_recording(path, subject, frames=3, seed=0):
    """A small ground-truth recording of a hand beside a candle, rendered together; returns the labels."""
    from core.recording import CameraCalibration, RecordingWriter
    from core.skin import scene_frame

    scenes = [scene_frame(subject, seed=seed * 100 + i, monk=i % 10 + 1) for i in range(frames)]
    h, w = scenes[0][1].depth.shape
    K = np.array([[262.5, 0, (w - 1) / 2], [0, 262.5, (h - 1) / 2], [0, 0, 1]])
    with RecordingWriter(path, CameraCalibration(K, w, h), ground_truth=True, source="test_skin") as writer:
        writer.attach_object_mesh(*scenes[0][4])
        for i, (color, rendered, keypoints, pose, _) in enumerate(scenes):
            writer.write_frame(i * 33_000_000, rendered.depth, color, object_pose=pose, hand_keypoints=keypoints)
    return [rendered.label for _, rendered, *_ in scenes]


@pytest.mark.parametrize("name", ["blue", "green"])
def test_on_a_recorded_capture_skin_reaches_95_percent_at_5_percent_false_positives(detector, tmp_path, name):
    from core.recording import open_recording
    from core.render import Renderer
    from core.skin import capture_pixels, frame_masks

    path = tmp_path / f"{name}.mcap"
    labels = write_scene_recording(path, name, frames=3, seed=5)
    # the ground-truth-derived masks agree with the renderer's labels
    with open_recording(path) as rec:
        renderer = Renderer(rec.calibration, ambient=1.0)
        for index, label in enumerate(labels):
            skin_mask, object_mask = frame_masks(renderer, rec.calibration, rec.object_mesh(), rec.frame(index))
            assert skin_mask.sum() > 0.8 * (label == 1).sum() and (label[skin_mask] == 1).mean() > 0.99
            assert object_mask.sum() > 0.5 * (label == 2).sum() and (label[object_mask] == 2).mean() > 0.99
    skin, objects = capture_pixels(path)
    thresholds = default_thresholds()
    tpr, fpr = roc(detector, skin, objects, thresholds)
    best_tpr, best_fpr, _ = operating_point(tpr, fpr, thresholds, 0.05)
    assert best_fpr <= 0.05 and best_tpr >= 0.95


def test_capture_pixels_needs_ground_truth(tmp_path):
    from core.recording import CameraCalibration, RecordingWriter
    from core.skin import capture_pixels

    path = tmp_path / "plain.mcap"
    with RecordingWriter(path, CameraCalibration(np.diag([262.5, 262.5, 1.0]), 32, 24)) as writer:
        writer.write_frame(0, np.full((24, 32), 0.5), np.zeros((24, 32, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="needs a recording with ground truth"):
        capture_pixels(path)


def test_hoi_skin_roc_writes_the_png_and_prints_the_table_with_a_recording_row(tmp_path):
    path = tmp_path / "hand_and_blue_candle.mcap"
    write_scene_recording(path, "blue", frames=2, seed=8)
    out = tmp_path / "roc.png"
    result = hoi("skin-roc", "-o", out, "--seed", 3, "--hands", 10, "--images", 1, "--table-size", 64,
                 "--source", "simple", "--recording", path)
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {line.split()[0]: line.split() for line in result.stdout.splitlines() if line.strip()}
    for name in ("red", "green", "blue", "brown", "hand_and_blue_candle"):
        assert name in rows
    for name in ("green", "blue", "hand_and_blue_candle"):
        assert float(rows[name][1].rstrip("%")) >= 95
    result = hoi("skin-roc", "-o", out, "--recording", tmp_path / "none.mcap")
    assert result.returncode == 2 and "no such recording" in result.stderr


@pytest.mark.parametrize("sample", ["cup", "phone"])  # the blue cup and the green phone
def test_on_the_bundled_samples_skin_reaches_95_percent_at_5_percent_false_positives(detector, sample):
    from core.skin import capture_pixels

    path = Path(__file__).resolve().parents[2] / "sample_scenes" / "recordings" / f"{sample}.mcap"
    skin, objects = capture_pixels(path)
    thresholds = default_thresholds()
    tpr, fpr = roc(detector, skin, objects, thresholds)
    best_tpr, best_fpr, _ = operating_point(tpr, fpr, thresholds, 0.05)
    assert best_fpr <= 0.05 and best_tpr >= 0.95
