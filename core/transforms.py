"""Rigid-transform helpers, batched over any leading axes.

Conventions: rotations are (..., 3, 3) matrices acting on column vectors;
rigid transforms are (..., 4, 4) with the rotation in [:3, :3] and the
translation (metres) in [:3, 3]. Angles in radians.
"""

from __future__ import annotations

import numpy as np


def rot_x(angle: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotation about +X."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(angle.shape + (3, 3))


def rot_y(angle: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotation about +Y."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(angle.shape + (3, 3))


def rot_z(angle: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotation about +Z."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(angle.shape + (3, 3))


def joint_rotation(angles: np.ndarray) -> np.ndarray:
    """(..., 3) (flex, abd, twist) radians -> (..., 3, 3) Rx(flex) Rz(abd) Ry(twist).

    This equals Blender's Euler rotation in mode 'YZX' with
    ``rotation_euler = (flex, twist, abd)``.
    """
    angles = np.asarray(angles, dtype=float)
    return rot_x(angles[..., 0]) @ rot_z(angles[..., 1]) @ rot_y(angles[..., 2])


def decompose_joint_rotation(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation -> (..., 3) (flex, abd, twist) with R = Rx Rz Ry.

    Abduction lies in [-pi/2, pi/2]; flexion and twist in (-pi, pi]. The
    decomposition is singular at |abduction| = pi/2 (gimbal lock), far outside
    any hand's range.
    """
    r = np.asarray(rotation, dtype=float)
    # R[0,1] = -sin(abd); R[2,1] = sin(flex) cos(abd); R[1,1] = cos(flex) cos(abd);
    # R[0,2] = cos(abd) sin(twist); R[0,0] = cos(abd) cos(twist)
    abd = np.arctan2(-r[..., 0, 1], np.hypot(r[..., 0, 0], r[..., 0, 2]))
    flex = np.arctan2(r[..., 2, 1], r[..., 1, 1])
    twist = np.arctan2(r[..., 0, 2], r[..., 0, 0])
    return np.stack([flex, abd, twist], axis=-1)


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) and (..., 3) -> (..., 4, 4) rigid transform."""
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transform -> its inverse (R^T, -R^T t)."""
    transform = np.asarray(transform, dtype=float)
    rt = np.swapaxes(transform[..., :3, :3], -1, -2)
    return make_transform(rt, -(rt @ transform[..., :3, 3, None])[..., 0])


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (..., 4, 4) to (..., N, 3) points (metres); broadcasts leading axes."""
    transform = np.asarray(transform, dtype=float)
    points = np.asarray(points, dtype=float)
    return points @ np.swapaxes(transform[..., :3, :3], -1, -2) + transform[..., None, :3, 3]


def normalize(vectors: np.ndarray, what: str = "vector") -> np.ndarray:
    """(..., 3) -> unit vectors; raises InvalidInputError on (near) zero length."""
    from .errors import InvalidInputError

    vectors = np.asarray(vectors, dtype=float)
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    if np.any(~np.isfinite(norm)) or np.any(norm < 1e-12):
        raise InvalidInputError(f"cannot normalise a zero-length or non-finite {what}")
    return vectors / norm


def frame_from_y_and_z_hint(y_axis: np.ndarray, z_hint: np.ndarray, what: str = "frame") -> np.ndarray:
    """Right-handed rotation whose +Y is ``y_axis`` and +Z is ``z_hint`` made orthogonal.

    y_axis, z_hint : (..., 3). Returns (..., 3, 3) with columns X, Y, Z and
    X = Y x Z. Raises InvalidInputError when the two are (nearly) parallel.
    """
    from .errors import InvalidInputError

    y = normalize(y_axis, what)
    z = np.asarray(z_hint, dtype=float)
    z = z - np.sum(z * y, axis=-1, keepdims=True) * y
    if np.any(np.linalg.norm(z, axis=-1) < 1e-6):
        raise InvalidInputError(f"{what}: the segment points along the palm normal; "
                                "its frame is undefined")
    z = normalize(z, what)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def rigid_fit(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rigid transform mapping (N, 3) ``source`` onto ``target`` (Kabsch).

    Returns (4, 4). Uses scipy's Rotation.align_vectors on the centred points.
    """
    from scipy.spatial.transform import Rotation

    source = np.asarray(source, dtype=float)
    target = np.asarray(target, dtype=float)
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=float)
    cs = np.average(source, axis=0, weights=w)
    ct = np.average(target, axis=0, weights=w)
    rotation, _ = Rotation.align_vectors(target - ct, source - cs, weights=w)
    r = rotation.as_matrix()
    return make_transform(r, ct - r @ cs)


def smooth_poses(poses: np.ndarray, sigma_frames: float) -> np.ndarray:
    """(F, ..., 4, 4) rigid poses over F consecutive frames, smoothed in time: every pose becomes
    the Gaussian-weighted mean (standard deviation ``sigma_frames`` frames, cut at 3 of them) of
    the poses around it, translations averaged, rotations as the normalised weighted sum of their
    quaternions (signs turned to the frame's own: the mean under the quaternions' chordal
    distance, which for the few degrees between neighbouring frames differs from the geodesic
    mean by far less than a degree). At the ends the window is
    cut and its weights renormalised, so the first and last poses do not count twice. A
    ``sigma_frames`` of 0 returns a copy."""
    from scipy.spatial.transform import Rotation

    from .errors import InvalidInputError

    poses = np.asarray(poses, dtype=float)
    if poses.ndim < 3 or poses.shape[-2:] != (4, 4):
        raise InvalidInputError(f"poses must be (F, ..., 4, 4), not {poses.shape}")
    if not (np.isfinite(sigma_frames) and sigma_frames >= 0):
        raise InvalidInputError(f"sigma_frames must be a finite number >= 0, not {sigma_frames!r}")
    frames = len(poses)
    if sigma_frames == 0 or frames < 2:
        return poses.copy()
    shape = poses.shape[1:-2]
    flat = poses.reshape(frames, -1, 4, 4)
    quats = Rotation.from_matrix(flat[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(frames, -1, 4)
    origins = flat[..., :3, 3]
    radius = int(np.ceil(3 * sigma_frames))
    index = np.arange(frames)
    q_sum, t_sum, w_sum = np.zeros_like(quats), np.zeros_like(origins), np.zeros(frames)
    for offset in range(-radius, radius + 1):
        other = index + offset
        inside = (other >= 0) & (other < frames)
        w = np.where(inside, np.exp(-0.5 * (offset / sigma_frames) ** 2), 0.0)
        other = np.clip(other, 0, frames - 1)
        q = quats[other]
        sign = np.where(np.sum(q * quats, axis=-1, keepdims=True) < 0, -1.0, 1.0)
        q_sum += w[:, None, None] * sign * q
        t_sum += w[:, None, None] * origins[other]
        w_sum += w
    out = flat.copy()
    out[..., :3, :3] = Rotation.from_quat(q_sum.reshape(-1, 4)).as_matrix().reshape(frames, -1, 3, 3)
    out[..., :3, 3] = t_sum / w_sum[:, None, None]
    return out.reshape((frames,) + shape + (4, 4))
