"""The sample shots as data (sample_scenes/shots.py): their ObjectAnimations without Blender.

That these equal Blender's evaluation of the committed .blend files is checked in
tests/blender/test_sample_scenes.py; here: the shots' structure against the committed models.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.animation import TrainedObject
from core.synthesis import object_timeline
from sample_scenes import shots as S


def test_blender_xyz_euler_is_rz_ry_rx():
    angles = np.array([[0.3, -1.2, 2.0], [1.6, 0.1, -0.4]])
    np.testing.assert_allclose(S.euler_xyz(angles), Rotation.from_euler("xyz", angles).as_matrix(), atol=1e-12)


def test_flat_handled_keys_are_a_smoothstep_held_outside():
    keys = [(1, 0.0), (11, 2.0), (21, 2.0)]
    v = S.key_value(keys, [0, 1, 3.5, 6, 11, 15, 30])
    np.testing.assert_allclose(v, [0.0, 0.0, 2.0 * (0.0625 * 2.5), 1.0, 2.0, 2.0, 2.0])
    assert S.constant_value([(1, 0.0), (5, 1.0), (9, 0.0)], [1, 4, 5, 8, 9, 12]).tolist() == [0, 0, 1, 1, 0, 0]


@pytest.mark.parametrize("name", S.SHOT_NAMES)
def test_each_shot_has_its_model_and_a_valid_animation(name):
    shot = S.shot(name)
    animation = S.object_animation(shot)
    assert animation.fps == 30.0 and animation.frame_count == shot.frame_count
    rot = animation.object_pose[:, :3, :3]
    np.testing.assert_allclose(rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    model = TrainedObject.load(shot.model_path)
    assert model.name == shot.object
    assert sorted(animation.articulation) == model.articulation_names


def test_the_shots_object_timelines():
    """What synthesis will see: the cup lifted and put down once (the pour stays "moving"), the
    phone opened and closed, the camera's lens out and back twice, the pestle in one state."""
    expected = {"cup_pour": [(0, 1), (1, 0)], "phone_dial": [(0, 1), (1, 0)],
                "camera_zoom": [(0, 1), (1, 0), (0, 1), (1, 0)], "mortar_pestle": []}
    for name, want in expected.items():
        shot = S.shot(name)
        state, transitions = object_timeline(TrainedObject.load(shot.model_path), S.object_animation(shot))
        assert [(t.before, t.after) for t in transitions] == want, name
    # the cup is tilted 95-100 degrees while held
    cup = S.object_animation(S.shot("cup_pour"))
    tilt = np.degrees(np.arccos(np.clip(cup.object_pose[:, 2, 2], -1, 1)))
    assert 95.0 <= tilt.max() <= 100.0 + 1e-9


def test_phone_dial_presses_each_key_through_a_thumb_contact():
    from core.objects import make_object

    shot = S.shot("phone_dial")
    animation = S.object_animation(shot)
    phone = make_object("phone")
    assert [w.segment for w in animation.contacts] == ["thumb_dp"] * len(S.PHONE_DIGITS)
    lid = animation.articulation["lid"]
    previous_last = -1
    for wish, digit in zip(animation.contacts, S.PHONE_DIGITS):
        active = np.flatnonzero(wish.active)
        assert len(active) >= 3 and np.all(np.diff(active) == 1)          # one run of a few frames
        assert active[0] > previous_last + 3                              # gaps between the presses
        previous_last = active[-1]
        assert np.all(lid[active] > 2.7)                                  # the lid is open
        offset = wish.point[active[0]] - phone.features[f"key_{digit}"]
        np.testing.assert_allclose(offset, (0.0, 0.0, S.KEY_OFFSET), atol=1e-12)


# -- the synthesized sample shots (issue #6 "What it must show") ----------------------------------------------
@pytest.fixture(scope="module")
def synthesized():
    """{shot name: (shot, animation, model, HandAnimation)} of the four sample shots."""
    from core.anatomy import default_anatomy
    from core.synthesis import synthesize_hand

    out = {}
    for name in ("camera_zoom", "phone_dial", "cup_pour", "mortar_pestle"):
        shot = S.shot(name)
        animation = S.object_animation(shot)
        model = TrainedObject.load(shot.model_path)
        out[name] = (shot, animation, model, synthesize_hand(model, animation, default_anatomy()))
    return out


def test_camera_zoom_the_finger_flexes_before_the_lens_by_the_learned_offset(synthesized):
    from core.handmodel import JOINT_NAMES

    shot, animation, model, hand = synthesized["camera_zoom"]
    index = [JOINT_NAMES.index(n) for n in ("index_mcp", "index_pip", "index_dip")]
    lens = animation.articulation["lens"]
    for t in hand.transitions:
        learned = model.transition(t.before, t.after)
        # the last frame before the finger moves for this transition (from the frame before the replay)
        first = next(k for f, kind, k in hand.keys if kind == "transition" and k.get("midpoint") == t.midpoint)
        start = first["first"]
        moved = np.degrees(np.abs(np.diff(hand.angles[start - 3:start + 6, index, 0], axis=0))).max(axis=1)
        onset = start - 3 + int(np.argmax(moved > 0.01))
        lens_start = int(np.flatnonzero(np.abs(np.diff(lens)) > 1e-7)[np.flatnonzero(np.abs(np.diff(lens)) > 1e-7)
                                                                      >= t.start - 1][0])
        assert onset < lens_start, "the finger starts to flex before the lens moves"
        expected = t.midpoint + first["scale"] * learned.hand_start_s * animation.fps
        assert abs(onset - expected) <= 1.0


def test_phone_dial_sqrt_profile_between_contact_keys(synthesized):
    """Eq. 6.2 between two dialled keys: the thumb tip is fast at first and slow at the end. Measured
    on the interpolation itself (the intersection avoidance off: where it lifts the thumb out of the
    keypad it adds its own motion to the profile)."""
    from core.kinematics import HandPose, pose_keypoints
    from core.synthesis import SynthesisSettings, synthesize_hand

    shot, animation, model, _ = synthesized["phone_dial"]
    hand = synthesize_hand(model, animation, shot_anatomy(), SynthesisSettings(avoid_penetration=False))
    tip = pose_keypoints(shot_anatomy(), HandPose(hand.palm_object, hand.angles))[:, 4]
    keys = [k for f, kind, k in hand.keys if kind == "contact"]
    assert len(keys) == 5
    for a, b in zip(keys, keys[1:]):
        speed = np.linalg.norm(np.diff(tip[a["last"]:b["first"] + 1], axis=0), axis=1)
        # fast at first, slow at the end (the lift between the keys rises at once and comes down
        # softly; eq. 6.2's strictly falling speed without it: tests/core/test_synthesis.py)
        assert speed[0] > 2.0 * speed[-1] and speed[-1] < speed.mean(), (a["last"], b["first"], speed.round(4))


def test_no_jump_at_the_transition_boundaries(synthesized):
    """Blending: at most 5 degrees between the frame before a hand transition or contact key and
    its first frame, and between its last frame and the next, on every sample shot. (phone_dial
    stepped 3-9 degrees where its closing replay left the last dialled key, and 14 inside it,
    before the replay was blended from the key pose within the joints' soft ranges.)"""
    checked = 0
    for name in S.SHOT_NAMES:
        shot, animation, model, hand = synthesized[name]
        steps = np.degrees(np.abs(np.diff(hand.angles, axis=0))).reshape(len(hand.angles) - 1, -1).max(axis=1)
        for f, kind, k in hand.keys:
            if kind not in ("transition", "contact") or "first" not in k:
                continue
            for boundary in (k["first"] - 1, k["last"]):
                if 0 <= boundary < len(steps):
                    checked += 1
                    assert steps[boundary] <= 5.0, f"{name}: {steps[boundary]:.1f} deg at frame {boundary}"
    assert checked >= 20                 # phone_dial alone: 2 replays and 5 keys


def test_no_joint_steps_above_5_degrees_anywhere(synthesized):
    """No pop on any frame of any sample shot: each joint angle changes by at most 5 degrees
    between consecutive frames (eq. 6.2 between keys, the lifts, the blended replays whose step
    is bounded, the avoidance's eased corrections). phone_dial had 15 steps above 5 degrees, up
    to 14.1 (its thumb's IP joint in the closing replay)."""
    for name in S.SHOT_NAMES:
        shot, animation, model, hand = synthesized[name]
        steps = np.degrees(np.abs(np.diff(hand.angles, axis=0))).reshape(len(hand.angles) - 1, -1).max(axis=1)
        assert steps.max() <= 5.0, f"{name}: {steps.max():.2f} degrees between frames {steps.argmax()} and " \
                                   f"{steps.argmax() + 1}"


def test_phone_dial_keys_keep_the_thumb_tip_in_its_range(synthesized):
    """The dialled keys' avoidance clears the keypad without hyperextending the thumb's IP joint
    (soft range -15..80 degrees): it straightened it to -16..-28 before the range term, which is
    what the closing replay then swept back by 88 degrees."""
    from core.handmodel import JOINT_NAMES

    shot, animation, model, hand = synthesized["phone_dial"]
    ip = JOINT_NAMES.index("thumb_ip")
    keys = [k for f, kind, k in hand.keys if kind == "contact"]
    assert len(keys) == 5
    flex = [np.degrees(hand.angles[k["first"]:k["last"] + 1, ip, 0]).min() for k in keys]
    assert min(flex) >= -18.0, np.round(flex, 1)


def shot_anatomy():
    from core.anatomy import default_anatomy

    return default_anatomy()


def test_phone_dial_core_path_meets_the_contact_and_penetration_goals(synthesized):
    """The shot as core synthesizes it from shots.object_animation with the default anatomy (not the
    .blend's keys and the rig's stored anatomy, which tests/blender/test_sample_scenes.py measures):
    every dialled key's pad within 1 mm of its point (an edited key that misses is synthesized anew),
    and on every frame the skinned mesh within 2 mm of each active contact and at most 2 mm inside."""
    from core.shotmetrics import shot_metrics

    shot, animation, model, hand = synthesized["phone_dial"]
    keys = [k for f, kind, k in hand.keys if kind == "contact"]
    assert len(keys) == 5 and max(max(k["miss_mm"]) for k in keys) <= 1.0, [k["miss_mm"] for k in keys]
    summary = shot_metrics(shot_anatomy(), hand.palm_object, hand.angles, animation.parts, animation.contacts).summary()
    assert summary["max_penetration_mm"] <= 2.0 and summary["max_contact_mm"] <= 2.0, summary
