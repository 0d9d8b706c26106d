"""In-hand scanning (thesis 3.4) and the range-scan registration it shares with object tracking (3.3).

A demonstrator turns an object in front of the depth camera. Per frame the
depth is back-projected, skin-coloured points (the hand) are removed, normals
are estimated, and the scan is registered to the previous one and to the
model built so far with point-to-plane ICP; correspondences are rejected by
distance and by normal angle (thesis 3.3: weight 0 "if the distance between
two points is too large, or if their normals are not consistent"). ICP is
initialised by the previous frame's motion (constant velocity); when that
fails (low fitness: large motion) a global registration by FPFH features and
RANSAC (open3d) gives the initial coarse registration instead, as the
thesis's texture features (Harris corners and SURF) did. Registered scans are
fused into a truncated signed distance volume (open3d VoxelBlockGrid,
Curless & Levoy) in the object's frame, whose zero level set is the mesh.

Frames: ``pose`` is always object frame -> camera frame (4, 4), metres, as
``/object/pose`` in ``shared/spec/recording.md``. The scanned mesh is in the
object frame of the first frame when the recording gives that frame's
``/object/pose`` (only the first frame's pose is read), else in the camera
frame of the first scan; :class:`ScanResult` ``.frame`` says which.

Parameters (``ScanSettings``; defaults for a structured-light or synthetic
sensor of about 1 mm noise at 0.4-1 m):

- registration voxel 2 mm, normals from 12 mm neighbourhoods (max 30 points);
- ICP: distances 20 -> 10 -> 5 -> 3 mm (coarse to fine, 8 iterations each at
  most), normal angle at most 45 degrees; a fitness (inlier share of the
  scan's points at the last distance) under 0.5 triggers global registration;
- TSDF: voxel 1.5 mm, truncation 6 mm, voxels seen in at least 5 frames (at most half
  the fused frames): the hand, moving over the object, stays out; depth 0.1-2.0 m; pixels at depth jumps
  over 8 mm and at view angles over 75 degrees are not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ExportError, HoiError, InvalidInputError


@dataclass
class ScanSettings:
    """Tolerances and defaults of scanning and registration (metres, degrees)."""

    depth_min: float = 0.1
    depth_max: float = 2.0
    edge_jump: float = 0.008          # depth step to a 4-neighbour that marks an edge pixel
    max_view_angle_deg: float = 75.0  # grazing points are noisy: dropped
    skin_dilate_px: int = 2           # skin mask grown by this many pixels (mixed edge pixels)
    reg_voxel: float = 0.002          # downsampling for registration
    normal_radius: float = 0.012
    normal_max_nn: int = 30
    icp_distances: tuple = (0.02, 0.01, 0.005, 0.003)
    icp_iterations: int = 8           # per distance stage
    normal_angle_deg: float = 45.0
    point_weight: float = 0.1         # weight of the point-to-point term beside point-to-plane
    min_fitness: float = 0.5          # below: global registration
    tsdf_voxel: float = 0.0015
    tsdf_trunc: float = 0.006
    min_weight: float = 5.0           # voxels observed fewer times are not meshed (at most half the fused frames)
    min_points: int = 200             # a scan with fewer object points is skipped
    min_component_share: float = 0.02 # mesh pieces smaller than this share of the faces are removed
    seed: int = 0


@dataclass
class Cloud:
    """A point cloud with unit normals: points, normals (N, 3) float64."""

    points: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def transformed(self, transform: np.ndarray) -> "Cloud":
        rotation, translation = transform[:3, :3], transform[:3, 3]
        return Cloud(self.points @ rotation.T + translation, self.normals @ rotation.T)


@dataclass
class IcpResult:
    """transform (4, 4) source -> target; fitness: share of source points with an accepted
    correspondence at the finest distance; rmse: their point-to-plane RMS distance (m)."""

    transform: np.ndarray
    fitness: float
    rmse: float
    inliers: int
    method: str = "icp"


@dataclass
class ScanResult:
    """What :func:`scan_frames` returns.

    vertices (V, 3) m, faces (T, 3): the fused mesh in ``frame``;
    frame: "object" (first frame's /object/pose) or "first-scan" (first scan's camera frame);
    poses (F, 4, 4): mesh frame -> camera per frame (NaN where a frame could not be registered);
    fitness (F,): registration fitness per frame (1 for the first);
    used (F,) bool: frames fused; methods: per frame "first", "icp", "global", "skipped: ...";
    warnings: list of str.
    """

    vertices: np.ndarray
    faces: np.ndarray
    frame: str
    poses: np.ndarray
    fitness: np.ndarray
    used: np.ndarray
    methods: list
    warnings: list = field(default_factory=list)
    colors: np.ndarray | None = None


# ---------------------------------------------------------------------------
# per-frame points

def _o3d():
    import open3d as o3d
    return o3d


def valid_depth_mask(depth: np.ndarray, settings: ScanSettings) -> np.ndarray:
    """(H, W) bool: finite depth in range and not beside a depth jump to another valid pixel
    (mixed pixels at occluding edges); pixels beside no data are kept."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > settings.depth_min) & (d < settings.depth_max)
    filled = np.where(ok, d, np.nan)
    edge = np.zeros_like(ok)
    for axis in (0, 1):
        with np.errstate(invalid="ignore"):
            jump = np.abs(np.diff(filled, axis=axis)) > settings.edge_jump  # NaN: no jump
        if axis == 0:
            edge[1:, :] |= jump
            edge[:-1, :] |= jump
        else:
            edge[:, 1:] |= jump
            edge[:, :-1] |= jump
    return ok & ~edge


_DETECTORS: dict = {}


def skin_detector(theta: float | None = None):
    """A shared ``core.skin.SkinDetector`` (thesis 3.2) per threshold (None: the detector's
    default); built once each, its lookup table is cached."""
    if theta not in _DETECTORS:
        from .skin import SkinDetector
        _DETECTORS[theta] = SkinDetector() if theta is None else SkinDetector(theta=theta)
    return _DETECTORS[theta]


def skin_mask(color: np.ndarray | None, settings: ScanSettings | None = None,
              depth: np.ndarray | None = None) -> np.ndarray | None:
    """(H, W) bool skin pixels of a registered colour image (``core.skin.SkinDetector``: Jones &
    Rehg mixtures, rg lookup table, binary median filter), dilated by ``skin_dilate_px``;
    None when there is no colour image."""
    if color is None:
        return None
    mask = np.asarray(skin_detector().segment(color, depth), dtype=bool)
    grow = (settings or ScanSettings()).skin_dilate_px
    if grow > 0 and mask.any():
        from scipy.ndimage import binary_dilation
        mask = binary_dilation(mask, iterations=grow)
    return mask


def backproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) of the pixels in ``mask`` (pinhole K, no distortion)."""
    v, u = np.nonzero(mask)
    z = np.asarray(depth, dtype=np.float64)[v, u]
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def make_cloud(points: np.ndarray, settings: ScanSettings, voxel: float | None = None,
               viewpoint=(0.0, 0.0, 0.0), drop_grazing: bool = True) -> Cloud:
    """Downsample (voxel grid), estimate normals (open3d, oriented to ``viewpoint``) and drop
    points seen at grazing angles."""
    o3d = _o3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    voxel = settings.reg_voxel if voxel is None else voxel
    if voxel > 0:
        pcd = pcd.voxel_down_sample(voxel)
    if len(pcd.points) < 3:
        return Cloud(np.zeros((0, 3)), np.zeros((0, 3)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
        radius=settings.normal_radius, max_nn=settings.normal_max_nn))
    pcd.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64))
    pts, nrm = np.asarray(pcd.points), np.asarray(pcd.normals)
    if drop_grazing:
        ray = pts - np.asarray(viewpoint, dtype=np.float64)
        ray /= np.linalg.norm(ray, axis=1, keepdims=True) + 1e-12
        cos_view = -np.sum(ray * nrm, axis=1)
        keep = cos_view > math.cos(math.radians(settings.max_view_angle_deg))
        pts, nrm = pts[keep], nrm[keep]
    return Cloud(pts.copy(), nrm.copy())


def frame_cloud(depth, K, settings: ScanSettings, color=None, use_skin: bool = True,
                extra_mask=None):
    """A frame's object points: (Cloud in the camera frame, pixel mask (H, W) of the pixels used).

    Removes skin (``core.skin`` on ``color``) when ``use_skin``; ``extra_mask`` (H, W) bool
    restricts the pixels further (e.g. a region of interest)."""
    mask = valid_depth_mask(depth, settings)
    if use_skin:
        skin = skin_mask(color, settings, depth)
        if skin is not None:
            mask &= ~skin
    if extra_mask is not None:
        mask &= extra_mask
    points = backproject(depth, K, mask)
    return make_cloud(points, settings), mask


# ---------------------------------------------------------------------------
# registration

def _pcd(points, normals=None):
    o3d = _o3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(normals)
    return pcd


class Target:
    """A registration target: a Cloud with its k-d tree and open3d point cloud, built once.

    The interface :func:`icp` uses: ``points``, ``normals`` (M, 3) (what pair indices refer to),
    ``pcd``, ``augmented(weight)``, ``match(moved, max_distance, normal_angle_deg)`` and
    ``empty``; ``core.objecttracking.ImageTarget`` offers the same with projective matching."""

    def __init__(self, cloud: Cloud):
        from scipy.spatial import cKDTree
        self.cloud = cloud
        self.points, self.normals = cloud.points, cloud.normals
        self.tree = cKDTree(cloud.points) if len(cloud) else None
        self.pcd = _pcd(cloud.points, cloud.normals)
        self._augmented = {}

    @property
    def empty(self) -> bool:
        return self.tree is None

    def match(self, moved: Cloud, max_distance: float, normal_angle_deg: float):
        return correspondences(moved, self, max_distance, normal_angle_deg)

    def augmented(self, weight: float):
        """The target three times: with its normals, and with its two tangent directions scaled
        by sqrt(weight) (see :func:`icp`)."""
        if weight not in self._augmented:
            n = self.normals
            helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
            t1 = np.cross(n, helper)
            t1 /= np.linalg.norm(t1, axis=1, keepdims=True) + 1e-12
            t2 = np.cross(n, t1)
            root = math.sqrt(weight)
            points = np.concatenate([self.points] * 3)
            normals = np.concatenate([n, root * t1, root * t2])
            self._augmented[weight] = _pcd(points, normals)
        return self._augmented[weight]


def correspondences(source: Cloud, target: Target, max_distance: float, normal_angle_deg: float):
    """Closest-point pairs (source index, target index) kept when nearer than ``max_distance``
    and with normals within ``normal_angle_deg`` (thesis 3.3's binary weights)."""
    if target.tree is None or len(source) == 0:
        return np.zeros((0, 2), dtype=np.int32), np.zeros(0)
    dist, idx = target.tree.query(source.points, distance_upper_bound=max_distance,
                                   workers=2 if len(source) > 20000 else 1)
    ok = np.isfinite(dist)
    src = np.nonzero(ok)[0]
    tgt = idx[ok]
    cos_angle = np.sum(source.normals[src] * target.cloud.normals[tgt], axis=1)
    keep = cos_angle >= math.cos(math.radians(normal_angle_deg))
    return np.stack([src[keep], tgt[keep]], axis=1).astype(np.int32), dist[ok][keep]


def icp(source: Cloud, target: Target | Cloud, init: np.ndarray | None = None,
        settings: ScanSettings | None = None, distances=None, iterations=None,
        point_weight: float | None = None, prior_weight: float = 0.0,
        prior_pose: np.ndarray | None = None) -> IcpResult:
    """Point-to-plane ICP of ``source`` onto ``target`` with rejection by distance and normal.

    Each iteration finds closest points (k-d tree), rejects pairs beyond the stage's distance or
    with normals more than ``normal_angle_deg`` apart, and solves the linearised point-to-plane
    problem (:func:`point_to_plane_step`, open3d's formulation in numpy). Distances shrink coarse to
    fine (``icp_distances``). ``point_weight`` (default ``settings.point_weight``) adds that
    weight times the point-to-point error: the target is given twice more with its two tangent
    directions (scaled by the weight's root) as "normals", so the point-to-plane step
    minimises the plane term plus the weighted tangential term. That keeps flat, face-on surfaces
    (a phone) from sliding along themselves, where the plane term alone is blind.
    ``prior_weight`` > 0 also pulls every source point towards where ``init`` put it (the same
    construction with the three axes; ``prior_pose`` instead of ``init`` when given): a weak prior that holds the directions the data do
    not constrain (a cup's turn about its axis while its handle is hidden) and barely moves the
    others. Returns the source -> target transform."""
    settings = settings or ScanSettings()
    target = Target(target) if isinstance(target, Cloud) else target
    distances = settings.icp_distances if distances is None else distances
    iterations = settings.icp_iterations if iterations is None else iterations
    transform = np.eye(4) if init is None else np.array(init, dtype=np.float64)
    if len(source) < 6 or target.empty:
        return IcpResult(transform, 0.0, float("inf"), 0)
    weight = settings.point_weight if point_weight is None else point_weight
    anchors = None
    if prior_weight > 0:
        anchors = source.transformed(transform if prior_pose is None else prior_pose).points
    for distance in distances:
        for _ in range(iterations):
            moved = source.transformed(transform)
            pairs, _ = target.match(moved, distance, settings.normal_angle_deg)
            if len(pairs) < 6:
                break
            step = point_to_plane_step(moved.points[pairs[:, 0]], target.points[pairs[:, 1]],
                                       target.normals[pairs[:, 1]], weight,
                                       moved.points if anchors is not None else None, anchors,
                                       prior_weight)
            transform = step @ transform
            moved_by = np.linalg.norm(step[:3, 3])
            turned = math.acos(min(1.0, max(-1.0, (np.trace(step[:3, :3]) - 1) / 2)))
            if moved_by < 1e-5 and turned < 1e-5:
                break
    moved = source.transformed(transform)
    pairs, _ = target.match(moved, distances[-1], settings.normal_angle_deg)
    if len(pairs) == 0:
        return IcpResult(transform, 0.0, float("inf"), 0)
    diff = moved.points[pairs[:, 0]] - target.points[pairs[:, 1]]
    residual = np.sum(diff * target.normals[pairs[:, 1]], axis=1)
    return IcpResult(transform, len(pairs) / len(source), float(np.sqrt(np.mean(residual ** 2))),
                     len(pairs))


def _point_sums(points, errors):
    """The normal matrix (6, 6) and vector (6,) of the point-to-point residuals ``errors`` (N, 3)
    at ``points`` (N, 3): with B = [[p]x; I] (d(point)/d(rotation, translation) transposed),
    sum B B^T = [[sum(|p|^2 I - p p^T), [sum p]x], [[sum p]x^T, N I]] and sum B e =
    [sum p x e, sum e], from a few sums instead of three residuals a point."""
    total = points.sum(axis=0)
    cross = np.array([[0.0, -total[2], total[1]], [total[2], 0.0, -total[0]],
                      [-total[1], total[0], 0.0]])
    a = np.empty((6, 6))
    a[:3, :3] = np.sum(points * points) * np.eye(3) - points.T @ points
    a[:3, 3:] = cross
    a[3:, :3] = cross.T
    a[3:, 3:] = len(points) * np.eye(3)
    b = np.concatenate([np.cross(points, errors).sum(axis=0), errors.sum(axis=0)])
    return a, b


def point_to_plane_step(p, q, n, point_weight: float = 0.0, prior_points=None, anchors=None,
                        prior_weight: float = 0.0) -> np.ndarray:
    """One linearised ICP step: the (4, 4) rigid motion minimising, over pairs of points ``p``
    (K, 3) and target points ``q`` with unit normals ``n`` (K, 3),

        sum ((p - q) . n)^2 + point_weight * sum |(p - q) - ((p - q) . n) n|^2
        + prior_weight * sum |prior_points - anchors|^2

    (point-to-plane, the tangential part of point-to-point, and a pull of ``prior_points``
    (N, 3) towards ``anchors`` (N, 3)), with the rotation linearised as open3d's
    ``TransformationEstimationPointToPlane`` does (x-y-z Euler angles, R = Rz Ry Rx). Solved
    from the 6x6 normal equations in numpy: the tangential term is point-to-point minus its
    normal part, so it needs no extra residuals; open3d's estimation sums in parallel threads,
    whose order changes the last bits run to run, where this keeps a run reproducible."""
    e = p - q
    c = np.cross(p, n)
    jacobian = np.concatenate([c, n], axis=1)                        # (K, 6)
    residual = np.einsum("ij,ij->i", e, n)
    a = (1.0 - point_weight) * (jacobian.T @ jacobian)
    b = (1.0 - point_weight) * (jacobian.T @ residual)
    if point_weight > 0:
        pa, pb = _point_sums(p, e)
        a += point_weight * pa
        b += point_weight * pb
    if prior_weight > 0 and prior_points is not None:
        pa, pb = _point_sums(prior_points, prior_points - anchors)
        a += prior_weight * pa
        b += prior_weight * pb
    try:
        x = -np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        return np.eye(4)
    if not np.all(np.isfinite(x)):
        return np.eye(4)
    alpha, beta, gamma = x[:3]
    ca, sa, cb, sb, cg, sg = (math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta),
                              math.cos(gamma), math.sin(gamma))
    step = np.eye(4)
    step[:3, :3] = np.array([[cg, -sg, 0], [sg, cg, 0], [0, 0, 1]]) @ \
        np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]]) @ np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    step[:3, 3] = x[3:]
    return step


def fpfh(cloud: Cloud, voxel: float):
    """open3d FPFH features of a cloud (radius 5 voxels, max 100 neighbours)."""
    o3d = _o3d()
    return o3d.pipelines.registration.compute_fpfh_feature(
        _pcd(cloud.points, cloud.normals),
        o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))


def global_registration(source: Cloud, target: Cloud, voxel: float = 0.005,
                        settings: ScanSettings | None = None, iterations: int = 100000) -> np.ndarray:
    """A coarse source -> target transform from FPFH features matched by RANSAC (open3d), with
    edge-length, distance and normal-angle checks; the clouds are downsampled to ``voxel``."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    settings = settings or ScanSettings()
    o3d.utility.random.seed(settings.seed)

    def down(cloud):
        pcd = _pcd(cloud.points, cloud.normals).voxel_down_sample(voxel)
        # normals of the voxel means keep the original orientation (outward / towards the camera)
        pts, nrm = np.asarray(pcd.points), np.asarray(pcd.normals)
        nrm = nrm / (np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12)
        return Cloud(pts, nrm)

    src, tgt = down(source), down(target)
    if len(src) < 10 or len(tgt) < 10:
        return np.eye(4)
    result = reg.registration_ransac_based_on_feature_matching(
        _pcd(src.points, src.normals), _pcd(tgt.points, tgt.normals), fpfh(src, voxel), fpfh(tgt, voxel),
        False, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel),
         reg.CorrespondenceCheckerBasedOnNormal(math.radians(settings.normal_angle_deg))],
        reg.RANSACConvergenceCriteria(iterations, 0.999))
    return np.asarray(result.transformation)


def register(source: Cloud, target: Target, init: np.ndarray, settings: ScanSettings,
             global_target: Cloud | None = None) -> IcpResult:
    """ICP from ``init``; when its fitness is under ``min_fitness``, also from a global
    registration (FPFH + RANSAC) and keep the better of the two."""
    result = icp(source, target, init, settings)
    if result.fitness >= settings.min_fitness:
        return result
    coarse = global_registration(source, global_target or target.cloud, settings=settings)
    second = icp(source, target, coarse, settings)
    second.method = "global"
    return second if second.fitness > result.fitness else result


# ---------------------------------------------------------------------------
# the model built so far: voxel-averaged points and normals in the mesh frame

class VoxelModel:
    """Registered points averaged per voxel (a denoised model cloud for scan-to-model ICP)."""

    def __init__(self, voxel: float):
        self.voxel = voxel
        self.keys = np.zeros((0, 3), dtype=np.int64)
        self.sums = np.zeros((0, 3))
        self.nsums = np.zeros((0, 3))
        self.counts = np.zeros(0)

    def add(self, cloud: Cloud) -> None:
        keys = np.floor(cloud.points / self.voxel).astype(np.int64)
        all_keys = np.concatenate([self.keys, keys])
        unique, inverse = np.unique(all_keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        n = len(unique)
        sums = np.zeros((n, 3))
        nsums = np.zeros((n, 3))
        counts = np.bincount(inverse, weights=np.concatenate([self.counts, np.ones(len(keys))]),
                             minlength=n)
        for axis in range(3):
            sums[:, axis] = np.bincount(inverse, np.concatenate([self.sums[:, axis], cloud.points[:, axis]]), n)
            nsums[:, axis] = np.bincount(inverse, np.concatenate([self.nsums[:, axis], cloud.normals[:, axis]]), n)
        self.keys, self.sums, self.nsums, self.counts = unique, sums, nsums, counts

    def cloud(self) -> Cloud:
        if len(self.counts) == 0:
            return Cloud(np.zeros((0, 3)), np.zeros((0, 3)))
        points = self.sums / self.counts[:, None]
        normals = self.nsums / (np.linalg.norm(self.nsums, axis=1, keepdims=True) + 1e-12)
        return Cloud(points, normals)


# ---------------------------------------------------------------------------
# scanning

def _invert(transform):
    inverse = np.eye(4)
    inverse[:3, :3] = transform[:3, :3].T
    inverse[:3, 3] = -transform[:3, :3].T @ transform[:3, 3]
    return inverse


def _calibration_K(calibration):
    K = np.asarray(getattr(calibration, "K"), dtype=np.float64).reshape(3, 3)
    return K, int(calibration.width), int(calibration.height)


class _Fusion:
    """open3d's VoxelBlockGrid (tensor TSDF with voxel hashing) fed with masked depth (and colour).

    (open3d 0.20's legacy ScalableTSDFVolume extracts no surface from float depth here, so the
    tensor grid is used.)"""

    def __init__(self, K, width, height, settings: ScanSettings, with_color: bool):
        o3d = _o3d()
        o3c = o3d.core
        self.o3d, self.o3c = o3d, o3c
        self.K = o3c.Tensor(np.asarray(K, dtype=np.float64))
        self.with_color = with_color
        names, dtypes, channels = ["tsdf", "weight"], [o3c.float32, o3c.float32], [1, 1]
        if with_color:
            names.append("color"), dtypes.append(o3c.float32), channels.append(3)
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=names, attr_dtypes=dtypes, attr_channels=channels,
            voxel_size=settings.tsdf_voxel, block_resolution=8, block_count=20000,
            device=o3c.Device("CPU:0"))
        self.multiplier = settings.tsdf_trunc / settings.tsdf_voxel
        self.settings = settings

    def integrate(self, depth, mask, color, pose):
        o3d, o3c = self.o3d, self.o3c
        d = np.ascontiguousarray(np.where(mask, np.nan_to_num(depth, nan=0.0), 0.0), dtype=np.float32)
        image = o3d.t.geometry.Image(o3c.Tensor(d))
        extrinsic = o3c.Tensor(np.asarray(pose, dtype=np.float64))
        depth_max = self.settings.depth_max
        blocks = self.grid.compute_unique_block_coordinates(
            image, self.K, extrinsic, 1.0, depth_max, trunc_voxel_multiplier=self.multiplier)
        if self.with_color:
            c = color if color is not None else np.zeros(d.shape + (3,), np.uint8)
            rgb = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(c, dtype=np.float32) / 255.0))
            self.grid.integrate(blocks, image, rgb, self.K, self.K, extrinsic, 1.0, depth_max,
                                self.multiplier)
        else:
            self.grid.integrate(blocks, image, self.K, extrinsic, 1.0, depth_max, self.multiplier)

    def mesh(self, frames: int):
        threshold = max(1.0, min(self.settings.min_weight, 0.5 * frames))
        tmesh = self.grid.extract_triangle_mesh(weight_threshold=threshold)
        mesh = tmesh.to_legacy()
        mesh.remove_duplicated_vertices()
        mesh.remove_degenerate_triangles()
        mesh.remove_unreferenced_vertices()
        faces = np.asarray(mesh.triangles)
        if len(faces):
            clusters, counts, _ = mesh.cluster_connected_triangles()
            clusters, counts = np.asarray(clusters), np.asarray(counts)
            small = counts[clusters] < self.settings.min_component_share * len(faces)
            mesh.remove_triangles_by_mask(small)
            mesh.remove_unreferenced_vertices()
        colors = np.asarray(mesh.vertex_colors) if self.with_color and mesh.has_vertex_colors() else None
        return np.asarray(mesh.vertices).copy(), np.asarray(mesh.triangles).copy(), colors


def _largest_cluster_sphere(cloud: Cloud, settings: ScanSettings):
    """(centre (3,), radius) of the largest connected cluster of a scan (open3d DBSCAN, 3 voxels),
    the radius grown by a fifth and 1 cm."""
    labels = np.asarray(_pcd(cloud.points).cluster_dbscan(eps=3 * settings.reg_voxel, min_points=5))
    if labels.max(initial=-1) < 0:
        points = cloud.points
    else:
        largest = np.bincount(labels[labels >= 0]).argmax()
        points = cloud.points[labels == largest]
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    return centre, 1.2 * float(np.linalg.norm(points - centre, axis=1).max()) + 0.01


def scan_frames(frames, calibration, settings: ScanSettings | None = None, use_skin: bool = True,
                total: int | None = None, source: str = "the recording"):
    """In-hand scanning of a sequence of frames; a generator yielding ``(step, total, label)``
    and returning a :class:`ScanResult`.

    frames : iterable of objects with ``.depth`` (H, W) metres (NaN = no data), ``.color``
        (H, W, 3) uint8 or None, ``.object_pose`` (4, 4) or None (only the first frame's is read)
    calibration : with ``.K`` (3, 3), ``.width``, ``.height``
    """
    settings = settings or ScanSettings()
    K, width, height = _calibration_K(calibration)
    model = VoxelModel(settings.reg_voxel)
    fusion = None
    poses, fitness, used, methods, warnings = [], [], [], [], []
    frame_kind = None
    previous = None          # (Target of the previous scan in its camera frame, its pose)
    before = None            # the pose before the previous one (constant-velocity prediction)
    count = 0
    roi = None               # (centre in the first scan's camera frame / mesh frame, radius)
    for index, frame in enumerate(frames):
        count += 1
        yield index, total, f"scanning frame {index}"
        depth = frame_depth(frame, index, source, (height, width), "scanning")
        color = getattr(frame, "color", None)
        cloud, mask = frame_cloud(depth, K, settings, color, use_skin)
        if len(cloud) >= settings.min_points:
            # region of interest: the object is the largest connected cluster of the first scan;
            # later scans keep what lies within its extent around its predicted place (hand
            # points the skin detector missed, and anything else in view, stay out)
            if roi is None or previous is None:
                roi = _largest_cluster_sphere(cloud, settings)
                centre_cam = roi[0]
            else:
                last_pose = previous[1]
                guess = last_pose if before is None else last_pose @ _invert(before) @ last_pose
                centre_cam = guess[:3, :3] @ roi[0] + guess[:3, 3]
            keep = np.linalg.norm(cloud.points - centre_cam, axis=1) <= roi[1]
            cloud = Cloud(cloud.points[keep], cloud.normals[keep])
        if fusion is None:
            fusion = _Fusion(K, width, height, settings, color is not None)
        if len(cloud) < settings.min_points:
            poses.append(np.full((4, 4), np.nan)), fitness.append(0.0), used.append(False)
            methods.append(f"skipped: {len(cloud)} object points")
            continue
        if frame_kind is None:
            given = getattr(frame, "object_pose", None)
            pose = np.asarray(given, dtype=np.float64) if given is not None else np.eye(4)
            frame_kind = "object" if given is not None else "first-scan"
            fit, method = 1.0, "first"
        else:
            last_target, last_pose = previous
            predicted = last_pose if before is None else last_pose @ _invert(before) @ last_pose
            # 1) consecutive scans: this scan (camera k) onto the previous (camera k-1)
            init = last_pose @ _invert(predicted)
            step = register(cloud, last_target, init, settings)
            pose = _invert(step.transform) @ last_pose
            # 2) refine against the model built so far (mesh frame), limits drift
            model_target = Target(model.cloud())
            refined = icp(cloud, model_target, _invert(pose), settings, distances=settings.icp_distances[-2:])
            if refined.fitness >= min(step.fitness, settings.min_fitness) or refined.fitness > 0.8:
                pose = _invert(refined.transform)
                fit, method = refined.fitness, step.method
            else:
                fit, method = step.fitness, step.method
            if fit < settings.min_fitness * 0.6:
                poses.append(np.full((4, 4), np.nan)), fitness.append(fit), used.append(False)
                methods.append(f"skipped: registration fitness {fit:.2f}")
                warnings.append(f"{source}: frame {index} could not be registered (fitness {fit:.2f}); "
                                f"it is left out of the mesh")
                continue
        if frame_kind is not None and roi is not None and len(roi) == 2:
            roi = (_invert(pose)[:3, :3] @ roi[0] + _invert(pose)[:3, 3], roi[1], "mesh")
        centre = pose[:3, :3] @ roi[0] + pose[:3, 3]
        v_, u_ = np.nonzero(mask)
        pixels = backproject(depth, K, mask)
        far = np.linalg.norm(pixels - centre, axis=1) > roi[1]
        mask = mask.copy()
        mask[v_[far], u_[far]] = False
        fusion.integrate(depth, mask, color, pose)
        model.add(cloud.transformed(_invert(pose)))
        before = previous[1] if previous is not None else None
        previous = (Target(cloud), pose)
        poses.append(pose), fitness.append(fit), used.append(True), methods.append(method)
    if count == 0:
        raise InvalidInputError(f"{source}: no frames to scan")
    if fusion is None or not any(used):
        raise HoiError(f"{source}: no frame had enough object points to scan "
                       f"(at least {settings.min_points} non-skin depth points between "
                       f"{settings.depth_min} and {settings.depth_max} m)")
    yield count, total, "extracting the mesh"
    vertices, faces, colors = fusion.mesh(int(sum(used)))
    if len(faces) == 0:
        raise HoiError(f"{source}: the fused volume holds no surface; nothing to write")
    return ScanResult(vertices, faces, frame_kind, np.array(poses), np.array(fitness),
                      np.array(used), methods, warnings, colors)


def scan_recording(path, settings: ScanSettings | None = None, use_skin: bool = True,
                   start: int = 0, stop: int | None = None, step: int = 1):
    """:func:`scan_frames` over a recording (``core.recording.open_recording``); a generator."""
    from .recording import open_recording

    with open_recording(path) as recording:
        if recording.frame_count == 0 or not recording.channels.get("/camera/depth"):
            raise InvalidInputError(f"{path}: the recording has no depth frames (/camera/depth); "
                                    f"scanning needs depth")
        end = recording.frame_count if stop is None else min(stop, recording.frame_count)
        total = max(0, (end - start + step - 1) // step)
        result = yield from scan_frames(recording.iter_frames(start, stop, step), recording.calibration,
                                        settings, use_skin, total=total, source=str(path))
        result.warnings = list(recording.warnings) + result.warnings
        return result




def frame_depth(frame, index: int, source: str, shape: tuple[int, int], job: str) -> np.ndarray:
    """The (H, W) depth of ``frame``; InvalidInputError naming the frame if it is missing or
    not of the calibration's ``shape`` (``job`` names what needs it, e.g. "scanning")."""
    depth = getattr(frame, "depth", None)
    if depth is None:
        raise InvalidInputError(f"{source}: frame {index} has no depth image; {job} needs depth")
    depth = np.asarray(depth)
    if depth.shape != shape:
        raise InvalidInputError(f"{source}: frame {index}: depth is {depth.shape[1]}x{depth.shape[0]}, "
                                f"the calibration says {shape[1]}x{shape[0]}")
    return depth


def write_mesh_ply(path, vertices, faces, colors=None) -> None:
    """Write a mesh as binary PLY (metres), atomically (temporary file, then rename)."""
    import trimesh

    target = Path(path)
    if not target.parent.is_dir():
        raise ExportError(f"{path}: the folder {target.parent} does not exist; create it or choose another path")
    if target.suffix.lower() != ".ply":
        raise ExportError(f"{path}: choose a .ply file name")
    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    if colors is not None and len(colors) == len(vertices):
        mesh.visual.vertex_colors = np.clip(np.asarray(colors) * 255, 0, 255).astype(np.uint8)
    from .files import write_atomic

    write_atomic(target, lambda fh: fh.write(mesh.export(file_type="ply")))


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (T, 3)) of a PLY/OBJ/STL mesh file; clear errors for a missing,
    unreadable or empty file."""
    import trimesh
    from .errors import FileFormatError

    file = Path(path)
    if not file.is_file():
        raise FileFormatError(f"{path}: mesh file not found")
    if file.stat().st_size == 0:
        raise FileFormatError(f"{path}: the mesh file is empty")
    try:
        mesh = trimesh.load(str(file), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for bad files
        raise FileFormatError(f"{path}: not a readable mesh ({exc})") from None
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise FileFormatError(f"{path}: the mesh has no triangles")
    if not np.all(np.isfinite(vertices)):
        raise FileFormatError(f"{path}: the mesh has NaN or infinite vertex coordinates")
    return vertices, faces
