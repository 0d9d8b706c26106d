"""Belief propagation on the hand graph (thesis 3.6 and 4.3.3).

Each of the 16 segments has a local tracker holding weighted pose samples;
the segments are the nodes of a tree-shaped pairwise Markov random field
(``core.handmodel.SEGMENT_PARENT``, rooted at the palm, fingertips as leaves).
The joint density over one sample per segment is (thesis eq. 4.4)

    p({x}) = 1/Z  prod_s phi_s(x_s)  prod_(parent(s), s) psi_s(x_parent(s), x_s)

with phi the local observation likelihood (computed elsewhere) and psi the
compatibility of a parent sample with a child sample (here): a proximity term
that keeps the joint closed and an angle term that keeps the joint angles in
their soft ranges (eqs. 4.5-4.7).

Everything is in the log domain: ``log_phi[s]`` is (N_s,) and ``log_psi[s-1]``
is (N_parent(s), N_s), parent samples along rows and the segment's samples
along columns. On a tree, two passes of sum-product (leaves to root, root to
leaves) give the exact marginals (thesis 3.6), and two passes of max-product
give the exact most probable joint configuration.

Our choices beyond the thesis text:

* The thesis leaves open which "corresponding endpoints" the proximity error
  compares. Here it is the parent's attachment point for the child (the
  child's rest origin in the parent frame, ``rest_local[child][:3, 3]``, i.e.
  the parent's distal end for a phalanx and the MCP or TM location on the
  palm for a finger's root) against the child's origin.
* Eqs. 4.6 and 4.7 are used exactly as written, exp(-(e/sigma)^2), without
  the 1/2 of ``core.kinematics.limit_probability``: with the thesis's sigmas
  an error of one sigma costs a factor exp(-1).
* A DoF a joint lacks (abduction of the hinges) has the range 0..0 of
  ``core.handmodel``, so any abduction there is penalised like leaving a
  range; twist has its small ranges.
* The relative angles are computed in single precision by default (about
  1e-6 rad; ``angle_dtype=np.float64`` for reference values): that part is
  most of the compatibilities' time.
* Angles come from the decomposition's principal ranges (flexion and twist in
  (-pi, pi]), as ``core.kinematics.inverse_kinematics`` gives them; a
  relative turn beyond 180 degrees reads as its short way round.
* The sample counts may differ per segment (lists of arrays).
* -inf is a legal log value (an impossible sample or pair); NaN and +inf are
  errors, and so is a graph in which every joint configuration is impossible.
  Log sums are our own max-shifted logsumexp (``_lse``), 3x faster than
  scipy.special.logsumexp on 256 x 256 messages and equal to it.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .handmodel import (
    N_SEGMENTS, SEGMENT_NAMES, SEGMENT_PARENT, SOFT_LIMIT_SIGMA_DEG, joint_limits_deg,
)

#: thesis 4.3.3: sigma_prox = 5 mm (metres)
SIGMA_PROX = 0.005
#: thesis 4.3.3: sigma_flex = sigma_abd = sigma_twist = 10 degrees (radians)
SIGMA_ANGLE = float(np.radians(SOFT_LIMIT_SIGMA_DEG))

#: children of every segment, in segment order (the tree of SEGMENT_PARENT)
CHILDREN = tuple(tuple(int(c) for c in np.flatnonzero(SEGMENT_PARENT == s)) for s in range(N_SEGMENTS))


def _depth_groups() -> tuple:
    """The segments below the palm grouped by their depth in the tree, root side first
    ((5 proximal segments), (5 middle), (5 distal)): one depth's messages do not depend on each
    other, so the stacked belief propagation computes each group's in one pass."""
    depth = np.zeros(N_SEGMENTS, dtype=int)
    for s in range(1, N_SEGMENTS):          # parents come before their children
        depth[s] = depth[SEGMENT_PARENT[s]] + 1
    return tuple(np.flatnonzero(depth == d) for d in range(1, depth.max() + 1))


#: segments by depth below the palm (see ``_depth_groups``)
DEPTH_GROUPS = _depth_groups()


def _check_poses(poses, what: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise InvalidInputError(f"{what} must be (N, 4, 4) with N >= 1, not {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InvalidInputError(f"{what} contain NaN or infinite values")
    return poses


def edge_log_compatibility(anatomy: Anatomy, child: int, parent_poses: np.ndarray,
                           child_poses: np.ndarray, sigma_prox: float = SIGMA_PROX,
                           sigma_angle=SIGMA_ANGLE, angle_dtype=np.float32) -> np.ndarray:
    """log psi between every parent sample and every child sample (thesis eqs. 4.5-4.7).

    anatomy : the tracked hand (its rest transforms and side)
    child : segment index 1..15; its parent is ``SEGMENT_PARENT[child]``
    parent_poses : (Np, 4, 4) parent-segment-to-camera transforms, metres
    child_poses : (Nc, 4, 4) child-segment-to-camera transforms, metres
    sigma_prox : metres (thesis: 5 mm)
    sigma_angle : radians, one value or (3,) for (flex, abd, twist) (thesis: 10 degrees)
    angle_dtype : float type of the relative-angle computation. float32 (the
        default) is 1.7x faster for 256 x 256 pairs; its angles are within
        about 1e-6 rad, so log psi is within about 1e-5 of float64's where it
        matters (log psi > -20) and relatively within 1e-5 beyond. float64
        gives the reference values.

    Returns (Np, Nc) float, <= 0: log p_prox + log p_ang with
    log p_prox = -(e_prox / sigma_prox)^2, e_prox the distance (metres) from
    the parent's attachment point for this child to the child's origin, and
    log p_ang = -sum_dof (e_dof / sigma_dof)^2, e_dof the radians by which the
    relative angle lies outside the joint's soft range (0 inside; the ranges
    of ``joint_limits_deg(anatomy.side)``). The relative rotation is the one
    of ``core.kinematics.inverse_kinematics``:
    R = (R_parent rest_local[child].R)^T R_child = Rx(flex) Rz(abd) Ry(twist).
    """
    if not (isinstance(child, (int, np.integer)) and 1 <= child < N_SEGMENTS):
        raise InvalidInputError(f"child segment must be an index 1..{N_SEGMENTS - 1}, not {child!r}")
    child = int(child)
    parent_poses = _check_poses(parent_poses, f"poses of {SEGMENT_NAMES[SEGMENT_PARENT[child]]}")
    child_poses = _check_poses(child_poses, f"poses of {SEGMENT_NAMES[child]}")
    sigma_angle, angle_dtype = _check_sigmas(sigma_prox, sigma_angle, angle_dtype)
    return _log_compatibilities(anatomy, np.array([child]), parent_poses[None], child_poses[None],
                                sigma_prox, sigma_angle, angle_dtype)[0]


#: sample pairs (edges x N x N) that ``stacked_log_compatibilities`` computes in one pass
STACKED_PAIRS = 5 * 64 * 64


def stacked_log_compatibilities(anatomy: Anatomy, samples: np.ndarray, sigma_prox: float = SIGMA_PROX,
                                sigma_angle=SIGMA_ANGLE, angle_dtype=np.float32) -> np.ndarray:
    """log psi of all 15 edges at once for N samples of every segment (the tracker's case).

    samples : (16, N, 4, 4) segment-to-camera samples, metres
    Returns (15, N, N): entry s - 1 is ``edge_log_compatibility(anatomy, s,
    samples[SEGMENT_PARENT[s]], samples[s], ...)`` (the same arithmetic, several edges in one
    pass, ``STACKED_PAIRS``: at the tracker's N = 64 the per-edge calls spend most of their
    time in numpy's per-call overhead).
    """
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 4 or samples.shape[0] != N_SEGMENTS or samples.shape[2:] != (4, 4) or samples.shape[1] == 0:
        raise InvalidInputError(f"samples must be ({N_SEGMENTS}, N, 4, 4) with N >= 1, not {samples.shape}")
    if not np.all(np.isfinite(samples)):
        raise InvalidInputError("the samples contain NaN or infinite values")
    sigma_angle, angle_dtype = _check_sigmas(sigma_prox, sigma_angle, angle_dtype)
    n = samples.shape[1]
    # edges in groups of at most STACKED_PAIRS sample pairs: measured (one BLAS thread), all 15
    # edges at once take 0.6 ms at N = 32 (edge by edge 2.5), but 3.3 ms at N = 64 where groups of
    # five take 1.6, and 9 ms at N = 128 where one edge at a time takes 4.2
    group = int(np.clip(STACKED_PAIRS // (n * n), 1, N_SEGMENTS - 1))
    out = np.empty((N_SEGMENTS - 1, n, n))
    for first in range(1, N_SEGMENTS, group):
        children = np.arange(first, min(first + group, N_SEGMENTS))
        out[children - 1] = _log_compatibilities(anatomy, children, samples[SEGMENT_PARENT[children]],
                                                 samples[children], sigma_prox, sigma_angle, angle_dtype)
    return out


def _check_sigmas(sigma_prox, sigma_angle, angle_dtype):
    sigma_angle = np.broadcast_to(np.asarray(sigma_angle, dtype=float), (3,))
    if not (np.isfinite(sigma_prox) and sigma_prox > 0 and np.all(np.isfinite(sigma_angle))
            and np.all(sigma_angle > 0)):
        raise InvalidInputError(f"compatibility sigmas must be positive: sigma_prox={sigma_prox}, "
                                f"sigma_angle={sigma_angle.tolist()}")
    angle_dtype = np.dtype(angle_dtype).type
    if angle_dtype not in (np.float32, np.float64):
        raise InvalidInputError(f"angle_dtype must be float32 or float64, not {angle_dtype.__name__}")
    return sigma_angle, angle_dtype


def _log_compatibilities(anatomy: Anatomy, children: np.ndarray, parent_poses: np.ndarray,
                         child_poses: np.ndarray, sigma_prox: float, sigma_angle: np.ndarray,
                         angle_dtype) -> np.ndarray:
    """(E, Np, Nc) log psi of E edges (checked arguments): children (E,) segments 1..15,
    parent_poses (E, Np, 4, 4) and child_poses (E, Nc, 4, 4)."""
    rest = anatomy.rest_local[children]                                        # (E, 4, 4)

    # proximity (eq. 4.6). Squared distances by the expansion
    # |a|^2 + |c|^2 - 2 a.c (one small matmul, 8x faster than Np x Nc x 3
    # differences), after moving the origin to the attachment points' mean:
    # then the terms are centimetres, not the half metre to the camera, and
    # rounding stays below 1e-17 m^2 (10 nm gaps)
    Rp = parent_poses[..., :3, :3]
    attach = (Rp @ rest[:, None, :3, 3:])[..., 0] + parent_poses[..., :3, 3]   # (E, Np, 3)
    origin = attach.mean(axis=1, keepdims=True)
    pa = attach - origin
    pc = child_poses[..., :3, 3] - origin
    sq = pa @ (-2.0 * np.swapaxes(pc, 1, 2))
    sq += np.einsum("eij,eij->ei", pa, pa)[:, :, None]
    sq += np.einsum("eij,eij->ei", pc, pc)[:, None, :]
    np.maximum(sq, 0.0, out=sq)
    log_psi = sq
    log_psi *= -1.0 / sigma_prox ** 2

    # angles (eq. 4.7): only the relative rotation's entries that the
    # decomposition reads, each one (Np, 3) @ (3, Nc) product per edge, instead
    # of Np x Nc full 3x3 matrices. rows[:, a] = row a of (R_p R_rest)^T per
    # parent sample, cols[:, c] = column c of R_child per child sample.
    # Single precision by default: the arctangents and the elementwise passes
    # over Np x Nc are most of the time, and float32 halves the memory
    # traffic and doubles the SIMD width (the thesis ran this on a GPU in
    # single precision too); the proximity term stays float64.
    rows = np.ascontiguousarray(np.transpose(Rp @ rest[:, None, :3, :3], (0, 3, 1, 2)),
                                dtype=angle_dtype)                             # (E, 3, Np, 3)
    cols = np.ascontiguousarray(np.transpose(child_poses[..., :3, :3], (0, 3, 2, 1)),
                                dtype=angle_dtype)                             # (E, 3, 3, Nc)
    r01 = rows[:, 0] @ cols[:, 1]
    # the formulas of core.transforms.decompose_joint_rotation; for a rotation
    # hypot(R00, R02) = sqrt(1 - R01^2), which is cheaper than hypot
    cos_abd = 1.0 - r01 * r01
    np.maximum(cos_abd, 0.0, out=cos_abd)
    np.sqrt(cos_abd, out=cos_abd)
    angles = (np.arctan2(rows[:, 2] @ cols[:, 1], rows[:, 1] @ cols[:, 1]),   # flex
              np.arctan2(-r01, cos_abd, out=cos_abd),                          # abd
              np.arctan2(rows[:, 0] @ cols[:, 2], rows[:, 0] @ cols[:, 0]))   # twist
    limits = np.radians(joint_limits_deg(anatomy.side)[children - 1]).astype(angle_dtype)  # (E, 3, 2)
    for d in range(3):
        # excess (limit_excess): distance from the angle to the range [lo, hi]
        excess = np.clip(angles[d], limits[:, d, 0, None, None], limits[:, d, 1, None, None])
        excess -= angles[d]
        excess *= excess
        excess *= angle_dtype(1.0 / sigma_angle[d] ** 2)
        log_psi -= excess
    return log_psi


def hand_log_compatibilities(anatomy: Anatomy, poses: Sequence[np.ndarray],
                             sigma_prox: float = SIGMA_PROX, sigma_angle=SIGMA_ANGLE,
                             angle_dtype=np.float32) -> list:
    """log psi of all 15 edges: a list of (N_parent(s), N_s) arrays, index s - 1.

    poses : 16 arrays (N_s, 4, 4) segment-to-camera samples (or one (16, N, 4, 4) array)
    """
    if len(poses) != N_SEGMENTS:
        raise InvalidInputError(f"need samples of all {N_SEGMENTS} segments, got {len(poses)}")
    return [edge_log_compatibility(anatomy, s, poses[SEGMENT_PARENT[s]], poses[s], sigma_prox,
                                   sigma_angle, angle_dtype) for s in range(1, N_SEGMENTS)]


# -- inference on the tree ------------------------------------------------------------
def _check_graph(log_phi, log_psi) -> tuple[list, list]:
    """Validate and return lists: log_phi 16 x (N_s,), log_psi 15 x (N_parent, N_s)."""
    if len(log_phi) != N_SEGMENTS:
        raise InvalidInputError(f"log_phi must hold {N_SEGMENTS} segments, not {len(log_phi)}")
    if len(log_psi) != N_SEGMENTS - 1:
        raise InvalidInputError(f"log_psi must hold {N_SEGMENTS - 1} edges, not {len(log_psi)}")
    phi = []
    for s in range(N_SEGMENTS):
        p = np.asarray(log_phi[s], dtype=float)
        if p.ndim != 1 or len(p) == 0:
            raise InvalidInputError(f"log_phi of {SEGMENT_NAMES[s]} must be (N,) with N >= 1, "
                                    f"not {p.shape}")
        if np.any(np.isnan(p)) or np.any(p == np.inf):
            raise InvalidInputError(f"log_phi of {SEGMENT_NAMES[s]} holds NaN or +inf")
        phi.append(p)
    psi = []
    for s in range(1, N_SEGMENTS):
        m = np.asarray(log_psi[s - 1], dtype=float)
        shape = (len(phi[SEGMENT_PARENT[s]]), len(phi[s]))
        if m.shape != shape:
            raise InvalidInputError(
                f"log_psi[{s - 1}] ({SEGMENT_NAMES[SEGMENT_PARENT[s]]} -> {SEGMENT_NAMES[s]}) "
                f"must be {shape}, not {m.shape}")
        if np.any(np.isnan(m)) or np.any(m == np.inf):
            raise InvalidInputError(f"log_psi[{s - 1}] ({SEGMENT_NAMES[s]}) holds NaN or +inf")
        psi.append(m)
    return phi, psi


def _lse(a: np.ndarray, axis: int) -> np.ndarray:
    """log sum exp of ``a`` along ``axis``; overwrites ``a`` (a temporary of the caller).

    scipy.special.logsumexp computes the same but takes 3x longer on a 256 x 256
    matrix (its generality: weights, signs, array API), and the messages are
    most of the tracker's belief propagation time. An all -inf slice (no
    compatible sample) gives -inf without a warning.
    """
    peak = np.max(a, axis=axis, keepdims=True)
    peak[~np.isfinite(peak)] = 0.0  # all -inf: exp(-inf - 0) = 0, log 0 = -inf
    a -= peak
    np.exp(a, out=a)
    with np.errstate(divide="ignore"):
        return np.log(np.sum(a, axis=axis)) + np.squeeze(peak, axis=axis)


def _inconsistent(what: str) -> InvalidInputError:
    return InvalidInputError(
        f"{what}: every joint configuration of the samples has zero probability "
        "(log_phi and log_psi are -inf wherever they meet); resample or check the inputs")


def _pack(values: list, like) -> np.ndarray | list:
    """Return a (16, N) array when the input was one array, else the list."""
    if isinstance(like, np.ndarray) and like.ndim == 2:
        return np.stack(values)
    return values


def belief_propagation(log_phi, log_psi):
    """Exact marginals of the hand MRF by two-pass sum-product (thesis 3.6, eqs. 3.7-3.8).

    log_phi : (16, N) float, or 16 arrays (N_s,): log observation likelihood
        of every sample (any additive constant per segment; -inf allowed)
    log_psi : (15, N, N) float, or 15 arrays (N_parent(s), N_s): log_psi[s - 1]
        is the log compatibility between samples of SEGMENT_PARENT[s] (rows)
        and of segment s (columns); -inf allowed

    Returns log beliefs, (16, N) when log_phi is one array, else 16 arrays
    (N_s,): log p(x_s) with logsumexp = 0 per segment. Raises
    InvalidInputError on NaN or +inf inputs, wrong shapes, or when no joint
    configuration has non-zero probability.
    """
    if _stacked(log_phi, log_psi):
        return _belief_propagation_stacked(*_check_stacked(log_phi, log_psi))
    phi, psi = _check_graph(log_phi, log_psi)
    up = [None] * N_SEGMENTS     # up[s]: message s -> parent(s), over the parent's samples
    # leaves to root: children come after their parents in segment order
    inner = [p.copy() for p in phi]  # phi times the messages from the children received so far
    for s in range(N_SEGMENTS - 1, 0, -1):
        up[s] = _lse(psi[s - 1] + inner[s][None, :], axis=1)
        inner[SEGMENT_PARENT[s]] += up[s]
    total = _lse(inner[0].copy(), axis=0)  # log Z
    if not np.isfinite(total):
        raise _inconsistent("belief propagation")
    belief = [None] * N_SEGMENTS
    belief[0] = inner[0] - total
    # root to leaves: the parent's belief without the child's own message is
    # what the parent tells the child (eq. 3.8)
    for s in range(1, N_SEGMENTS):
        p = SEGMENT_PARENT[s]
        with np.errstate(invalid="ignore"):
            # -inf - -inf: a parent sample the child's message rules out sends nothing
            cavity = np.where(np.isneginf(up[s]), -np.inf, belief[p] - up[s])
        down = _lse(psi[s - 1] + cavity[:, None], axis=0)
        b = inner[s] + down
        belief[s] = b - _lse(b.copy(), axis=0)
    return _pack(belief, log_phi)


def max_product(log_phi, log_psi) -> tuple[np.ndarray, float]:
    """The most probable joint configuration of the hand MRF (two-pass max-product).

    log_phi, log_psi : as for :func:`belief_propagation`.

    Returns (indices, log_max): indices (16,) int, the sample index of every
    segment in the jointly most probable configuration (ties: the lowest
    index), and log_max, its unnormalised log probability
    sum_s log_phi[s][i_s] + sum_s log_psi[s - 1][i_parent, i_s].
    """
    if _stacked(log_phi, log_psi):
        return _max_product_stacked(*_check_stacked(log_phi, log_psi))
    phi, psi = _check_graph(log_phi, log_psi)
    inner = [p.copy() for p in phi]
    best_child = [None] * N_SEGMENTS  # best_child[s][i]: s's best sample given parent sample i
    for s in range(N_SEGMENTS - 1, 0, -1):
        scores = psi[s - 1] + inner[s][None, :]
        best_child[s] = np.argmax(scores, axis=1)
        inner[SEGMENT_PARENT[s]] += scores[np.arange(len(scores)), best_child[s]]
    indices = np.empty(N_SEGMENTS, dtype=int)
    indices[0] = int(np.argmax(inner[0]))
    log_max = float(inner[0][indices[0]])
    if not np.isfinite(log_max):
        raise _inconsistent("max-product")
    for s in range(1, N_SEGMENTS):
        indices[s] = best_child[s][indices[SEGMENT_PARENT[s]]]
    return indices, log_max


# -- the same on stacked arrays (every segment N samples: the tracker), a depth of the tree at a time
def _stacked(log_phi, log_psi) -> bool:
    return (isinstance(log_phi, np.ndarray) and isinstance(log_psi, np.ndarray) and log_phi.ndim == 2
            and log_psi.ndim == 3)


def _check_stacked(log_phi: np.ndarray, log_psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate (16, N) log_phi and (15, N, N) log_psi (the messages of ``_check_graph``)."""
    phi = np.asarray(log_phi, dtype=float)
    psi = np.asarray(log_psi, dtype=float)
    if phi.shape[0] != N_SEGMENTS or phi.shape[1] == 0:
        raise InvalidInputError(f"log_phi must hold {N_SEGMENTS} segments of N >= 1 samples, not {phi.shape}")
    n = phi.shape[1]
    if psi.shape[0] != N_SEGMENTS - 1:
        raise InvalidInputError(f"log_psi must hold {N_SEGMENTS - 1} edges, not {psi.shape[0]}")
    if psi.shape != (N_SEGMENTS - 1, n, n):
        raise InvalidInputError(f"log_psi must be ({N_SEGMENTS - 1}, {n}, {n}) for log_phi {phi.shape}, "
                                f"not {psi.shape}")
    for what, values, first in (("log_phi of", phi, 0), ("log_psi of the edge to", psi, 1)):
        bad = np.isnan(values) | (values == np.inf)
        if bad.any():
            s = int(np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))[0]) + first
            raise InvalidInputError(f"{what} {SEGMENT_NAMES[s]} holds NaN or +inf")
    return phi, psi


def _belief_propagation_stacked(phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """``belief_propagation`` of checked (16, N) and (15, N, N) arrays; returns (16, N)."""
    inner = phi.copy()
    up = np.empty_like(phi)
    for group in DEPTH_GROUPS[::-1]:                  # leaves to root
        up[group] = _lse(psi[group - 1] + inner[group][:, None, :], axis=2)
        np.add.at(inner, SEGMENT_PARENT[group], up[group])
    total = _lse(inner[0].copy(), axis=0)
    if not np.isfinite(total):
        raise _inconsistent("belief propagation")
    belief = np.empty_like(phi)
    belief[0] = inner[0] - total
    for group in DEPTH_GROUPS:                        # root to leaves (eq. 3.8)
        with np.errstate(invalid="ignore"):
            cavity = np.where(np.isneginf(up[group]), -np.inf, belief[SEGMENT_PARENT[group]] - up[group])
        b = inner[group] + _lse(psi[group - 1] + cavity[:, :, None], axis=1)
        belief[group] = b - _lse(b.copy(), axis=1)[:, None]
    return belief


def _max_product_stacked(phi: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, float]:
    """``max_product`` of checked (16, N) and (15, N, N) arrays."""
    inner = phi.copy()
    best_child = np.zeros(phi.shape, dtype=int)
    for group in DEPTH_GROUPS[::-1]:
        scores = psi[group - 1] + inner[group][:, None, :]                    # (G, N parent, N)
        best_child[group] = np.argmax(scores, axis=2)
        np.add.at(inner, SEGMENT_PARENT[group], np.take_along_axis(scores, best_child[group][..., None], 2)[..., 0])
    indices = np.empty(N_SEGMENTS, dtype=int)
    indices[0] = int(np.argmax(inner[0]))
    log_max = float(inner[0][indices[0]])
    if not np.isfinite(log_max):
        raise _inconsistent("max-product")
    for group in DEPTH_GROUPS:
        indices[group] = best_child[group, indices[SEGMENT_PARENT[group]]]
    return indices, log_max
