"""The object-dependent hand pose prior (thesis 5.2-5.4.1, 5.3): observations in object
coordinates, contacts, temporal segmentation, the Parzen density, retargeting, warping, files."""

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.anatomy import default_anatomy
from core.errors import FileFormatError, InvalidInputError
from core.handmodel import N_SEGMENTS, SEGMENT_NAMES, TIP_KEYPOINTS
from core.kinematics import forward_kinematics, keypoints_from_segments
from core.prior import (
    PRIOR_FORMAT, PRIOR_VERSION, HandPrior, TrainingSequence, build_prior, firm_grasp_frames,
    sequence_from_recording, sequence_from_scenario, training_sequences,
)
from core.scenarios import make_scenario
from core.transforms import invert_transform

ROOT = Path(__file__).resolve().parents[2]
CUP_MCAP = ROOT / "sample_scenes" / "recordings" / "cup.mcap"
FIST_MCAP = ROOT / "sample_scenes" / "recordings" / "fist.mcap"
SEG = {name: i for i, name in enumerate(SEGMENT_NAMES)}


@pytest.fixture(scope="module")
def cup():
    return make_scenario("cup")


@pytest.fixture(scope="module")
def cup_sequence(cup):
    return sequence_from_scenario(cup)


@pytest.fixture(scope="module")
def two_sequences():
    """The default hand on the big cup, two grip variations (stored grasp: fast)."""
    return training_sequences("cup_big", [0, 0], seeds=[1, 2])


def camera_segments(scenario):
    return forward_kinematics(scenario.anatomy, scenario.hand)


# ------------------------------------------------------------------------------------
# temporal segmentation
def test_firm_frames_match_the_scripted_grasp(cup):
    start, end = cup.events["grasp"]
    mask = firm_grasp_frames(camera_segments(cup), cup.object_pose, cup.fps)
    frames = np.flatnonzero(mask)
    assert len(frames) == frames[-1] - frames[0] + 1, "one held interval"
    assert abs(frames[0] - start) <= 3 and abs(frames[-1] - end) <= 3
    # the lift (the cup moving) lies inside
    lo, hi = cup.events["lifted"]
    assert mask[lo + 3:hi - 3].all()


@pytest.mark.parametrize("position_mm, rotation_deg", [(2.0, 2.0), (4.0, 4.0)])
def test_firm_frames_under_tracking_noise(cup, position_mm, rotation_deg):
    rng = np.random.default_rng(7)
    cam = camera_segments(cup).copy()
    obj = cup.object_pose.copy()
    f = len(cam)
    cam[..., :3, 3] += rng.normal(0.0, position_mm / 1000, cam[..., :3, 3].shape)
    turn = Rotation.from_rotvec(rng.normal(0.0, np.radians(rotation_deg), (f * N_SEGMENTS, 3))).as_matrix()
    cam[..., :3, :3] = turn.reshape(f, N_SEGMENTS, 3, 3) @ cam[..., :3, :3]
    obj[:, :3, 3] += rng.normal(0.0, 0.0005, (f, 3))
    frames = np.flatnonzero(firm_grasp_frames(cam, obj, cup.fps))
    start, end = cup.events["grasp"]
    assert len(frames) > 0.85 * (end - start)
    assert abs(frames[0] - start) <= 5 and abs(frames[-1] - end) <= 5


def test_firm_frames_need_a_moving_object_and_contact(cup):
    cam = camera_segments(cup)
    still = np.broadcast_to(cup.object_pose[0], cup.object_pose.shape)
    # the object never moves: the hand following it is not observed
    hand_still_rel = still[:, None] @ (invert_transform(cup.object_pose)[:, None] @ cam)
    assert not firm_grasp_frames(hand_still_rel, still, cup.fps).any()
    assert not firm_grasp_frames(cam, cup.object_pose, cup.fps, in_contact=np.zeros(len(cam), bool)).any()
    with pytest.raises(InvalidInputError, match="object poses"):
        firm_grasp_frames(cam, cup.object_pose[:10], cup.fps)
    with pytest.raises(InvalidInputError, match="fps"):
        firm_grasp_frames(cam, cup.object_pose, 0.0)


# ------------------------------------------------------------------------------------
# observations and contacts
def test_sequence_in_object_coordinates(cup, cup_sequence):
    seq = cup_sequence
    cam = camera_segments(cup)
    expected = invert_transform(cup.object_pose[seq.frames])[:, None] @ cam[seq.frames]
    assert np.allclose(seq.segments, expected, atol=1e-12)
    # held firmly: the hand hardly moves in object coordinates (the script's ease into and out
    # of the grip lets the fingertips creep by a millimetre or two at the interval's ends)
    tips = keypoints_from_segments(cup.anatomy, seq.segments)
    assert np.linalg.norm(tips - tips[len(tips) // 2], axis=-1).max() < 0.003


def test_contacts_of_the_authored_grasp(cup, cup_sequence):
    seq = cup_sequence
    grasp_contacts = [c.segment for c in cup.events["grasp_result"].info["contacts"]]
    assert set(grasp_contacts) == {"index_dp", "middle_dp", "thumb_dp"}
    vertices = np.concatenate([part.vertices for part in cup.object.parts])
    mesh_deviation = np.abs(cup.object.signed_distance(vertices)).max()
    for name in grasp_contacts:
        pts = seq.contacts[SEG[name]]
        assert len(pts) >= 20, name
        # they lie on the cup's surface (the object's own analytic signed distance), as near
        # as the mesh they come from does (its vertices, at the rim, up to 2 mm off; the
        # thumb's pad rests near the rim) ...
        d = np.abs(cup.object.signed_distance(pts))
        assert d.max() < mesh_deviation + 0.0002 and np.percentile(d, 95) < 0.0005, name
        # ... near the segment: within its length + radius + threshold of its origin
        pose = seq.segments[0, SEG[name]]
        reach = cup.anatomy.segment_lengths[SEG[name]] + cup.anatomy.thickness[SEG[name]] + 0.003
        assert np.linalg.norm(pts - pose[:3, 3], axis=1).max() < reach
        # the mean contact point is on the pad side (+Z palmar) within the segment
        anchor = seq.contact_anchor[SEG[name]]
        assert anchor[2] > 0 and -0.002 < anchor[1] < cup.anatomy.segment_lengths[SEG[name]] + 0.01
    for name in ("palm", "little_dp", "ring_dp"):
        assert len(seq.contacts[SEG[name]]) == 0 and np.isnan(seq.contact_anchor[SEG[name]]).all()


def test_manual_frames_override(cup):
    seq = sequence_from_scenario(cup, frames=(80, 100))
    assert np.array_equal(seq.frames, np.arange(80, 100))
    seq = sequence_from_scenario(cup, frames=[5, 3, 3])
    assert np.array_equal(seq.frames, [3, 5])
    with pytest.raises(InvalidInputError, match="holds no frame"):
        sequence_from_scenario(cup, frames=(100, 100))
    with pytest.raises(InvalidInputError, match="frames must lie in 0..179"):
        sequence_from_scenario(cup, frames=[200])


def test_no_firm_frames_says_so():
    fist_like = make_scenario("cup", frames=60)
    fist_like.object_pose = np.broadcast_to(fist_like.object_pose[0], fist_like.object_pose.shape).copy()
    with pytest.raises(InvalidInputError, match="no firmly held frame.*--frames"):
        sequence_from_scenario(fist_like)


# ------------------------------------------------------------------------------------
# the density (eq. 5.2) and the contact kernel (eq. 5.7)
def synthetic_sequence(name, positions, rotations=None, contacts=None):
    """A sequence whose samples of every segment are the given poses (analytic tests)."""
    n = len(positions)
    poses = np.tile(np.eye(4), (n, N_SEGMENTS, 1, 1))
    poses[:, :, :3, 3] = np.asarray(positions, float)[:, None]
    if rotations is not None:
        poses[:, :, :3, :3] = np.asarray(rotations)[:, None]
    c = [np.zeros((0, 3))] * N_SEGMENTS
    if contacts is not None:
        c = [np.zeros((0, 3))] * 3 + [np.asarray(contacts, float)] + [np.zeros((0, 3))] * 12
    return TrainingSequence(name, default_anatomy(), poses, np.arange(n), tuple(c))


def test_log_density_is_the_gaussian_kernel_of_eq_5_2():
    seq = synthetic_sequence("one", [[0.0, 0.0, 0.0]])
    prior = build_prior([seq], min_sigma=0.01)
    sigma = prior.sigma[5]
    assert sigma == pytest.approx(0.01)
    norm = -3.0 * np.log(2 * np.pi * sigma ** 2)
    q = np.tile(np.eye(4), (3, 1, 1))
    q[1, :3, 3] = [0.004, 0.0, 0.003]                      # 5 mm away
    theta = np.radians(30.0)
    q[2, :3, :3] = Rotation.from_rotvec([0.0, theta, 0.0]).as_matrix()
    got = prior.log_density(5, q)
    chord = prior.rotation_scale * 2 * np.sin(theta / 2)   # the documented rotation distance
    assert got == pytest.approx([norm, norm - 0.005 ** 2 / (2 * sigma ** 2), norm - chord ** 2 / (2 * sigma ** 2)])
    # far away: finite, very small (logsumexp)
    far = np.eye(4)[None].copy()
    far[0, :3, 3] = [5.0, 0.0, 0.0]
    assert np.isfinite(prior.log_density("index_ip", far)).all()


def test_sample_densities_rank_a_cluster_above_an_outlier():
    """Figure 5.12's colouring: each sample's density under its own segment's prior; five poses
    within 2 mm of each other score above one 40 mm away, and the values are eq. 5.2's sum
    (computed here from the positions alone: the rotations are all the identity)."""
    cluster = [[0.0, 0.0, 0.0], [0.002, 0.0, 0.0], [0.0, 0.002, 0.0], [0.0, 0.0, 0.002], [0.001, 0.001, 0.0]]
    positions = np.array(cluster + [[0.04, 0.0, 0.0]])
    prior = build_prior([synthetic_sequence("one", positions)], min_sigma=0.01, max_sigma=0.01)
    got = prior.sample_log_densities()
    assert got.shape == (6, N_SEGMENTS)
    sigma = 0.01
    d2 = ((positions[:, None] - positions[None]) ** 2).sum(-1)
    expected = np.log(np.exp(-d2 / (2 * sigma ** 2)).mean(axis=1)) - 3.0 * np.log(2 * np.pi * sigma ** 2)
    for s in (0, 7, 15):
        np.testing.assert_allclose(got[:, s], expected, rtol=1e-9, atol=1e-9)
    assert np.argmin(got[:, 4]) == 5 and got[:5, 4].min() > got[5, 4] + 1.5   # about log 5: own kernel only


def test_a_widened_prior_raises_only_the_narrower_kernels():
    a = synthetic_sequence("a", [[0.0, 0.0, 0.0], [0.003, 0.0, 0.0]])
    prior = build_prior([a], sigma_factor=2.0, min_sigma=1e-4)          # 6 mm kernels
    prior.sigma[3] = 0.02
    wide = prior.widened(0.01)
    assert wide.sigma[3] == pytest.approx(0.02) and np.delete(wide.sigma, 3) == pytest.approx(0.01)
    assert prior.sigma[0] == pytest.approx(0.006)                        # the original kept
    q = np.tile(np.eye(4), (1, 1, 1))
    q[0, :3, 3] = [0.0, 0.0, 0.03]
    assert wide.log_density(0, q) > prior.log_density(0, q)              # 30 mm off: likelier when wider
    with pytest.raises(InvalidInputError, match="kernel width"):
        prior.widened(-0.01)


def test_nearest_neighbour_sigma_and_equal_sequence_weights():
    # sequence a: 4 samples 2 mm apart on a line, b: 1 sample 3 mm beyond a's end
    a = synthetic_sequence("a", [[0.0005 + 0.002 * i, 0.0, 0.0] for i in range(4)])
    b = synthetic_sequence("b", [[0.0095, 0.0, 0.0]])
    prior = build_prior([a, b], sigma_factor=2.0, min_sigma=1e-4)
    assert prior.sigma == pytest.approx(np.full(N_SEGMENTS, 2.0 * 0.003))
    assert prior.weights.sum() == pytest.approx(1.0)
    assert prior.weights[prior.sequence_index == 0].sum() == pytest.approx(0.5)
    assert prior.weights[prior.sequence_index == 1] == pytest.approx([0.5])
    assert prior.samples_per_sequence().tolist() == [4, 1]
    # a direct sum over the samples
    q = np.tile(np.eye(4), (7, 1, 1))
    q[:, :3, 3] = np.random.default_rng(0).normal(0, 0.004, (7, 3))
    s = prior.sigma[0]
    d2 = ((q[:, None, :3, 3] - prior.samples[None, :, 0, :3, 3]) ** 2).sum(-1)
    direct = np.log((prior.weights * np.exp(-d2 / (2 * s * s))).sum(1)) - 3 * np.log(2 * np.pi * s * s)
    assert prior.log_density(0, q) == pytest.approx(direct)
    # the bounds
    assert build_prior([a, b], sigma_factor=100.0).sigma.max() == pytest.approx(0.03)
    assert build_prior([a]).sigma.min() == pytest.approx(10 * 0.002)
    assert build_prior([b]).sigma.min() == pytest.approx(0.005)       # one pose: the floor
    # repeats (a held pose) and near-repeats (< 1 mm) count once
    c = synthetic_sequence("c", [[0.0005, 0, 0], [0.0005, 0, 0], [0.0007, 0, 0], [0.0045, 0, 0]])
    assert build_prior([c], sigma_factor=1.0, min_sigma=1e-4).sigma[0] == pytest.approx(0.004)


def test_contact_density():
    pts = [[0.0, 0.0, 0.0], [0.002, 0.0, 0.0], [0.002, 0.002, 0.0]]
    prior = build_prior([synthetic_sequence("c", [[0, 0, 0]], contacts=pts)], contact_sigma_factor=1.5)
    s = 3
    assert prior.contact_sigma[s] == pytest.approx(1.5 * 0.002)
    assert np.isnan(prior.contact_sigma[4])
    sc = prior.contact_sigma[s]
    q = np.array([[0.001, 0.001, 0.0], [0.0, 0.0, 0.01]])
    d2 = ((q[:, None] - np.array(pts)[None]) ** 2).sum(-1)
    direct = np.log(np.exp(-d2 / (2 * sc * sc)).mean(1)) - 1.5 * np.log(2 * np.pi * sc * sc)
    assert prior.contact_log_density(s, q) == pytest.approx(direct)
    assert np.all(prior.contact_log_density(4, q) == -np.inf)


def test_prior_of_two_cup_sequences(two_sequences):
    prior = build_prior(two_sequences)
    assert len(prior.sequence_names) == 2 and prior.anatomy is None
    assert np.isclose(prior.weights.sum(), 1.0)
    # the two grips differ, so the held poses differ (grip variation) ...
    a, b = (prior.samples[prior.sequence_index == k][0] for k in (0, 1))
    assert 1e-4 < np.linalg.norm(a[0, :3, 3] - b[0, :3, 3]) < 0.02
    # ... and each is denser in the prior than a pose 2 cm off
    for s in range(N_SEGMENTS):
        off = prior.samples[:1, s].copy()
        off[0, :3, 3] += [0.0, 0.0, 0.02]
        assert prior.log_density(s, prior.samples[:1, s])[0] > prior.log_density(s, off)[0]
    assert np.all(np.isfinite(prior.contact_anchor[SEG["index_dp"]]))


# ------------------------------------------------------------------------------------
# retargeting (5.4.1) and warping (5.4.2 hook)
def test_retargeted_to_its_own_hand_is_unchanged(two_sequences):
    prior = build_prior(two_sequences)
    same = prior.retargeted(default_anatomy())
    assert np.allclose(same.samples, prior.samples)
    assert np.allclose(same.contact_anchor, prior.contact_anchor, equal_nan=True)
    assert same.anatomy is not None and same.sigma == pytest.approx(prior.sigma)


def test_retargeting_keeps_fingertips(two_sequences):
    prior = build_prior(two_sequences)
    large = default_anatomy(preset="large")
    moved = prior.retargeted(large)
    assert moved.anatomy is large
    before = keypoints_from_segments(default_anatomy(), prior.samples)[:, TIP_KEYPOINTS]
    after = keypoints_from_segments(large, moved.samples)[:, TIP_KEYPOINTS]
    assert np.abs(after - before).max() < 1e-9
    # the segments have the new hand's lengths: the palm's origin moved
    assert np.linalg.norm(moved.samples[:, 0, :3, 3] - prior.samples[:, 0, :3, 3], axis=1).min() > 0.002
    assert moved.sample_lengths[0] == pytest.approx(large.segment_lengths)
    # the distal contact anchors keep their distance from the fingertip
    s = SEG["index_dp"]
    old_len, new_len = default_anatomy().segment_lengths[s], large.segment_lengths[s]
    assert new_len - moved.contact_anchor[s, 1] == pytest.approx(old_len - prior.contact_anchor[s, 1])


class ShiftWarp:
    """A stand-in MeshWarp: a pure translation."""

    def __init__(self, prior, shift):
        self.shift = np.asarray(shift, float)
        self.target_vertices = prior.mesh_vertices + self.shift
        self.target_faces = prior.mesh_faces
        self.calls = []

    def warp_points(self, points):
        return np.asarray(points) + self.shift

    def warp_poses(self, poses, lengths):
        self.calls.append((poses.shape, np.asarray(lengths).shape))
        out = np.array(poses)
        out[:, :3, 3] += self.shift
        return out


def test_warped_through_a_warp(two_sequences):
    prior = build_prior(two_sequences)
    warp = ShiftWarp(prior, [0.01, -0.02, 0.005])
    moved = prior.warped(warp)
    m = len(prior.samples)
    assert warp.calls == [((m * N_SEGMENTS, 4, 4), (m * N_SEGMENTS,))]
    assert np.allclose(moved.samples[..., :3, 3], prior.samples[..., :3, 3] + warp.shift)
    assert np.allclose(moved.samples[..., :3, :3], prior.samples[..., :3, :3])
    for a, b in zip(moved.contacts, prior.contacts):
        assert np.allclose(a, b + warp.shift) and a.shape == b.shape
    assert np.allclose(moved.mesh_vertices, warp.target_vertices)
    q = prior.samples[:3, SEG["index_dp"]].copy()
    shifted = q.copy()
    shifted[:, :3, 3] += warp.shift
    assert moved.log_density("index_dp", shifted) == pytest.approx(prior.log_density("index_dp", q))


# ------------------------------------------------------------------------------------
# files
def test_save_load_roundtrip(tmp_path, two_sequences):
    prior = build_prior(two_sequences).retargeted(default_anatomy(preset="small"))
    path = tmp_path / "prior.npz"
    prior.save(path)
    assert sorted(os.listdir(tmp_path)) == ["prior.npz"], "no temporary file left"
    back = HandPrior.load(path)
    for name in ("samples", "weights", "sequence_index", "contact_anchor", "mesh_vertices", "mesh_faces",
                 "sigma", "contact_sigma"):
        assert np.allclose(getattr(back, name), getattr(prior, name), equal_nan=True), name
    assert back.sequence_names == prior.sequence_names
    assert all(np.allclose(a, b) for a, b in zip(back.contacts, prior.contacts))
    assert all(np.allclose(a, b) for a, b in zip(back.contact_weights, prior.contact_weights))
    assert np.allclose(back.anatomy.rest_keypoints, prior.anatomy.rest_keypoints, atol=1e-8)
    assert np.allclose(back.anatomies[0].thickness, prior.anatomies[0].thickness, atol=1e-8)
    q = prior.samples[:4, 7]
    assert back.log_density(7, q) == pytest.approx(prior.log_density(7, q))


def test_load_rejects_other_files(tmp_path, two_sequences):
    path = tmp_path / "old.npz"
    build_prior(two_sequences[:1]).save(path)
    data = dict(np.load(path))
    data["format_version"] = np.array(PRIOR_VERSION + 1)
    np.savez(path, **data)
    with pytest.raises(FileFormatError, match=rf"old.npz: format '{PRIOR_FORMAT}' version 2, expected .* version 1"):
        HandPrior.load(path)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match="junk.npz: not a prior file"):
        HandPrior.load(junk)
    with pytest.raises(FileFormatError, match="prior file not found"):
        HandPrior.load(tmp_path / "missing.npz")


# ------------------------------------------------------------------------------------
# recordings and the command line
def test_sequence_from_the_sample_recording(cup):
    seq = sequence_from_recording(CUP_MCAP)
    start, end = cup.events["grasp"]
    assert abs(seq.frames[0] - start) <= 3 and abs(seq.frames[-1] - end) <= 3
    assert all(len(seq.contacts[SEG[n]]) for n in ("index_dp", "middle_dp", "thumb_dp"))
    with pytest.raises(InvalidInputError, match=r"no /object/pose; track the object with 'hoi track-object"):
        sequence_from_recording(FIST_MCAP)


def test_hand_and_object_from_two_recordings(tmp_path, cup):
    """``hoi track`` writes only the hand: the object's poses come from a second recording
    (``hoi track-object``'s), paired by timestamp; the anatomy from the attachment."""
    from core.jobs import run
    from core.recording import ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE, open_recording, write_derived

    with open_recording(CUP_MCAP) as rec:
        segments = np.stack([f.hand_segments for f in rec.iter_frames()])
    hand_only = tmp_path / "hand.mcap"
    anatomy = default_anatomy(preset="large")
    run(write_derived(CUP_MCAP, hand_only, lambda i: {"hand_segments": segments[i]}, len(segments),
                      keep_color=False, attachments=[(ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE,
                                                     anatomy.to_json().encode())]))
    with pytest.raises(InvalidInputError, match=r"--object OBJECT.mcap"):
        sequence_from_recording(hand_only)
    seq = sequence_from_recording(hand_only, object_path=CUP_MCAP)
    assert np.allclose(seq.anatomy.rest_keypoints, anatomy.rest_keypoints, atol=1e-8)
    truth = sequence_from_recording(CUP_MCAP, frames=seq.frames)
    assert np.allclose(seq.segments, truth.segments, atol=1e-6)


def test_cli_build_and_info(tmp_path, capsys):
    from core.cli import main

    out = tmp_path / "p.npz"
    assert main(["prior", "build", str(CUP_MCAP), "--mesh", str(ROOT / "sample_scenes/meshes/cup_big.ply"),
                 "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "[1/2] cup.mcap:" in text and "index_dp" in text and out.is_file()
    assert main(["prior", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "1 sequences" in text and "index_dp" in text
    assert main(["prior", "build", str(FIST_MCAP), "-o", str(tmp_path / "f.npz")]) == 2
    assert "hoi track-object" in capsys.readouterr().err
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    assert main(["prior", "build", str(CUP_MCAP), "--mesh", str(empty), "-o", str(tmp_path / "e.npz")]) == 2
    assert "empty" in capsys.readouterr().err


def test_a_prior_is_for_one_object(two_sequences):
    medium = sequence_from_scenario(make_scenario("cup", cup="cup_medium", frames=90))
    with pytest.raises(InvalidInputError, match="different object meshes"):
        build_prior([two_sequences[0], medium])
    with pytest.raises(InvalidInputError, match="at least one training sequence"):
        build_prior([])


def test_training_sequences_names_and_seeds(two_sequences):
    assert [s.name for s in two_sequences] == ["cup_big:person0:seed1", "cup_big:person0:seed2"]
    with pytest.raises(InvalidInputError, match="2 seeds for 1 persons"):
        training_sequences("cup_big", [0], seeds=[1, 2])


def test_contact_density_counts_the_sequences_that_touched_nothing(tmp_path):
    """Two sequences, one touching with segment 3: the density is half the kernel sum plus half a
    uniform over the object's box grown by 3 cm, so far from the contacts it stays at that floor."""
    from core.objects import box
    from core.prior import CONTACT_FREE_MARGIN

    pts = [[0.0, 0.0, 0.0], [0.002, 0.0, 0.0]]
    mesh = box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))
    touched = synthetic_sequence("touched", [[0, 0, 0]], contacts=pts)
    free = synthetic_sequence("free", [[0.01, 0, 0]])
    alone = build_prior([touched], mesh=mesh)
    both = build_prior([touched, free], mesh=mesh)
    assert both.contact_presence[3] == 0.5 and alone.contact_presence[3] == 1.0 and both.contact_presence[4] == 0.0
    q = np.array([[0.001, 0.0, 0.0], [0.0, 0.0, 0.05]])
    volume = (0.04 + 2 * CONTACT_FREE_MARGIN) ** 3
    expected = np.logaddexp(np.log(0.5) + alone.contact_log_density(3, q), np.log(0.5) - np.log(volume))
    assert both.contact_log_density(3, q) == pytest.approx(expected)
    assert both.contact_log_density(3, q)[1] > np.log(0.5 / volume) - 1e-9 > alone.contact_log_density(3, q)[1]
    both.save(tmp_path / "p.npz")
    assert np.array_equal(HandPrior.load(tmp_path / "p.npz").contact_presence, both.contact_presence)


def test_cli_build_refuses_bad_arguments(tmp_path, capsys):
    """Each refused before any work, one line on stderr, status 2, no prior written."""
    from core.cli import main

    out = tmp_path / "p.npz"
    cases = [
        (["--object", str(CUP_MCAP), "--object", str(CUP_MCAP)],
         "2 object recordings for 1 hand recordings; give one --object per recording, in the same order"),
        (["--sigma-factor", "-1"], "--sigma-factor -1.0: expected a positive number"),
        (["--contact-threshold", "0"], "--contact-threshold 0.0: expected a positive number of mm"),
    ]
    for extra, message in cases:
        assert main(["prior", "build", str(CUP_MCAP), "-o", str(out)] + extra) == 2
        assert message in capsys.readouterr().err
    assert main(["prior", "build", str(CUP_MCAP), "-o", str(tmp_path / "p.txt")]) == 2
    assert "choose a .npz file name for the prior" in capsys.readouterr().err
    assert main(["prior", "build", str(tmp_path / "none.mcap"), "-o", str(out)]) == 2
    assert "none.mcap: recording not found" in capsys.readouterr().err
    assert not out.exists()


def test_a_left_and_a_right_hand_do_not_pool():
    from core.scenarios import make_scenario

    right = sequence_from_scenario(make_scenario("cup", frames=40), name="right")
    left = TrainingSequence("left", right.anatomy.mirrored(), right.segments, right.frames, right.contacts)
    with pytest.raises(InvalidInputError, match="'left' is a left hand, 'right' a right one; mirror one first"):
        build_prior([right, left])
