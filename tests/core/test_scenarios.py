"""Scripted scenarios: frame counts, smooth and plausible motion, the scripted events."""

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.kinematics import forward_kinematics, limit_penalty, pose_keypoints
from core.scenarios import DEFAULT_FRAMES, finger_samples, make_scenario, persons
from core.transforms import invert_transform, transform_points

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
MAX_STEP_DEG = 5.0
MAX_PALM_STEP = 0.02      # metres a frame (0.6 m/s)


def project(points):
    p = points @ K.T
    return p[..., :2] / p[..., 2:3]


def check_motion(scenario, max_penalty=0.5):
    hand = scenario.hand
    assert scenario.fps == 30
    steps = np.degrees(np.abs(np.diff(hand.angles, axis=0)))
    assert steps.max() <= MAX_STEP_DEG, f"joint jump {steps.max():.1f} deg"
    palm_steps = np.linalg.norm(np.diff(hand.palm[:, :3, 3], axis=0), axis=1)
    assert palm_steps.max() <= MAX_PALM_STEP
    rot_steps = np.einsum("fij,fij->f", hand.palm[1:, :3, :3], hand.palm[:-1, :3, :3])
    assert np.degrees(np.arccos(np.clip((rot_steps - 1) / 2, -1, 1))).max() <= MAX_STEP_DEG
    assert limit_penalty(hand.angles, scenario.side).max() <= max_penalty
    r = hand.palm[:, :3, :3]
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=1e-9)


def palm_local_keypoints(scenario):
    kp = pose_keypoints(scenario.anatomy, scenario.hand)
    return kp, transform_points(invert_transform(scenario.hand.palm), kp)


def test_fist():
    s = make_scenario("fist")
    assert len(s.hand) == 160 and s.object is None and s.occluders == []
    check_motion(s, max_penalty=0.05)
    kp, local = palm_local_keypoints(s)
    # about 0.7 m away, the palm facing the camera (palm normal toward -z)
    assert np.all(np.abs(kp[:, 0, 2] - 0.7) < 0.03)
    assert np.all(s.hand.palm[:, 2, 2] < -0.9)
    palm_centre = 0.5 * s.anatomy.rest_keypoints[9]
    tips = [8, 12, 16, 20]
    for f in s.events["fist"]:
        d = np.linalg.norm(local[f, tips] - palm_centre, axis=1)
        assert np.all(d < 0.05), d
        assert np.all(local[f, tips, 2] > 0), "the fingertips curl to the palmar side"
    for f in s.events["open"]:
        assert np.all(np.linalg.norm(local[f, tips] - palm_centre, axis=1) > 0.09)
    # joined fingers in the first half, spread in the second
    def spread(f):
        return np.linalg.norm(local[f, 8] - local[f, 20])
    first = max(spread(f) for f in range(0, 74))
    assert spread(s.events["spread"][0]) > first + 0.03
    assert s.events["fist"][0] < 80 < s.events["spread"][0] < s.events["fist"][1]


def test_frames_scale_the_timeline():
    s = make_scenario("fist", frames=320)
    assert len(s.hand) == 320
    assert abs(s.events["fist"][0] - 2 * make_scenario("fist").events["fist"][0]) <= 1
    with pytest.raises(InvalidInputError):
        make_scenario("fist", frames=3)
    with pytest.raises(InvalidInputError, match="unknown scenario"):
        make_scenario("juggling")


def test_left_hand_is_the_mirror_image():
    right = make_scenario("fist")
    left = make_scenario("fist", anatomy=default_anatomy("left"))
    assert left.side == "left"
    kr = pose_keypoints(right.anatomy, right.hand)
    kl = pose_keypoints(left.anatomy, left.hand)
    assert np.allclose(kl, kr * np.array([-1.0, 1.0, 1.0]), atol=1e-9)


def occluded_fraction(scenario):
    """Fraction of points along the finger bones (all frames) that the occluders hide."""
    kp = finger_samples(pose_keypoints(scenario.anatomy, scenario.hand))        # (F, 140, 3)
    uv = project(kp)
    covered = np.zeros(kp.shape[:2], bool)
    for vertices, faces, poses in scenario.occluders:
        for f in range(len(kp)):
            v = transform_points(poses[f], vertices)
            p = project(v)
            lo, hi = p.min(axis=0), p.max(axis=0)
            inside = np.all((uv[f] >= lo) & (uv[f] <= hi), axis=1) & (kp[f, :, 2] > v[:, 2].max())
            covered[f] |= inside
    return covered.mean()


def test_occlusion_levels():
    fractions = []
    for level in range(7):
        s = make_scenario("occlusion", occlusion_level=level)
        assert len(s.hand) == 45
        check_motion(s, max_penalty=0.05)
        assert len(s.occluders) == (0 if level == 0 else 1)
        fractions.append(occluded_fraction(s))
    assert fractions[0] == 0.0 and fractions[6] == 1.0
    assert np.allclose(fractions, np.arange(7) / 6, atol=0.06), fractions
    assert all(b > a for a, b in zip(fractions, fractions[1:])), fractions
    # spread, rest 3 frames, join again
    s = make_scenario("occlusion")
    a, b = s.events["spread"]
    assert b - a == 3
    assert np.allclose(s.hand.angles[a], s.hand.angles[b])
    assert np.allclose(s.hand.angles[0], s.hand.angles[-1])
    assert np.abs(s.hand.angles[a, 12, 1]) > np.radians(15)
    with pytest.raises(InvalidInputError, match="occlusion_level"):
        make_scenario("occlusion", occlusion_level=7)


def test_persons_vary():
    hands = persons(7, seed=3)
    assert len(hands) == 7 and hands[0].hand_length == pytest.approx(0.187)
    lengths = [h.hand_length for h in hands]
    assert max(lengths) - min(lengths) > 0.02
    assert len({round(h.segment_lengths[6] / h.segment_lengths[9], 4) for h in hands}) > 3
    again = persons(7, seed=3)
    assert all(np.array_equal(a.rest_keypoints, b.rest_keypoints) for a, b in zip(hands, again))
    s = make_scenario("fist", anatomy=hands[2])
    check_motion(s, max_penalty=0.05)
