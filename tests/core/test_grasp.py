"""Grasp synthesis (core.grasp, thesis 5.5): the energies on analytic cases, synthesis on the
training cup and on another cup and hand, and ``hoi grasp`` end to end."""

import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import InvalidInputError
from core.grasp import (
    GraspSettings, contact_energy, hand_volume, intersection_energy, penetration_depth,
    prior_energy, synthesize_grasp,
)
from core.handmodel import SEGMENT_NAMES, TIP_KEYPOINTS
from core.kinematics import keypoints_from_segments

ROOT = Path(__file__).resolve().parents[2]
INDEX_DP = SEGMENT_NAMES.index("index_dp")
THUMB_DP = SEGMENT_NAMES.index("thumb_dp")


@pytest.fixture(scope="module")
def training():
    """One person's firm grasp of cup_big (ground truth of the cup scenario, 40 frames)."""
    from core.prior import build_prior, sequence_from_scenario
    from core.scenarios import make_scenario

    scenario = make_scenario("cup", frames=40)
    start, end = scenario.events["grasp"]
    sequence = sequence_from_scenario(scenario, frames=(start, end + 1))
    return scenario, sequence, build_prior([sequence])


@pytest.fixture(scope="module")
def cup_surface(training):
    from core.graspmetrics import ObjectSurface

    scenario = training[0]
    vertices, faces = scenario.object.mesh()[:2]
    return ObjectSurface(vertices, faces, what="cup_big")


@pytest.fixture(scope="module")
def box_surface():
    """A 10 cm cube centred at the origin: its top face is the plane z = 0.05."""
    import trimesh

    from core.graspmetrics import ObjectSurface

    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    return ObjectSurface(np.asarray(box.vertices), np.asarray(box.faces), what="box")


def _lying_on_top(height):
    """index_dp poses with their axis along world +X, pad (+Z) facing down, the axis
    ``height`` metres above the cube's top face (negative: inside). (N, 4, 4)."""
    # columns: the segment's X, Y (the axis) and Z (palmar) in the cube's frame
    rotation = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    assert np.isclose(np.linalg.det(rotation), 1.0)
    poses = np.tile(np.eye(4), (len(height), 1, 1))
    poses[:, :3, :3] = rotation
    poses[:, :3, 3] = np.stack([np.full(len(height), -0.01), np.zeros(len(height)),
                                0.05 + np.asarray(height)], axis=1)
    return poses


# -- V4, intersection (eq. 5.8) -----------------------------------------------------------
def test_intersection_is_zero_away_from_the_object_and_grows_inside(box_surface):
    from core.anatomy import default_anatomy

    anatomy = default_anatomy()
    radius = 0.5 * anatomy.thickness[INDEX_DP]     # the swept spheres' largest radius (proximal end)
    assert hand_volume(anatomy)[INDEX_DP][1].max() == pytest.approx(radius)
    heights = np.array([0.05, 0.02, radius + 0.0005, radius - 0.001, 0.002, 0.0, -0.003])
    depth = penetration_depth(box_surface, anatomy, INDEX_DP, _lying_on_top(heights))
    # analytic: every axis point lies `height` above the face, so d_inter = r_max - height
    expected = np.maximum(radius - heights, 0.0)
    np.testing.assert_allclose(depth, expected, atol=2e-5)
    sigma = 0.0005
    v4 = intersection_energy(box_surface, anatomy, INDEX_DP, _lying_on_top(heights), sigma)
    np.testing.assert_allclose(v4, (expected / sigma) ** 2, rtol=1e-3, atol=1e-3)
    assert v4[0] == v4[1] == v4[2] == 0.0
    assert np.all(np.diff(v4[3:]) > 0)                # deeper inside costs more
    # 1 mm of penetration costs (1 / 0.5)^2 = 4 nats with the default sigma_inter
    one_mm = intersection_energy(box_surface, anatomy, INDEX_DP, _lying_on_top(np.array([radius - 0.001])))
    assert one_mm[0] == pytest.approx(4.0, rel=1e-2)


def test_intersection_of_the_palm_plate(box_surface):
    from core.anatomy import default_anatomy

    anatomy = default_anatomy()
    # the palm flat on the cube, its palmar side (+Z) down: the plate's radius is 0.45 x 30 mm
    palm = np.eye(4)
    palm[:3, :3] = np.diag([1.0, -1.0, -1.0])
    radius = 0.45 * anatomy.thickness[0]
    for height, want in ((radius + 0.002, 0.0), (radius - 0.002, 0.002)):
        pose = palm.copy()
        pose[:3, 3] = (0.0, 0.04, 0.05 + height)     # the plate spans y 0.04 - (0..0.08), over the face
        d = penetration_depth(box_surface, anatomy, 0, pose[None])
        assert d[0] == pytest.approx(want, abs=1e-4)


# -- V2, V3 ---------------------------------------------------------------------------------
def test_prior_energy_is_lowest_at_the_observed_poses(training):
    _, sequence, prior = training
    observed = sequence.segments[:, INDEX_DP]
    moved = observed.copy()
    moved[:, :3, 3] += (0.0, 0.0, 0.01)
    assert np.all(prior_energy(prior, INDEX_DP, observed) < prior_energy(prior, INDEX_DP, moved))


def test_contact_energy_is_lowest_at_the_contacts(training):
    _, sequence, prior = training
    for segment in (THUMB_DP, INDEX_DP):
        observed = sequence.segments[len(sequence.segments) // 2][segment]
        energies = []
        for shift in (0.0, 0.003, 0.006, 0.012):
            pose = observed.copy()
            pose[:3, 3] -= shift * observed[:3, 2]       # away from the object: the pad is +Z
            energies.append(contact_energy(prior, segment, pose[None])[0])
        assert np.all(np.diff(energies) > 0), (SEGMENT_NAMES[segment], energies)
    # a segment that never touched has no contact term
    little = SEGMENT_NAMES.index("little_dp")
    assert len(prior.contacts[little]) == 0
    assert np.all(contact_energy(prior, little, sequence.segments[:, little]) == 0.0)


def test_bad_arguments_raise_clear_errors(training, box_surface):
    from core.anatomy import default_anatomy

    prior = training[2]
    with pytest.raises(InvalidInputError, match="segment must be an index 0..15"):
        prior_energy(prior, 16, np.eye(4)[None])
    with pytest.raises(InvalidInputError, match=r"\(N, 4, 4\)"):
        intersection_energy(box_surface, default_anatomy(), 3, np.eye(4))
    with pytest.raises(InvalidInputError, match="samples must be a whole number >= 1"):
        GraspSettings(samples=0)
    with pytest.raises(InvalidInputError, match="unknown segment names index_tip"):
        GraspSettings(contact_segments=("index_tip",))
    with pytest.raises(InvalidInputError, match="sigma_inter must be a positive number"):
        GraspSettings(sigma_inter=0.0)
    with pytest.raises(InvalidInputError, match="contact_closing must be a number of metres >= 0"):
        GraspSettings(contact_closing=-0.001)
    with pytest.raises(InvalidInputError, match="closing_rounds must be a whole number >= 0"):
        GraspSettings(closing_rounds=-1)


# -- contact closing (step 5) ---------------------------------------------------------------
def test_contact_gap_is_the_skin_distance_to_the_nearest_contact_point(box_surface):
    from scipy.spatial import cKDTree

    from core.anatomy import default_anatomy
    from core.grasp import contact_gap

    anatomy = default_anatomy()
    radius = hand_volume(anatomy)[INDEX_DP][1].max()
    # contact points on the cube's top face (z = 0.05) under the phalanx, 0.5 mm apart
    xs, ys = np.meshgrid(np.arange(-0.02, 0.03, 0.0005), np.arange(-0.01, 0.0105, 0.0005))
    contacts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.05)], axis=1)
    heights = np.array([radius + 0.003, radius + 0.0005, radius - 0.001, 0.05])
    gap = contact_gap(cKDTree(contacts), anatomy, INDEX_DP, _lying_on_top(heights))
    # analytic: the thickest sphere is `height - radius` above the points below it
    np.testing.assert_allclose(gap[:3], [0.003, 0.0005, 0.0], atol=5e-5)
    assert gap[3] == pytest.approx(0.01)                       # capped
    # contact points elsewhere on the face: the gap is to them, not to the surface
    far = contacts.copy()
    far[:, 1] += 0.04                                          # the nearest row is 30 mm aside
    gap = contact_gap(cKDTree(far), anatomy, INDEX_DP, _lying_on_top(heights[2:3]), cap=0.05)[0]
    assert gap == pytest.approx(np.hypot(0.03, heights[2]) - radius, abs=5e-5)


def test_closing_acts_on_the_segments_that_touched_in_every_sequence(training):
    import dataclasses

    from core.grasp import closing_segments, has_contacts

    prior = training[2]
    touched = [s for s in range(1, 16) if has_contacts(prior, s)]
    assert touched and closing_segments(prior, GraspSettings()) == touched
    presence = prior.contact_presence.copy()
    presence[INDEX_DP] = 0.5
    fewer = closing_segments(dataclasses.replace(prior, contact_presence=presence), GraspSettings())
    assert INDEX_DP in touched and INDEX_DP not in fewer and len(fewer) == len(touched) - 1
    assert closing_segments(prior, GraspSettings(contact_closing=0.0)) == []
    assert closing_segments(prior, GraspSettings(contact_segments=("thumb_dp",))) == [THUMB_DP]


def test_the_closing_stage_never_raises_its_energy(training, cup_surface):
    """The contact-closing stage starts from the refinement's winner (the same random stream up
    to there), so its energy, contact-closing term included, is at most that winner's."""
    from core.grasp import closed_hand_energy, closing_segments, compact_prior, contact_trees

    scenario, sequence, prior = training
    prior = compact_prior(prior)
    base = dict(samples=16, hand_samples=8, levels=2, refine_rounds=2, seed=3)
    without = synthesize_grasp(prior, scenario.anatomy, cup_surface, GraspSettings(closing_rounds=0, **base))
    settings = GraspSettings(closing_rounds=2, **base)
    closed = synthesize_grasp(prior, scenario.anatomy, cup_surface, settings)
    trees = contact_trees(prior, closing_segments(prior, settings))

    def energy(result):
        return closed_hand_energy(prior, cup_surface, scenario.anatomy, result.segment_poses[None],
                                  result.pose.angles[None], settings, closing=trees)[0]

    assert energy(closed) <= energy(without) + 1e-6


# -- synthesis ------------------------------------------------------------------------------
def test_synthesis_on_the_training_cup_reproduces_the_observed_grasp(training, cup_surface):
    scenario, sequence, prior = training
    calls = []
    result = synthesize_grasp(prior, scenario.anatomy, cup_surface, GraspSettings(seed=0),
                              progress=lambda *step: calls.append(step))
    observed = keypoints_from_segments(scenario.anatomy, sequence.segments[len(sequence.segments) // 2])
    errors_mm = 1000 * np.linalg.norm(result.keypoints - observed, axis=1)[TIP_KEYPOINTS]
    # thumb, index and middle hold the handle: measured 0.1-1.8 mm; ring and little curl below it
    assert np.all(errors_mm[:3] < 4.0), errors_mm
    assert np.all(errors_mm < 8.0), errors_mm
    m = result.metrics
    assert m["max_penetration_mm"] <= 2.0
    assert m["anatomical_violation_deg"] <= 10.0
    for name in ("thumb_dp", "index_dp", "middle_dp"):
        assert m["contact_mm"][name] <= 2.0, (name, m["contact_mm"])
    # the closed hand: every joint closed, the BP result's gaps small
    from core.grasp import joint_gaps

    assert joint_gaps(scenario.anatomy, result.segment_poses).max() < 1e-9
    assert result.gaps.max() < 0.003
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1]


def test_synthesis_is_deterministic_for_a_seed(training, cup_surface):
    scenario, _, prior = training
    settings = GraspSettings(levels=3, samples=24, hand_samples=8, seed=5)
    a = synthesize_grasp(prior, scenario.anatomy, cup_surface, settings)
    b = synthesize_grasp(prior, scenario.anatomy, cup_surface, settings)
    np.testing.assert_array_equal(a.segment_poses, b.segment_poses)
    c = synthesize_grasp(prior, scenario.anatomy, cup_surface,
                         GraspSettings(levels=3, samples=24, hand_samples=8, seed=6))
    assert not np.array_equal(a.segment_poses, c.segment_poses)


def _pairs(source: str, target: str):
    """The committed correspondences, or pairs made from the cups' features."""
    from core.warp import Correspondences, read_correspondences

    path = ROOT / "sample_scenes" / "correspondences" / f"{source}_to_{target}.json"
    if path.is_file():
        return read_correspondences(path)
    from core.objects import make_object

    a, b = make_object(source), make_object(target)
    names = ("handle_top", "handle_bottom", "handle_outer", "handle_opening", "rim_centre")
    src = [a.features[n] for n in names] + [(0.0, 0.04, 0.05), (-0.04, 0.0, 0.05), (0.0, -0.04, 0.05)]
    dst = [b.features[n] for n in names] + [(0.0, 0.04, 0.05), (-0.04, 0.0, 0.05), (0.0, -0.04, 0.05)]
    return Correspondences(np.array(src), np.array(dst), list(names) + ["body 90", "body 180", "body 270"])


def test_transfer_to_another_cup_and_another_hand(training):
    """Figure 5.14/5.15: the prior of one person on cup_big grasps cup_medium with a smaller hand."""
    from core.graspmetrics import ObjectSurface
    from core.scanning import read_mesh
    from core.scenarios import persons
    from core.warp import MeshWarp

    prior = training[2]
    vertices, faces = read_mesh(ROOT / "sample_scenes" / "meshes" / "cup_medium.ply")
    warp = MeshWarp.fit(prior.mesh_vertices, prior.mesh_faces, vertices, faces, _pairs("cup_big", "cup_medium"))
    hand = persons(2)[1]                                # 168 mm, the training hand is 187 mm
    adapted = prior.retargeted(hand).warped(warp)
    result = synthesize_grasp(adapted, hand, ObjectSurface(vertices, faces), GraspSettings(seed=0))
    m = result.metrics
    assert m["max_penetration_mm"] <= 2.0, m
    assert m["anatomical_violation_deg"] <= 10.0, m
    for name in ("thumb_dp", "index_dp", "middle_dp"):
        assert m["contact_mm"][name] <= 2.5, (name, m["contact_mm"])
    # the grasp is for the target hand: its segment lengths
    np.testing.assert_allclose(np.linalg.norm(result.keypoints[4] - result.keypoints[3]),
                               hand.segment_lengths[THUMB_DP], rtol=1e-6)


# -- hoi grasp -------------------------------------------------------------------------------
def test_hoi_grasp_end_to_end(training, tmp_path, capsys):
    from core.cli import main
    from core.graspmetrics import read_grasp
    from core.scenarios import persons
    from core.warp import write_correspondences

    prior_path = tmp_path / "prior.npz"
    training[2].save(prior_path)
    pairs_path = tmp_path / "pairs.json"
    write_correspondences(pairs_path, _pairs("cup_big", "cup_medium"))
    hand_path = tmp_path / "hand.json"
    hand = persons(2)[1]
    hand_path.write_text(hand.to_json())
    out = tmp_path / "grasp.json"
    mesh = ROOT / "sample_scenes" / "meshes" / "cup_medium.ply"
    code = main(["grasp", str(prior_path), "--mesh", str(mesh), "--correspondences", str(pairs_path),
                 "--hand", str(hand_path), "--seed", "1", "--levels", "4", "-q", "-o", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "max penetration" in printed.out and "anatomical violation" in printed.out
    grasp = read_grasp(out)
    np.testing.assert_allclose(grasp["anatomy"].rest_keypoints, hand.rest_keypoints, atol=1e-8)
    assert grasp["metrics"]["max_penetration_mm"] <= 3.0
    assert set(grasp["metrics"]["contact_mm"]) >= {"thumb_dp", "index_dp", "middle_dp"}
    # the keypoints are the segments' (hand-model.md)
    np.testing.assert_allclose(keypoints_from_segments(hand, grasp["segment_poses"]), grasp["keypoints"],
                               atol=1e-8)


def test_hoi_grasp_bad_inputs_give_one_clear_line(training, tmp_path, capsys):
    from core.cli import main

    mesh = ROOT / "sample_scenes" / "meshes" / "cup_medium.ply"
    bad_prior = tmp_path / "old.npz"
    np.savez(bad_prior, format=np.array("hoi.prior"), format_version=np.array(99))
    pairs = tmp_path / "pairs.json"
    pairs.write_text(json.dumps({"format": "hoi.correspondences", "format_version": 1, "pairs": []}))
    code = main(["grasp", str(bad_prior), "--mesh", str(mesh), "--correspondences", str(pairs),
                 "-o", str(tmp_path / "g.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert "version 99" in err and "Traceback" not in err
    good_prior = tmp_path / "prior.npz"
    training[2].save(good_prior)
    code = main(["grasp", str(good_prior), "--mesh", str(mesh), "--correspondences", str(pairs),
                 "--seed", "-1", "-o", str(tmp_path / "g.json")])
    assert code == 2
    assert "--seed -1: must be >= 0" in capsys.readouterr().err


def test_compact_prior_keeps_the_densities(training):
    from core.grasp import compact_prior

    prior = training[2]
    compact = compact_prior(prior)
    # ground truth holds one pose through the firm grasp: the repeated rows merge
    assert len(compact.samples) < len(prior.samples)
    assert compact.weights.sum() == pytest.approx(1.0)
    query = prior.samples[:, INDEX_DP].copy()
    query[:, :3, 3] += (0.002, -0.003, 0.004)
    np.testing.assert_allclose(compact.log_density(INDEX_DP, query), prior.log_density(INDEX_DP, query),
                               atol=1e-9)
    points = prior.contacts[INDEX_DP][::7] + 0.001
    np.testing.assert_allclose(compact.contact_log_density(INDEX_DP, points),
                               prior.contact_log_density(INDEX_DP, points), atol=1e-9)


def test_closed_hand_refinement_never_raises_the_energy(training, cup_surface):
    from core.grasp import closed_hand_energy, compact_prior, refine_closed_hand, snap_to_hand
    from core.handsampling import default_ranges
    from core.kinematics import forward_kinematics

    scenario, sequence, prior = training
    prior = compact_prior(prior)
    settings = GraspSettings(samples=16, refine_rounds=3)
    start = sequence.segments[0].copy()
    start[SEGMENT_NAMES.index("middle_dp"), :3, 3] += 0.004    # a perturbed observed hand
    pose = snap_to_hand(scenario.anatomy, start)
    first = closed_hand_energy(prior, cup_surface, scenario.anatomy,
                               forward_kinematics(scenario.anatomy, pose)[None], pose.angles[None], settings)[0]
    ranges = [r.scaled(settings.range_scale) for r in default_ranges(scenario.anatomy)]
    values = [e for _, e in refine_closed_hand(prior, cup_surface, scenario.anatomy, pose, settings, ranges,
                                               np.random.default_rng(0))]
    assert len(values) == 3
    assert values[0] <= first + 1e-9 and np.all(np.diff(values) <= 1e-9)
    final, energy = list(refine_closed_hand(prior, cup_surface, scenario.anatomy, pose, settings, ranges,
                                            np.random.default_rng(0)))[-1]
    recomputed = closed_hand_energy(prior, cup_surface, scenario.anatomy,
                                    forward_kinematics(scenario.anatomy, final)[None], final.angles[None],
                                    settings)[0]
    assert recomputed == pytest.approx(energy, abs=1e-6)


def test_hand_proposals_are_closed_hands_around_the_configuration(training):
    from core.grasp import hand_proposals, joint_gaps
    from core.handsampling import default_ranges
    from core.kinematics import forward_kinematics, inverse_kinematics

    scenario, sequence, _ = training
    anatomy = scenario.anatomy
    config = sequence.segments[0]
    ranges = default_ranges(anatomy)
    hands = hand_proposals(anatomy, config, ranges, 0.5, 8, np.random.default_rng(1))
    assert hands.shape == (8, 16, 4, 4)
    base = inverse_kinematics(anatomy, config)
    for k, hand in enumerate(hands):
        # the configuration's own root offsets are kept, the fingers stay closed chains
        np.testing.assert_allclose(joint_gaps(anatomy, hand), joint_gaps(anatomy, forward_kinematics(
            anatomy, inverse_kinematics(anatomy, hand))), atol=1e-9)
        moved = inverse_kinematics(anatomy, hand)
        limit = np.array([r.rotation for r in ranges[1:]]) * 0.5
        assert np.all(np.abs(moved.angles - base.angles) <= limit + 1e-9)
        palm_still = np.allclose(hand[0], config[0])
        assert palm_still == (k % 4 != 0)
    assert len(hand_proposals(anatomy, config, ranges, 0.5, 0, np.random.default_rng(1))) == 0


def test_initial_rows_are_drawn_by_weight():
    from types import SimpleNamespace

    from core.grasp import _initial_rows

    weights = np.array([0.0, 0.5, 0.2, 0.0, 0.3])
    prior = SimpleNamespace(weights=weights)
    rows = _initial_rows(prior, 2, np.random.default_rng(0))
    assert len(rows) == 2 and np.all(np.diff(rows) > 0) and np.all(weights[rows] > 0)
    np.testing.assert_array_equal(_initial_rows(prior, 3, np.random.default_rng(0)), [1, 2, 4])
    np.testing.assert_array_equal(_initial_rows(prior, 9, np.random.default_rng(0)), np.arange(5))


def test_finger_overlap_measures_fingers_sharing_space():
    """Two fingers on top of each other overlap by about a finger's diameter; a flat hand barely
    (its neighbouring middle phalanges almost touch); a chain only counts its own overlaps."""
    from core.anatomy import default_anatomy
    from core.grasp import finger_overlap
    from core.handmodel import FINGER_SEGMENTS
    from core.kinematics import HandPose, forward_kinematics

    hand = default_anatomy()
    flat = forward_kinematics(hand, HandPose(np.eye(4), np.zeros((15, 3))))
    assert finger_overlap(hand, flat[None])[0] < 0.001
    stacked = flat.copy()
    stacked[FINGER_SEGMENTS[1]] = flat[FINGER_SEGMENTS[2]]          # index where the middle finger is
    depth = finger_overlap(hand, stacked[None])[0]
    assert depth == pytest.approx(0.5 * (hand.thickness[5] + hand.thickness[8]), abs=0.002)
    assert finger_overlap(hand, stacked[None], chain=FINGER_SEGMENTS[4])[0] < 0.001   # the little finger is clear
    assert finger_overlap(hand, stacked[None], chain=FINGER_SEGMENTS[1])[0] == pytest.approx(depth)


def test_the_grasp_is_never_worse_than_the_best_observed_hand(training, cup_surface):
    """The refinement also starts from the prior's best closed row (an observed hand), so the
    synthesized hand's energy is at most that row's (figure 5.17: mixing rows of different
    demonstrations can be worse than any one of them)."""
    from core.grasp import closed_hand_energy, compact_prior
    from core.kinematics import forward_kinematics, inverse_kinematics

    scenario, _, prior = training
    prior = compact_prior(prior)
    # without the contact-closing stage, which minimises another energy (its own test)
    settings = GraspSettings(samples=16, hand_samples=8, levels=2, refine_rounds=2, closing_rounds=0)
    result = synthesize_grasp(prior, scenario.anatomy, cup_surface, settings)
    observed = inverse_kinematics(scenario.anatomy, prior.samples)
    rows = closed_hand_energy(prior, cup_surface, scenario.anatomy,
                              forward_kinematics(scenario.anatomy, observed), observed.angles, settings)
    final = closed_hand_energy(prior, cup_surface, scenario.anatomy, result.segment_poses[None],
                               result.pose.angles[None], settings)[0]
    assert final <= rows.min() + 1e-6
