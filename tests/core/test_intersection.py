"""Intersection avoidance over a shot (core.intersection) and per-frame shot metrics (core.shotmetrics).

Truth: analytic boxes (the depth a flat hand is sunk by, the distance of a point from a pad),
the articulated objects' own shapes (core.objects), not the code under test.
"""

import numpy as np
import pytest
import trimesh

from core.anatomy import default_anatomy
from core.errors import InvalidInputError
from core.graspmetrics import ObjectSurface, max_penetration
from core.handmesh import hand_mesh, skin_vertices
from core.handmodel import SEGMENT_NAMES
from core.intersection import AvoidanceSettings, Part, avoid_penetration, object_parts, sphere_penetration
from core.kinematics import HandPose, forward_kinematics
from core.objects import make_object
from core.shotmetrics import articulated_surfaces, contact_distance, shot_metrics, write_shot_metrics
from core.synthesis import ContactWish, pad_anchor

INDEX_DP = SEGMENT_NAMES.index("index_dp")


@pytest.fixture(scope="module")
def anatomy():
    return default_anatomy()


@pytest.fixture(scope="module")
def rest_vertices(anatomy):
    return skin_vertices(hand_mesh(anatomy), anatomy, forward_kinematics(anatomy, HandPose.rest()))


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b = trimesh.creation.box(extents=hi - lo)
    return ObjectSurface(b.vertices + 0.5 * (lo + hi), b.faces, "box")


def sunk_shot(anatomy, rest_vertices, depths):
    """The flat rest hand under a slab touching its palmar side (+Z), pressed in by depths[f] metres
    on frame f (the palmar side is the one that grasps)."""
    z0 = rest_vertices[:, 2].max()
    surface = box((-0.3, -0.3, z0), (0.3, 0.4, z0 + 0.1))
    frames = len(depths)
    palm = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
    palm[:, 2, 3] = np.asarray(depths)
    return surface, palm, np.zeros((frames, 15, 3))


def test_a_sunk_hand_is_lifted_out_by_about_the_depth(anatomy, rest_vertices):
    surface, palm, angles = sunk_shot(anatomy, rest_vertices, [0.004] * 5)
    before = max_penetration(anatomy, forward_kinematics(anatomy, HandPose(palm[0], angles[0])), surface)
    assert before == pytest.approx(0.004, abs=1e-4)
    new_palm, new_angles, info = avoid_penetration(anatomy, palm, angles, [Part(surface)])
    assert info["frames"] == 5 and info["before_mm"] > 3.0
    for f in range(5):
        depth = max_penetration(anatomy, forward_kinematics(anatomy, HandPose(new_palm[f], new_angles[f])), surface)
        assert depth < 0.001
    lift = palm[:, 2, 3] - new_palm[:, 2, 3]
    assert np.all((lift > 0.001) & (lift < 0.008))
    # the least change, once converged: a pure lift of the palm by about the depth the spheres
    # enter (3.3 mm; the fixed-step Gauss-Newton before needed 80 iterations, its 30 left the
    # fingers bent by up to 18 degrees; Levenberg-Marquardt stalls there within 15)
    palm2, angles2, _ = avoid_penetration(anatomy, palm, angles, [Part(surface)], settings=AvoidanceSettings(iterations=15))
    assert np.allclose(palm[:, 2, 3] - palm2[:, 2, 3], 0.0033, atol=0.0004)
    assert np.degrees(np.abs(angles2 - angles).max()) < 1.0
    # the same inputs, the same result to the bit
    palm3, angles3, _ = avoid_penetration(anatomy, palm, angles, [Part(surface)], settings=AvoidanceSettings(iterations=15))
    assert np.array_equal(palm2, palm3) and np.array_equal(angles2, angles3)


def test_untouched_frames_stay_and_the_correction_is_eased(anatomy, rest_vertices):
    # 3 mm clear of the slab, pressed 2 mm into it around frame 30 (a smooth bump)
    t = np.arange(60)
    bump = np.where(np.abs(t - 30) < 10, 0.5 + 0.5 * np.cos(np.pi * (t - 30) / 10), 0.0)
    surface, palm, angles = sunk_shot(anatomy, rest_vertices, -0.003 + 0.005 * bump)
    settings = AvoidanceSettings()
    new_palm, new_angles, info = avoid_penetration(anatomy, palm, angles, [Part(surface)], settings=settings)
    bad = np.flatnonzero(sphere_penetration(anatomy, palm, angles, [Part(surface)]) > settings.tolerance)
    assert info["frames"] == len(bad) > 5
    far = np.flatnonzero(np.min(np.abs(t[:, None] - bad[None]), axis=1) > settings.ramp)
    assert len(far) > 20
    assert np.array_equal(new_palm[far], palm[far]) and np.array_equal(new_angles[far], angles[far])
    pen = sphere_penetration(anatomy, new_palm, new_angles, [Part(surface)])
    assert pen.max() < settings.tolerance + 0.0005
    steps = np.degrees(np.abs(np.diff(new_angles, axis=0))).max()
    assert steps < 5.0
    assert np.abs(np.diff(new_palm[:, :3, 3], axis=0)).max() < 0.001    # no jump of the palm either


def test_the_ease_between_two_runs_is_continuous():
    """Two corrected runs 8 frames apart with opposite corrections: the frames between go from one
    to the other without a jump (taking the larger correction by magnitude flipped its sign in one
    frame), those beside a run take nearly its correction, those beyond the ramp none."""
    from core.intersection import _ease

    frames, ramp = 50, 12
    fixed = np.zeros(frames, bool)
    fixed[10:13] = fixed[21:24] = True
    corrections = np.zeros((frames, 2))
    corrections[10:13] = (1.0, 0.5)
    corrections[21:24] = (-1.0, 0.5)
    out = _ease(corrections, fixed, ramp)
    assert np.array_equal(out[fixed], corrections[fixed])
    steps = np.abs(np.diff(out, axis=0))
    assert steps.max() < 0.3, steps.max(axis=1).round(3)     # the larger one by magnitude: 1.6
    assert np.all(np.diff(out[12:22, 0]) < 0)                 # from +1 down to -1, monotone
    assert np.all(out[13:21, 1] > 0.35)                       # the same correction on both sides: eased, kept
    assert np.allclose(out[9], corrections[10], atol=0.02) and np.allclose(out[24], corrections[23], atol=0.02)
    assert np.all(out[23 + ramp + 1:] == 0) and np.all(out[23 + ramp] != 0)


def test_an_active_contact_wish_is_kept(anatomy, rest_vertices):
    """Index pad wished on a block the finger is pressed into: out of it, the pad on the point."""
    seg = forward_kinematics(anatomy, HandPose.rest())
    pad = seg[INDEX_DP, :3, :3] @ pad_anchor(anatomy, INDEX_DP) + seg[INDEX_DP, :3, 3]
    # a block on the index finger's palmar side, its face 2 mm inside the pad (the finger sunk 2 mm)
    surface = box(pad + (-0.01, -0.01, -0.002), pad + (0.01, 0.01, 0.05))
    frames = 4
    palm = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
    angles = np.zeros((frames, 15, 3))
    target = pad + (0.0, 0.0, -0.002)
    wish = (INDEX_DP, np.ones(frames, bool), np.broadcast_to(target, (frames, 3)))
    new_palm, new_angles, info = avoid_penetration(anatomy, palm, angles, [Part(surface)], [wish])
    assert info["before_mm"] > 1.5
    seg = forward_kinematics(anatomy, HandPose(new_palm[0], new_angles[0]))
    moved = seg[INDEX_DP, :3, :3] @ pad_anchor(anatomy, INDEX_DP) + seg[INDEX_DP, :3, 3]
    assert np.linalg.norm(moved - target) < 0.0007
    assert info["after_mm"] < 0.7


def test_a_wish_off_its_point_is_pulled_on_where_nothing_penetrates(anatomy):
    """A frame whose active wish's pad is 3 mm off its point, the hand clear of the object: solved
    (``wish_tolerance`` 1 mm), its pad brought within a few tenths of a millimetre; not solved
    with the tolerance off."""
    seg = forward_kinematics(anatomy, HandPose.rest())
    pad = seg[INDEX_DP, :3, :3] @ pad_anchor(anatomy, INDEX_DP) + seg[INDEX_DP, :3, 3]
    surface = box(pad + (-0.01, -0.01, 0.02), pad + (0.01, 0.01, 0.05))      # 2 cm above the pad
    frames = 3
    palm = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
    angles = np.zeros((frames, 15, 3))
    target = pad + (0.0, 0.003, 0.0)
    wish = (INDEX_DP, np.array([False, True, False]), np.broadcast_to(target, (frames, 3)))
    new_palm, new_angles, info = avoid_penetration(anatomy, palm, angles, [Part(surface)], [wish])
    assert info["frames"] == 1 and info["before_mm"] == 0.0
    seg = forward_kinematics(anatomy, HandPose(new_palm[1], new_angles[1]))
    moved = seg[INDEX_DP, :3, :3] @ pad_anchor(anatomy, INDEX_DP) + seg[INDEX_DP, :3, 3]
    assert np.linalg.norm(moved - target) < 0.0005
    off = AvoidanceSettings(wish_tolerance=float("inf"))
    same_palm, same_angles, info = avoid_penetration(anatomy, palm, angles, [Part(surface)], [wish], off)
    assert info["frames"] == 0 and np.array_equal(same_palm, palm) and np.array_equal(same_angles, angles)


def test_the_coarse_distance_bound_is_below_the_distance():
    """core.grasp's grid bound (nearest node less half its diagonal), which decides which points
    the avoidance queries, is at most the exact signed distance, inside, outside and beyond the grid."""
    from core.grasp import signed_distance_lower_bound

    phone = make_object("phone")
    surface = object_parts(phone, None, 1)[0].surface
    rng = np.random.default_rng(3)
    lo, hi = surface.bounds
    points = rng.uniform(lo - 0.04, hi + 0.04, size=(4000, 3))
    bound = signed_distance_lower_bound(surface, points)
    exact = surface.signed_distance(points)
    assert np.all(bound <= exact + 1e-6)
    assert (exact < 0).any() and (bound > 0.01).any()          # both sides, and a bound that culls
    # and within the grid at most a node's diagonal below it (4 mm spacing: 6.9 mm)
    inside_grid = np.all((points > lo - 0.03) & (points < hi + 0.03), axis=1)
    assert inside_grid.sum() > 1000 and (exact - bound)[inside_grid].max() <= 0.004 * np.sqrt(3.0) + 1e-6


def test_articulated_parts_follow_the_hinge():
    phone = make_object("phone")
    lid = np.linspace(0.0, 2.8, 5)
    parts = object_parts(phone, {"lid": lid}, 5)
    moving = [p for p in parts if p.poses is not None]
    assert len(parts) == 2 and len(moving) == 1
    # a lid vertex posed by the part's pose lies on the posed object's surface (core.objects.mesh)
    surfaces = articulated_surfaces(phone, {"lid": lid})
    for f in (0, 2, 4):
        v = moving[0].surface.vertices[::50]
        posed = v @ moving[0].poses[f, :3, :3].T + moving[0].poses[f, :3, 3]
        assert np.abs(surfaces(f).unsigned_distance(posed)).max() < 1e-6


def test_bad_arguments(anatomy):
    with pytest.raises(InvalidInputError, match="at least one Part"):
        avoid_penetration(anatomy, np.eye(4)[None], np.zeros((1, 15, 3)), [])
    with pytest.raises(InvalidInputError, match=r"\(F, 4, 4\)"):
        avoid_penetration(anatomy, np.eye(4), np.zeros((1, 15, 3)), [Part(None)])
    with pytest.raises(InvalidInputError, match="iterations"):
        AvoidanceSettings(iterations=0)
    with pytest.raises(InvalidInputError, match="lm_fits"):
        AvoidanceSettings(lm_fits=-1)
    with pytest.raises(InvalidInputError, match="wish_tolerance"):
        AvoidanceSettings(wish_tolerance=float("nan"))


# -- shot metrics ------------------------------------------------------------------------------
def test_contact_distance_is_the_offset_from_the_pad(anatomy):
    seg = forward_kinematics(anatomy, HandPose.rest())
    pad = seg[INDEX_DP, :3, :3] @ pad_anchor(anatomy, INDEX_DP) + seg[INDEX_DP, :3, 3]
    normal = seg[INDEX_DP, :3, 2]                               # the pad faces the segment's +Z
    for offset in (0.0, 0.003, 0.01):
        d = contact_distance(anatomy, seg, INDEX_DP, pad + offset * normal)
        # the skin mesh and the swept spheres agree to its faceting (about half a millimetre)
        assert d == pytest.approx(offset, abs=0.0007)


def test_shot_metrics_per_frame(anatomy, rest_vertices, tmp_path):
    depths = np.array([0.0, 0.0015, 0.005, 0.0])
    surface, palm, angles = sunk_shot(anatomy, rest_vertices, depths)
    angles[3, 5, 0] = np.radians(4.0)
    seg = forward_kinematics(anatomy, HandPose.rest())
    pad = seg[INDEX_DP, :3, :3] @ pad_anchor(anatomy, INDEX_DP) + seg[INDEX_DP, :3, 3]
    wish = ContactWish("index_dp", [True, True, False, False], pad + (0.0, 0.0, -0.004))
    m = shot_metrics(anatomy, palm, angles, surface, [wish])
    np.testing.assert_allclose(m.penetration_mm, depths * 1000, atol=0.02)
    # frame 1 is pressed 1.5 mm up, away from the point 4 mm below the pad: 5.5 mm
    assert m.contact_mm[0][0] == pytest.approx(4.0, abs=0.7)
    assert m.contact_mm[0][1] == pytest.approx(5.5, abs=0.7)
    assert np.isnan(m.contact_mm[0][2:]).all()
    assert m.joint_step_deg[-1] == pytest.approx(4.0)
    summary = m.summary()
    assert summary["max_penetration_frame"] == 2 and summary["frames_over_2mm"] == 1
    write_shot_metrics(tmp_path / "m.json", m, "test")
    import json

    data = json.loads((tmp_path / "m.json").read_text())
    assert data["per_frame"]["contact_mm"]["0"]["values"][2] is None


def test_shot_metrics_over_parts_match_the_posed_mesh(anatomy):
    """The phone's lid as a moving Part measures as the posed object's mesh (core.objects)."""
    phone = make_object("phone")
    lid = np.array([0.0, 1.0, 2.8])
    parts = object_parts(phone, {"lid": lid}, 3)
    surfaces = articulated_surfaces(phone, {"lid": lid})
    # the hand with its palm on the open lid's inner face region: some frames touch, some not
    kp = phone.feature("lid_push", {"lid": 0.0})
    palm = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    palm[:, :3, 3] = kp + (0.0, -0.05, 0.0)
    angles = np.zeros((3, 15, 3))
    by_parts = shot_metrics(anatomy, palm, angles, parts).penetration_mm
    by_mesh = shot_metrics(anatomy, palm, angles, surfaces).penetration_mm
    assert by_mesh.max() > 1.0                     # the placement does penetrate somewhere
    np.testing.assert_allclose(by_parts, by_mesh, atol=0.05)


def test_the_chain_solve_is_the_dense_solve():
    """The banded solve of the smoothness-coupled step equals numpy's dense solve of the same system."""
    from core.intersection import _block_tridiagonal_solve

    rng = np.random.default_rng(0)
    n, d = 7, 4
    blocks = rng.normal(size=(n, d, d))
    blocks = blocks @ blocks.transpose(0, 2, 1) + 5 * np.eye(d)
    coupling = rng.uniform(0.5, 1.0, d)
    linked = np.array([1, 1, 0, 1, 1, 1], bool)
    rhs = rng.normal(size=(n, d))
    dense = np.zeros((n * d, n * d))
    for i in range(n):
        dense[i * d:(i + 1) * d, i * d:(i + 1) * d] = blocks[i]
        if i < n - 1 and linked[i]:
            dense[i * d:(i + 1) * d, (i + 1) * d:(i + 2) * d] = -np.diag(coupling)
            dense[(i + 1) * d:(i + 2) * d, i * d:(i + 1) * d] = -np.diag(coupling)
    np.testing.assert_allclose(_block_tridiagonal_solve(blocks, coupling, linked, rhs).ravel(),
                               np.linalg.solve(dense, rhs.ravel()), atol=1e-12)


def test_analytic_jacobian_matches_finite_differences(anatomy):
    """The Gauss-Newton's derivatives of the skinned volume points (palm translation, palm rotation
    vector at a non-zero value, every avoided joint DoF) against central differences of the forward
    kinematics itself."""
    from core.intersection import _DOFS, _apply, _dof_axes, _gathered, _left_jacobian, _point_jacobian, _volume

    rng = np.random.default_rng(5)
    n = 3
    palm = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    palm[:, :3, 3] = rng.normal(size=(n, 3)) * 0.05
    angles = rng.normal(size=(n, 15, 3)) * 0.3
    seg, local, weight, rad = _volume(anatomy)
    rows, cols = np.repeat(np.arange(n), len(rad)), np.tile(np.arange(len(rad)), n)
    dim = 6 + len(_DOFS)
    x = rng.normal(size=(n, dim)) * 0.3
    p0, a0 = _apply(palm, angles, x)
    poses0 = forward_kinematics(anatomy, HandPose(p0, a0))
    axes, pivots = _dof_axes(anatomy, poses0, a0)
    jac = _point_jacobian(poses0, axes, pivots, _left_jacobian(x[:, 3:6]), seg[cols], local[cols], weight[cols], rows)
    h = 1e-6
    for k in range(dim):
        def at(delta):
            xk = x.copy()
            xk[:, k] += delta
            pk, ak = _apply(palm, angles, xk)
            return _gathered(forward_kinematics(anatomy, HandPose(pk, ak)), seg[cols], local[cols], weight[cols], rows)
        assert np.abs((at(h) - at(-h)) / (2 * h) - jac[:, k]).max() < 1e-6, f"parameter {k}"
