"""Grasp metrics and the grasp file (thesis 5.5-5.6, issue #5 "Metrics"; shared/spec/grasp.md).

The thesis judges its synthesized grasps by eye (figures 5.14-5.17: "the
selected grasp", "intersection constraints are strongly violated"); its only
quantitative notion of a bad grasp is the intersection term of equation 5.8,
``d_inter = max(0, -(d_min - d))`` from a sample's distance to the mesh. Here
the grasps (synthesized in issue #5, animated per frame in issue #6) are
measured on the skinned hand mesh of ``core.handmesh`` (the synthetic hand of
thesis 3.5.2, which the thesis renders its grasps with, figures 5.14e, 5.15e)
against the object's closed mesh:

``max_penetration_mm``
    The deepest point of either surface inside the other, millimetres:
    ``max(max over hand vertices of -sdf_object, max over object vertices of
    -sdf_hand, 0)``. The second term (object vertices inside the hand mesh;
    only those within the hand's bounding box are tested) catches thin object
    features that pass between hand vertices (median hand edge 2.5 mm): in
    the medium-cup grasp of ``core.scenarios.cup_grasp`` as first authored,
    the cup's rim lay 7.9 mm deep in the thumb's pad (confirmed by the
    generalized winding number) while no hand vertex was deeper than 2.0 mm
    in the cup (it has been re-authored since: 0.25 mm).
    Both terms are vertex samples: a face of one crossing a face of the other
    between vertices can still be under-estimated by a fraction of the
    edge lengths.
``penetration_volume_cm3``, ``voxel_mm``
    The volume inside both the hand mesh and the object, cm^3, counted on
    voxels of ``voxel`` metres (1 mm by default; reported as ``voxel_mm``)
    over the overlap of the two bounding boxes: a voxel counts when its centre
    is inside both. The grid is anchored at the overlap box's lower corner.
    Evaluated coarse to fine (an octree walk): cells of S x S x S voxels (S a
    power of two, at most ``TOP_CELLS`` cells at the top) are kept while the
    signed distance of both meshes at the cell's centre is under the cell's
    half diagonal, then split into 8; at S = 1 the voxel centres are tested
    for inside (the object first, the hand only where inside the object).
    Distances are true Euclidean distances, so a dropped cell lies wholly
    outside one mesh: the pruning never changes the count. Checked against an
    independent Monte Carlo estimate with the generalized winding number
    (400 000 samples): authored cup grasps 0.025 and 2.09 cm^3 (0.5 mm
    voxels) against 0.024 and 2.05 cm^3; and in the tests against the
    analytic volume of a hand sunk into a box.
``contact_mm``
    For every segment named in ``contact_segments``, the distance of its skin
    (the hand-mesh vertices whose largest skin weight is that segment) to the
    object's surface, millimetres: ``max(0, min over those vertices of
    sdf_object)``, i.e. the smallest unsigned distance when the skin is
    outside and 0 when it touches or penetrates (penetration is reported by
    the penetration metrics, not here).
``anatomical_violation_deg``
    The largest angle outside the soft joint ranges of
    shared/spec/hand-model.md, degrees: the joint angles of
    ``core.kinematics.inverse_kinematics`` (the relative rotation of every
    child segment in its parent, decomposed flex/abd/twist), their
    ``core.kinematics.limit_excess``, maximum over all 15 x 3 DoFs. Hinge
    joints have an abduction range of 0..0, so an abducted hinge counts as
    its abduction (as in the tracker's soft-limit penalty). Gaps between
    segments (root offsets) are not angles and are not counted.
``finger_overlap_mm``
    The deepest overlap of two different fingers' swept spheres
    (``core.grasp.finger_overlap``), millimetres: the thesis's "strong
    self-intersection of two fingers" (figure 5.16), which the hand-object
    metrics do not see. Flagged grasps of the benchmark overlap by 4.2-5.0 mm,
    valid ones by at most 0.4 mm (docs/grasp.md).

Inside and outside (choices the thesis leaves open):

* Object: ``ObjectSurface`` splits the mesh into its connected components
  (closed shells) and builds one ``open3d.t.geometry.RaycastingScene`` over
  the whole mesh (unsigned distances, closest points) and, for a mesh of
  several shells, one per shell (inside/outside by ray parity,
  ``compute_occupancy`` with ``NSAMPLES`` rays voting, because a ray from a
  grid point can pass through an edge of an axis-aligned face). A point is
  inside when it is inside any shell; its signed distance is then minus the
  largest distance to a shell containing it, else the unsigned distance:
  the minimum of the shells' signed distances (CSG union). This is exact
  outside the object and wherever the nearest surface belongs to the union's
  boundary, and a lower bound on the depth where shells overlap (the sample
  cups' handle ends are embedded in the cup wall, where one parity test over
  both shells would say "outside"). Winding does not matter. Occupancy costs
  about a tenth of a distance query, so ``grasp_metrics`` computes distances
  only where it needs them (points inside, contact segments' skin, cells
  near both surfaces).
* Hand: one RaycastingScene of the skinned hand mesh, built per call (16 758
  triangles: a few milliseconds), inside by ray parity. Where the skinned
  mesh overlaps itself (a curled finger pressed into its neighbour or the
  palm; linear blend skinning does not prevent it) the parity is even and
  such points count as outside the hand: the volume and the object-vertex
  depth may be under-estimated there. On the authored cup grasps parity and
  the winding number agree at every sample inside the cup. The hand-vertex
  depth does not depend on the hand's inside at all.
* The hand mesh of an anatomy (``core.handmesh.hand_mesh``) is cached per
  anatomy (keyed by side, rest keypoints and thickness), with its vertex
  owners (argmax of the skin weights).
* The mesh checks of ``ObjectSurface`` (non-empty, indices in range, finite,
  every edge shared by exactly two faces, size between ``MIN_EXTENT`` and
  ``MAX_EXTENT``) are done here, independently of ``core.warp``.

Grasp file (shared/spec/grasp.md): ``write_grasp`` writes the JSON
atomically (a temporary file in the same folder, then ``os.replace``);
``joints`` are named ``<joint>_<dof>`` by ``core.handmodel.angles_to_dict``,
as the /hand/joints channel of recordings. ``read_grasp`` checks format and
version and returns arrays.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .anatomy import Anatomy
from .errors import FileFormatError, InvalidInputError
from .files import write_atomic
from .handmodel import N_SEGMENTS, SEGMENT_NAMES, angles_from_dict, angles_to_dict, check_side

GRASP_FORMAT = "hoi.grasp"
GRASP_VERSION = 1

#: the metric keys of shared/spec/grasp.md
METRIC_KEYS = ("max_penetration_mm", "penetration_volume_cm3", "voxel_mm", "contact_mm",
               "anatomical_violation_deg")

#: rays voting on inside/outside for the object (odd; see the module docstring)
NSAMPLES = 3
#: a mesh whose bounding-box diagonal lies outside this range (metres) is in the wrong units
MIN_EXTENT = 0.002
MAX_EXTENT = 5.0
#: at most this many cells at the top level of the coarse-to-fine volume count
TOP_CELLS = 4096
#: ... and at most this many at any finer level (memory; else a larger voxel is asked for)
MAX_CELLS = 4_000_000


# =====================================================================================
# the object's surface
# =====================================================================================
def _as_points(points, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"{what}: expected points of shape (N, 3), not {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InvalidInputError(f"{what}: points contain NaN or infinite values")
    return p


def _components(faces: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    """Face index arrays of the connected components (faces sharing a vertex)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = len(faces)
    rows = np.repeat(np.arange(t), 3)
    incidence = coo_matrix((np.ones(3 * t), (rows, faces.ravel())), shape=(t, n_vertices)).tocsr()
    n, label = connected_components(incidence @ incidence.T, directed=False)
    order = np.argsort(label, kind="stable")
    return np.split(order, np.cumsum(np.bincount(label, minlength=n))[:-1])


def _open_edges(faces: np.ndarray) -> int:
    """Number of undirected edges not shared by exactly two faces."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.count_nonzero(counts != 2))


def _scene(vertices: np.ndarray, faces: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)))
    return scene


def _tensor(points: np.ndarray):
    import open3d as o3d

    return o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))


class _Solid:
    """Inside/outside and distances of a closed mesh made of one or more closed components.

    One RaycastingScene over all triangles (unsigned distances, closest
    points) and, for a mesh of several components, one per component (ray
    parity); the union's signed distance is the minimum of the components'.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, split: bool = True,
                 nsamples: int = NSAMPLES):
        self.scene = _scene(vertices, faces)
        comps = _components(faces, len(vertices)) if split else [None]
        self.parts = [self.scene] if len(comps) == 1 else [_scene(vertices, faces[c]) for c in comps]
        # each component's bounding box: a point outside it is not inside the component
        used = [np.unique(faces if c is None else faces[c]) for c in comps]
        self.boxes = np.stack([np.stack([vertices[u].min(axis=0), vertices[u].max(axis=0)]) for u in used])
        self.nsamples = nsamples

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        """(C, N) bool: inside each component (ray parity), tested only for the points inside the
        component's bounding box (the phone has 14 shells; most points lie in one box or none)."""
        out = np.zeros((len(self.parts), len(points)), bool)
        for c, s in enumerate(self.parts):
            box = self.boxes[c]
            idx = np.flatnonzero(np.all((points >= box[0]) & (points <= box[1]), axis=1))
            if len(idx):
                out[c, idx] = s.compute_occupancy(_tensor(points[idx]), nsamples=self.nsamples).numpy() > 0.5
        return out

    def signed(self, points: np.ndarray) -> np.ndarray:
        q = _tensor(points)
        occ = self.occupancy(points)
        out = self.scene.compute_distance(q).numpy().astype(np.float64)
        inside = occ.any(axis=0)
        if len(self.parts) > 1 and inside.any():
            idx = np.flatnonzero(inside)
            qi = _tensor(points[idx])
            depth = np.zeros(len(idx))
            for c, s in enumerate(self.parts):
                sel = occ[c, idx]
                if sel.any():
                    d = s.compute_distance(qi).numpy().astype(np.float64)
                    depth = np.where(sel, np.maximum(depth, d), depth)
            out[idx] = depth
        out[inside] *= -1.0
        return out

    def below(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(N,) bool: signed distance < radius (distances computed only for outside points)."""
        keep = self.occupancy(points).any(axis=0)
        if radius > 0 and not keep.all():
            idx = np.flatnonzero(~keep)
            keep[idx] = self.scene.compute_distance(_tensor(points[idx])).numpy() < radius
        return keep

    def inside(self, points: np.ndarray) -> np.ndarray:
        return self.occupancy(points).any(axis=0)


class ObjectSurface:
    """A closed object mesh, prepared once for distance queries (open3d RaycastingScene).

    vertices : (V, 3) float, metres (object frame); faces : (T, 3) int
    what : names the mesh in error messages (e.g. the file name)

    Raises InvalidInputError for an empty mesh, indices out of range,
    non-finite vertices, open edges (a signed distance needs a closed
    surface) or a size that is not in metres.
    """

    def __init__(self, vertices, faces, what: str = "object"):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise InvalidInputError(f"{what}: the mesh has no vertices (expected (V, 3) metres, "
                                    f"got shape {v.shape})")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InvalidInputError(f"{what}: the mesh has no triangles (expected faces (T, 3), "
                                    f"got shape {f.shape})")
        if not np.issubdtype(f.dtype, np.integer):
            if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
                raise InvalidInputError(f"{what}: face indices must be integers")
        f = f.astype(np.int64)
        if f.min() < 0 or f.max() >= len(v):
            raise InvalidInputError(f"{what}: face indices must lie in 0..{len(v) - 1}, "
                                    f"found {int(f.min())}..{int(f.max())}")
        if not np.all(np.isfinite(v)):
            raise InvalidInputError(f"{what}: the mesh has NaN or infinite vertex coordinates")
        used = v[np.unique(f)]
        extent = float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))
        if not MIN_EXTENT <= extent <= MAX_EXTENT:
            raise InvalidInputError(
                f"{what}: the mesh measures {extent:.4g} across its bounding box; meshes must be in "
                f"metres ({MIN_EXTENT}-{MAX_EXTENT} m); rescale it (e.g. by 0.001 from millimetres)")
        open_edges = _open_edges(f)
        if open_edges:
            raise InvalidInputError(
                f"{what}: the mesh is not watertight ({open_edges} edges are not shared by exactly "
                f"two triangles); a signed distance needs a closed surface: close its holes "
                f"(e.g. Blender's 3D-Print toolbox 'Make Manifold' or Fill Holes) and try again")
        self.vertices = v
        self.faces = f
        self.what = what
        self.bounds = np.stack([used.min(axis=0), used.max(axis=0)])   # (2, 3) metres
        self._solid = _Solid(v, f)
        from scipy.spatial import cKDTree

        self._tree = cKDTree(v)

    @property
    def n_components(self) -> int:
        """Number of connected components (closed shells) of the mesh."""
        return len(self._solid.parts)

    def signed_distance(self, points) -> np.ndarray:
        """(N, 3) points, object frame, metres -> (N,) float64 metres, negative inside."""
        p = _as_points(points, f"{self.what}: signed_distance")
        return self._solid.signed(p) if len(p) else np.zeros(0)

    def contains(self, points) -> np.ndarray:
        """(N, 3) -> (N,) bool, inside the object (ray parity of each component)."""
        p = _as_points(points, f"{self.what}: contains")
        return self._solid.inside(p) if len(p) else np.zeros(0, bool)

    def unsigned_distance(self, points) -> np.ndarray:
        """(N, 3) -> (N,) float64 metres to the nearest point of the surface."""
        p = _as_points(points, f"{self.what}: unsigned_distance")
        if len(p) == 0:
            return np.zeros(0)
        return self._solid.scene.compute_distance(_tensor(p)).numpy().astype(np.float64)

    def closest_points(self, points) -> np.ndarray:
        """(N, 3) -> (N, 3) float64: the nearest point of the surface to each point, metres."""
        p = _as_points(points, f"{self.what}: closest_points")
        if len(p) == 0:
            return np.zeros((0, 3))
        result = self._solid.scene.compute_closest_points(_tensor(p))
        return result["points"].numpy().astype(np.float64)

    def vertex_distance(self, points) -> np.ndarray:
        """(N, 3) -> (N,) float64 metres, unsigned distance to the nearest mesh vertex (cKDTree)."""
        p = _as_points(points, f"{self.what}: vertex_distance")
        if len(p) == 0:
            return np.zeros(0)
        d, _ = self._tree.query(p)
        return d


# =====================================================================================
# metrics
# =====================================================================================
_MESH_CACHE: dict = {}


def _hand(anatomy: Anatomy):
    """(HandMesh, owner (V,) int) of ``anatomy``, cached."""
    from .handmesh import hand_mesh

    key = (anatomy.side, anatomy.rest_keypoints.tobytes(), anatomy.thickness.tobytes())
    if key not in _MESH_CACHE:
        if len(_MESH_CACHE) >= 16:
            _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
        mesh = hand_mesh(anatomy)
        _MESH_CACHE[key] = (mesh, np.argmax(mesh.weights, axis=1))
    return _MESH_CACHE[key]


def _check_poses(segment_poses) -> np.ndarray:
    poses = np.asarray(segment_poses, dtype=np.float64)
    if poses.shape != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"segment_poses must be (16, 4, 4) segment -> object transforms, "
                                f"not {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InvalidInputError("segment_poses contain NaN or infinite values")
    return poses


def _contact_indices(contact_segments) -> list[int]:
    if contact_segments is None:
        return []
    if isinstance(contact_segments, str):
        contact_segments = [contact_segments]
    out = []
    for name in contact_segments:
        if name not in SEGMENT_NAMES:
            raise InvalidInputError(f"contact segment {name!r} is not a segment; use one of "
                                    f"{', '.join(SEGMENT_NAMES)}")
        out.append(SEGMENT_NAMES.index(name))
    return out


def _overlap_volume(a: _Solid, a_bounds: np.ndarray, b: _Solid, b_bounds: np.ndarray,
                    voxel: float) -> float:
    """Volume inside both closed meshes a and b, m^3, on voxels of ``voxel`` metres.

    a_bounds, b_bounds : (2, 3) bounding boxes, metres. Voxel centres on the
    grid anchored at the lower corner of the boxes' overlap; coarse to fine:
    cells of S voxels (S a power of two, at most TOP_CELLS of them at the
    top) are kept only while both signed distances at the cell's centre are
    under its half diagonal, then split into 8; at S = 1 a voxel counts when
    its centre is inside both (module docstring).
    """
    lo = np.maximum(a_bounds[0], b_bounds[0])
    hi = np.minimum(a_bounds[1], b_bounds[1])
    if np.any(hi <= lo):
        return 0.0
    n = np.maximum(np.ceil((hi - lo) / voxel).astype(np.int64), 1)
    size = 1
    while np.prod(-(-n // size)) > TOP_CELLS:
        size *= 2
    cells = np.stack(np.meshgrid(*[np.arange(k) for k in -(-n // size)], indexing="ij"),
                     axis=-1).reshape(-1, 3)
    children = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    while size > 1 and len(cells):
        centres = lo + (cells + 0.5) * size * voxel
        radius = 0.5 * math.sqrt(3.0) * size * voxel
        keep = a.below(centres, radius)
        if keep.any():
            keep[keep] = b.below(centres[keep], radius)
        size //= 2
        if 8 * int(np.count_nonzero(keep)) > MAX_CELLS:
            raise InvalidInputError(
                f"penetration volume: hand and object overlap over more than {MAX_CELLS} cells of "
                f"{size * voxel * 1000:.3g} mm; choose a larger voxel than {voxel * 1000:.3g} mm")
        cells = (cells[keep, None, :] * 2 + children[None]).reshape(-1, 3)
        cells = cells[np.all(cells * size < n, axis=1)]
    if len(cells) == 0:
        return 0.0
    points = lo + (cells + 0.5) * voxel
    points = points[a.inside(points)]
    if len(points) == 0:
        return 0.0
    return int(np.count_nonzero(b.inside(points))) * voxel ** 3


def _longest_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Metres: the longest edge of a triangle mesh."""
    tri = vertices[faces]
    return float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max())


def _penetration(anatomy: Anatomy, poses: np.ndarray, surface: ObjectSurface, contacts=()):
    """The deepest point of either surface inside the other (module docstring), metres, and what
    grasp_metrics reuses: (depth, skin vertices (V, 3), their sdf (V,) (inf where not needed),
    the hand's _Solid, its bounds (2, 3), vertex owners (V,), the HandMesh)."""
    from .handmesh import skin_vertices

    mesh, owner = _hand(anatomy)
    verts = skin_vertices(mesh, anatomy, poses)                       # (V, 3) object frame
    obj = surface._solid
    # hand vertices in the object: distances only where they matter
    inside = np.zeros(len(verts), bool)
    in_box = np.all((verts >= surface.bounds[0]) & (verts <= surface.bounds[1]), axis=1)
    # the object's coarse distance grid (core.grasp) proves most vertices outside at once: only
    # those whose lower bound is not above zero get the ray-parity test (a shot measures every frame)
    from .grasp import signed_distance_lower_bound

    bound = signed_distance_lower_bound(surface, verts)
    if bound is not None:
        in_box &= bound <= 0.0
    if in_box.any():
        inside[in_box] = obj.inside(verts[in_box])
    wanted = inside | np.isin(owner, contacts)
    sdf = np.full(len(verts), np.inf)
    if wanted.any():
        sdf[wanted] = obj.signed(verts[wanted])
    depth = max(0.0, float(-sdf.min()))

    hand = _Solid(verts, mesh.faces, split=False)
    hand_bounds = np.stack([verts.min(axis=0), verts.max(axis=0)])
    ov = surface.vertices
    near = ov[np.all((ov >= hand_bounds[0]) & (ov <= hand_bounds[1]), axis=1)]
    # the object can enter the hand only where its surface crosses the hand's, within an edge of a
    # hand vertex: when every vertex is proven farther than the hand's longest edge, it does not
    if bound is not None and len(near) and bound.min() > 0.002 and bound.min() > _longest_edge(verts, mesh.faces):
        near = near[:0]
    if len(near):
        near = near[hand.inside(near)]
        if len(near):
            depth = max(depth, float(hand.scene.compute_distance(_tensor(near)).numpy().max()))
    return depth, verts, sdf, hand, hand_bounds, owner, mesh


def max_penetration(anatomy: Anatomy, segment_poses, surface: ObjectSurface) -> float:
    """``max_penetration_mm`` of :func:`grasp_metrics` alone (no volume): metres.

    anatomy : the hand; segment_poses : (16, 4, 4) segment -> object, metres
    """
    if not isinstance(surface, ObjectSurface):
        raise InvalidInputError(f"max_penetration needs an ObjectSurface, not {type(surface).__name__}")
    return _penetration(anatomy, _check_poses(segment_poses), surface)[0]


def grasp_metrics(anatomy: Anatomy, segment_poses, surface: ObjectSurface,
                  contact_segments=(), voxel: float = 0.001) -> dict:
    """The metrics of one grasp (keys and units of shared/spec/grasp.md "metrics").

    anatomy : the hand; segment_poses : (16, 4, 4) float, segment -> object, metres
    surface : the object's ObjectSurface (object frame)
    contact_segments : segment names whose distance to the surface is reported
    voxel : edge of the voxels of the penetration volume, metres (0.0001-0.02)

    Returns {"max_penetration_mm": float, "penetration_volume_cm3": float,
    "voxel_mm": float, "contact_mm": {segment: float}, "anatomical_violation_deg": float,
    "finger_overlap_mm": float} (definitions in the module docstring).
    """
    from .grasp import finger_overlap
    from .kinematics import inverse_kinematics, limit_excess

    if not isinstance(anatomy, Anatomy):
        raise InvalidInputError(f"grasp_metrics needs an Anatomy, not {type(anatomy).__name__}")
    if not isinstance(surface, ObjectSurface):
        raise InvalidInputError(f"grasp_metrics needs an ObjectSurface, not {type(surface).__name__}")
    poses = _check_poses(segment_poses)
    contacts = _contact_indices(contact_segments)
    voxel = float(voxel)
    if not (np.isfinite(voxel) and 1e-4 <= voxel <= 0.02):
        raise InvalidInputError(f"voxel must be 0.0001-0.02 metres, not {voxel}")

    depth, verts, sdf, hand, hand_bounds, owner, mesh = _penetration(anatomy, poses, surface, contacts)
    volume = _overlap_volume(surface._solid, surface.bounds, hand, hand_bounds, voxel)

    contact_mm = {SEGMENT_NAMES[s]: max(0.0, float(sdf[owner == s].min())) * 1000.0 for s in contacts}

    angles = inverse_kinematics(anatomy, poses).angles
    violation = float(np.degrees(limit_excess(angles, anatomy.side).max()))

    return {"max_penetration_mm": round(depth * 1000.0, 6),
            "penetration_volume_cm3": round(volume * 1e6, 6),
            "voxel_mm": round(voxel * 1000.0, 6),
            "contact_mm": {k: round(v, 6) for k, v in contact_mm.items()},
            "anatomical_violation_deg": round(violation, 6),
            "finger_overlap_mm": round(float(finger_overlap(anatomy, poses[None])[0]) * 1000.0, 6)}


# =====================================================================================
# the grasp file
# =====================================================================================
def _check_metrics(metrics) -> dict:
    if not isinstance(metrics, dict):
        raise InvalidInputError(f"grasp metrics must be a dict with {', '.join(METRIC_KEYS)}")
    missing = [k for k in METRIC_KEYS if k not in metrics]
    if missing:
        raise InvalidInputError(f"grasp metrics lack {', '.join(missing)} (see shared/spec/grasp.md)")
    out = {}
    for k, value in metrics.items():
        try:
            if k == "contact_mm":
                out[k] = {str(n): float(d) for n, d in value.items()}
            else:
                out[k] = float(value)
        except (AttributeError, TypeError, ValueError):
            what = "a dict of segment names to millimetres" if k == "contact_mm" else "a number"
            raise InvalidInputError(f"grasp metrics: {k} must be {what}, not {value!r}") from None
    return out


def grasp_dict(anatomy: Anatomy, segment_poses, metrics: dict, hand_side: str | None = None) -> dict:
    """The JSON-ready dict of shared/spec/grasp.md (object frame, metres, radians)."""
    from .kinematics import inverse_kinematics, keypoints_from_segments

    poses = _check_poses(segment_poses)
    side = check_side(anatomy.side if hand_side is None else hand_side)
    if side != anatomy.side:
        raise InvalidInputError(f"hand_side {side!r} differs from the anatomy's side {anatomy.side!r}")
    keypoints = keypoints_from_segments(anatomy, poses)
    angles = inverse_kinematics(anatomy, poses).angles
    anat = anatomy.to_dict()
    return {
        "format": GRASP_FORMAT, "format_version": GRASP_VERSION,
        "hand_side": side,
        "anatomy": {"rest_keypoints": anat["rest_keypoints"], "thickness": anat["thickness"]},
        "keypoints": [[round(float(x), 9) for x in p] for p in keypoints],
        "segments": [{"name": name, "matrix": [[round(float(x), 12) for x in row] for row in poses[s]]}
                     for s, name in enumerate(SEGMENT_NAMES)],
        "joints": {k: round(v, 12) for k, v in angles_to_dict(angles).items()},
        "metrics": _check_metrics(metrics),
    }


def write_grasp(path, anatomy: Anatomy, segment_poses, metrics: dict, hand_side: str | None = None) -> None:
    """Write a grasp file (shared/spec/grasp.md) atomically.

    segment_poses : (16, 4, 4) segment -> object, metres; metrics : as grasp_metrics returns.
    The JSON goes to a temporary file in the same folder, then replaces ``path``.
    Raises ExportError when the folder does not exist or the file cannot be written.
    """
    data = grasp_dict(anatomy, segment_poses, metrics, hand_side)
    def dump(fh):
        json.dump(data, fh, indent=1)
        fh.write("\n")

    write_atomic(path, dump, mode="w")


def read_grasp(path) -> dict:
    """Read a grasp file (shared/spec/grasp.md).

    Returns {"hand_side": str, "anatomy": Anatomy, "keypoints": (21, 3) metres,
    "segment_poses": (16, 4, 4) segment -> object in SEGMENT_NAMES order,
    "joints": {"<joint>_<dof>": radians}, "angles": (15, 3) radians,
    "metrics": dict}. Raises FileFormatError naming the file for a missing,
    unreadable, other-format or other-version file or malformed content.
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(f"{source}: grasp file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{source}: cannot be read ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{source}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise FileFormatError(f"{source}: expected a JSON object of format {GRASP_FORMAT!r}")
    fmt, version = data.get("format"), data.get("format_version")
    if fmt != GRASP_FORMAT or version != GRASP_VERSION:
        raise FileFormatError(f"{source}: format {fmt!r} version {version!r} is not "
                              f"{GRASP_FORMAT!r} version {GRASP_VERSION}")
    try:
        side = check_side(data.get("hand_side", "right"))
    except InvalidInputError as exc:
        raise FileFormatError(f"{source}: {exc}") from None
    anatomy_data = data.get("anatomy")
    if not isinstance(anatomy_data, dict):
        raise FileFormatError(f"{source}: 'anatomy' must hold rest_keypoints and thickness")
    try:
        anatomy = Anatomy.from_dict({**anatomy_data, "side": side}, source)
    except InvalidInputError as exc:      # a malformed anatomy is malformed file content here
        raise FileFormatError(str(exc)) from None
    try:
        keypoints = np.asarray(data["keypoints"], dtype=np.float64)
        segments = data["segments"]
        joints = {str(k): float(v) for k, v in data["joints"].items()}
        metrics = data["metrics"]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise FileFormatError(f"{source}: missing or malformed keypoints/segments/joints/metrics "
                              f"({exc})") from None
    if keypoints.shape != (21, 3) or not np.all(np.isfinite(keypoints)):
        raise FileFormatError(f"{source}: keypoints must be 21 finite points (metres), "
                              f"not shape {keypoints.shape}")
    if not isinstance(segments, list) or len(segments) != N_SEGMENTS:
        raise FileFormatError(f"{source}: 'segments' must list the 16 segments of hand-model.md")
    poses = np.full((N_SEGMENTS, 4, 4), np.nan)
    for item in segments:
        name = item.get("name") if isinstance(item, dict) else None
        if name not in SEGMENT_NAMES:
            raise FileFormatError(f"{source}: unknown segment {name!r} in 'segments'")
        if not np.isnan(poses[SEGMENT_NAMES.index(name), 0, 0]):
            raise FileFormatError(f"{source}: segment {name!r} appears twice in 'segments'")
        try:
            m = np.asarray(item["matrix"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            m = np.zeros(0)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise FileFormatError(f"{source}: segment {name!r}: 'matrix' must be 4x4 finite numbers "
                                  f"(row-major)")
        poses[SEGMENT_NAMES.index(name)] = m
    missing = [SEGMENT_NAMES[s] for s in range(N_SEGMENTS) if np.isnan(poses[s, 0, 0])]
    if missing:
        raise FileFormatError(f"{source}: 'segments' lacks {', '.join(missing)}")
    try:
        angles = angles_from_dict(joints)
        metrics = _check_metrics(metrics)
    except InvalidInputError as exc:
        raise FileFormatError(f"{source}: {exc}") from None
    return {"hand_side": side, "anatomy": anatomy, "keypoints": keypoints, "segment_poses": poses,
            "joints": joints, "angles": angles, "metrics": metrics}
