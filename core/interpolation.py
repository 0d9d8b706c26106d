"""Hand pose interpolation between key frames (thesis 6.3.3, equation 6.2 and the blend).

Synthesis (6.3.3) fills the frames between the hand's key frames in one of three ways:

* ``freeze``: the object rests in a state, the hand holds its pose.
* ``sqrt_interpolation``: between key poses made from contact points, linear in the joint
  angles with the time warp of eq. 6.2, ``theta_t = theta_0 + sqrt(t) (theta_1 - theta_0)``:
  fast at first, slow toward the target (after Rao et al. 2002). ``sqrt_pose_interpolation``
  does the same for a palm pose (position linear, rotation by slerp, both with sqrt(t)).
* ``stretch`` + ``blend`` (``blended_transition``): an observed hand transition is
  temporally scaled to the artist's timing, split into increments ``dTheta~_t`` and blended
  toward the start of the next transition by

      argmin_{dTheta_t} sum_t |dTheta_t - dTheta~_t|^2 + alpha |Theta_0 + sum_t dTheta_t - Theta_1|^2

  with alpha = 10 as in the thesis.

Closed form of the blend (derived here; the thesis gives none). The cost is a convex
quadratic; its gradient with respect to dTheta_t is
``2 (dTheta_t - dTheta~_t) + 2 alpha e`` with ``e = Theta_0 + sum_s dTheta_s - Theta_1``, the
same for every t. At the minimum all increments therefore move by the same vector,
``dTheta_t = dTheta~_t - alpha e``; summing over the T increments gives
``e = -r / (1 + alpha T)`` with ``r = Theta_1 - Theta_0 - sum_t dTheta~_t`` (the replay's
miss), so

      dTheta_t = dTheta~_t + alpha r / (1 + alpha T).

The correction is spread evenly over the transition; the end misses Theta_1 by
``r / (1 + alpha T)``. alpha -> 0 gives the replay, alpha -> inf (``alpha=np.inf``) hits
Theta_1 exactly (correction r / T). Every DoF is independent, so the formula holds for any
trailing shape (joint angles (T, 15, 3), flattened features (T, D), ...).

Bounds (ours): ``blended_transition(..., lower, upper, max_step)`` minimises the same cost with
the path's frames kept within [lower, upper] (a joint's soft range, never narrower than theta0,
theta1 and the replay's own extent: the blend may go where the demonstration or the keys went,
not further) and every step within max_step (radians per frame). The constant correction of
the closed form is what carries a replay that starts far from theta0 past a joint's range: a
thumb observed pressing with its IP joint flexed 98 degrees, replayed from a key pose that holds
it at -15, extends by the replay's 39 degrees to -46 at first. Per DoF this is a convex quadratic
programme in x_1 .. x_T with a tridiagonal Hessian: where the closed form keeps the bounds it is
the answer; otherwise an active-set iteration (the frames beyond a range and the increments
beyond the step get a penalty of ``BOUND_WEIGHT`` 1e4 times a squared deviation, solved by a
banded solve, until neither set changes; within 3e-5 of SLSQP's constrained optimum in the
tests). The path then waits at the bound while the replay moves outward and follows it again
after, its step capped where the replay is faster than max_step.

Choices the thesis leaves open (and why):

* **Endpoints of eq. 6.2.** ``n`` frames cover both key frames: ``t_i = i / (n - 1)``,
  i = 0..n-1, so frame 0 is theta_0 and frame n-1 is theta_1 exactly (the key poses are kept
  on their key frames). ``n = 1`` (both keys on one frame) gives theta_1, the later key.
  sqrt(t) has infinite slope at t = 0; on frames the first step is the largest,
  ``sqrt(1/(n-1))`` of the way, and the steps shrink monotonically toward t = 1.
* **Angles.** Interpolation is linear in the joint angles (radians, the decomposed
  Rx Rz Ry angles of shared/spec/hand-model.md), as the thesis: the hand's joints stay
  within a fraction of a turn, so no wrapping is done.
* **stretch**: linear resampling in time. The M observed frames span the transition's
  duration; output frame j (of n) samples the replay at source time ``j (M - 1) / (n - 1)``,
  interpolating linearly between the two nearest observed frames. Both endpoints are
  kept exactly, the replay's shape is kept, and nothing overshoots (a cubic resampler
  would overshoot at a pause's edges). A single observed frame is frozen.
* **Increments of a transition.** ``blended_transition(replay, theta0, theta1_next, n)``
  writes the n frames from the transition's start (frame 0 = theta0) up to the frame before
  the next transition starts; the next transition's first frame (theta1_next) is the
  (n+1)-th. The replay is therefore stretched to n + 1 samples, giving T = n increments,
  the last of which leads into theta1_next. Chained transitions then meet without a
  repeated frame, and the step across the boundary is the last blended increment.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .errors import InvalidInputError

#: the thesis's trade-off between replay and blending (6.3.3, "In our experiments we set alpha to 10")
DEFAULT_ALPHA = 10.0


def _count(n, what: str = "n") -> int:
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError(f"{what} must be a whole number of frames >= 1, not {n!r}")
    return int(n)


def _array(value, what: str) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{what} must be an array of numbers, not {type(value).__name__}") from None
    if not np.all(np.isfinite(out)):
        raise InvalidInputError(f"{what} contains NaN or infinite values")
    return out


def _pair(theta0, theta1, names=("theta0", "theta1")):
    a, b = _array(theta0, names[0]), _array(theta1, names[1])
    if a.shape != b.shape:
        raise InvalidInputError(f"{names[0]} {a.shape} and {names[1]} {b.shape} must have the same shape")
    return a, b


def sqrt_weights(n: int) -> np.ndarray:
    """(n,) the time warp of eq. 6.2: sqrt(t_i), t_i = i / (n - 1); [1.0] for n = 1."""
    n = _count(n)
    if n == 1:
        return np.ones(1)
    return np.sqrt(np.arange(n) / (n - 1.0))


def freeze(theta, n: int) -> np.ndarray:
    """A pause in an object state: ``theta`` (...) repeated -> (n, ...) (a copy)."""
    theta = _array(theta, "theta")
    return np.broadcast_to(theta, (_count(n),) + theta.shape).copy()


def sqrt_interpolation(theta0, theta1, n: int) -> np.ndarray:
    """Eq. 6.2 between two key poses: (n, ...) with frame 0 = theta0, frame n-1 = theta1.

    theta0, theta1 : (...) joint angles, radians (e.g. (15, 3) or (D,)); same shape
    """
    a, b = _pair(theta0, theta1)
    w = sqrt_weights(n).reshape((-1,) + (1,) * a.ndim)
    out = a + w * (b - a)
    out[-1] = b                       # exactly the key pose (a + (b - a) may differ in the last bit)
    return out


def sqrt_pose_interpolation(pose0, pose1, n: int) -> np.ndarray:
    """Eq. 6.2's warp for rigid poses (a palm): (n, 4, 4), frame 0 = pose0, frame n-1 = pose1.

    pose0, pose1 : (4, 4) rigid transforms, metres; the position moves linearly and the
    rotation by slerp, both with the weight sqrt(t).
    """
    p0, p1 = _pair(pose0, pose1, ("pose0", "pose1"))
    if p0.shape != (4, 4):
        raise InvalidInputError(f"pose0 and pose1 must be 4x4 rigid transforms, not {p0.shape}")
    w = sqrt_weights(n)
    try:
        rots = Rotation.from_matrix(np.stack([p0[:3, :3], p1[:3, :3]]))
    except ValueError as exc:
        raise InvalidInputError(f"pose0 / pose1 rotation is not a rotation matrix ({exc})") from None
    out = np.zeros((len(w), 4, 4))
    out[:, :3, :3] = Slerp([0.0, 1.0], rots)(w).as_matrix()
    out[:, :3, 3] = p0[:3, 3] + w[:, None] * (p1[:3, 3] - p0[:3, 3])
    out[:, 3, 3] = 1.0
    out[0], out[-1] = (p0, p1) if len(w) > 1 else (p1, p1)
    return out


def stretch(replay, n: int) -> np.ndarray:
    """The observed transition ``replay`` (M, ...) temporally scaled to n frames: (n, ...).

    Linear resampling in time (module docstring); frame 0 and frame n-1 are the replay's
    first and last frames exactly; n = 1 gives the last frame (as eq. 6.2's n = 1).
    """
    replay = _array(replay, "replay")
    if replay.ndim < 1 or len(replay) < 1:
        raise InvalidInputError(f"replay must hold at least one frame (M, ...), not shape {replay.shape}")
    n = _count(n)
    m = len(replay)
    if m == 1 or n == 1:
        return freeze(replay[0] if n > 1 or m == 1 else replay[-1], n)
    s = np.arange(n) * (m - 1.0) / (n - 1.0)
    lo = np.minimum(np.floor(s).astype(int), m - 2)
    f = (s - lo).reshape((-1,) + (1,) * (replay.ndim - 1))
    out = (1.0 - f) * replay[lo] + f * replay[lo + 1]
    out[0], out[-1] = replay[0], replay[-1]
    return out


def blend(dtheta_tilde, theta0, theta1, alpha: float = DEFAULT_ALPHA) -> np.ndarray:
    """The closed-form blend of 6.3.3: (T, ...) increments dTheta_t.

    dtheta_tilde : (T, ...) increments of the stretched replay, radians per frame
    theta0 : (...) joint angles at the start of this transition, radians
    theta1 : (...) joint angles at the start of the next transition, radians
    alpha : >= 0, or np.inf (hit theta1 exactly)

    Returns dtheta_tilde + alpha r / (1 + alpha T), r = theta1 - theta0 - sum dtheta_tilde.
    """
    d = _array(dtheta_tilde, "dtheta_tilde")
    a, b = _pair(theta0, theta1)
    if d.ndim < 1 or len(d) < 1 or d.shape[1:] != a.shape:
        raise InvalidInputError(f"dtheta_tilde must be (T, {', '.join(map(str, a.shape))}) with T >= 1 "
                                f"increments of theta0's shape {a.shape}, not {d.shape}")
    try:
        alpha = float(alpha)
    except (TypeError, ValueError):
        raise InvalidInputError(f"alpha must be a number >= 0 (the thesis uses 10), not {alpha!r}") from None
    if not alpha >= 0.0:
        raise InvalidInputError(f"alpha must be >= 0 (the thesis uses 10), not {alpha!r}")
    t = len(d)
    r = b - a - d.sum(axis=0)
    gain = 1.0 / t if np.isinf(alpha) else alpha / (1.0 + alpha * t)
    return d + gain * r


def _bounded_blend(a: np.ndarray, d: np.ndarray, blended: np.ndarray, b: np.ndarray, alpha: float,
                   lo: np.ndarray, hi: np.ndarray, max_step: float) -> np.ndarray:
    """The blend's path x_1 .. x_T (T, D), x_1 .. x_{T-1} within [lo, hi] (D,) and every increment
    x_t - x_{t-1} within +-max_step (radians per frame; inf: none).

    a, b : (D,) theta0 and theta1; d : (T, D) the replay's increments; blended : (T, D) their
    unbounded closed-form blend (``blend``). Minimises the blend's cost
    ``sum_t (x_t - x_{t-1} - d_t)^2 + alpha (x_T - b)^2`` (x_0 = a) plus ``BOUND_WEIGHT`` times the
    squared excess over the bounds, per DoF: the unbounded closed form where it keeps them, else
    an active-set iteration of tridiagonal solves (the frames beyond a range and the increments
    beyond the step, until neither set changes).
    """
    from scipy.linalg import solve_banded

    t = len(d)
    x = a + np.cumsum(blended, axis=0)
    steps = np.diff(np.concatenate([a[None], x]), axis=0)
    inner = x[:-1]
    bad = np.flatnonzero(np.any((inner < lo - BOUND_SLACK) | (inner > hi + BOUND_SLACK), axis=0)
                         | np.any(np.abs(steps) > max_step + BOUND_SLACK, axis=0))
    w = BOUND_WEIGHT
    for k in bad:
        below, above = inner[:, k] < lo[k], inner[:, k] > hi[k]
        fast, slow = steps[:, k] > max_step, steps[:, k] < -max_step
        for _ in range(4 * t + 4):
            # increment t's term c_t (x_t - x_{t-1} - e_t)^2: the replay's, plus w (x_t - x_{t-1} -+
            # max_step)^2 where it is beyond the step
            c = 1.0 + w * (fast | slow)
            e = (d[:, k] + w * max_step * (fast.astype(float) - slow)) / c if np.isfinite(max_step) else d[:, k]
            # the normal equations (halved), tridiagonal in x_1 .. x_T; alpha = inf pins x_T = b
            ab = np.zeros((3, t))
            ab[1] = c
            ab[1, :-1] += c[1:] + w * (below | above)
            ab[0, 1:] = -c[1:]
            ab[2, :-1] = -c[1:]
            rhs = c * e
            rhs[:-1] -= c[1:] * e[1:]
            rhs[:-1] += w * (below * lo[k] + above * hi[k])
            rhs[0] += c[0] * a[k]
            if np.isinf(alpha):
                ab[1, -1], ab[2, -2], rhs[-1] = 1.0, 0.0, b[k]
            else:
                ab[1, -1] += alpha
                rhs[-1] += alpha * b[k]
            xk = solve_banded((1, 1), ab, rhs)
            sk = np.diff(np.r_[a[k], xk])
            new = (xk[:-1] < lo[k], xk[:-1] > hi[k], sk > max_step, sk < -max_step)
            if all(np.array_equal(n_, o_) for n_, o_ in zip(new, (below, above, fast, slow))):
                break
            below, above, fast, slow = new
        x[:, k] = xk
    return x


#: radians: the blend's path may leave its bounds by this much before the bounded solve runs
BOUND_SLACK = 1e-9
#: the squared excess over a bound costs this many times a squared deviation from the replay's
#: increments (a bound is then kept to about 1e-4 of the pull against it)
BOUND_WEIGHT = 1e4


def blended_transition(replay, theta0, theta1_next, n: int, alpha: float = DEFAULT_ALPHA,
                       lower=None, upper=None, max_step: float | None = None) -> np.ndarray:
    """An observed transition replayed at the artist's timing and blended: (n, ...) radians.

    replay : (M, ...) the observed joint angles of the transition, from its start to the
        start of the next one (e.g. (M, 15, 3) radians)
    theta0 : (...) this transition's first frame (the curve starts here exactly)
    theta1_next : (...) the next transition's first frame, which follows the curve's last frame
    n : frames of this transition at the artist's timing
    alpha : the blend's weight (thesis: 10)
    lower, upper : optional (...) radians, the joints' soft range (None: unbounded, the thesis's
        blend). Where the blend would take a DoF beyond its range, and farther than theta0,
        theta1_next and the replay itself go, the path stops at that bound (module docstring)
    max_step : optional radians per frame: no DoF's step along the path larger (None: unbounded)

    Frame i is theta0 + sum of the first i blended increments of ``stretch(replay, n + 1)``;
    the n-th increment leads from the last frame into theta1_next (module docstring).
    """
    n = _count(n)
    replay = _array(replay, "replay")
    a, b = _pair(theta0, theta1_next, ("theta0", "theta1_next"))
    if replay.ndim < 1 or replay.shape[1:] != a.shape:
        raise InvalidInputError(f"replay must be (M, {', '.join(map(str, a.shape))}) frames of theta0's shape "
                                f"{a.shape}, not {replay.shape}")
    increments = np.diff(stretch(replay, n + 1), axis=0)          # (n, ...)
    out = np.empty((n,) + a.shape)
    out[0] = a
    d = blend(increments, a, b, alpha)                              # also validates alpha and the shapes
    if lower is None and upper is None and max_step is None:
        if n > 1:
            out[1:] = a + np.cumsum(d[:-1], axis=0)
        return out
    alpha = float(alpha)
    lo = np.full(a.shape, -np.inf) if lower is None else np.broadcast_to(_array(lower, "lower"), a.shape)
    hi = np.full(a.shape, np.inf) if upper is None else np.broadcast_to(_array(upper, "upper"), a.shape)
    # never narrower than where the transition starts and ends and where the observation went
    lo = np.minimum.reduce([lo, a, b, replay.min(axis=0)]).reshape(-1)
    hi = np.maximum.reduce([hi, a, b, replay.max(axis=0)]).reshape(-1)
    if max_step is None:
        max_step = np.inf
    else:
        try:
            max_step = float(max_step)
        except (TypeError, ValueError):
            raise InvalidInputError(f"max_step must be a number > 0 (radians per frame), not {max_step!r}") from None
        if not max_step > 0.0:
            raise InvalidInputError(f"max_step must be a number > 0 (radians per frame), not {max_step!r}")
    x = _bounded_blend(a.reshape(-1), increments.reshape(n, -1), d.reshape(n, -1), b.reshape(-1), alpha,
                       lo, hi, max_step)
    if n > 1:
        out[1:] = x[:-1].reshape((n - 1,) + a.shape)
    return out


__all__ = ["DEFAULT_ALPHA", "sqrt_weights", "freeze", "sqrt_interpolation", "sqrt_pose_interpolation",
           "stretch", "blend", "blended_transition"]
