"""Skin tones (Monk Skin Tone scale) and object colours for synthetic captures."""

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.appearance import (MONK_SKIN_TONES, OBJECT_COLORS, linear_to_srgb, linear_to_srgb8, object_albedo,
                             skin_albedo, skin_tone, srgb_to_linear)
from core.errors import InvalidInputError


def chromaticity(rgb):
    rgb = np.asarray(rgb, float)
    return rgb[..., :2] / rgb.sum(axis=-1, keepdims=True)


def test_monk_swatches_round_trip_to_their_published_hex_values():
    assert linear_to_srgb8(MONK_SKIN_TONES[0]).tolist() == [0xF6, 0xED, 0xE4]  # MST 1
    assert linear_to_srgb8(MONK_SKIN_TONES[9]).tolist() == [0x29, 0x24, 0x20]  # MST 10
    lum = MONK_SKIN_TONES @ np.array([0.2126, 0.7152, 0.0722])
    # light to dark (MST 3 is a yellower swatch as light as MST 1 and 2)
    assert lum[:3].min() > lum[3] and np.all(np.diff(lum[2:]) < 0)


def test_srgb_transfer_round_trip():
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)


def test_skin_tone_is_reproducible_varied_and_in_range():
    a = skin_tone(np.random.default_rng(3))
    b = skin_tone(np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    tones = np.array([skin_tone(rng) for _ in range(200)])
    assert tones.shape == (200, 3) and tones.min() >= 0 and tones.max() <= 1
    assert np.all(tones[:, 0] >= tones[:, 1]) and np.all(tones[:, 1] >= tones[:, 2])  # warm: R >= G >= B
    same_class = np.array([skin_tone(rng, monk=5) for _ in range(50)])
    assert same_class.std(axis=0).min() > 0.005  # people of one MST class differ
    np.testing.assert_allclose(same_class.mean(axis=0), MONK_SKIN_TONES[4], rtol=0.15)


def test_skin_albedo_varies_smoothly_and_is_redder_at_knuckles_and_tips():
    anatomy = default_anatomy()
    keypoints = np.asarray(anatomy.rest_keypoints)
    rng = np.random.default_rng(1)
    tone = skin_tone(rng, monk=4)
    # points around the hand: at keypoints and far from them (palm centre)
    far = keypoints[[0, 5, 9, 13, 17]].mean(axis=0) + np.array([0, 0, 0.0])
    points = np.vstack([keypoints[[8, 12, 6]], far[None, :] + rng.normal(0, 0.002, (20, 3))])
    albedo = skin_albedo(points, tone, seed=7, keypoints=keypoints)
    assert albedo.shape == (23, 3) and albedo.min() >= 0 and albedo.max() <= 1
    np.testing.assert_array_equal(albedo, skin_albedo(points, tone, seed=7, keypoints=keypoints))
    ratio = albedo[:, 1] / albedo[:, 0]  # green over red: lower = redder
    assert ratio[:3].max() < ratio[3:].min()
    # mottling: a few percent of lightness, smooth (nearby points alike)
    plain = skin_albedo(points[3:], tone, seed=7)
    assert 0.001 < (plain[:, 0] / tone[0]).std() < 0.08
    near = skin_albedo(far[None, :] + np.array([[0, 0, 0], [0.0005, 0, 0]]), tone, seed=7)
    np.testing.assert_allclose(near[0], near[1], rtol=0.01)


def test_object_colors_cover_the_thesis_objects_and_neutrals():
    for name in ("red", "green", "blue", "brown", "white", "grey", "black"):
        c = OBJECT_COLORS[name]
        assert c.shape == (3,) and 0 <= c.min() and c.max() <= 1
    assert np.argmax(OBJECT_COLORS["red"]) == 0
    assert np.argmax(OBJECT_COLORS["green"]) == 1
    assert np.argmax(OBJECT_COLORS["blue"]) == 2
    assert OBJECT_COLORS["brown"][0] > OBJECT_COLORS["brown"][1] > OBJECT_COLORS["brown"][2]


def test_object_albedo_keeps_its_chromaticity():
    points = np.random.default_rng(2).uniform(-0.05, 0.05, (500, 3))
    albedo = object_albedo("blue", points, seed=3)
    assert albedo.shape == (500, 3)
    spread = chromaticity(albedo).std(axis=0)
    assert spread.max() < 0.005
    assert 0.005 < (albedo[:, 2] / OBJECT_COLORS["blue"][2]).std() < 0.06


@pytest.mark.parametrize("call, message", [
    (lambda: skin_tone(np.random.default_rng(0), monk=11), "Monk Skin Tone index is 1..10"),
    (lambda: skin_tone("seed"), "numpy Generator or an integer seed"),
    (lambda: skin_albedo(np.zeros((4, 2)), OBJECT_COLORS["red"]), "shape (N, 3)"),
    (lambda: skin_albedo(np.full((2, 3), np.nan), OBJECT_COLORS["red"]), "NaN"),
    (lambda: skin_albedo(np.zeros((2, 3)), [1.5, 0, 0]), "tone: expected 3 linear rgb values in 0..1"),
    (lambda: skin_albedo(np.zeros((2, 3)), [0.5, 0.4, 0.3], keypoints=np.zeros((20, 3))), "keypoints"),
    (lambda: object_albedo("purple", np.zeros((2, 3))), "unknown object colour 'purple'"),
])
def test_bad_input_is_refused_with_a_clear_message(call, message):
    with pytest.raises(InvalidInputError) as info:
        call()
    assert message in str(info.value)
