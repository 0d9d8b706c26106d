"""Object tracking: the per-frame 6D pose of a known mesh (thesis 3.3, 5.3, 6.2.1).

"With the mesh of the object available, we determine in an offline process
the object's 6d pose (translation and orientation) for each frame ... by
fitting the mesh to the observation with ICP" (5.3). Per frame the depth is
back-projected, skin-coloured points are removed (``core.skin`` on the
registered colour image), and points sampled on the mesh are registered to
the remaining points with point-to-plane ICP (``core.scanning.icp``, thesis
3.3: equation 3.5, binary weights w_i for pairs too far apart or with
inconsistent normals, coarse to fine), initialised by the previous frame's
pose; the first frame starts from its ``/object/pose`` when the recording has
one (only that frame's is read), else from a global registration (FPFH
features + RANSAC, and a set of rotations). Only the model points the camera
can see at the initial pose take part: facing the camera and not hidden by
the mesh itself (open3d ray casting).

Articulated objects (6.2.1): "for articulated objects we produce a separate
mesh for each extreme articulation" - one mesh per state (phone open /
closed, camera lens in / out); every state is fitted in every frame and the
state with the better fit is kept. The fit score is the mean of two shares
at the finest ICP distance (3 mm): visible model points with an accepted
correspondence, and observed points near the object explained by the model;
ties go to the lower RMSE; another state must score ``state_hysteresis``
better to take over. When the states' articulation values are known
(``state_articulation``), the chosen state's values are reported as the
frame's articulation.

Our additions beyond the thesis (issue #3), each measured on the committed
samples ``cup.mcap`` and ``phone.mcap`` (``benchmarks/bench_objecttracking.py``):

* Rigid prediction. Each frame's ICP starts from the constant-velocity
  prediction of the last two poses, its rotation projected onto SO(3)
  (``_rigid``): the product pose @ inv(previous) @ pose with the transpose as
  inverse doubled the rotation's departure from orthonormality every frame,
  a 3 % scale after 40 frames, which sheared the model (cup.mcap: 12 degrees
  median error before, 0.1 after). A step larger than ``max_step_deg`` /
  ``max_step`` is not extrapolated (a corrected jump would flip back).
* Occlusion by what the camera sees (``ImageTarget``): a model point whose
  pixel shows a surface more than ``occlusion_margin`` in front of it is
  hidden (by the hand) and gets no pair, the line-of-sight test of the
  thesis's ICP variant [Jaeggli and Van Gool 2003] used as a weight. The
  samples' pale hands are not skin to the Jones & Rehg detector (p(skin|c)
  0.2 to 0.4 < 0.5), so this, not skin removal, keeps the hand from pulling
  the model there.
* Weak motion prior: every model point is also pulled towards where the
  prediction puts it with weight ``motion_prior`` (0.01 against 1 for a data
  pair); it holds only directions the data leave free (a symmetric cup's turn
  about its axis while the fingers hide the handle).
* Coarse stages free of the prior (``free_coarse``): the prior's pull towards
  a lagging prediction kept ICP from sliding a lifted cup along its weakly
  observed axis (from 5 to 40 mm off, it stayed there; without the prior it
  converged to 0.3 mm), so the coarse stages run without it and the
  refinement's prior keeps the prediction's rotation about the centre the
  data gave (a faster 90-frame cup capture: worst translation 23 -> 7 mm).
* Hold instead of guess: while tracking, a fit under ``hold_ratio`` of the
  recent fitness is first retried with the coarser stages
  ``retry_distances``; if that fails too the frame keeps the prediction
  (method "held"); after ``max_hold`` held frames, or when not tracking, a fit
  under ``lost_fitness`` is re-initialised by global registration.
* Transitions (``between``): the thesis has no registration while an
  articulated object moves between its states. Given meshes of articulations
  between the two states (``articulation_path``: 24 evenly spaced from a
  ``core.objects`` model), they form a chain with the states at its ends;
  every frame the current mesh and both states are fitted fully, the
  current mesh's ``chain_window`` neighbours either side are ranked by a
  short ICP (walking on while the best lies at the window's end, so a fast
  lid is followed), and the best ranked is fitted fully and competes too.
  (Fitting the states only by the short ICP let a 150-frame phone capture
  lock onto a wrong in-between fit, 19 degrees off, for its whole open phase.) A frame fitted
  best by an in-between mesh reports the nearer state and that mesh's
  articulation. Without it the phone sample's closing was lost for good
  (frames 208 to 239, 110 degrees); with it the worst frame is 5 degrees.
* Reproducible runs: the ICP step is solved in numpy
  (``core.scanning.point_to_plane_step``), not by open3d's estimation, whose
  threaded sums changed the last bits run to run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import HoiError, InvalidInputError
from .scanning import (Cloud, ScanSettings, Target, _calibration_K, _invert, correspondences,
                       frame_cloud, frame_depth, global_registration, icp)


@dataclass
class TrackSettings(ScanSettings):
    """ScanSettings plus the tracker's own values."""

    model_voxel: float = 0.002        # spacing of the points sampled on the mesh
    icp_distances: tuple = (0.01, 0.005, 0.003)   # frame to frame: motion under 1 cm
    icp_iterations: int = 10
    lost_fitness: float = 0.3         # below: re-initialise by global registration
    state_hysteresis: float = 0.02    # another state must score this much better to switch
    max_step_deg: float = 15.0        # a frame-to-frame turn beyond this is no velocity to extrapolate
    max_step: float = 0.02            # nor a move beyond this (m)
    motion_prior: float = 0.01        # weight of the constant-velocity prior per model point
    hold_ratio: float = 0.7           # while tracking, a best fitness under this share of the
                                      # recent fitness (a running mean) holds the last pose
    max_hold: int = 30                # ... for at most this many frames, then global registration
    occlusion_margin: float = 0.005   # a model point this far behind the observed depth at its
                                      # pixel is hidden by something in front (the hand): no pair
    free_coarse: bool = True          # coarse ICP stages without the motion prior (see _fit_state)
    retry_distances: tuple = (0.05, 0.03, 0.02)  # a poor fit is retried with these stages first
    chain_window: int = 2             # meshes between the states: this many either side of the
                                      # current one are ranked every frame (more while the best
                                      # lies at the window's end)


@dataclass
class TrackResult:
    """What :func:`track_frames` returns.

    poses (F, 4, 4): object frame -> camera (NaN where lost); states: per frame the state name
    (None where lost); fitness (F,), rmse (F,) m of the chosen state; scores {state: (F,)};
    articulation: per frame a dict or None; methods: per frame "given", "global", "icp", "lost";
    warnings: list of str.
    """

    poses: np.ndarray
    states: list
    fitness: np.ndarray
    rmse: np.ndarray
    scores: dict
    articulation: list
    methods: list
    warnings: list = field(default_factory=list)


class ImageTarget(Target):
    """A frame's object points (:class:`core.scanning.Target`) with the frame's depth image:
    :meth:`match` drops the pairs of model points hidden behind what the camera sees at their
    pixel (the observed depth nearer than the model point by more than the occlusion margin, or
    than the stage's distance when that is larger). A hand in front of the object, also where the
    skin detector misses it, then neither pulls the model points it hides nor counts against
    them (thesis 3.3's binary weight w_i, with the line of sight of [Jaeggli and Van Gool 2003])."""

    def __init__(self, cloud: Cloud, depth, K, margin: float):
        super().__init__(cloud)
        self.depth = np.asarray(depth, dtype=np.float64)
        self.K = K
        self.margin = margin

    def hidden(self, points, margin: float) -> np.ndarray:
        """(N,) bool: camera-frame ``points`` (N, 3) m behind the observed depth by > margin."""
        height, width = self.depth.shape
        z = np.maximum(points[:, 2], 1e-9)
        u = np.rint(self.K[0, 0] * points[:, 0] / z + self.K[0, 2]).astype(np.int64)
        v = np.rint(self.K[1, 1] * points[:, 1] / z + self.K[1, 2]).astype(np.int64)
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        observed = np.full(len(points), np.nan)
        observed[inside] = self.depth[v[inside], u[inside]]
        with np.errstate(invalid="ignore"):
            return np.isfinite(observed) & (observed > 0) & (observed < z - margin)

    def match(self, moved: Cloud, max_distance: float, normal_angle_deg: float):
        pairs, dist = correspondences(moved, self, max_distance, normal_angle_deg)
        if len(pairs) and self.margin > 0:
            keep = ~self.hidden(moved.points[pairs[:, 0]], max(self.margin, 0.5 * max_distance))
            pairs, dist = pairs[keep], dist[keep]
        return pairs, dist


class StateModel:
    """A state's mesh as points with outward normals (object frame), and its extent."""

    def __init__(self, name, vertices, faces, settings: TrackSettings):
        import open3d as o3d

        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        if len(vertices) == 0 or len(faces) == 0:
            raise InvalidInputError(f"mesh of state {name!r} has no triangles")
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                         o3d.utility.Vector3iVector(faces.astype(np.int32)))
        area = mesh.get_surface_area()
        if not area > 0:
            raise InvalidInputError(f"mesh of state {name!r} has no area")
        mesh.compute_triangle_normals()
        count = int(min(200000, max(2000, 4 * area / settings.model_voxel ** 2)))
        o3d.utility.random.seed(settings.seed)
        dense = mesh.sample_points_uniformly(count, use_triangle_normal=True)
        sparse = dense.voxel_down_sample(settings.model_voxel)
        normals = np.asarray(sparse.normals)
        normals = normals / (np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12)
        self.name = name
        self.cloud = Cloud(np.asarray(sparse.points).copy(), normals)
        self.centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        self.radius = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)) / 2)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(vertices.astype(np.float32), faces.astype(np.uint32))
        self.scenes = [self.scene]       # a point is visible when no mesh of these hides it
        self.o3d = o3d
        self.min_cos_view = math.cos(math.radians(settings.max_view_angle_deg))

    def visible(self, pose, camera=None) -> Cloud:
        """The model points seen by the camera at ``pose`` (object frame): facing the camera at
        most ``max_view_angle_deg`` from the line of sight (as the scan's points) and not hidden
        by another part of the mesh (ray casting); with ``camera`` (K, width, height), also
        inside the image."""
        eye = _invert(pose)[:3, 3]                      # the camera centre in the object frame
        ray = self.cloud.points - eye
        cos_view = -np.sum(ray * self.cloud.normals, axis=1) / (np.linalg.norm(ray, axis=1) + 1e-12)
        facing = cos_view > self.min_cos_view      # as the scan: no grazing points
        if camera is not None:
            K, width, height = camera
            p = self.cloud.points @ pose[:3, :3].T + pose[:3, 3]
            z = np.maximum(p[:, 2], 1e-9)
            u = K[0, 0] * p[:, 0] / z + K[0, 2]
            v = K[1, 1] * p[:, 1] / z + K[1, 2]
            facing &= (p[:, 2] > 0) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
        if facing.sum() < 20:
            return self.cloud
        points, normals, ray = self.cloud.points[facing], self.cloud.normals[facing], ray[facing]
        rays = np.concatenate([np.broadcast_to(eye, ray.shape), ray], axis=1).astype(np.float32)
        tolerance = 0.002 / (np.linalg.norm(ray, axis=1) + 1e-12)
        seen = np.zeros(len(points), dtype=bool)
        for scene in self.scenes:
            hit = scene.cast_rays(self.o3d.core.Tensor(rays))["t_hit"].numpy()
            seen |= hit >= 1.0 - tolerance
        if seen.sum() < 20:
            return Cloud(points, normals)
        return Cloud(points[seen], normals[seen])

    def flip_normals(self):
        self.cloud = Cloud(self.cloud.points, -self.cloud.normals)


def _scan_share(model: StateModel, pose, scan: Target, distance, radius) -> float:
    """Share of the observed points within ``radius`` of the object's centre that lie within
    ``distance`` of the model at ``pose``."""
    from scipy.spatial import cKDTree

    centre = pose[:3, :3] @ model.centre + pose[:3, 3]
    near = scan.tree.query_ball_point(centre, radius)
    if len(near) == 0:
        return 0.0
    points = scan.cloud.points[near]
    moved = model.cloud.transformed(pose)
    dist, _ = cKDTree(moved.points).query(points, distance_upper_bound=distance)
    return float(np.mean(np.isfinite(dist)))


@dataclass
class _Fit:
    pose: np.ndarray
    fitness: float
    rmse: float
    share: float
    method: str

    @property
    def score(self) -> float:
        return 0.5 * (self.fitness + self.share)


def _fit_state(model: StateModel, scan: Target, init, settings: TrackSettings, radius, method,
               camera=None, prior=None, distances=None, quick=False):
    """ICP from ``init``; with ``prior`` (the constant-velocity prediction), the motion prior
    of ``settings.motion_prior`` holds the directions the data leave free. ``quick``: one short
    ICP (the finer two stages, 5 iterations each) without the refinement, to rank meshes."""
    weight = settings.motion_prior if prior is not None else 0.0
    source = model.visible(init, camera)
    if quick:
        result = icp(source, scan, init, settings, distances=settings.icp_distances[-2:],
                     iterations=5, prior_weight=weight, prior_pose=prior)
        share = _scan_share(model, result.transform, scan, settings.icp_distances[-1], radius)
        return _Fit(result.transform, result.fitness, result.rmse, share, method)
    if settings.free_coarse and prior is not None:
        # the coarse stages without the prior, which would hold a lagging prediction along
        # weakly observed directions (a lifted cup along its axis); the refinement's prior then
        # keeps the prediction's rotation about where the data put the object's centre
        result = icp(source, scan, init, settings, distances=distances)
        centre = result.transform[:3, :3] @ model.centre + result.transform[:3, 3]
        prior = np.array(prior, dtype=np.float64)
        prior[:3, 3] = centre - prior[:3, :3] @ model.centre
    else:
        result = icp(source, scan, init, settings, distances=distances, prior_weight=weight,
                     prior_pose=prior)
    # refine with the visibility of the fitted pose
    source = model.visible(result.transform, camera)
    result = icp(source, scan, result.transform, settings, distances=settings.icp_distances[-2:],
                 prior_weight=weight, prior_pose=prior)
    share = _scan_share(model, result.transform, scan, settings.icp_distances[-1], radius)
    return _Fit(result.transform, result.fitness, result.rmse, share, method)


def _global_fit(model: StateModel, scan: Target, settings: TrackSettings, radius, camera=None):
    """Global initialisation: candidates from FPFH + RANSAC (open3d) and from the 60 rotations
    of the icosahedral group placed at the observed points' centroid (set back by half the
    object's radius along the line of sight, since only the front is seen); each is refined by a
    short ICP, the four best by the full one; the best score wins."""
    from scipy.spatial.transform import Rotation

    candidates = [global_registration(model.cloud, scan.cloud, voxel=max(0.004, model.radius / 10),
                                      settings=settings)]
    centroid = scan.cloud.points.mean(axis=0)
    centroid = centroid + 0.5 * model.radius * centroid / (np.linalg.norm(centroid) + 1e-12)
    for rotation in Rotation.create_group("I").as_matrix():
        candidate = np.eye(4)
        candidate[:3, :3] = rotation
        candidate[:3, 3] = centroid - rotation @ model.centre
        candidates.append(candidate)
    quick = []
    for candidate in candidates:
        result = icp(model.visible(candidate, camera), scan, candidate, settings,
                     distances=(0.03, 0.015), iterations=6)
        share = _scan_share(model, result.transform, scan, 0.005, radius)
        quick.append((result.fitness + share, result.transform))
    quick.sort(key=lambda item: -item[0])
    fits = [_fit_state(model, scan, transform, settings, radius, "global", camera)
            for _, transform in quick[:4]]
    return max(fits, key=lambda fit: (fit.score, -fit.rmse))


def _step_angle(transform) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(transform[:3, :3]) - 1) / 2))))


def _predict(pose, previous_pose, settings: TrackSettings):
    """The constant-velocity prediction from the last two poses; the last pose when their
    difference is no plausible motion (a jump, e.g. a symmetric flip corrected: extrapolating it
    would flip the next frame back)."""
    if previous_pose is None:
        return pose
    step = pose @ _invert(previous_pose)
    if _step_angle(step) > settings.max_step_deg or np.linalg.norm(step[:3, 3]) > settings.max_step:
        return pose
    return _rigid(step @ pose)


def _rigid(transform):
    """``transform`` with its rotation block projected onto the nearest rotation (SVD): the
    constant-velocity product pose @ inv(previous) @ pose, with the transpose as the inverse,
    doubles a rotation's departure from orthonormality every frame (measured: 1e-4 after 30
    frames, a 3 % scale after 40), which shears the model and breaks the error measure."""
    u, _, vt = np.linalg.svd(transform[:3, :3])
    out = np.array(transform, dtype=np.float64)
    out[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return out


def articulation_path(model, steps: int = 12) -> list:
    """Meshes of ``steps`` articulations evenly between the two extreme states of an articulated
    ``core.objects.ObjectModel`` (its ``states()`` and ``mesh(articulation)``), in order from
    the first state to the second: ``[(articulation dict, (vertices (V, 3) m, faces (T, 3))),
    ...]``; empty for a rigid object or one without exactly two states. For
    :func:`track_frames`' ``between``."""
    states = model.states()
    if steps <= 0 or len(states) != 2:
        return []
    (_, first), (_, second) = states.items()
    if not first or set(first) != set(second):
        return []
    path = []
    for k in range(1, steps + 1):
        t = k / (steps + 1)
        values = {name: (1 - t) * first[name] + t * second[name] for name in first}
        vertices, faces, _ = model.mesh(values)
        path.append((values, (vertices, faces)))
    return path


def _orient_normals(models, scan: Target, pose, settings):
    """Meshes wound inside out (e.g. some scanned meshes) get their normals flipped: the sign
    with more accepted correspondences at the first pose wins."""
    for model in models:
        moved = model.cloud.transformed(pose)
        as_is, _ = correspondences(moved, scan, settings.icp_distances[1], settings.normal_angle_deg)
        flipped, _ = correspondences(Cloud(moved.points, -moved.normals), scan,
                                     settings.icp_distances[1], settings.normal_angle_deg)
        if len(flipped) > 1.5 * max(len(as_is), 1):
            model.flip_normals()


def track_frames(frames, calibration, meshes: dict, settings: TrackSettings | None = None,
                 state_articulation: dict | None = None, use_skin: bool = True,
                 total: int | None = None, source: str = "the recording", between=None,
                 sink: list | None = None):
    """Track a known (possibly articulated) mesh through frames; a generator yielding
    ``(step, total, label)`` and returning a :class:`TrackResult`.

    frames : iterable of objects with ``.depth`` (H, W) m, ``.color`` (H, W, 3) uint8 or None,
        ``.object_pose`` (4, 4) or None (only the first frame's is read, as the initial pose)
    meshes : {state name: (vertices (V, 3) m, faces (T, 3))} in the object frame; one entry for
        a rigid object
    state_articulation : {state name: {articulation name: value}} where known
    between : with two states, ``[(articulation dict, (vertices, faces)), ...]`` of
        articulations between them, ordered from the first state of ``meshes`` to the second
        (:func:`articulation_path`): they bridge the transitions; a frame fitted best by one
        reports the nearer state and that articulation
    sink : a list that gets each frame's ``(pose (4, 4), state, articulation, method)`` as soon
        as the frame is done (a caller that may stop the job keeps the frames tracked so far)
    """
    settings = settings or TrackSettings()
    if not meshes:
        raise InvalidInputError("object tracking needs at least one mesh")
    K, width, height = _calibration_K(calibration)
    camera = (K, width, height)
    names = list(meshes)
    # the chain: the states, with the meshes between them in order when given (two states only)
    chain = [StateModel(name, *meshes[name], settings) for name in names]
    for model, name in zip(chain, names):
        model.state = name
        model.values = dict(state_articulation[name]) if state_articulation and \
            name in state_articulation else None
    if between and len(names) == 2:
        steps = []
        for k, (values, (vertices, faces)) in enumerate(between):
            step = StateModel(f"{names[0]}->{names[1]} {k + 1}", vertices, faces, settings)
            step.state = names[0] if k + 1 < (len(between) + 1) / 2 else names[1]
            step.values = dict(values)
            steps.append(step)
        chain = [chain[0]] + steps + [chain[1]]
    extremes = [0, len(chain) - 1] if len(names) == 2 else list(range(len(chain)))
    radius = 1.3 * max(m.radius for m in chain)
    poses, states, fitness, rmse, arts, methods, warnings = [], [], [], [], [], [], []
    scores = {name: [] for name in names}
    pose, current, previous_pose = None, None, None
    count = 0
    oriented = False
    held, reference = 0, None

    def self_fit(i, scan, init, method, prior, pose, held, reference):
        """Mesh ``i`` fitted from ``init``: a wide retry on a poor fit, global registration when
        lost."""
        model = chain[i]
        if init is None:
            return _global_fit(model, scan, settings, radius, camera)
        fit = _fit_state(model, scan, init, settings, radius, method, camera, prior)
        if method == "icp" and fit.fitness < settings.hold_ratio * (reference or 1.0):
            # far from the prediction (a fast move, data lost to motion artefacts): coarser
            # stages first
            wide = _fit_state(model, scan, init, settings, radius, method, camera, None,
                              distances=settings.retry_distances + tuple(settings.icp_distances))
            if wide.score > fit.score:
                fit = wide
        if fit.fitness < settings.lost_fitness and (pose is None or held >= settings.max_hold):
            again = _global_fit(model, scan, settings, radius, camera)
            if again.score > fit.score:
                fit = again
        return fit

    def record(chosen_pose, index, fit, error, method):
        poses.append(chosen_pose.copy())
        states.append(chain[index].state if index is not None else None)
        fitness.append(fit), rmse.append(error), methods.append(method)
        values = chain[index].values if index is not None else None
        arts.append(dict(values) if values is not None else None)
        if sink is not None:
            sink.append((poses[-1], states[-1], arts[-1], method))

    for index, frame in enumerate(frames):
        count += 1
        yield index, total, f"tracking frame {index}"
        depth = frame_depth(frame, index, source, (height, width), "tracking")
        cloud, _ = frame_cloud(depth, K, settings, getattr(frame, "color", None), use_skin)
        fits, extreme_scores = {}, {}
        if len(cloud) >= settings.min_points:
            scan = ImageTarget(cloud, depth, K, settings.occlusion_margin)
            if pose is None:
                given = getattr(frame, "object_pose", None) if index == 0 else None
                if given is not None:
                    init, method = np.asarray(given, dtype=np.float64), "given"
                else:
                    init, method = None, "global"
            else:
                init, method = _predict(pose, previous_pose, settings), "icp"
            if init is not None and not oriented:
                _orient_normals(chain, scan, init, settings)
                oriented = True
            prior = init if method == "icp" and held == 0 and settings.motion_prior > 0 else None
            # every state each frame (6.2.1); with a chain (meshes between the states), also the
            # current mesh fully and its neighbours by a quick fit, the best of those fully
            if len(chain) == len(names) or current is None or init is None:
                full = list(range(len(chain))) if len(chain) == len(names) else list(extremes)
            else:
                full = sorted({current, *extremes})
            for i in full:
                fits[i] = self_fit(i, scan, init, method, prior, pose, held, reference)
            if len(chain) > len(names) and current is not None and init is not None:
                quick = {}

                def look(i):
                    if 0 <= i < len(chain) and i not in quick and i not in fits:
                        quick[i] = _fit_state(chain[i], scan, init, settings, radius, method,
                                              camera, prior, quick=True)

                low = max(0, current - settings.chain_window)
                high = min(len(chain) - 1, current + settings.chain_window)
                for i in list(range(low, high + 1)) + list(extremes):
                    look(i)
                while quick:
                    # walk on along the chain while its end of the window is the best
                    top = max(quick, key=lambda i: quick[i].score)
                    if top == low and low > 0:
                        low -= 1
                        look(low)
                    elif top == high and high < len(chain) - 1:
                        high += 1
                        look(high)
                    else:
                        break
                if quick:
                    top = max(quick, key=lambda i: quick[i].score)
                    if quick[top].score > fits[current].score - settings.state_hysteresis:
                        fits[top] = self_fit(top, scan, quick[top].pose, method, prior, pose, held,
                                             reference)
                    for k in extremes:
                        if k not in fits and k in quick:
                            extreme_scores[k] = quick[k].score
            if not oriented and fits:
                oriented = True
        for k, name in zip(extremes, names):
            scores[name].append(fits[k].score if k in fits else extreme_scores.get(k, 0.0))
        best = None
        if fits:
            best = min(fits, key=lambda i: (-fits[i].score, fits[i].rmse))
            if current in fits and best != current and \
                    fits[best].score < fits[current].score + settings.state_hysteresis:
                best = current
        if pose is not None and held < settings.max_hold and \
                (best is None or reference is not None and
                 fits[best].fitness < settings.hold_ratio * reference):
            # a poor fit while tracking (a heavy occlusion, motion dropout): keep the
            # constant-velocity prediction rather than jump to a global registration's guess
            held += 1
            previous_pose, pose = pose, _predict(pose, previous_pose, settings)
            record(pose, current, fits[best].fitness if best is not None else 0.0,
                   fits[best].rmse if best is not None else float("inf"), "held")
            continue
        held = 0
        if best is None or fits[best].fitness < settings.lost_fitness:
            record(np.full((4, 4), np.nan), None, fits[best].fitness if best is not None else 0.0,
                   float("inf"), "lost")
            warnings.append(f"{source}: frame {index}: the object was not found "
                            f"({len(cloud)} object points" +
                            (f", best fitness {fits[best].fitness:.2f})" if best is not None else ")"))
            pose, previous_pose, current = None, None, None
            continue
        chosen = fits[best]
        reference = chosen.fitness if reference is None else 0.8 * reference + 0.2 * chosen.fitness
        previous_pose, pose, current = pose, _rigid(chosen.pose), best
        record(pose, best, chosen.fitness, chosen.rmse, chosen.method)
    if count == 0:
        raise InvalidInputError(f"{source}: no frames to track")
    if all(m == "lost" for m in methods):
        raise HoiError(f"{source}: the object was found in no frame (no /object/pose for the first "
                       f"frame and global registration failed); check the mesh (metres, the object's "
                       f"frame) or give the first frame's /object/pose")
    return TrackResult(np.array(poses), states, np.array(fitness), np.array(rmse),
                       {n: np.array(s) for n, s in scores.items()}, arts, methods, warnings)


def track_recording(path, meshes: dict | None = None, out_path=None,
                    settings: TrackSettings | None = None, state_articulation: dict | None = None,
                    use_skin: bool = True, start: int = 0, stop: int | None = None,
                    keep_color: bool = True, source: str | None = None, between=None,
                    sink: list | None = None, first_pose=None):
    """Track the object of a recording; a generator returning a :class:`TrackResult`.

    meshes : {state: (vertices, faces)}; None: the recording's "object.ply" attachment.
    out_path : when given, write the result as a recording (see :func:`write_tracking`).
    sink : see :func:`track_frames`.
    first_pose : (4, 4) object -> camera, the initial pose of frame ``start`` instead of its
        /object/pose (e.g. where an artist placed the mesh over the points).
    """
    from .recording import open_recording

    with open_recording(path) as recording:
        if recording.frame_count == 0 or not recording.channels.get("/camera/depth"):
            raise InvalidInputError(f"{path}: the recording has no depth frames (/camera/depth); "
                                    f"object tracking needs depth")
        if meshes is None:
            attached = recording.object_mesh()
            if attached is None:
                raise InvalidInputError(f"{path}: no mesh given and the recording carries no "
                                        f"'object.ply' attachment; pass --mesh MESH.ply")
            meshes = {"object": attached}
        end = recording.frame_count if stop is None else min(stop, recording.frame_count)
        frames = recording.iter_frames(start, end)
        if first_pose is not None:
            frames = _with_first_pose(frames, np.asarray(first_pose, dtype=np.float64))
        result = yield from track_frames(frames, recording.calibration,
                                         meshes, settings, state_articulation, use_skin,
                                         total=end - start, source=str(path), between=between,
                                         sink=sink)
        result.warnings = list(recording.warnings) + result.warnings
    if out_path is not None:
        yield from write_tracking(path, out_path, result, meshes, start=start, keep_color=keep_color,
                                  source=source)
    return result


def _with_first_pose(frames, pose):
    """``frames`` (core.recording.Frame) with the first one's ``object_pose`` replaced by ``pose``."""
    import dataclasses

    for k, frame in enumerate(frames):
        yield dataclasses.replace(frame, object_pose=pose) if k == 0 else frame


def write_tracking(in_path, out_path, result: TrackResult, meshes: dict, start: int = 0,
                   keep_color: bool = True, source: str | None = None):
    """Write a tracking result as a recording: the input's calibration and /camera/depth (a
    required channel of ``shared/spec/recording.md``), its /camera/color (unless
    ``keep_color`` is False), and /object/pose and /object/articulation per frame where tracked.
    The first state's mesh is attached as "object.ply". Written to a temporary file beside
    ``out_path`` and renamed when complete. A generator (progress)."""
    from .recording import write_derived

    def per_frame(i):
        pose = result.poses[i]
        return dict(object_pose=pose if np.all(np.isfinite(pose)) else None,
                    articulation=result.articulation[i] or None)

    first = next(iter(meshes.values()))
    yield from write_derived(in_path, out_path, per_frame, len(result.poses), start=start,
                             source=source or f"hoi track-object {in_path}", keep_color=keep_color,
                             mesh=first, what="object tracking")


def pose_errors(estimated: np.ndarray, truth: np.ndarray):
    """Per-frame (rotation error (F,) degrees, translation error (F,) metres); NaN where either
    pose is missing."""
    estimated, truth = np.asarray(estimated, float), np.asarray(truth, float)
    relative = np.einsum("fji,fjk->fik", truth[:, :3, :3], estimated[:, :3, :3])
    cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1)
    rotation = np.degrees(np.arccos(cos))
    translation = np.linalg.norm(estimated[:, :3, 3] - truth[:, :3, 3], axis=1)
    return rotation, translation


__all__ = ["TrackSettings", "TrackResult", "StateModel", "ImageTarget", "articulation_path",
           "track_frames", "track_recording", "write_tracking", "pose_errors"]
