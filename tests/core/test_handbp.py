"""Belief propagation on the hand graph and the joint compatibilities (core.handbp)."""

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.spatial.transform import Rotation

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.handbp import (
    CHILDREN, DEPTH_GROUPS, SIGMA_ANGLE, SIGMA_PROX, belief_propagation, edge_log_compatibility,
    hand_log_compatibilities, max_product, stacked_log_compatibilities,
)
from core.handmodel import (
    FINGER_SEGMENTS, JOINT_NAMES, N_SEGMENTS, SEGMENT_NAMES, SEGMENT_PARENT, joint_limits_deg,
)
from core.kinematics import HandPose, forward_kinematics, limit_excess
from core.transforms import decompose_joint_rotation, make_transform


# -- brute force -----------------------------------------------------------------------
def enumerate_joint(log_phi, log_psi):
    """(configurations (M, 16) int, log joint (M,)) over every combination of samples."""
    sizes = [len(p) for p in log_phi]
    configs = np.array(list(itertools.product(*[range(n) for n in sizes])))
    log_joint = sum(np.asarray(log_phi[s])[configs[:, s]] for s in range(N_SEGMENTS))
    for s in range(1, N_SEGMENTS):
        log_joint = log_joint + np.asarray(log_psi[s - 1])[configs[:, SEGMENT_PARENT[s]], configs[:, s]]
    return configs, log_joint


def brute_marginals(log_phi, log_psi):
    configs, log_joint = enumerate_joint(log_phi, log_psi)
    log_z = logsumexp(log_joint)
    out = []
    for s in range(N_SEGMENTS):
        out.append(np.array([logsumexp(log_joint[configs[:, s] == i]) - log_z
                             for i in range(len(log_phi[s]))]))
    return out


def random_graph(rng, sizes, scale=3.0):
    log_phi = [rng.normal(0, scale, n) for n in sizes]
    log_psi = [rng.normal(0, scale, (sizes[SEGMENT_PARENT[s]], sizes[s])) for s in range(1, N_SEGMENTS)]
    return log_phi, log_psi


# -- belief propagation ------------------------------------------------------------------
def test_tree_children_follow_segment_parent():
    assert CHILDREN[0] == (1, 4, 7, 10, 13)
    assert all(CHILDREN[f[-1]] == () for f in FINGER_SEGMENTS)
    for s in range(1, N_SEGMENTS):
        assert s in CHILDREN[SEGMENT_PARENT[s]]


def test_bp_equals_enumeration_on_the_whole_tree_with_two_samples(rng):
    # 2^16 = 65536 joint configurations: exact enumeration is cheap
    log_phi, log_psi = random_graph(rng, [2] * N_SEGMENTS)
    belief = belief_propagation(np.array(log_phi), np.array(log_psi))
    assert belief.shape == (N_SEGMENTS, 2)
    np.testing.assert_allclose(belief, np.array(brute_marginals(log_phi, log_psi)), atol=1e-10)


def test_bp_equals_enumeration_with_different_sample_counts(rng):
    # a longer chain palm - index_pp - index_ip - index_dp with 3-4 samples, the
    # rest 1-2: 4 * 3 * 4 * 3 * 2^6 = 9216 configurations
    sizes = [1] * N_SEGMENTS
    for s, n in zip((0, 4, 5, 6), (4, 3, 4, 3)):
        sizes[s] = n
    for s in (1, 3, 8, 9, 12, 15):
        sizes[s] = 2
    log_phi, log_psi = random_graph(rng, sizes)
    belief = belief_propagation(log_phi, log_psi)
    assert isinstance(belief, list) and [len(b) for b in belief] == sizes
    for got, want in zip(belief, brute_marginals(log_phi, log_psi)):
        np.testing.assert_allclose(got, want, atol=1e-10)
        assert logsumexp(got) == pytest.approx(0.0, abs=1e-12)


def test_max_product_finds_the_enumerated_map(rng):
    sizes = [2] * N_SEGMENTS
    sizes[0], sizes[4], sizes[5], sizes[6] = 3, 3, 3, 3
    for _ in range(3):
        log_phi, log_psi = random_graph(rng, sizes)
        configs, log_joint = enumerate_joint(log_phi, log_psi)
        indices, log_max = max_product(log_phi, log_psi)
        assert indices.shape == (N_SEGMENTS,)
        np.testing.assert_array_equal(indices, configs[np.argmax(log_joint)])
        assert log_max == pytest.approx(log_joint.max(), abs=1e-10)


def test_stacked_arrays_give_what_the_per_segment_lists_give(rng):
    # (16, N) and (15, N, N) arrays take the tracker's path (a depth of the tree at a time); lists
    # of arrays go segment by segment. Impossible pairs (-inf) included.
    assert [g.tolist() for g in DEPTH_GROUPS] == [[1, 4, 7, 10, 13], [2, 5, 8, 11, 14], [3, 6, 9, 12, 15]]
    n = 24
    log_phi = rng.normal(0, 3.0, (N_SEGMENTS, n))
    log_psi = rng.normal(0, 3.0, (N_SEGMENTS - 1, n, n))
    log_psi[rng.random(log_psi.shape) < 0.3] = -np.inf
    log_phi[2, :5] = -np.inf
    stacked = belief_propagation(log_phi, log_psi)
    listed = belief_propagation(list(log_phi), list(log_psi))
    assert isinstance(stacked, np.ndarray) and isinstance(listed, list)
    np.testing.assert_array_equal(np.isneginf(stacked), np.isneginf(np.array(listed)))
    finite = np.isfinite(stacked)
    np.testing.assert_allclose(stacked[finite], np.array(listed)[finite], atol=1e-11)
    i_stacked, max_stacked = max_product(log_phi, log_psi)
    i_listed, max_listed = max_product(list(log_phi), list(log_psi))
    np.testing.assert_array_equal(i_stacked, i_listed)
    assert max_stacked == pytest.approx(max_listed, abs=1e-10)


def test_max_product_on_stacked_arrays_finds_the_enumerated_map(rng):
    for _ in range(3):
        log_phi, log_psi = random_graph(rng, [2] * N_SEGMENTS)
        configs, log_joint = enumerate_joint(log_phi, log_psi)
        indices, log_max = max_product(np.array(log_phi), np.array(log_psi))
        np.testing.assert_array_equal(indices, configs[np.argmax(log_joint)])
        assert log_max == pytest.approx(log_joint.max(), abs=1e-10)


def test_bp_stays_finite_for_extreme_but_finite_inputs(rng):
    # log-likelihoods a tracker produces far from the data: -1e5 and worse
    log_phi = rng.uniform(-1e5, 0, (N_SEGMENTS, 16))
    log_psi = rng.uniform(-1e6, -1e4, (N_SEGMENTS - 1, 16, 16))
    belief = belief_propagation(log_phi, log_psi)
    assert np.all(np.isfinite(belief))
    np.testing.assert_allclose(logsumexp(belief, axis=1), 0.0, atol=1e-9)


def test_rows_of_minus_infinity_give_no_nan(rng):
    log_phi, log_psi = random_graph(rng, [2] * N_SEGMENTS)
    log_phi, log_psi = np.array(log_phi), np.array(log_psi)
    log_psi[4][0, :] = -np.inf      # index_ip: index_pp's sample 0 fits none of its samples
    log_psi[0][:, 1] = -np.inf      # thumb_mc: its sample 1 fits no palm sample
    log_phi[9][1] = -np.inf         # middle_dp: sample 1 impossible
    belief = belief_propagation(log_phi, log_psi)
    assert not np.any(np.isnan(belief))
    assert belief[4, 0] == -np.inf and belief[1, 1] == -np.inf and belief[9, 1] == -np.inf
    np.testing.assert_allclose(logsumexp(belief, axis=1), 0.0, atol=1e-12)
    with np.errstate(divide="ignore"):
        want = brute_marginals(log_phi, log_psi)
    np.testing.assert_allclose(belief, np.array(want), atol=1e-10)
    indices, _ = max_product(log_phi, log_psi)
    assert indices[4] == 1 and indices[1] == 0 and indices[9] == 0


def test_bp_rejects_impossible_and_malformed_inputs(rng):
    log_phi, log_psi = random_graph(rng, [2] * N_SEGMENTS)
    log_phi, log_psi = np.array(log_phi), np.array(log_psi)
    impossible = log_psi.copy()
    impossible[6] = -np.inf
    with pytest.raises(InvalidInputError, match="zero probability"):
        belief_propagation(log_phi, impossible)
    with pytest.raises(InvalidInputError, match="zero probability"):
        max_product(log_phi, impossible)
    bad = log_phi.copy()
    bad[3, 0] = np.nan
    with pytest.raises(InvalidInputError, match="thumb_dp"):
        belief_propagation(bad, log_psi)
    with pytest.raises(InvalidInputError, match="must be"):
        belief_propagation(log_phi, log_psi[:, :, :1])
    with pytest.raises(InvalidInputError, match="15 edges"):
        belief_propagation(log_phi, log_psi[:14])


# -- compatibilities -----------------------------------------------------------------
def inside_pose(rng, frames, side):
    """Random poses with every angle strictly inside its soft range (hinges: abduction 0)."""
    limits = np.radians(joint_limits_deg(side))
    low, high = limits[..., 0], limits[..., 1]
    span = high - low
    angles = low + span * rng.uniform(0.05, 0.95, (frames, 15, 3))
    rotation = Rotation.random(frames, random_state=int(rng.integers(1 << 30))).as_matrix()
    palm = make_transform(rotation, rng.uniform(-0.3, 0.3, (frames, 3)) + [0, 0, 0.6])
    return HandPose(palm, angles)


@pytest.mark.parametrize("side", ["right", "left"])
def test_compatibility_is_one_for_a_valid_hand(rng, side):
    anatomy = default_anatomy(side)
    segments = forward_kinematics(anatomy, inside_pose(rng, 12, side))
    for s in range(1, N_SEGMENTS):
        log_psi = edge_log_compatibility(anatomy, s, segments[:, SEGMENT_PARENT[s]], segments[:, s])
        assert log_psi.shape == (12, 12)
        np.testing.assert_allclose(np.diag(log_psi), 0.0, atol=1e-9, err_msg=SEGMENT_NAMES[s])
        # samples of different hands do not fit together
        assert np.all(log_psi[~np.eye(12, dtype=bool)] < -1.0)


@pytest.mark.parametrize("side", ["right", "left"])
def test_a_gap_of_sigma_prox_costs_exp_minus_one(rng, side):
    anatomy = default_anatomy(side)
    segments = forward_kinematics(anatomy, inside_pose(rng, 1, side))[0]
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    for s in (1, 5, 6, 13):
        gaps = np.array([0.0, 0.5, 1.0, 2.0]) * SIGMA_PROX
        child = np.repeat(segments[s][None], len(gaps), axis=0)
        child[:, :3, 3] += gaps[:, None] * direction
        log_psi = edge_log_compatibility(anatomy, s, segments[SEGMENT_PARENT[s]][None], child)[0]
        np.testing.assert_allclose(log_psi, -(gaps / SIGMA_PROX) ** 2, atol=1e-9)
        assert np.exp(log_psi[2]) == pytest.approx(np.exp(-1.0))


@pytest.mark.parametrize("side", ["right", "left"])
def test_angles_outside_the_range_cost_exp_minus_one_per_sigma(side):
    assert SIGMA_ANGLE == pytest.approx(np.radians(10.0)) and SIGMA_PROX == 0.005  # thesis 4.3.3
    anatomy = default_anatomy(side)
    limits = joint_limits_deg(side)
    pip = JOINT_NAMES.index("index_pip")
    mcp = JOINT_NAMES.index("middle_mcp")
    cases = [  # joint, DoF, angle in degrees, expected log psi
        (pip, 0, limits[pip, 0, 1] + 10.0, -1.0),       # 10 degrees past full flexion
        (pip, 0, limits[pip, 0, 1] + 20.0, -4.0),
        (pip, 0, limits[pip, 0, 0] - 10.0, -1.0),       # hyperextension
        (pip, 1, 10.0, -1.0),                           # a hinge has no abduction: range 0..0
        (mcp, 1, limits[mcp, 1, 0] - 10.0, -1.0),       # side-aware abduction range
        (mcp, 2, limits[mcp, 2, 1] + 10.0, -1.0),       # twist
        (mcp, 1, 0.5 * (limits[mcp, 1, 0] + limits[mcp, 1, 1]), 0.0),
    ]
    for joint, dof, angle_deg, expected in cases:
        angles = np.zeros((15, 3))
        angles[joint, dof] = np.radians(angle_deg)
        segments = forward_kinematics(anatomy, HandPose(np.eye(4), angles))
        s = joint + 1
        log_psi = edge_log_compatibility(anatomy, s, segments[None, SEGMENT_PARENT[s]], segments[None, s])
        assert log_psi[0, 0] == pytest.approx(expected, abs=1e-5), (JOINT_NAMES[joint], dof, angle_deg)
        exact = edge_log_compatibility(anatomy, s, segments[None, SEGMENT_PARENT[s]], segments[None, s],
                                       angle_dtype=np.float64)
        assert exact[0, 0] == pytest.approx(expected, abs=1e-9)


def test_compatibility_matches_a_pairwise_reference(rng, random_pose):
    # poses off the hand model (random angles beyond the ranges, root offsets, noise);
    # reference: the decomposition and limit_excess of core.kinematics pair by pair
    for side in ("right", "left"):
        anatomy = default_anatomy(side)
        pose = random_pose(rng, 6, side, margin_deg=30.0)
        pose.root_offsets = rng.normal(0, 0.004, (6, 5, 3))
        segments = forward_kinematics(anatomy, pose)
        segments[..., :3, 3] += rng.normal(0, 0.003, segments.shape[:-2] + (3,))
        sigmas = np.radians([8.0, 12.0, 6.0])
        for s in (1, 3, 4, 6, 14):
            p, rest = SEGMENT_PARENT[s], anatomy.rest_local[s]
            got = edge_log_compatibility(anatomy, s, segments[:, p], segments[:, s], 0.007, sigmas,
                                         angle_dtype=np.float64)
            fast = edge_log_compatibility(anatomy, s, segments[:, p], segments[:, s], 0.007, sigmas)
            want = np.empty((6, 6))
            for i in range(6):
                for j in range(6):
                    attach = segments[i, p] @ rest[:, 3]
                    gap = np.linalg.norm(attach[:3] - segments[j, s, :3, 3])
                    rel = (segments[i, p, :3, :3] @ rest[:3, :3]).T @ segments[j, s, :3, :3]
                    all_angles = np.zeros((15, 3))
                    all_angles[s - 1] = decompose_joint_rotation(rel)
                    excess = limit_excess(all_angles, side)[s - 1]
                    want[i, j] = -(gap / 0.007) ** 2 - np.sum((excess / sigmas) ** 2)
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
            # single precision (the default) within 1e-5, relative beyond -1
            np.testing.assert_allclose(fast, want, rtol=1e-5, atol=1e-5)


def test_compatibility_rejects_bad_input(rng):
    anatomy = default_anatomy()
    poses = np.broadcast_to(np.eye(4), (3, 4, 4))
    with pytest.raises(InvalidInputError, match="child segment"):
        edge_log_compatibility(anatomy, 0, poses, poses)
    with pytest.raises(InvalidInputError, match="index_pp"):
        edge_log_compatibility(anatomy, 5, poses[:, :3], poses)
    with pytest.raises(InvalidInputError, match="sigma"):
        edge_log_compatibility(anatomy, 5, poses, poses, sigma_prox=0.0)
    with pytest.raises(InvalidInputError, match="angle_dtype"):
        edge_log_compatibility(anatomy, 5, poses, poses, angle_dtype=np.float16)


# -- the constraints at work -----------------------------------------------------------
def endpoint_error(anatomy, s, poses, truth):
    """Mean distance (metres) of a segment's two endpoints from the truth's (thesis 4.4.1)."""
    length = anatomy.segment_lengths[s]
    ends = np.stack([poses[:, :3, 3], poses[:, :3, 3] + length * poses[:, :3, 1]])
    true_ends = np.stack([truth[:3, 3], truth[:3, 3] + length * truth[:3, 1]])
    return np.linalg.norm(ends - true_ends[:, None], axis=-1).mean(axis=0)


def noisy_samples(rng, truth, n, sigma_t=0.008, sigma_deg=12.0):
    """(n, 4, 4) poses scattered around a (4, 4) pose in its own frame."""
    rot = Rotation.from_rotvec(rng.normal(0, np.radians(sigma_deg), (n, 3))).as_matrix()
    out = np.repeat(truth[None], n, axis=0)
    out[:, :3, :3] = truth[:3, :3] @ rot
    out[:, :3, 3] += rng.normal(0, sigma_t, (n, 3))
    return out


@pytest.mark.parametrize("side", ["right", "left"])
def test_constraints_pull_an_unobserved_finger_toward_the_truth(rng, side):
    # the index finger's proximal and middle phalanx have a flat likelihood
    # (fully occluded, thesis 4.3.2); its tip and every other segment are
    # observed. Without the constraints the occluded phalanges' posterior is
    # flat (any sample, the median error); BP must put them near the truth.
    # Averaged over a few random hands: one hand's 96 samples are a noisy test.
    anatomy = default_anatomy(side)
    n, hands, hidden = 96, 4, (4, 5)  # index_pp, index_ip
    ratios = {"marginal": [], "joint": [], "posterior": []}
    for _ in range(hands):
        truth = forward_kinematics(anatomy, inside_pose(rng, 1, side))[0]
        samples = [noisy_samples(rng, truth[s], n) for s in range(N_SEGMENTS)]
        errors = np.array([endpoint_error(anatomy, s, samples[s], truth[s]) for s in range(N_SEGMENTS)])
        # an observation model's stand-in: Gaussian in the endpoint error, 5 mm
        log_phi = -(errors / 0.005) ** 2
        log_phi[list(hidden)] = 0.0
        log_psi = np.array(hand_log_compatibilities(anatomy, samples))
        belief = belief_propagation(log_phi, log_psi)
        indices, _ = max_product(log_phi, log_psi)
        for s in hidden:
            median = np.median(errors[s])
            ratios["marginal"].append(errors[s][np.argmax(belief[s])] / median)
            ratios["joint"].append(errors[s][indices[s]] / median)
            ratios["posterior"].append(np.sum(np.exp(belief[s]) * errors[s]) / np.mean(errors[s]))
    means = {k: float(np.mean(v)) for k, v in ratios.items()}
    # measured 0.45-0.46, 0.54-0.55 and 0.49-0.52 (seeded); chance is 1
    assert means["marginal"] < 0.7, means
    assert means["joint"] < 0.7, means
    assert means["posterior"] < 0.75, means


def test_own_logsumexp_equals_scipy(rng):
    from core.handbp import _lse

    a = rng.normal(0, 50, (7, 9))
    a[2] = -np.inf
    a[4, :3] = -np.inf
    for axis in (0, 1):
        with np.errstate(divide="ignore"):
            want = logsumexp(a, axis=axis)
        np.testing.assert_allclose(_lse(a.copy(), axis), want, rtol=1e-13)


@pytest.mark.parametrize("n", [12, 64])      # all 15 edges in one pass; five at a time (STACKED_PAIRS)
def test_stacked_compatibilities_are_the_per_edge_ones(rng, n):
    anatomy = default_anatomy("right")
    segments = forward_kinematics(anatomy, inside_pose(rng, n, "right"))       # (n, 16, 4, 4)
    per_segment = np.swapaxes(segments, 0, 1).copy()                           # (16, n, 4, 4)
    per_segment[:, ::3, :3, 3] += rng.normal(0, 0.004, (N_SEGMENTS, len(range(0, n, 3)), 3))  # some gaps
    sigmas = np.radians([8.0, 10.0, 12.0])
    stacked = stacked_log_compatibilities(anatomy, per_segment, 0.006, sigmas)
    assert stacked.shape == (N_SEGMENTS - 1, n, n)
    assert stacked.min() < -1.0                                                # the gaps cost
    for s in range(1, N_SEGMENTS):
        np.testing.assert_allclose(
            stacked[s - 1], edge_log_compatibility(anatomy, s, per_segment[SEGMENT_PARENT[s]], per_segment[s],
                                                   0.006, sigmas), rtol=1e-6, atol=1e-9)
    with pytest.raises(InvalidInputError, match=r"\(16, N, 4, 4\)"):
        stacked_log_compatibilities(anatomy, per_segment[:15])
    bad = per_segment.copy()
    bad[3, 0, 0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        stacked_log_compatibilities(anatomy, bad)
    with pytest.raises(InvalidInputError, match="sigmas"):
        stacked_log_compatibilities(anatomy, per_segment, sigma_prox=-1.0)


def test_hand_compatibilities_cover_every_edge(rng):
    anatomy = default_anatomy("left")
    segments = forward_kinematics(anatomy, inside_pose(rng, 5, "left"))  # (5, 16, 4, 4)
    per_segment = np.swapaxes(segments, 0, 1)                           # (16, 5, 4, 4)
    log_psi = hand_log_compatibilities(anatomy, per_segment)
    assert len(log_psi) == N_SEGMENTS - 1
    for s in range(1, N_SEGMENTS):
        np.testing.assert_array_equal(
            log_psi[s - 1], edge_log_compatibility(anatomy, s, per_segment[SEGMENT_PARENT[s]], per_segment[s]))
    with pytest.raises(InvalidInputError, match="all 16 segments"):
        hand_log_compatibilities(anatomy, per_segment[:15])
