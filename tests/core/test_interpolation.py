"""Tests of core.interpolation (thesis 6.3.3): freeze, eq. 6.2, stretch and the blend."""

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from core.errors import InvalidInputError
from core.interpolation import (
    blend, blended_transition, freeze, sqrt_interpolation, sqrt_pose_interpolation, sqrt_weights, stretch,
)
from core.scenarios import make_scenario


def test_freeze_repeats_and_copies():
    theta = np.arange(45.0).reshape(15, 3)
    out = freeze(theta, 4)
    assert out.shape == (4, 15, 3)
    assert np.array_equal(out[3], theta)
    out[0, 0, 0] = -1.0
    assert theta[0, 0] == 0.0 and out[1, 0, 0] == 0.0


def test_sqrt_interpolation_endpoints_and_profile():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(15, 3)), rng.normal(size=(15, 3))
    out = sqrt_interpolation(a, b, 21)
    assert out.shape == (21, 15, 3)
    assert np.array_equal(out[0], a) and np.allclose(out[-1], b, atol=1e-15)
    # fraction of the way: sqrt(t) at every frame, every DoF on the line a -> b
    frac = (out - a) / (b - a)
    assert np.allclose(frac, np.sqrt(np.arange(21) / 20.0)[:, None, None])
    # speed falls monotonically toward t = 1 (fast first, slow at the end)
    speed = np.linalg.norm(np.diff(out, axis=0).reshape(20, -1), axis=1)
    assert np.all(np.diff(speed) < 0)
    assert speed[0] > 4 * speed[-1]
    assert sqrt_interpolation(a, b, 1).shape == (1, 15, 3) and np.array_equal(sqrt_interpolation(a, b, 1)[0], b)


def test_sqrt_interpolation_fingertip_speed_falls_on_a_scripted_hand():
    """Fingertip speed of the skinned hand's chain between two scripted key poses falls toward the target."""
    from core.kinematics import HandPose, pose_keypoints

    s = make_scenario("camera")
    raised, pressed = s.hand.angles[0], s.hand.angles[s.events["press"][0]]
    angles = sqrt_interpolation(raised, pressed, 16)
    tips = pose_keypoints(s.anatomy, HandPose(np.broadcast_to(np.eye(4), (16, 4, 4)), angles))[:, 8]
    speed = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert np.all(np.diff(speed) < 1e-12)
    assert speed[0] > 3 * speed[-1]


def test_sqrt_pose_interpolation():
    p0 = np.eye(4)
    p1 = np.eye(4)
    p1[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 1.2]).as_matrix()
    p1[:3, 3] = (0.1, -0.2, 0.3)
    out = sqrt_pose_interpolation(p0, p1, 11)
    w = np.sqrt(np.arange(11) / 10.0)
    assert np.allclose(out[0], p0) and np.allclose(out[-1], p1)
    assert np.allclose(out[:, :3, 3], w[:, None] * p1[:3, 3])
    angle = Rotation.from_matrix(out[:, :3, :3]).magnitude()
    assert np.allclose(angle, 1.2 * w)
    with pytest.raises(InvalidInputError, match="4x4"):
        sqrt_pose_interpolation(np.eye(3), np.eye(3), 4)


def test_stretch_linear_resampling():
    replay = np.array([[0.0], [1.0], [4.0]])            # three frames
    out = stretch(replay, 5)
    assert np.allclose(out[:, 0], [0.0, 0.5, 1.0, 2.5, 4.0])
    same = stretch(replay, 3)
    assert np.array_equal(same, replay)
    assert np.array_equal(stretch(replay[:1], 4), np.zeros((4, 1)))
    assert np.array_equal(stretch(replay, 1), replay[-1:])
    # a scripted transition stretched to double length keeps its start, end and range
    s = make_scenario("camera")
    obs = s.hand.angles[8:26]
    long = stretch(obs, 35)
    assert np.array_equal(long[0], obs[0]) and np.array_equal(long[-1], obs[-1])
    assert long.max() <= obs.max() + 1e-12 and long.min() >= obs.min() - 1e-12


def _cost(d, dt, a, b, alpha):
    return np.sum((d - dt) ** 2) + alpha * np.sum((a + d.sum(axis=0) - b) ** 2)


@pytest.mark.parametrize("alpha", [0.5, 10.0, 200.0])
def test_blend_equals_numerical_optimum(alpha):
    rng = np.random.default_rng(7)
    t, dim = 9, 5
    dt, a, b = rng.normal(size=(t, dim)), rng.normal(size=dim), rng.normal(size=dim)
    closed = blend(dt, a, b, alpha)

    def f(x):
        return _cost(x.reshape(t, dim), dt, a, b, alpha)

    def g(x):
        d = x.reshape(t, dim)
        e = a + d.sum(axis=0) - b
        return (2 * (d - dt) + 2 * alpha * e).ravel()

    num = minimize(f, dt.ravel(), jac=g, method="BFGS", options={"gtol": 1e-10}).x.reshape(t, dim)
    assert np.allclose(closed, num, atol=1e-6)
    assert _cost(closed, dt, a, b, alpha) <= _cost(num, dt, a, b, alpha) + 1e-9
    # the end misses theta1 by r / (1 + alpha T)
    r = b - a - dt.sum(axis=0)
    assert np.allclose(a + closed.sum(axis=0) - b, -r / (1 + alpha * t))


def test_blend_limits():
    rng = np.random.default_rng(3)
    dt, a, b = rng.normal(size=(6, 15, 3)), rng.normal(size=(15, 3)), rng.normal(size=(15, 3))
    assert np.allclose(blend(dt, a, b, 0.0), dt)
    assert np.allclose(blend(dt, a, b, 1e-9), dt, atol=1e-8)
    assert np.allclose(a + blend(dt, a, b, np.inf).sum(axis=0), b)
    assert np.allclose(a + blend(dt, a, b, 1e9).sum(axis=0), b, atol=1e-8)


def test_blended_transition_alpha_limits_and_start():
    s = make_scenario("camera")
    replay = s.hand.angles[8:53]                         # raised -> pressed -> raised, observed
    theta0 = s.hand.angles[0] + np.radians(3.0)          # a different start
    theta1 = s.hand.angles[0] - np.radians(4.0)
    n = 60
    out = blended_transition(replay, theta0, theta1, n, alpha=0.0)
    # alpha = 0: the stretched replay's increments from theta0
    assert np.array_equal(out[0], theta0)
    assert np.allclose(out - theta0, stretch(replay, n + 1)[:n] - replay[0], atol=1e-12)
    hit = blended_transition(replay, theta0, theta1, n, alpha=np.inf)
    step_into_next = theta1 - hit[-1]
    assert np.allclose(hit[-1] + (stretch(replay, n + 1)[-1] - stretch(replay, n + 1)[-2])
                       + (theta1 - theta0 - (replay[-1] - replay[0])) / n, theta1)
    assert np.degrees(np.abs(step_into_next)).max() < 1.0


def test_chained_transitions_have_no_jump():
    """Two observed transitions chained at the artist's timing: no joint-angle step above the
    bound between consecutive frames, across the boundaries too (the issue's 5 degrees)."""
    s = make_scenario("camera")
    a = s.hand.angles
    flex, extend = a[8:26], a[31:53]                    # raised -> pressed, pressed -> raised
    # the next key poses differ from where the replays end (another hand, another object)
    pressed_key = a[25] + np.radians(12.0) * (np.arange(45).reshape(15, 3) % 3 == 0)
    raised_key = a[8] - np.radians(8.0) * (np.arange(45).reshape(15, 3) % 3 == 0)
    first = blended_transition(flex, raised_key, pressed_key, 20)
    hold = np.broadcast_to(pressed_key, (6, 15, 3))
    second = blended_transition(extend, pressed_key, raised_key, 30)
    shot = np.concatenate([first, hold, second, raised_key[None]])
    step = np.degrees(np.abs(np.diff(shot, axis=0))).max(axis=(1, 2))
    assert step.max() < 5.0
    # a plain replay (alpha = 0) jumps at the boundary by the key poses' difference (12 degrees)
    replayed = np.concatenate([blended_transition(flex, raised_key, pressed_key, 20, alpha=0.0), hold])
    assert np.degrees(np.abs(np.diff(replayed, axis=0))).max() > 10.0


def _constrained_reference(replay, theta0, theta1, n, alpha, lower, upper, max_step):
    """The bounded blend of one DoF by a general solver: x_1 .. x_n of the blend's cost with the
    frames 1 .. n-1 within [lower, upper] and every increment within max_step (SLSQP)."""
    d = np.diff(stretch(replay, n + 1), axis=0)

    def cost(y):
        x = np.r_[theta0, y]
        return np.sum((np.diff(x) - d) ** 2) + alpha * (y[-1] - theta1) ** 2

    cons = [{"type": "ineq", "fun": lambda y: y[:-1] - lower}, {"type": "ineq", "fun": lambda y: upper - y[:-1]},
            {"type": "ineq", "fun": lambda y: max_step - np.diff(np.r_[theta0, y])},
            {"type": "ineq", "fun": lambda y: max_step + np.diff(np.r_[theta0, y])}]
    start = np.clip(np.linspace(theta0, theta1, n + 1)[1:], lower, upper)
    res = minimize(cost, start, constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 1000})
    return np.r_[theta0, res.x[:-1]]


def test_bounded_blend_is_the_constrained_optimum():
    """Within the bounds the thesis's closed form; where it would leave a range or step faster than
    max_step, the minimum of the same cost under those constraints (checked against SLSQP)."""
    rng = np.random.default_rng(7)
    n = 14
    replay = np.cumsum(rng.normal(size=(10, 4)) * 0.15, axis=0)
    theta0, theta1 = np.array([0.0, 0.3, -0.2, 0.1]), np.array([0.9, 0.2, 0.4, 0.1])
    lower, upper = np.full(4, -0.6), np.full(4, 0.6)
    wide = blended_transition(replay, theta0, theta1, n, 10.0, lower - 10, upper + 10, 10.0)
    assert np.allclose(wide, blended_transition(replay, theta0, theta1, n, 10.0), atol=1e-12)
    out = blended_transition(replay, theta0, theta1, n, 10.0, lower, upper, 0.12)
    # the bounds, widened to where the transition starts and ends and the replay goes
    lo = np.minimum.reduce([lower, theta0, theta1, replay.min(axis=0)])
    hi = np.maximum.reduce([upper, theta0, theta1, replay.max(axis=0)])
    assert np.array_equal(out[0], theta0)
    assert np.all(out >= lo - 1e-3) and np.all(out <= hi + 1e-3)
    assert np.abs(np.diff(out, axis=0)).max() <= 0.12 + 1e-3
    free = blended_transition(replay, theta0, theta1, n, 10.0)
    assert np.abs(out - free).max() > 0.05                     # the constraints did act
    for k in range(4):
        ref = _constrained_reference(replay[:, k], theta0[k], theta1[k], n, 10.0, lo[k], hi[k], 0.12)
        assert np.allclose(out[:, k], ref, atol=1e-3), (k, np.abs(out[:, k] - ref).max())


def test_bounded_blend_holds_a_joint_at_its_range_instead_of_overshooting():
    """A key pose at the end of a joint's range and a replay that first moves further out (a thumb
    leaving a key, observed flexed, synthesized extended): the blend waits at the range instead of
    carrying the replay's motion past it, and no step exceeds the bound."""
    replay = np.r_[np.linspace(98.0, 59.0, 8), np.full(10, 59.0), np.linspace(59.0, 82.0, 9), np.full(20, 82.0)]
    replay = np.radians(replay)[:, None]
    start, end, n = np.radians([-16.0]), np.radians([82.0]), 60
    free = np.degrees(blended_transition(replay, start, end, n))
    assert free.min() < -35.0                                 # the thesis's blend alone: 21 degrees further out
    out = np.degrees(blended_transition(replay, start, end, n, lower=np.radians([-15.0]),
                                        upper=np.radians([80.0]), max_step=np.radians(4.5)))
    assert out.min() >= -16.0 - 1e-2                          # never beyond where it started
    assert np.abs(np.diff(np.r_[out[:, 0], np.degrees(end)])).max() <= 4.5 + 1e-2
    assert abs(out[-1, 0] - 82.0) < 5.0


def test_bad_input():
    with pytest.raises(InvalidInputError, match="n must be a whole number of frames >= 1"):
        freeze(np.zeros(3), 0)
    with pytest.raises(InvalidInputError, match="same shape"):
        sqrt_interpolation(np.zeros(3), np.zeros(4), 5)
    with pytest.raises(InvalidInputError, match="NaN"):
        sqrt_interpolation(np.zeros(3), np.array([0, np.nan, 0]), 5)
    with pytest.raises(InvalidInputError, match="alpha must be >= 0"):
        blend(np.zeros((3, 2)), np.zeros(2), np.ones(2), -1.0)
    with pytest.raises(InvalidInputError, match=r"dtheta_tilde must be \(T, 2\)"):
        blend(np.zeros((3, 4)), np.zeros(2), np.ones(2))
    with pytest.raises(InvalidInputError, match="replay must be"):
        blended_transition(np.zeros((5, 3)), np.zeros((15, 3)), np.zeros((15, 3)), 4)
    with pytest.raises(InvalidInputError, match="max_step must be a number > 0"):
        blended_transition(np.zeros((5, 3)), np.zeros(3), np.zeros(3), 4, max_step=0.0)
    assert sqrt_weights(2).tolist() == [0.0, 1.0]
