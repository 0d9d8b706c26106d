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



@pytest.mark.parametrize("hand", range(9))
def test_the_fists_thumb_lies_on_the_fingers_not_in_them(hand):
    """In both fists (joined and spread) the thumb's phalanges keep their axes at least 0.8 of the
    two radii summed from every finger phalanx's (the first script's thumb ran through the middle
    finger: 0.14), and lie on the index or middle finger's middle phalanx: touching it in the
    joined fist (at most 1.0), within a few millimetres in the spread one (at most 1.35)."""
    from core.handmetrics import segment_distances, segment_endpoints
    from core.kinematics import HandPose
    from core.scenarios import FIST, FIST_SPREAD

    anatomy = default_anatomy() if hand == 0 else persons(8)[hand - 1]
    radius = 0.5 * anatomy.thickness
    for angles in (FIST, FIST_SPREAD):
        ends = segment_endpoints(forward_kinematics(anatomy, HandPose(np.eye(4)[None], angles[None]))[0],
                                 anatomy.segment_lengths)
        share = {(t, f): segment_distances(*ends[t], *ends[f]) / (radius[t] + radius[f])
                 for t in (2, 3) for f in range(4, 16)}
        assert min(share.values()) >= 0.8, min(share, key=share.get)
        on = min(share[(t, f)] for t in (2, 3) for f in (5, 8))
        assert on <= (1.0 if angles is FIST else 1.35), on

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


# -- object scenarios -------------------------------------------------------------------
def object_frame_skin(scenario, frame):
    """Skinned hand vertices of ``frame`` in the object's frame."""
    from core.grasping_tools import cached_hand_mesh
    from core.handmesh import skin_vertices

    mesh = cached_hand_mesh(scenario.anatomy)
    verts = skin_vertices(mesh, scenario.anatomy, forward_kinematics(scenario.anatomy, scenario.hand[frame]))
    return mesh, transform_points(invert_transform(scenario.object_pose[frame]), verts)


def mesh_signed_distance(model, points, articulation=None):
    """Signed distance to the posed parts' triangle meshes (open3d), min over parts."""
    import open3d as o3d

    best = np.full(len(points), np.inf)
    for part in model.parts:
        t = model.part_transform(part, articulation)
        v = part.vertices @ t[:3, :3].T + t[:3, 3]
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(part.faces.astype(np.uint32)))
        d = scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
        best = np.minimum(best, d)
    return best


def relative_hold(scenario, frames):
    rel = invert_transform(scenario.object_pose[frames]) @ scenario.hand.palm[frames]
    return np.abs(rel - rel[0]).max()


@pytest.fixture(scope="module")
def cup():
    return make_scenario("cup")


def test_cup_grasp_contact_and_penetration(cup):
    from core.grasping_tools import segment_index

    assert len(cup.hand) == DEFAULT_FRAMES["cup"] and cup.object.name == "cup_big"
    check_motion(cup)
    start, end = cup.events["grasp"]
    contacts = [c.segment for c in cup.events["grasp_result"].info["contacts"]]
    assert {"index_dp", "middle_dp", "thumb_dp"} <= set(contacts)
    for f in (start, (start + end) // 2, end):
        mesh, verts = object_frame_skin(cup, f)
        d = mesh_signed_distance(cup.object, verts)
        assert -d.min() <= 0.002, f"frame {f}: the hand enters the cup by {-d.min() * 1000:.1f} mm"
        for seg in contacts:
            own = mesh.weights[:, segment_index(seg)] >= 0.5
            assert np.abs(d[own]).min() <= 0.002, f"frame {f}: {seg} is not on the cup"
    # index and middle pass through the handle: where each finger's bones cross the
    # handle's plane (y = 0) lies inside the opening; the ring finger's does not
    kp = transform_points(invert_transform(cup.object_pose[start]), pose_keypoints(cup.anatomy, cup.hand[start]))
    assert [finger_through_handle(cup.object, kp, chain) for chain in ((5, 6, 7, 8), (9, 10, 11, 12),
                                                                       (13, 14, 15, 16))] == [True, True, False]


def finger_through_handle(cup, kp, chain):
    info = cup.info
    for a, b in zip(chain[:-1], chain[1:]):
        ya, yb = kp[a, 1], kp[b, 1]
        if ya * yb < 0:
            p = kp[a] + (kp[b] - kp[a]) * ya / (ya - yb)
            inside_x = info["radius"] < p[0] < info["radius"] + info["handle_opening_width"]
            inside_z = abs(p[2] - info["handle_centre_z"]) < 0.5 * info["handle_opening_height"]
            return bool(inside_x and inside_z)
    return False


@pytest.mark.parametrize("name, fingers", [("cup_medium", 2), ("cup_tiny", 1)])
def test_other_cups(name, fingers):
    s = make_scenario("cup", cup=name, frames=90)
    assert s.object.name == name and len(s.hand) == 90
    start, end = s.events["grasp"]
    kp = transform_points(invert_transform(s.object_pose[start]), pose_keypoints(s.anatomy, s.hand[start]))
    through = [finger_through_handle(s.object, kp, c) for c in ((5, 6, 7, 8), (9, 10, 11, 12))]
    assert sum(through) == fingers and through[0]
    grasp = s.events["grasp_result"]
    assert grasp.penetration <= 0.002 and max(grasp.contact_distance.values()) <= 0.002
    assert grasp.limit_penalty < 1.0


def _warped_medium_and_big(anatomy):
    """(16, 4, 4) segment poses of ``anatomy``'s medium-cup grasp warped onto the big cup
    (the committed correspondences, core.warp) and (16, 4, 4) its big-cup grasp."""
    from pathlib import Path

    from core.objects import make_object
    from core.scenarios import cup_grasp
    from core.warp import fit_from_files

    root = Path(__file__).resolve().parents[2] / "sample_scenes"
    warp = fit_from_files(root / "meshes" / "cup_medium.ply", root / "meshes" / "cup_big.ply",
                          root / "correspondences" / "cup_medium_to_cup_big.json")
    medium = forward_kinematics(anatomy, cup_grasp(make_object("cup_medium"), anatomy).pose)
    big = forward_kinematics(anatomy, cup_grasp(make_object("cup_big"), anatomy).pose)
    return warp.warp_poses(medium, anatomy.segment_lengths), big


def test_two_finger_cup_grasps_agree_in_the_handles_frame():
    """One grasp type on the big and the medium handle (the thesis's people held cups 1 and 3
    alike): the medium grasp, warped onto the big cup, is where the big grasp is. Bounds: the
    palm's origin (the wrist) within 10 mm, as the warp's extrapolation moves it by 5-6 mm
    there, 120 mm from the handle; the contact segments' origins within 10 mm, as the two
    fingers, carried from a 45 mm opening into a 37 mm one, converge by turning about their
    MCP joints and, kept out of each other, curl more, which moves their distal phalanges
    farther than the 4 mm each finger moves in the opening (2.8-9.2 mm measured; 3-6 mm
    when the fingers could lie in each other). The grasps authored cup by cup were 29 mm
    (palm) and 13-17 mm (index_dp, middle_dp, thumb_dp) apart."""
    from core.handmodel import SEGMENT_NAMES

    warped, big = _warped_medium_and_big(default_anatomy())
    gap = {name: 1e3 * np.linalg.norm(warped[i, :3, 3] - big[i, :3, 3]) for i, name in enumerate(SEGMENT_NAMES)}
    assert gap["palm"] <= 10.0, gap
    for name in ("index_dp", "middle_dp", "thumb_dp"):
        assert gap[name] <= 10.0, (name, gap)


def test_a_strained_hand_gives_its_palm_to_stay_in_its_soft_ranges():
    """Person 2's carried medium grasp: with the palm held a DIP flexes 20 degrees past the
    soft range (measured), so the palm is given, regularised toward its carried place (2 mm,
    2 degrees): it moves a few mm and degrees, the strain falls, every joint ends within 1.5
    soft-limit sigmas (10 degrees) of its range (14.2 measured, the index DIP: the two fingers
    kept apart in the 37 mm opening curl more; 6.6 when they could lie in each other), the
    contacts hold, and the grasp still agrees with the big one in the handles' frame."""
    from scipy.spatial.transform import Rotation

    from core.kinematics import limit_excess
    from core.objects import make_object
    from core.scenarios import CUP_CARRY_STRAIN_DEG, cup_grasp, cup_handle_anchor, _translated

    person = persons(7)[2]
    big, medium = make_object("cup_big"), make_object("cup_medium")
    grasp = cup_grasp(medium, person)
    assert grasp.info["held_strain_deg"] > CUP_CARRY_STRAIN_DEG
    given = np.degrees(np.abs(limit_excess(grasp.pose.angles, person.side))).max()
    assert given < grasp.info["held_strain_deg"] - 3.0 and given <= 1.5 * CUP_CARRY_STRAIN_DEG
    carried = _translated(cup_grasp(big, person).pose.palm, cup_handle_anchor(medium) - cup_handle_anchor(big))
    moved = invert_transform(carried) @ grasp.pose.palm
    assert 1e-4 < np.linalg.norm(moved[:3, 3]) <= 0.006
    assert np.degrees(Rotation.from_matrix(moved[:3, :3]).magnitude()) <= 6.0
    assert max(grasp.contact_distance.values()) <= 0.0005 and grasp.penetration <= 0.0021
    warped, reference = _warped_medium_and_big(person)
    assert np.linalg.norm(warped[0, :3, 3] - reference[0, :3, 3]) <= 0.010


def test_palm_regulariser_scales():
    """author_pose's palm_sigma: a tight regulariser keeps the palm at its start while the
    loose default lets it travel to the contact; bad scales are refused."""
    from core.grasping_tools import Contact, author_pose
    from core.objects import make_object
    from core.scenarios import cup_grasp

    anatomy = default_anatomy()
    cup = make_object("cup_big")
    start = cup_grasp(cup, anatomy).pose
    def pad(pose):
        """(3,) the palm's contact point of the capsule model (its centre, on the palmar side)."""
        frame = forward_kinematics(anatomy, pose)[0]
        return frame[:3, :3] @ [0.0, 0.5 * anatomy.segment_lengths[0], 0.5 * anatomy.thickness[0]] + frame[:3, 3]

    # the palm's contact asked 10 mm away from where the start puts it, fingers fixed
    target = pad(start) + np.array([0.0, 0.0, 0.01])
    contacts = [Contact("palm", target, on_surface=False, tolerance=0.001)]
    kwargs = dict(free_joints=np.zeros((15, 3), bool), rounds=0, model="capsule", avoid=False, max_nfev=20)
    loose = author_pose(anatomy, cup, contacts, start.palm, start.angles, **kwargs)
    tight = author_pose(anatomy, cup, contacts, start.palm, start.angles, palm_sigma=(1e-4, 0.1), **kwargs)
    travel = lambda r: np.linalg.norm(pad(r.pose) - pad(start))
    assert travel(loose) > 0.009 and travel(tight) < 0.001, (travel(loose), travel(tight))
    with pytest.raises(InvalidInputError, match="palm_sigma"):
        author_pose(anatomy, cup, contacts, start.palm, start.angles, palm_sigma=(0.0, 2.0), **kwargs)


@pytest.mark.parametrize("name, options", [("cup", {}), ("cup", {"cup": "cup_medium"}), ("camera", {}),
                                           ("pestle", {})])
def test_scripted_grips_keep_the_fingers_apart(name, options):
    """No scripted motion puts a phalanx into another digit's: every pair of neighbouring
    fingers' phalanges and the thumb's against every finger's keep their axes at least 0.65 of
    their radii summed apart on every frame, for the default hand and another person. Before
    the authoring kept them apart, the medium cup's index and middle came 0.03 apart (their
    straight approach crossing at the tips); the camera's and pestle's thumbs lay 0.18-0.24
    inside the index. The phone is left out: its stored grip keeps its index and middle 0.36
    apart and its thumb may pass the middle fingertip between two keys (core.scenarios' known
    limits)."""
    from core.handmetrics import clearance_shares

    for anatomy in (default_anatomy(), persons(4)[3]):
        scenario = make_scenario(name, anatomy=anatomy, **options)
        shares = clearance_shares(anatomy, forward_kinematics(anatomy, scenario.hand))
        frame, pair = np.unravel_index(shares.argmin(), shares.shape)
        assert shares.min() >= 0.65, (name, options, frame, pair, shares.min())


def test_the_authoring_keeps_fingers_out_of_each_other():
    """author_pose's clearance term: the middle finger turned 10 degrees into the index (their
    axes 0.22 of their radii summed apart) comes out to about 0.8 with the term
    (the palm and every other joint held) and stays in without it (its soft range alone takes it
    to about 0.52, still inside); the straight approach pose
    of a converging grip turns its fingers apart (scenarios._straightened)."""
    from core.grasping_tools import FINGER_CLEARANCE_SHARE, author_pose
    from core.handmetrics import clearance_shares
    from core.objects import make_object
    from core.scenarios import _FINGER_JOINTS, _straightened, cup_grasp

    anatomy = default_anatomy()
    cup = make_object("cup_big")
    grip = cup_grasp(cup, anatomy).pose
    angles = grip.angles.copy()
    mcp = _FINGER_JOINTS["middle"][0]
    angles[mcp, 1] -= np.radians(10.0)
    into = lambda a: clearance_shares(anatomy, forward_kinematics(anatomy, type(grip)(grip.palm, a))).min()
    assert into(angles) < 0.5
    free = np.zeros((15, 3), bool)
    free[mcp, 1] = True
    kwargs = dict(free_joints=free, move_palm=False, rounds=0, model="capsule", avoid=False, max_nfev=20)
    kept = author_pose(anatomy, cup, [], grip.palm, angles, prior_angles=angles, **kwargs)
    left = author_pose(anatomy, cup, [], grip.palm, angles, prior_angles=angles, keep_fingers_apart=False, **kwargs)
    assert abs(kept.info["finger_clearance"] - FINGER_CLEARANCE_SHARE) < 0.05, kept.info["finger_clearance"]
    assert left.info["finger_clearance"] < 0.6
    straight = _straightened(angles, anatomy)
    assert into(straight) >= FINGER_CLEARANCE_SHARE - 0.05


def test_refining_a_stored_grip_keeps_it_and_the_store():
    """``python -m core.scenarios --author --refine``: a stored grip refined from itself keeps
    its palm (REFINE_PALM_SIGMA, 1 mm and 1 degree) and its contacts and stays apart; its
    joints may go on a little toward the optimum the refinement stopped short of (the tiny
    cup's index DIP 9.5 degrees, measured); the refined result is returned, and the stored
    grips and the cache are as before afterwards."""
    from core.scenarios import AUTHORED, _GRASP_CACHE, author_defaults, main

    before = {k: dict(v) for k, v in AUTHORED.items()}
    stored = make_scenario("cup", cup="cup_tiny", frames=10).events["grasp_result"]
    refined = author_defaults(["cup_tiny"], refine=True)["cup_tiny"]
    assert AUTHORED == before and not any(k[0] == ("cup", "cup_tiny") for k in _GRASP_CACHE)
    moved = invert_transform(stored.pose.palm) @ refined.pose.palm
    assert np.linalg.norm(moved[:3, 3]) < 0.001
    assert np.degrees(np.abs(refined.pose.angles - stored.pose.angles)).max() < 12.0
    assert refined.info["finger_clearance"] >= 0.75 and max(refined.contact_distance.values()) < 0.0005
    assert main(["--author", "cup_tiny", "--refine"]) == 0


def test_cup_handle_map_carries_the_handle_features():
    """The handle map takes the big handle's features onto the medium handle's ones; the
    anchor is the object's handle_opening feature; unknown grips are refused by name."""
    from core.objects import make_object
    from core.scenarios import author_defaults, cup_handle_anchor, cup_handle_map

    big, medium = make_object("cup_big"), make_object("cup_medium")
    for feature in ("handle_top", "handle_bottom", "handle_outer"):
        assert np.allclose(cup_handle_map(big.features[feature], big, medium), medium.features[feature], atol=1e-9)
    assert np.allclose(cup_handle_anchor(medium), medium.features["handle_opening"])
    with pytest.raises(InvalidInputError, match="no grip named"):
        author_defaults(["cup_huge"])


def test_one_finger_grasp_of_the_medium_handle():
    """Thesis figure 5.17: a hand holding the medium handle with one finger only."""
    s = make_scenario("cup", cup="cup_medium", frames=90, handle_fingers=1)
    start, _ = s.events["grasp"]
    kp = transform_points(invert_transform(s.object_pose[start]), pose_keypoints(s.anatomy, s.hand[start]))
    through = [finger_through_handle(s.object, kp, c) for c in ((5, 6, 7, 8), (9, 10, 11, 12))]
    assert through == [True, False]
    grasp = s.events["grasp_result"]
    assert grasp.penetration <= 0.002 and max(grasp.contact_distance.values()) <= 0.002
    with pytest.raises(InvalidInputError, match="handle_fingers"):
        make_scenario("cup", handle_fingers=3)


def test_cup_grip_variation_differs_per_seed_and_keeps_the_hold():
    from core.grasping_tools import evaluate_pose
    from core.kinematics import HandPose

    plain = make_scenario("cup", frames=60)
    assert "grip_variation" not in plain.events
    assert np.array_equal(plain.hand.palm, make_scenario("cup", frames=60, seed=3).hand.palm)
    held = []
    for seed in (1, 2):
        s = make_scenario("cup", frames=60, seed=seed, grip_variation=True)
        start, end = s.events["grasp"]
        palm = invert_transform(s.object_pose[start]) @ s.hand.palm[start]
        held.append(palm)
        g = s.events["grasp_result"]
        assert np.allclose(palm, s.events["grip_variation"] @ g.pose.palm)
        r = evaluate_pose(s.anatomy, s.object, HandPose(palm, g.pose.angles), g.info["contacts"])
        assert r.penetration <= 0.002 and max(r.contact_distance.values()) <= 0.001
    shift = np.linalg.norm(held[0][:3, 3] - held[1][:3, 3])
    assert 1e-4 < shift < 0.02


def test_cup_for_another_person():
    person = persons(3, seed=1)[1]
    s = make_scenario("cup", anatomy=person)
    check_motion(s)
    grasp = s.events["grasp_result"]
    assert grasp.penetration <= 0.003
    assert max(grasp.contact_distance.values()) <= 0.003


def test_cup_moves_with_the_hand(cup):
    start, end = cup.events["grasp"]
    lo, hi = cup.events["lifted"]
    assert relative_hold(cup, np.arange(start, end + 1)) < 1e-9
    centre = cup.object_pose[:, :3, 3]
    lift = np.linalg.norm(centre[(cup.events["top"][0])] - centre[0])
    assert 0.06 < lift < 0.1
    # the cup rests on the table before the grasp and after the release
    assert np.allclose(cup.object_pose[:lo], cup.object_pose[0])
    assert np.allclose(cup.object_pose[hi:], cup.object_pose[0])
    # the hand comes from away and leaves again
    palm = cup.hand.palm[:, :3, 3]
    assert np.linalg.norm(palm[0] - palm[start]) > 0.08
    assert np.linalg.norm(palm[-1] - palm[end]) > 0.05
    # about half a metre from the camera
    assert 0.4 < np.linalg.norm(centre[0]) < 0.7


@pytest.fixture(scope="module")
def phone():
    return make_scenario("phone", digits="5214")


def test_phone_opens_dials_and_closes(phone):
    from core.objects import PHONE_OPEN

    # the thumb leaves its soft ranges while it pushes the lid open (TM extension about
    # 28 degrees beyond; a known limit of the phone grip, see core.scenarios)
    check_motion(phone, max_penalty=5.0)
    lid = phone.articulation["lid"]
    assert lid.shape == (len(phone.hand),)
    assert lid[0] == 0.0 and lid[-1] == 0.0
    assert np.isclose(lid.max(), PHONE_OPEN)
    a, b = phone.events["push"]
    assert np.all(np.diff(lid[a:b + 1]) >= 0) and lid[b] > 0.15
    kp = pose_keypoints(phone.anatomy, phone.hand)
    local = transform_points(invert_transform(phone.object_pose), kp)
    dial = phone.events["dial"]
    assert [name for _, name in dial] == ["key_5", "key_2", "key_1", "key_4"]
    for f, name in dial:
        assert np.isclose(lid[f], PHONE_OPEN), "dialling happens with the phone open"
        gap = np.linalg.norm(local[f, 4] - phone.object.features[name])
        assert gap < 0.003, f"thumb tip {gap * 1000:.1f} mm from {name}"
        # and away from the other keys
        others = [np.linalg.norm(local[f, 4] - phone.object.features[k]) for _, k in dial if k != name]
        assert min(others) > 0.006
    # and for every key of the keypad
    other = make_scenario("phone", digits="0123456789", frames=200)
    kp = transform_points(invert_transform(other.object_pose), pose_keypoints(other.anatomy, other.hand))
    for f, name in other.events["dial"]:
        assert np.linalg.norm(kp[f, 4] - other.object.features[name]) < 0.004, name
    # between presses the thumb lifts off the keys
    f0, f1 = dial[0][0], dial[1][0]
    assert local[(f0 + f1) // 2, 4, 2] > phone.object.features["key_5"][2] + 0.004
    # the phone is held: it moves rigidly with the hand
    assert relative_hold(phone, np.arange(len(phone.hand))) < 1e-9
    # the thumb pushes the lid up at its side during the push
    for f in (a, b):
        push = phone.object.feature("lid_push", {"lid": lid[f]})
        assert np.linalg.norm(local[f, 4] - push) < 0.004


def test_phone_grip_holds(phone):
    grip = phone.events["grip_result"]
    assert grip.penetration <= 0.002
    for seg in ("index_dp", "middle_dp", "ring_dp"):
        assert grip.contact_distance[seg] <= 0.002
    with pytest.raises(InvalidInputError, match="digits"):
        make_scenario("phone", digits="12a")


@pytest.fixture(scope="module")
def camera():
    return make_scenario("camera")


def test_camera_lens_follows_the_press_with_a_delay(camera):
    from core.grasping_tools import segment_index
    from core.scenarios import CAMERA_DELAY_FRAMES

    check_motion(camera)
    lens = camera.articulation["lens"]
    travel = camera.object.articulations["lens"].limits[1]
    presses = camera.events["press"]
    assert len(presses) == 2
    assert np.all(lens >= 0) and np.all(lens <= travel + 1e-12)
    p1, p2 = presses
    d = CAMERA_DELAY_FRAMES
    # the lens rests until `delay` frames after each press, then moves
    assert np.all(lens[:p1 + d + 1] == 0.0)
    assert lens[p1 + d + 2] > 0.0
    assert np.isclose(lens[p2], travel) and np.isclose(lens[p2 + d], travel)
    assert lens[p2 + d + 2] < travel
    assert lens[-1] == 0.0
    # the index finger presses the button at the press frames and is raised before
    mesh, verts = object_frame_skin(camera, p1)
    d_button = camera.object.signed_distance(verts, parts=["button"])
    own = mesh.weights[:, segment_index("index_dp")] >= 0.5
    assert np.abs(d_button[own]).min() <= 0.002
    kp = transform_points(invert_transform(camera.object_pose), pose_keypoints(camera.anatomy, camera.hand))
    button = camera.object.features["button"]
    assert kp[0, 8, 2] > button[2] + 0.006
    assert kp[p1, 8, 2] < kp[0, 8, 2] - 0.004
    # the hand transition precedes the object transition (thesis figure 6.6)
    flex = camera.hand.angles[:, 4, 0]
    assert np.argmax(flex[:p1 + d] > flex[0] + np.radians(2)) < p1
    assert relative_hold(camera, np.arange(len(camera.hand))) < 1e-9


def test_pestle_crushes_in_the_mortar():
    s = make_scenario("pestle")
    check_motion(s)
    assert s.object.name == "pestle" and s.extra_objects[0][0].name == "mortar"
    mortar, mortar_pose = s.extra_objects[0]
    assert relative_hold(s, np.arange(len(s.hand))) < 1e-9
    floor = mortar.features["bowl_bottom"][2]
    tip_in_mortar = (invert_transform(mortar_pose) @ s.object_pose)[:, :3, 3]   # the pestle's origin
    for f in s.events["strike"]:
        assert abs(tip_in_mortar[f, 2] - floor) < 0.002
    assert tip_in_mortar[:, 2].max() > floor + 0.03
    assert np.all(np.linalg.norm(tip_in_mortar[:, :2], axis=1) < 0.02)
    grip = s.events["grip_result"]
    assert grip.penetration <= 0.0025
    assert sum(v <= 0.002 for v in grip.contact_distance.values()) >= 4


def _hidden_behind(box_vertices, box_pose, points):
    """(N,) bool: the camera ray to each point (camera frame) passes through the box (slab test
    in the box's own frame, where it is axis-aligned) before reaching the point."""
    from core.transforms import invert_transform, transform_points

    inv = invert_transform(box_pose)
    o = transform_points(inv, np.zeros((1, 3)))[0]
    p = transform_points(inv, points)
    lo, hi = box_vertices.min(axis=0), box_vertices.max(axis=0)
    d = p - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
    near = np.nanmax(np.minimum(t0, t1), axis=1)
    far = np.nanmin(np.maximum(t0, t1), axis=1)
    return (near <= far) & (far > 0) & (near < 1)


def test_cup_occlusion_levels_hide_the_fingers_in_the_handle():
    from core.handmodel import SEGMENT_KEYPOINTS, SEGMENT_NAMES
    from core.kinematics import pose_keypoints
    from core.scenarios import CUP_OCCLUDED_SEGMENTS

    plain = make_scenario("cup", frames=60)
    assert plain.occluders == []
    for level in (1, 3):
        s = make_scenario("cup", frames=60, occlusion_level=level)
        assert np.allclose(s.hand.angles, plain.hand.angles) and len(s.occluders) == 1
        vertices, _, poses = s.occluders[0]
        a, b = s.events["grasp"]
        kp = pose_keypoints(s.anatomy, s.hand)
        t = np.linspace(0.1, 0.9, 5)[:, None]
        for name in SEGMENT_NAMES[1:]:
            i, j = SEGMENT_KEYPOINTS[SEGMENT_NAMES.index(name)]
            hidden = np.mean([_hidden_behind(vertices, poses[f], kp[f, i] + t * (kp[f, j] - kp[f, i])).mean()
                              for f in range(a, b + 1)])
            if name in CUP_OCCLUDED_SEGMENTS[level]:
                assert hidden > 0.9, (level, name, hidden)       # held the whole grasp, also while lifted
            elif name in ("palm", "thumb_pp", "thumb_dp", "ring_dp", "little_dp"):
                assert hidden < 0.3, (level, name, hidden)       # the rest of the hand stays in view
        # a thin box well in front of the hand
        assert np.ptp(vertices[:, 2]) == pytest.approx(0.005)
        assert np.all(poses[:, 2, 3] < kp[:, :, 2].min(axis=1) - 0.1)
    with pytest.raises(InvalidInputError, match="cup scenario has occlusion levels 0-3"):
        make_scenario("cup", frames=60, occlusion_level=4)
    with pytest.raises(InvalidInputError, match="'phone' has no occlusion levels"):
        make_scenario("phone", occlusion_level=1)
