"""Tests of core.synthesis (thesis 6.3.3): the hand synthesized from a trained camera.

The model is trained (core.animation) from the camera scenario's ground truth; the truth of
the checks is the script (core.scenarios: its press and lens events, its hand angles) and the
object's surface, not the synthesis itself.
"""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.animation import demonstration_from_scenario, train_object
from core.errors import InvalidInputError
from core.graspmetrics import ObjectSurface, _hand
from core.handmesh import skin_vertices
from core.handmodel import JOINT_NAMES, SEGMENT_NAMES
from core.kinematics import HandPose, forward_kinematics
from core.scenarios import make_scenario
from core.synthesis import (
    pad_anchor, ContactWish, ObjectAnimation, SynthesisSettings, Synthesizer, object_timeline, synthesize_hand,
)

INDEX = [JOINT_NAMES.index(n) for n in ("index_mcp", "index_pip", "index_dip")]
THUMB_DP = SEGMENT_NAMES.index("thumb_dp")


@pytest.fixture(scope="module")
def camera():
    scenario = make_scenario("camera")
    model = train_object([demonstration_from_scenario(scenario)])
    return scenario, model


def onset(angles, reference, threshold_deg=0.01):
    """First frame at which the index finger's flexion leaves ``reference`` by threshold_deg."""
    d = np.degrees(np.abs(angles[:, INDEX, 0] - reference[INDEX, 0]).max(axis=1))
    return int(np.argmax(d > threshold_deg))


def animation_of(scenario, contacts=(), pose=None):
    return ObjectAnimation(scenario.fps, scenario.object_pose if pose is None else pose,
                           scenario.articulation, list(contacts))


def test_camera_timing_follows_the_learned_offset(camera):
    scenario, model = camera
    hand = synthesize_hand(model, animation_of(scenario), scenario.anatomy)
    learned = model.transition(0, 1)
    mid = hand.transitions[0].midpoint
    assert abs(mid - scenario.events["lens_mid"][0]) < 1.0
    start = onset(hand.angles, hand.angles[0])
    # the finger starts to flex before the lens moves, by the learned offset, within one frame
    assert start < scenario.events["lens_start"][0]
    # the last frame at rest is the learned start, within one frame
    assert abs(start - 1 - (mid + learned.hand_start_s * scenario.fps)) <= 1.0
    # and as the script did
    assert abs(start - onset(scenario.hand.angles, scenario.hand.angles[0])) <= 1
    assert np.degrees(np.abs(hand.angles - scenario.hand.angles).max()) < 6.0


def test_camera_retimed_scales_the_offsets(camera):
    scenario, model = camera
    slow = make_scenario("camera", frames=300)          # the artist's lens takes twice as long
    hand = synthesize_hand(model, animation_of(slow), scenario.anatomy)
    key = [k for k in hand.keys if k[1] == "transition"][0][2]
    t = hand.transitions[0]
    k = (t.end - t.start) / slow.fps / model.transition(0, 1).object_duration_s
    assert 1.5 < key["scale"] < 2.6 and key["scale"] == pytest.approx(k)
    start = onset(hand.angles, hand.angles[0])
    assert abs(start - 1 - (t.midpoint + k * model.transition(0, 1).hand_start_s * slow.fps)) <= 1.0
    assert start < slow.events["lens_start"][0]
    # the script's own slow press starts earlier: its lens and press are both exactly 2x slower,
    # while the durations measured on whole frames (last frame of one state to the first of the
    # next) give 18 / 10 = 1.8 (a known limit, see core/synthesis.py)
    assert start - onset(slow.hand.angles, slow.hand.angles[0]) <= 7


def test_no_jump_at_transition_boundaries(camera):
    scenario, model = camera
    hand = synthesize_hand(model, animation_of(scenario), scenario.anatomy)
    steps = np.degrees(np.abs(np.diff(hand.angles, axis=0)).max(axis=(1, 2)))        # (F-1,)
    pieces = [k[2] for k in hand.keys if k[1] == "transition"]
    assert len(pieces) == 2
    for info in pieces:
        for f in (info["first"] - 1, info["first"], info["last"], info["last"] + 1):
            if 0 <= f < len(steps):
                assert steps[f] < 5.0, (f, steps[f])
    assert steps.max() < 5.0


def test_a_blended_replay_keeps_its_step_bound(camera):
    """``blend_max_step_deg``: no joint moves more than that between two frames of a replay (here
    0.4 degrees, below the observed finger's own 0.65), the replay still ends near where it did."""
    scenario, model = camera
    free = synthesize_hand(model, animation_of(scenario), scenario.anatomy, SynthesisSettings(blend_max_step_deg=0))
    capped = synthesize_hand(model, animation_of(scenario), scenario.anatomy, SynthesisSettings(blend_max_step_deg=0.4))
    for hand, bound in ((free, None), (capped, 0.4)):
        pieces = [k[2] for k in hand.keys if k[1] == "transition"]
        assert len(pieces) == 2
        steps = [np.degrees(np.abs(np.diff(hand.angles[p["first"]:p["last"] + 1], axis=0))).max() for p in pieces]
        if bound is None:
            assert max(steps) > 0.6
        else:
            assert max(steps) <= bound + 0.01, steps
    for p in [k[2] for k in capped.keys if k[1] == "transition"]:
        assert np.degrees(np.abs(capped.angles[p["last"]] - free.angles[p["last"]])).max() < 2.0


@pytest.fixture(scope="module")
def contact_shot(camera):
    """Two thumb wishes on observed contact points of the lens-out state, 6 mm apart, while the
    camera turns and slides."""
    scenario, model = camera
    observed = model.states[1].prior.contacts[THUMB_DP]
    a = observed[np.argmin(np.linalg.norm(observed - observed.mean(axis=0), axis=1))]
    b = observed[np.argmin(np.abs(np.linalg.norm(observed - a, axis=1) - 0.006))]
    frames = len(scenario.object_pose)
    on_a, on_b = np.zeros(frames, bool), np.zeros(frames, bool)
    on_a[56:63], on_b[72:79] = True, True
    pose = scenario.object_pose.copy()
    for f in range(frames):
        turn = Rotation.from_rotvec([0.0, 0.0, 0.01 * max(0, f - 50)]).as_matrix()
        pose[f, :3, :3] = turn @ pose[f, :3, :3]
        pose[f, :3, 3] += [0.002 * max(0, f - 50), 0.0, 0.0]
    animation = animation_of(scenario, [ContactWish("thumb_dp", on_a, a), ContactWish("thumb_dp", on_b, b)], pose)
    # eq. 6.2 exactly: without the lift between contact keys (ours; tested on its own below)
    synth = Synthesizer(model, scenario.anatomy, SynthesisSettings(lift=0.0))
    hand = synth.synthesize(animation)
    return scenario, model, animation, synth, hand, (a, b), (on_a, on_b)


def skin_distance(anatomy, segments, segment, point):
    mesh, owner = _hand(anatomy)
    v = skin_vertices(mesh, anatomy, segments)[owner == segment]
    return float(np.linalg.norm(v - point, axis=1).min())


def test_contact_wishes_are_met_on_every_active_frame(contact_shot):
    scenario, model, animation, synth, hand, points, active = contact_shot
    segments = forward_kinematics(scenario.anatomy, HandPose(hand.palm_object, hand.angles))
    for point, on in zip(points, active):
        for f in np.flatnonzero(on):
            assert skin_distance(scenario.anatomy, segments[f], THUMB_DP, point) < 0.002, f
    surface = ObjectSurface(model.mesh_vertices, model.mesh_faces)
    from core.graspmetrics import grasp_metrics

    # the contact keys' avoidance keeps the hand within a few millimetres of the surface (3.01 mm
    # at frame 56 with the camera grip's thumb kept out of the index, under 3 before)
    for f in (56, 72):
        metrics = grasp_metrics(scenario.anatomy, segments[f], surface, ["thumb_dp"])
        assert metrics["max_penetration_mm"] < 3.5
    assert [k[2]["first"] for k in hand.keys if k[1] == "contact"] == [56, 72]


def test_sqrt_profile_between_contact_keys(contact_shot):
    scenario, model, animation, synth, hand, points, active = contact_shot
    segments = forward_kinematics(scenario.anatomy, HandPose(hand.palm_object, hand.angles))
    tip = segments[:, THUMB_DP, :3, 3]
    speed = np.linalg.norm(np.diff(tip[62:73], axis=0), axis=1)            # frames 62 -> 72
    assert speed[0] > 2.0 * speed[-1] > 0
    assert np.all(np.diff(speed) <= 1e-9)                                   # slows toward the target
    steps = np.degrees(np.abs(np.diff(hand.angles[61:74], axis=0)).max(axis=(1, 2)))
    assert steps.max() < 5.0


def test_the_lift_between_contact_keys(contact_shot):
    """With the lift (ours) the thumb's pad leaves the surface between the keys by about ``lift`` at
    its highest and still arrives slowing down; the keys themselves are unchanged."""
    scenario, model, animation, synth, hand, points, active = contact_shot
    settings = SynthesisSettings()
    lifted = Synthesizer(model, scenario.anatomy, settings).synthesize(animation)
    pad = {}
    for name, h in (("plain", hand), ("lifted", lifted)):
        seg = forward_kinematics(scenario.anatomy, HandPose(h.palm_object, h.angles))[:, THUMB_DP]
        pad[name] = np.einsum("fij,j->fi", seg[:, :3, :3], pad_anchor(scenario.anatomy, THUMB_DP)) + seg[:, :3, 3]
    rise = np.linalg.norm(pad["lifted"] - pad["plain"], axis=1)
    keyed = np.any(np.atleast_2d(np.array(active, dtype=bool)), axis=0)
    assert np.all(rise[keyed] < 1e-6)                                       # the keys as they were
    assert settings.lift * 0.8 < rise[62:73].max() < settings.lift * 1.5
    speed = np.linalg.norm(np.diff(pad["lifted"][62:73], axis=0), axis=1)
    assert speed[0] > 2.0 * speed[-1] and speed[-1] < speed.mean()         # fast at first, slow at the end


def test_hand_follows_a_moving_held_object(contact_shot):
    scenario, model, animation, synth, hand, points, active = contact_shot
    for on in active:
        held = np.flatnonzero(on)
        rel = hand.palm_object[held]
        assert np.abs(rel - rel[0]).max() < 1e-9                            # fixed in object coordinates
        world = animation.object_pose[held] @ rel[0]
        assert np.abs(hand.palm[held] - world).max() < 1e-9
        assert np.linalg.norm(hand.palm[held[-1], :3, 3] - hand.palm[held[0], :3, 3]) > 0.01   # it moved


def test_resynthesis_reuses_unchanged_keys(contact_shot):
    scenario, model, animation, synth, hand, points, active = contact_shot
    misses = synth.misses
    again = synth.synthesize(animation)
    assert synth.misses == misses
    assert np.array_equal(again.angles, hand.angles)
    moved = dataclasses.replace(animation.contacts[1], point=points[1] + np.array([0.0, -0.002, 0.0]))
    surface = ObjectSurface(model.mesh_vertices, model.mesh_faces)
    target = surface.closest_points(moved.point[:1])[0]
    moved = ContactWish("thumb_dp", active[1], target)
    edited = synth.synthesize(ObjectAnimation(animation.fps, animation.object_pose, animation.articulation,
                                              [animation.contacts[0], moved]))
    infos = [k[2] for k in edited.keys if k[1] == "contact"]
    assert infos[0]["cached"] and not infos[1]["cached"]
    assert np.array_equal(edited.angles[56:63], hand.angles[56:63])
    segments = forward_kinematics(scenario.anatomy, HandPose(edited.palm_object[72], edited.angles[72]))
    assert skin_distance(scenario.anatomy, segments, THUMB_DP, target) < 0.002


def test_object_timeline_of_the_script(camera):
    scenario, model = camera
    state, transitions = object_timeline(model, animation_of(scenario))
    assert [(t.before, t.after) for t in transitions] == [(0, 1), (1, 0)]
    for t, mid in zip(transitions, scenario.events["lens_mid"]):
        assert abs(t.midpoint - mid) < 1.0
    assert state[0] == 0 and state[75] == 1 and state[-1] == 0


def test_bad_input(camera):
    scenario, model = camera
    with pytest.raises(InvalidInputError, match="no frames"):
        ObjectAnimation(30.0, np.zeros((0, 4, 4)))
    pose = scenario.object_pose.copy()
    pose[3, 0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN or infinite on frame"):
        ObjectAnimation(30.0, pose)
    with pytest.raises(InvalidInputError, match="unknown segment 'index_tip'"):
        ContactWish("index_tip", np.ones(4, bool), np.zeros(3))
    with pytest.raises(InvalidInputError, match="has no states"):
        synthesize_hand(dataclasses.replace(model, states=[]), animation_of(scenario), scenario.anatomy)
    with pytest.raises(InvalidInputError, match="lacks the articulation lens"):
        synthesize_hand(model, ObjectAnimation(30.0, scenario.object_pose), scenario.anatomy)
    with pytest.raises(InvalidInputError, match="covers 4 frames"):
        ObjectAnimation(30.0, scenario.object_pose, scenario.articulation,
                        [ContactWish("thumb_dp", np.ones(4, bool), np.zeros(3))])
    with pytest.raises(InvalidInputError, match="time_scale"):
        SynthesisSettings(time_scale="fast")
    with pytest.raises(InvalidInputError, match="blend_max_step_deg must be a number >= 0"):
        SynthesisSettings(blend_max_step_deg=-1.0)
    for threads in (0, 1.5, True):
        with pytest.raises(InvalidInputError, match="blas_threads must be a whole number"):
            SynthesisSettings(blas_threads=threads)


def test_rigid_cup_held_while_it_moves():
    """The cup (rigid: still / moving states): no wishes; the grasp replayed before the lift is held
    in object coordinates while the cup moves, as the script holds it."""
    from core.transforms import invert_transform

    scenario = make_scenario("cup")
    model = train_object([demonstration_from_scenario(scenario)])
    hand = synthesize_hand(model, animation_of(scenario), scenario.anatomy)
    assert [(t.kind, t.before, t.after) for t in hand.transitions] == [("motion", 0, 1), ("motion", 1, 0)]
    lift, down = scenario.events["lifted"]
    assert hand.transitions[0].midpoint <= lift and hand.transitions[1].midpoint >= down
    held = np.arange(lift, down + 1)
    rel = hand.palm_object[held]
    assert np.abs(rel - rel[0]).max() < 1e-9
    assert np.abs(hand.palm[held] - scenario.object_pose[held] @ rel[0]).max() < 1e-9
    moved = np.linalg.norm(scenario.object_pose[held, :3, 3] - scenario.object_pose[lift, :3, 3], axis=1).max()
    assert moved > 0.03
    truth = invert_transform(scenario.object_pose[held]) @ scenario.hand.palm[held]
    assert np.linalg.norm(rel[:, :3, 3] - truth[:, :3, 3], axis=1).max() < 0.003


def test_the_synthesis_runs_with_its_blas_threads_and_gives_them_back(camera, monkeypatch):
    """Every step of the job runs with ``blas_threads`` (core.threads); the caller's count is
    restored between steps and after; the result does not depend on it."""
    import core.threads as threads

    calls = []
    monkeypatch.setattr(threads, "set_blas_threads", lambda n: calls.append(n) or {})
    monkeypatch.setattr(threads, "get_blas_threads", lambda: {"lib": 2})
    scenario, model = camera
    animation = animation_of(scenario)
    one = synthesize_hand(model, animation, scenario.anatomy, SynthesisSettings(blas_threads=1))
    assert calls and set(calls) == {1}            # set for every step ...
    calls.clear()
    untouched = synthesize_hand(model, animation, scenario.anatomy, SynthesisSettings(blas_threads=None))
    assert calls == []                            # ... and never with None
    np.testing.assert_array_equal(one.angles, untouched.angles)
