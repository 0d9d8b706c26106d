"""Object warping: map a hand prior from one object onto another (thesis 5.4.2, figure 5.6).

The thesis warps the source object's mesh onto the target's with the method of
[Zhang et al. 2004] (feature-based surface parameterization) from manually
clicked correspondence pairs; the output is "an offset for each vertex of the
original mesh that yields a point on the target mesh". Hand segment samples,
which lie off the surface, are moved by a warp field extrapolated with radial
basis functions [Botsch and Kobbelt 2005], through three points per sample
(centre, end point, a point fixing the roll); contact points, which lie on the
mesh, are warped by the mesh warp itself (section 5.5, equation 5.7's
``f_O(c)``).

What is implemented here (``MeshWarp.fit``), and how it differs from Zhang et al.
---------------------------------------------------------------------------------
Zhang et al. cut both meshes into matching patches along paths between the
feature points, parameterize each patch pair on a common domain and resample;
that needs the pairs to form a consistent patch layout (a mesh of feature
paths) and is fragile on the self-intersecting, multi-part meshes of scans and
of ``core.objects``. We keep its contract (feature pairs in, a dense per-vertex
map onto the target surface out) and use a correspondence-driven deformation
instead:

1. **Snapping** (``Correspondences.snapped``): every clicked point is moved to
   the closest point of its mesh's surface (``shared/spec/grasp.md``); a point
   farther than ``max_distance`` from its mesh (default: the larger of 5 mm and
   5 % of the mesh's bounding-box diagonal) is an error, it was clicked on the
   wrong object or in the wrong frame.
2. **Deformation**: a thin-plate-spline RBF (``scipy.interpolate.RBFInterpolator``,
   kernel ``r^2 log r``, with its affine part, degree 1) interpolating the
   pairs' displacements ``target - source``, applied to every source vertex.
   The affine part needs at least ``MIN_PAIRS`` = 4 pairs whose source points
   are not coplanar (nor whose target points are): with fewer, the 4x4
   polynomial block of the spline's system is singular.
3. **Projection** onto the target surface (open3d ``RaycastingScene``): each
   deformed vertex is shot along its deformed normal, both ways; the nearer
   hit on a triangle facing the same way (cosine >= 0.5) is taken when it is
   at most 3 times as far as the closest surface point (and within 4 median
   source edges), else the closest surface point
   (``compute_closest_points``). Normal shooting keeps a vertex on the
   top of a handle on the handle where the closest point would be the wall
   beside it (cup_big -> cup_tiny: 13 -> 4 visible handle vertices more
   than 1 mm from the wall end up on the target's wall); ``projection=
   "closest"`` gives plain closest points. A visible source vertex never lands
   inside the target: where its projection is deeper than 0.1 mm inside
   another connected part of the target (meshes assembled from parts, like
   the cups' handle ends inside the wall), it is projected again onto the
   triangles without hidden vertices and, if a large triangle still reaches
   into the other part, pushed out: alternating closest-point projections
   onto the parts, and where three rounds do not settle it, the nearest of
   dense samples (0.3 mm apart) of the visible surface around the creases
   where the parts meet.
4. **Relaxation**, ``rounds`` times (default 10): the offset field beyond the
   pairs' least-squares affine map is smoothed over the source mesh's edges
   (``smooth_steps`` uniform-Laplacian steps of weight ``smooth_weight``,
   default 4 x 0.5), the pairs are pinned again (a second thin-plate spline
   of the residuals between each pair's target and where the current mesh
   warp sends its source point, added to the offsets), and the vertices are
   projected again. Projection alone bunches vertices on convex edges of the
   target, leaves concave parts uncovered and drags the wall beside a moving
   handle along; the Laplacian spreads them back along the surface and pulls
   the wall back (cup_tiny -> cup_big: wall vertices slide at most 18 mm
   without relaxation, 6 mm after it). Smoothing only the part beyond the
   affine map keeps affine warps exact (a uniform Laplacian would slide
   vertices of an irregular mesh along the surface even for a pure scaling).
   The last operation is always the projection, so ``source_vertices +
   offsets`` lies on the target surface (to float32 precision of open3d,
   ~1e-8 m); the pairs land within ``report["pair_residual_mm"]`` of their
   targets (sample cups: at most 1 mm, on the wall inside the opening just
   above cup_tiny's handle; handle pairs under 0.1 mm).

The extrapolating warp field (``warp_points``)
----------------------------------------------
* A thin-plate-spline ``RBFInterpolator`` (degree 1, global, no neighbour
  limit, ``smoothing`` 1e-9) fitted to ``vertex -> offset`` on up to
  ``rbf_centres`` = 500 visible source vertices (not inside another part of
  the mesh: ``hidden_vertices``) chosen by farthest-point sampling (even
  coverage; the dense handle is not over-represented, nor the sparse body
  under-represented; meshes of more than 20000 vertices are first subsampled
  at random, seeded). Global rather than local (``neighbors=k``): scipy's
  local evaluation solves one small system per query and was 5-10 times
  slower for 10^5 points at equal accuracy; 500 centres are about twice as
  fast as 1000 (0.5 s against 0.9 s for 10^5 points) and differ from the
  field of all of cup_big's 2314 visible vertices by a median 0.14 mm
  (1000: 0.11 mm; 250: 0.30 mm) within 2 cm of the cup (measured in
  ``benchmarks/bench_warp.py``). Far from the object the thin plate spline
  tends to its affine part, the best affine fit of the surface offsets.
* Near the source surface (closer than ``surface_band``, default 3 mm) the
  field is corrected toward the mesh warp itself: with ``c`` the closest
  (visible) surface point and ``m(c)`` the mesh warp's offset there (the
  barycentric interpolation of the vertex offsets on its triangle, snapped
  onto the target's visible surface: across a crease, a triangle's corners
  land on different sheets and the plain interpolation would cut the
  corner), ``f(x) = rbf(x) + w(d) (m(c) - rbf(c))`` with
  ``w`` the smoothstep from 1 at distance 0 to 0 at ``surface_band``. So a
  point on the source surface (a contact point) is warped by the mesh warp
  exactly, and the field is continuous off the surface. The band is narrower
  than half of the thinnest part of the sample cups (a 4 mm wall, a handle
  tube of 8 mm), so the closest-point jump at a medial axis happens only
  inside thin walls, never outside the object.

Hand segment poses (``warp_poses``)
-----------------------------------
For a segment of length ``L`` (metres, along its +Y axis, the bone direction
of ``shared/spec/hand-model.md``) the three points are the centre
``o + 0.5 L y``, the end point ``o + L y`` and the roll point
``centre + r z`` (+Z, the palmar direction) with ``r = 0.5 L``, the same
distance as centre-to-end (so all three probe the warp field over the
segment's own size, and the roll is as well conditioned as the bone axis).
The warped frame: ``Y`` from warped centre to warped end, ``Z`` the roll
point's direction made orthogonal to ``Y`` (Gram-Schmidt), ``X = Y x Z``;
origin ``centre' - 0.5 L Y`` (the segment keeps its length; the rotation
stays proper and orthonormal).

Meshes (``check_object_mesh``)
------------------------------
A target mesh must be non-empty, finite, watertight (after merging duplicate
vertices: every edge shared by exactly two triangles; the warp's projection
and the penetration metrics need an inside), not flat and in metres (a
source mesh, e.g. a partial in-hand scan, may be open; ``MeshWarp.fit``
merges duplicate vertices, as in STL files, before building edges): its
bounding-box diagonal within ``MESH_DIAGONAL_RANGE`` =
1 cm .. 2 m (hand-held objects); outside it the message names the likely
unit and the size scaling would give (200 .. 2000: millimetres, scale by
0.001; 10 .. 200: millimetres, or centimetres for objects of 10 cm .. 2 m,
both named; 2 .. 10: centimetres, scale by 0.01).

Errors: ``FileFormatError`` for an unreadable or malformed correspondence
file (not JSON, wrong format or version, a pair of the wrong shape, NaN);
``InvalidInputError`` for content that is well-formed but unusable (too few
pairs, coplanar pairs, duplicate pairs, a point off its mesh, a bad mesh, bad
arrays).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FileFormatError, InvalidInputError

CORRESPONDENCE_FORMAT = "hoi.correspondences"
CORRESPONDENCE_VERSION = 1
#: the warp's affine part needs this many pairs, not coplanar
MIN_PAIRS = 4
#: a clicked point may lie this far from its mesh (metres), or this share of
#: the mesh's bounding-box diagonal, whichever is larger, before snapping
SNAP_DISTANCE = 0.005
SNAP_FRACTION = 0.05
#: accepted bounding-box diagonal of an object mesh (metres)
MESH_DIAGONAL_RANGE = (0.01, 2.0)
#: two pairs whose source points are closer than this (metres) are duplicates
DUPLICATE_DISTANCE = 1e-5
#: relative thinness (smallest / largest singular value of the centred points)
#: under which correspondence points count as coplanar
COPLANAR_RATIO = 1e-3


# =====================================================================================
# correspondences
# =====================================================================================
@dataclass
class Correspondences:
    """Pairs of points clicked on the source and the target mesh.

    source : (P, 3) float, source mesh frame, metres
    target : (P, 3) float, target mesh frame, metres
    labels : P names (``"pair i"`` where the file gave none)
    path : where they were read from (for messages), or None
    """

    source: np.ndarray
    target: np.ndarray
    labels: list
    path: str | None = None

    def __post_init__(self):
        self.source = np.asarray(self.source, dtype=float)
        self.target = np.asarray(self.target, dtype=float)
        where = self._where()
        for name, arr in (("source", self.source), ("target", self.target)):
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise InvalidInputError(
                    f"{where}: {name} points must be an array (P, 3), got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                i = int(np.nonzero(~np.all(np.isfinite(arr), axis=1))[0][0])
                raise InvalidInputError(f"{where}: {self._pair(i)}: {name} point is NaN or infinite")
        if len(self.source) != len(self.target):
            raise InvalidInputError(
                f"{where}: {len(self.source)} source points but {len(self.target)} target points")
        if self.labels is None:
            self.labels = [f"pair {i}" for i in range(len(self.source))]
        self.labels = [str(label) for label in self.labels]
        if len(self.labels) != len(self.source):
            raise InvalidInputError(f"{where}: {len(self.labels)} labels for {len(self.source)} pairs")

    def __len__(self) -> int:
        return len(self.source)

    def _where(self) -> str:
        return str(self.path) if self.path else "correspondences"

    def _pair(self, i: int) -> str:
        label = self.labels[i] if self.labels is not None and i < len(self.labels) else f"pair {i}"
        return f"pair {i}" + ("" if label == f"pair {i}" else f" ({label!r})")

    def validate(self) -> None:
        """Raise InvalidInputError if the pairs cannot drive the warp: fewer than
        ``MIN_PAIRS``, duplicate source points, or coplanar source or target points."""
        where, n = self._where(), len(self)
        if n < MIN_PAIRS:
            raise InvalidInputError(
                f"{where}: {n} correspondence pair(s); the warp needs at least {MIN_PAIRS} pairs "
                "whose points are not all in one plane (its affine part): click more pairs, e.g. "
                "on the rim, the bottom and the handle")
        for name, pts in (("source", self.source), ("target", self.target)):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
            d[np.triu_indices(n)] = np.inf
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            if d[i, j] < DUPLICATE_DISTANCE:
                raise InvalidInputError(
                    f"{where}: {self._pair(j)} and {self._pair(i)} have the same {name} point "
                    f"({d[i, j] * 1000:.3f} mm apart); remove one of them")
            centred = pts - pts.mean(axis=0)
            s = np.linalg.svd(centred, compute_uv=False)
            if s[0] <= 0 or s[-1] / s[0] < COPLANAR_RATIO:
                raise InvalidInputError(
                    f"{where}: the {n} {name} points all lie in one plane (or on a line); the warp "
                    f"needs at least {MIN_PAIRS} pairs not in one plane: add pairs off that plane "
                    "(e.g. on the bottom and the rim)")

    def snapped(self, source_vertices, source_faces, target_vertices, target_faces,
                max_distance: float | None = None) -> "Correspondences":
        """The pairs with every point moved to the closest point of its mesh's surface.

        source_vertices (V, 3), source_faces (T, 3); target_vertices (W, 3), target_faces (U, 3):
            the meshes, metres, each in its own frame
        max_distance : metres a point may lie off its mesh before snapping; default
            ``max(SNAP_DISTANCE, SNAP_FRACTION * bounding-box diagonal)`` per mesh
        Raises InvalidInputError naming the pair (index and label) that is off its mesh.
        """
        out = {}
        for name, pts, v, f in (("source", self.source, source_vertices, source_faces),
                                ("target", self.target, target_vertices, target_faces)):
            v = np.asarray(v, dtype=float)
            limit = max_distance
            if limit is None:
                diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
                limit = max(SNAP_DISTANCE, SNAP_FRACTION * diag)
            closest = _SurfaceQuery(v, f).closest(pts)[0]
            dist = np.linalg.norm(closest - pts, axis=1)
            bad = np.nonzero(dist > limit)[0]
            if len(bad):
                i = int(bad[np.argmax(dist[bad])])
                raise InvalidInputError(
                    f"{self._where()}: {self._pair(i)}: the {name} point {np.round(pts[i], 4).tolist()} "
                    f"is {dist[i] * 1000:.1f} mm from the {name} mesh (at most {limit * 1000:.1f} mm "
                    f"allowed; {len(bad)} pair(s) off their mesh): place it on the {name} object's "
                    "surface, in that object's own frame, metres")
            out[name] = closest
        return Correspondences(out["source"], out["target"], list(self.labels), self.path)


def read_correspondences(path) -> Correspondences:
    """Read a correspondence file (``shared/spec/grasp.md``: JSON, ``"format":
    "hoi.correspondences"``, ``"format_version": 1``, ``pairs`` of ``source`` /
    ``target`` points in metres, optional ``label``).

    Returns the pairs as written (not yet snapped: ``.snapped(...)`` or
    ``MeshWarp.fit`` snap them onto the meshes). Raises FileFormatError for a
    missing, non-JSON or malformed file (naming the pair index and label) and
    InvalidInputError for too few, duplicate or coplanar pairs.
    """
    file = Path(path)
    if not file.is_file():
        raise FileFormatError(f"{path}: correspondence file not found")
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a correspondence file (not UTF-8 text JSON)") from None
    except json.JSONDecodeError as exc:
        raise FileFormatError(
            f"{path}: not a correspondence file (not JSON: {exc.msg} at line {exc.lineno}, "
            f"column {exc.colno})") from None
    if not isinstance(data, dict) or data.get("format") != CORRESPONDENCE_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise FileFormatError(
            f"{path}: not a correspondence file (\"format\" is {got!r}, expected "
            f"{CORRESPONDENCE_FORMAT!r})")
    version = data.get("format_version")
    if version != CORRESPONDENCE_VERSION:
        raise FileFormatError(
            f"{path}: correspondence format_version {version!r}; this version of HOI Animator "
            f"reads version {CORRESPONDENCE_VERSION}")
    pairs = data.get("pairs")
    if not isinstance(pairs, list):
        raise FileFormatError(f"{path}: \"pairs\" must be a list of {{\"source\", \"target\"}} objects")
    source, target, labels = [], [], []
    for i, pair in enumerate(pairs):
        if not isinstance(pair, dict):
            raise FileFormatError(f"{path}: pair {i} is not an object with \"source\" and \"target\"")
        label = pair.get("label", f"pair {i}")
        if not isinstance(label, str):
            raise FileFormatError(f"{path}: pair {i}: \"label\" must be a string, got {label!r}")
        name = f"pair {i}" + ("" if label == f"pair {i}" else f" ({label!r})")
        for key, out in (("source", source), ("target", target)):
            value = pair.get(key)
            if value is None:
                raise FileFormatError(f"{path}: {name} has no {key!r} point")
            try:
                point = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise FileFormatError(
                    f"{path}: {name}: {key} must be 3 numbers (x, y, z metres), got {value!r}") from None
            if point.shape != (3,):
                raise FileFormatError(
                    f"{path}: {name}: {key} must be 3 numbers (x, y, z metres), got shape "
                    f"{point.shape}")
            if not np.all(np.isfinite(point)):
                raise FileFormatError(f"{path}: {name}: {key} point {value!r} is NaN or infinite")
            out.append(point)
        labels.append(label)
    corr = Correspondences(np.reshape(source, (-1, 3)), np.reshape(target, (-1, 3)), labels, str(path))
    corr.validate()
    return corr


def write_correspondences(path, correspondences: Correspondences) -> None:
    """Write pairs as a ``hoi.correspondences`` file (atomic: temporary file, then rename)."""
    def coords(p):
        return [round(float(c), 7) + 0.0 for c in p]     # + 0.0: no "-0.0"

    lines = [json.dumps({"source": coords(s), "target": coords(t), "label": label})
             for s, t, label in zip(correspondences.source, correspondences.target,
                                    correspondences.labels)]
    text = (f'{{"format": "{CORRESPONDENCE_FORMAT}", "format_version": {CORRESPONDENCE_VERSION},\n'
            ' "pairs": [\n  ' + ",\n  ".join(lines) + "\n ]\n}")
    from .files import write_atomic

    write_atomic(path, lambda fh: fh.write(text + "\n"), mode="w")


# =====================================================================================
# mesh checks
# =====================================================================================
def check_object_mesh(vertices, faces, what: str, watertight: bool = True) -> None:
    """Raise InvalidInputError if a mesh cannot serve as an object for the warp or grasp.

    vertices : (V, 3) float, metres; faces : (T, 3) int
    what : the mesh's name in messages (its file, or "target mesh")
    watertight : also require a closed surface (the target of a warp, the object of a grasp;
        a warp's source, e.g. a partial in-hand scan, may be open)

    Checks: shapes, numbers, finiteness, face indices, empty, flat (a plane or a line),
    units (bounding-box diagonal within ``MESH_DIAGONAL_RANGE``), degenerate, watertight.
    """
    try:
        v = np.asarray(vertices, dtype=float)
        f = np.asarray(faces)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{what}: vertices must be numbers, an array (V, 3) in metres") from None
    if v.size == 0 or f.size == 0:
        raise InvalidInputError(
            f"{what}: the mesh is empty ({len(v)} vertices, {len(f)} triangles); "
            "give a closed triangle mesh of the object")
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidInputError(f"{what}: vertices must be an array (V, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InvalidInputError(
            f"{what}: faces must be triangles, an array (T, 3), got shape {f.shape}; triangulate the mesh")
    v = v.astype(float)
    if not np.all(np.isfinite(v)):
        raise InvalidInputError(f"{what}: {int(np.sum(~np.isfinite(v).all(axis=1)))} vertices are "
                                "NaN or infinite")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.number) or not np.all(np.isfinite(f)) \
                or np.any(f != np.round(f)):
            raise InvalidInputError(f"{what}: face indices must be integers")
        f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InvalidInputError(
            f"{what}: face indices must lie in 0..{len(v) - 1}, found {int(f.min())}..{int(f.max())}")
    extent = v.max(axis=0) - v.min(axis=0)
    diag = float(np.linalg.norm(extent))
    low, high = MESH_DIAGONAL_RANGE
    if diag < low or diag > high:
        size = f"its bounding-box diagonal is {diag:.6g} m"
        if 200.0 < diag <= 2000.0:
            hint = f"it looks like millimetres: scale it by 0.001 ({diag / 10:.3g} cm across)"
        elif 10.0 <= diag <= 200.0:
            hint = (f"it looks like millimetres: scale it by 0.001 ({diag / 10:.3g} cm across); if it "
                    f"was modelled in centimetres, scale it by 0.01 ({diag:.3g} cm across)")
        elif 2.0 < diag < 10.0:
            hint = f"it looks like centimetres: scale it by 0.01 ({diag:.3g} cm across)"
        elif diag > 2000.0:
            hint = "far too large for a hand-held object: check its units and scale it to metres"
        elif diag > 0.0:
            hint = ("too small for a hand to grasp: if it was modelled in other units, scale it "
                    "to metres")
        else:
            hint = "all its vertices coincide"
        raise InvalidInputError(
            f"{what}: {size}, outside {low} .. {high} m for a hand-held object in metres; {hint}")
    if extent.min() < 1e-6 * diag:
        raise InvalidInputError(
            f"{what}: the mesh is flat (its extent is {np.round(extent, 6).tolist()} m): an object "
            "needs a closed volume")
    import trimesh

    mesh = trimesh.Trimesh(v, f, process=True, validate=False)   # merges duplicate vertices
    if len(mesh.faces) == 0 or float(mesh.area) <= 0.0:
        raise InvalidInputError(f"{what}: all triangles are degenerate (zero area)")
    if watertight and not mesh.is_watertight:
        edges = mesh.edges_sorted
        _, counts = np.unique(edges, axis=0, return_counts=True)
        open_edges = int(np.sum(counts == 1))
        other = int(np.sum(counts > 2))
        detail = f"{open_edges} open edges" + (f", {other} edges shared by more than two triangles"
                                               if other else "")
        raise InvalidInputError(
            f"{what}: the mesh is not watertight ({detail}); close its holes (Blender: Select > "
            "Select All by Trait > Non Manifold, then Face > Fill, or the 3D-Print Toolbox's "
            "Make Manifold): the warp and the penetration metrics need an inside")
    if watertight and abs(float(mesh.volume)) < 1e-9 * diag ** 3:
        raise InvalidInputError(f"{what}: the mesh encloses no volume; an object needs a closed volume")


# =====================================================================================
# surface queries (open3d)
# =====================================================================================
class _SurfaceQuery:
    """Closest points on a triangle mesh (open3d RaycastingScene, float32 inside)."""

    def __init__(self, vertices, faces):
        import open3d as o3d

        self.vertices = np.asarray(vertices, dtype=float)
        self.faces = np.asarray(faces, dtype=np.int64)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                  o3d.core.Tensor(self.faces.astype(np.uint32)))
        self._o3d = o3d

    def closest(self, points):
        """(N, 3) -> closest points (N, 3), triangle ids (N,), barycentric weights (N, 3)."""
        points = np.asarray(points, dtype=float)
        if len(points) == 0:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        ans = self._scene.compute_closest_points(
            self._o3d.core.Tensor(points.astype(np.float32)))
        tri = ans["primitive_ids"].numpy().astype(np.int64)
        uv = ans["primitive_uvs"].numpy().astype(float)
        bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        # the point in double precision from the barycentric coordinates
        closest = np.einsum("nk,nkj->nj", bary, self.vertices[self.faces[tri]])
        return closest, tri, bary

    def face_normals(self) -> np.ndarray:
        """(T, 3) unit normals of the triangles (right-hand winding)."""
        if getattr(self, "_normals", None) is None:
            tri = self.vertices[self.faces]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            self._normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return self._normals

    def project(self, points, normals, max_shoot: float, min_cos: float = 0.5,
                ratio: float = 3.0, slack: float = 1e-5):
        """Project points onto the surface along their normals where possible.

        points (N, 3), normals (N, 3) unit: a ray each way along the normal; the nearer hit
        whose triangle faces the same way (cosine >= ``min_cos``) and that is at most
        ``ratio`` times as far as the closest surface point (plus ``slack`` metres) and at
        most ``max_shoot`` metres away wins; other points go to their closest surface point.
        Returns (N, 3) points on the surface, (N,) triangle ids, (N,) bool: projected along
        the normal.
        """
        o3d = self._o3d
        points = np.asarray(points, dtype=float)
        closest, best_tri, _ = self.closest(points)
        limit = np.minimum(ratio * np.linalg.norm(closest - points, axis=1) + slack, max_shoot)
        best_t = np.full(len(points), np.inf)
        best = closest.copy()
        fn = self.face_normals()
        for sign in (1.0, -1.0):
            rays = np.concatenate([points, sign * normals], axis=1).astype(np.float32)
            ans = self._scene.cast_rays(o3d.core.Tensor(rays))
            t = ans["t_hit"].numpy().astype(float)
            tri = ans["primitive_ids"].numpy().astype(np.int64)
            ok = np.isfinite(t) & (t <= limit) & (t < best_t)
            ok[ok] &= np.einsum("nj,nj->n", fn[tri[ok]], normals[ok]) >= min_cos
            uv = ans["primitive_uvs"].numpy().astype(float)[ok]
            bary = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
            best[ok] = np.einsum("nk,nkj->nj", bary, self.vertices[self.faces[tri[ok]]])
            best_t[ok] = t[ok]
            best_tri[ok] = tri[ok]
        return best, best_tri, np.isfinite(best_t)


def _vertex_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(out, faces[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def _edge_laplacian(faces, n_vertices):
    """(V, V) sparse row-normalised adjacency over the mesh's edges (uniform Laplacian)."""
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n_vertices, n_vertices)).tocsr()
    a.data[:] = 1.0                                  # duplicates summed: back to 1
    deg = np.asarray(a.sum(axis=1)).ravel()
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)
    return sp.diags(inv) @ a, deg > 0


def _merge_duplicates(vertices, faces, tol: float = 1e-9):
    """Vertices at the same place (within ``tol`` metres) made one, as in STL files.

    Returns (vertices (V', 3), faces (T, 3) into them, inverse (V,) original -> merged),
    or the inputs and None when there are no duplicates.
    """
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    keys = np.round(v / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(v):
        return v, f, None
    inverse = inverse.ravel()
    return v[first], inverse[f], inverse


class _Parts:
    """The connected components of a mesh, each closed one as its own signed-distance scene."""

    #: only the largest components occlude others (scans can hold many small pieces)
    MAX_PARTS = 50

    def __init__(self, vertices, faces):
        import open3d as o3d
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self._o3d = o3d
        v = np.asarray(vertices, dtype=float)
        f = np.asarray(faces, dtype=np.int64)
        self._vertices, self._faces = v, f
        n = len(v)
        graph = coo_matrix((np.ones(2 * len(f)), (np.concatenate([f[:, 0], f[:, 1]]),
                                                   np.concatenate([f[:, 1], f[:, 2]]))), shape=(n, n))
        self.count, self.vertex_label = connected_components(graph, directed=False)
        self.face_label = self.vertex_label[f[:, 0]]
        self.scenes = {}
        if self.count < 2:
            return
        sizes = np.bincount(self.face_label, minlength=self.count)
        order = np.argsort(-sizes)[:self.MAX_PARTS]
        for c in order[sizes[order] >= 4]:          # a closed component has at least 4 triangles
            part = f[self.face_label == c]
            edges = np.sort(np.concatenate([part[:, [0, 1]], part[:, [1, 2]], part[:, [2, 0]]]), axis=1)
            if np.any(np.unique(edges, axis=0, return_counts=True)[1] != 2):
                continue                            # open: it has no inside to hide anything
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                                o3d.core.Tensor(f[self.face_label == c].astype(np.uint32)))
            self.scenes[int(c)] = scene

    def inside_other(self, points, own, depth: float = 0.0) -> np.ndarray:
        """(N,) bool: each point deeper than ``depth`` metres inside a component other than
        ``own`` (N,) (component labels)."""
        points = np.asarray(points, dtype=float)
        out = np.zeros(len(points), dtype=bool)
        for c, scene in self.scenes.items():
            others = np.nonzero(own != c)[0]
            if len(others) == 0:
                continue
            sd = scene.compute_signed_distance(
                self._o3d.core.Tensor(points[others].astype(np.float32))).numpy()
            out[others[sd < -depth]] = True
        return out


    def push_out(self, points, depth: float = 0.0, rounds: int = 3) -> np.ndarray:
        """(N, 3) points moved out of every component they are deeper than ``depth`` inside,
        onto the visible surface.

        First alternating projections (a point inside a component goes to that component's
        closest surface point, which may lie inside another); points still inside after
        ``rounds`` go to the nearest of dense samples of the visible surface around the
        creases where parts meet (``CREASE_SPACING`` apart).
        """
        out = np.array(points, dtype=float)
        for _ in range(rounds):
            moved = False
            for scene in self.scenes.values():
                t = self._o3d.core.Tensor(out.astype(np.float32))
                inside = scene.compute_signed_distance(t).numpy() < -depth
                if inside.any():
                    query = self._o3d.core.Tensor(out[inside].astype(np.float32))
                    out[inside] = scene.compute_closest_points(query)["points"].numpy()
                    moved = True
            if not moved:
                return out
        still = self._inside_any(out, depth)
        if still.any():
            samples, tree = self._crease_samples()
            if len(samples):
                out[still] = samples[tree.query(out[still])[1]]
        return out

    #: spacing of the visible-surface samples around creases (metres)
    CREASE_SPACING = 3e-4

    def _inside_any(self, points, depth):
        out = np.zeros(len(points), dtype=bool)
        t = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))
        for scene in self.scenes.values():
            out |= scene.compute_signed_distance(t).numpy() < -depth
        return out

    def _crease_samples(self):
        """Dense samples of the visible surface on triangles near another part, and a KD-tree."""
        if getattr(self, "_crease", None) is None:
            from scipy.spatial import cKDTree

            v, f = self._vertices, self._faces
            tri = v[f]
            size = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
            probe = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2], tri.mean(axis=1)])
            near = np.zeros(len(f), dtype=bool)
            t = self._o3d.core.Tensor(probe.astype(np.float32))
            for c, scene in self.scenes.items():
                sd = np.abs(scene.compute_signed_distance(t).numpy()).reshape(4, -1).min(axis=0)
                near |= (self.face_label != c) & (sd < 0.5 * size)
            rng = np.random.default_rng(0)
            idx = np.nonzero(near)[0]
            area = 0.5 * np.linalg.norm(np.cross(tri[idx, 1] - tri[idx, 0], tri[idx, 2] - tri[idx, 0]),
                                        axis=1)
            count = np.minimum(np.ceil(2.0 * area / self.CREASE_SPACING ** 2).astype(int) + 3, 20000)
            which = np.repeat(idx, count)
            a, b = rng.random((2, len(which), 1))
            flip = a + b > 1
            a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
            pts = tri[which, 0] + a * (tri[which, 1] - tri[which, 0]) + b * (tri[which, 2] - tri[which, 0])
            pts = pts[~self.inside_other(pts, self.face_label[which], 1e-6)]
            self._crease = (pts, cKDTree(pts) if len(pts) else None)
        return self._crease


def hidden_vertices(vertices, faces) -> np.ndarray:
    """(V,) bool: vertices inside another connected component of the mesh.

    Meshes built from parts (``core.objects``: a cup's handle tube ends inside
    the body's wall) and scans merged from pieces have surface inside the
    object; the warp field is not fitted there (a hidden handle end moves with
    the handle, the wall around it stays: no smooth field does both), and
    visible source vertices are not projected there.
    """
    mv, mf, inverse = _merge_duplicates(vertices, faces)
    parts = _Parts(mv, mf)
    hidden = parts.inside_other(mv, parts.vertex_label)
    return hidden if inverse is None else hidden[inverse]


def _farthest_points(points, count: int, seed_index: int = 0) -> np.ndarray:
    """Indices of ``count`` points spread evenly by farthest-point sampling."""
    n = len(points)
    if count >= n:
        return np.arange(n)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = seed_index
    dist = np.linalg.norm(points - points[seed_index], axis=1)
    for k in range(1, count):
        chosen[k] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[k]], axis=1))
    return chosen


def _smoothstep_fade(d, band):
    """1 at d = 0, 0 at d >= band, C1 in between."""
    s = np.clip(np.asarray(d) / band, 0.0, 1.0)
    return 1.0 - s * s * (3.0 - 2.0 * s)


def _points_array(points, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"{name} must be an array (N, 3) of points in metres, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InvalidInputError(f"{name}: {int(np.sum(~np.isfinite(p).all(axis=1)))} points are NaN or infinite")
    return p


# =====================================================================================
# the warp
# =====================================================================================
class MeshWarp:
    """A warp from a source object's mesh onto a target object's (thesis 5.4.2).

    source_vertices : (V, 3) metres, source frame; source_faces : (T, 3)
    target_vertices : (W, 3) metres, target frame; target_faces : (U, 3)
    offsets : (V, 3) metres; ``source_vertices + offsets`` lies on the target surface
    correspondences : the snapped pairs the warp was fitted to
    report : diagnostics of the fit (see ``fit``)

    Build with ``MeshWarp.fit``; see the module docstring for the method.
    """

    def __init__(self, source_vertices, source_faces, target_vertices, target_faces, offsets,
                 correspondences: Correspondences | None = None, rbf_centres: int = 500,
                 surface_band: float = 0.003, report: dict | None = None):
        from scipy.interpolate import RBFInterpolator

        self.source_vertices = np.asarray(source_vertices, dtype=float)
        self.source_faces = np.asarray(source_faces, dtype=np.int64)
        self.target_vertices = np.asarray(target_vertices, dtype=float)
        self.target_faces = np.asarray(target_faces, dtype=np.int64)
        self.offsets = np.asarray(offsets, dtype=float)
        if self.offsets.shape != self.source_vertices.shape:
            raise InvalidInputError(
                f"offsets must be (V, 3) = {self.source_vertices.shape}, got {self.offsets.shape}")
        self.correspondences = correspondences
        self.surface_band = float(surface_band)
        self.report = dict(report or {})
        used = np.zeros(len(self.source_vertices), dtype=bool)
        used[self.source_faces.ravel()] = True
        self.hidden = hidden_vertices(self.source_vertices, self.source_faces)
        candidates = np.nonzero(used & ~self.hidden)[0]
        if len(candidates) < MIN_PAIRS:
            candidates = np.nonzero(used)[0]
        if len(candidates) > 20000:
            candidates = np.sort(np.random.default_rng(0).choice(candidates, 20000, replace=False))
        centres = candidates[_farthest_points(self.source_vertices[candidates], int(rbf_centres))]
        self.centre_indices = centres
        self._field = RBFInterpolator(self.source_vertices[centres], self.offsets[centres],
                                      kernel="thin_plate_spline", degree=1, smoothing=1e-9)
        # the surface correction uses the visible surface only (triangles with a visible vertex)
        visible = ~np.all(self.hidden[self.source_faces], axis=1)
        self._surface_faces = self.source_faces[visible]
        self._source_query = _SurfaceQuery(self.source_vertices, self._surface_faces)
        self._target_query = None
        self._target_parts = None

    def _onto_target(self, points) -> np.ndarray:
        """(N, 3) points moved to the target's closest visible surface point."""
        if self._target_query is None:
            tv, tf, _ = _merge_duplicates(self.target_vertices, self.target_faces)
            self._target_query = _SurfaceQuery(tv, tf)
            self._target_parts = _Parts(tv, tf)
        out = self._target_query.closest(points)[0]
        return self._target_parts.push_out(out, 1e-4) if self._target_parts.scenes else out

    def _source_hidden(self, closest, tri) -> np.ndarray:
        """(N,) bool: source-surface points deeper than 0.1 mm inside another source part."""
        if getattr(self, "_source_parts", None) is None:
            sv, sf, inverse = _merge_duplicates(self.source_vertices, self.source_faces)
            self._source_parts = _Parts(sv, sf)
            self._source_inverse = inverse
        parts = self._source_parts
        if not parts.scenes:
            return np.zeros(len(closest), dtype=bool)
        corner = self._surface_faces[tri, 0]
        if self._source_inverse is not None:
            corner = self._source_inverse[corner]
        return parts.inside_other(closest, parts.vertex_label[corner], 1e-4)

    # -- fitting ------------------------------------------------------------------
    @classmethod
    def fit(cls, source_vertices, source_faces, target_vertices, target_faces,
            correspondences: Correspondences, *, max_distance: float | None = None,
            rounds: int = 10, smooth_steps: int = 4, smooth_weight: float = 0.5,
            rbf_centres: int = 500, surface_band: float = 0.003, projection: str = "normal",
            max_shoot: float | None = None,
            source_name: str = "source mesh", target_name: str = "target mesh") -> "MeshWarp":
        """Warp the source mesh onto the target from correspondence pairs.

        source_vertices (V, 3), source_faces (T, 3): the mesh the prior was observed on, metres
        target_vertices (W, 3), target_faces (U, 3): the new object, metres
        correspondences : pairs (source frame, target frame), snapped here onto the meshes
        max_distance : see ``Correspondences.snapped``
        rounds, smooth_steps, smooth_weight : the relaxation (module docstring, step 4)
        rbf_centres, surface_band : the extrapolating field (module docstring)
        source_name, target_name : the meshes' names in error messages (e.g. their files)

        ``report`` of the result: ``pair_residual_mm`` (P,) distance of each pair's
        warped source point to its target point, ``max_surface_mm`` the largest distance of
        a warped vertex to the target surface, ``target_coverage`` the share of target
        vertices within ``coverage_mm`` of a warped source vertex, ``seconds``.
        """
        import time

        from scipy.interpolate import RBFInterpolator

        t0 = time.perf_counter()
        check_object_mesh(source_vertices, source_faces, source_name, watertight=False)
        check_object_mesh(target_vertices, target_faces, target_name)
        if not isinstance(correspondences, Correspondences):
            raise InvalidInputError("correspondences must be a Correspondences (read_correspondences(path))")
        if not isinstance(rounds, int) or rounds < 0:
            raise InvalidInputError(f"rounds must be a whole number >= 0, got {rounds!r}")
        if projection not in ("normal", "closest"):
            raise InvalidInputError(f"projection must be 'normal' or 'closest', got {projection!r}")
        if not 0.0 <= smooth_weight <= 1.0:
            raise InvalidInputError(f"smooth_weight must lie in 0..1, got {smooth_weight!r}")
        correspondences.validate()
        sv = np.asarray(source_vertices, dtype=float)
        sf = np.asarray(source_faces, dtype=np.int64)
        tv = np.asarray(target_vertices, dtype=float)
        tf = np.asarray(target_faces, dtype=np.int64)
        pairs = correspondences.snapped(sv, sf, tv, tf, max_distance=max_distance)
        pairs.validate()          # snapping can merge points: check again
        # work on meshes with duplicate vertices merged (STL): edges connect the triangles
        given_sv, given_sf, given_tv, given_tf = sv, sf, tv, tf
        sv, sf, source_inverse = _merge_duplicates(sv, sf)
        tv, tf, _ = _merge_duplicates(tv, tf)

        source_query = _SurfaceQuery(sv, sf)
        target_query = _SurfaceQuery(tv, tf)
        # visible source vertices go onto the target's visible surface, not inside a part:
        # where a projection lands deeper than 0.1 mm inside another part of the target, it is
        # redone onto the triangles with no hidden vertex
        target_parts = _Parts(tv, tf)
        source_visible = ~hidden_vertices(sv, sf)
        strict_faces = tf[~np.any(target_parts.inside_other(tv, target_parts.vertex_label)[tf], axis=1)]
        strict_query = _SurfaceQuery(tv, strict_faces) if len(strict_faces) else target_query
        _, pair_tri, pair_bary = source_query.closest(pairs.source)
        pair_faces = sf[pair_tri]

        def pair_positions(offsets):
            return pairs.source + np.einsum("pk,pkj->pj", pair_bary, offsets[pair_faces])

        # 2. correspondence-driven thin-plate-spline deformation
        tps = RBFInterpolator(pairs.source, pairs.target - pairs.source,
                              kernel="thin_plate_spline", degree=1)
        deformed = sv + tps(sv)
        # 3. projection onto the target
        edge = np.linalg.norm(sv[sf[:, 0]] - sv[sf[:, 1]], axis=1)
        shoot = float(max_shoot) if max_shoot is not None else 4.0 * float(np.median(edge))

        def project(points):
            normals = _vertex_normals(points, sf)

            def onto(query, p, n):
                if projection == "closest":
                    return query.closest(p)[:2]
                return query.project(p, n, shoot)[:2]

            out, tri = onto(target_query, points, normals)
            bad = source_visible & target_parts.inside_other(out, target_parts.face_label[tri], 1e-4)
            if bad.any():
                out[bad] = onto(strict_query, points[bad], normals[bad])[0]
                # a large triangle can still reach into the other part: out of it, to its surface
                out[bad] = target_parts.push_out(out[bad], 1e-4)
            return out

        offsets = project(deformed) - sv
        # 4. relaxation: smooth, pin the pairs, project
        # the pairs' least-squares affine map: smoothing acts on the offsets beyond it
        homogeneous = np.c_[pairs.source, np.ones(len(pairs))]
        affine = np.linalg.lstsq(homogeneous, pairs.target - pairs.source, rcond=None)[0]
        base = np.c_[sv, np.ones(len(sv))] @ affine
        lap, has_edges = _edge_laplacian(sf, len(sv))
        for _ in range(rounds):
            rest = offsets - base
            for _ in range(smooth_steps):
                rest = np.where(has_edges[:, None],
                                (1.0 - smooth_weight) * rest + smooth_weight * (lap @ rest), rest)
            offsets = base + rest
            residual = pairs.target - pair_positions(offsets)
            pin = RBFInterpolator(pairs.source, residual, kernel="thin_plate_spline", degree=1)
            offsets = offsets + pin(sv)
            offsets = project(sv + offsets) - sv

        warped = sv + offsets
        pair_residual = np.linalg.norm(pair_positions(offsets) - pairs.target, axis=1)
        surface = np.linalg.norm(target_query.closest(warped)[0] - warped, axis=1)
        from scipy.spatial import cKDTree

        edge = np.linalg.norm(tv[tf[:, 0]] - tv[tf[:, 1]], axis=1)
        coverage_radius = max(0.002, 2.0 * float(np.median(edge)))
        near, _ = cKDTree(warped).query(tv, k=1)
        report = {
            "pair_residual_mm": pair_residual * 1000.0,
            "max_surface_mm": float(surface.max() * 1000.0),
            "target_coverage": float(np.mean(near <= coverage_radius)),
            "coverage_mm": coverage_radius * 1000.0,
        }
        if source_inverse is not None:
            offsets = offsets[source_inverse]
        warp = cls(given_sv, given_sf, given_tv, given_tf, offsets, pairs, rbf_centres=rbf_centres,
                   surface_band=surface_band, report=report)
        warp.report["seconds"] = time.perf_counter() - t0
        return warp

    # -- applying -------------------------------------------------------------------
    def mesh_offsets(self, points) -> np.ndarray:
        """(N, 3) offsets of the mesh warp at the closest visible source-surface point ``c`` of
        each point, metres: ``c`` plus the barycentric interpolation of its triangle's vertex
        offsets, snapped onto the target's visible surface, minus ``c``."""
        p = _points_array(points, "points")
        closest, tri, bary = self._source_query.closest(p)
        return self._mesh_offsets(closest, tri, bary)

    def _mesh_offsets(self, closest, tri, bary):
        offsets = np.einsum("nk,nkj->nj", bary, self.offsets[self._surface_faces[tri]])
        # a triangle whose corners land on different sheets (across a crease) interpolates
        # off the target's surface: the snap puts a contact point back on it (not points
        # hidden inside another part of the source: they may stay inside)
        visible = ~self._source_hidden(closest, tri)
        if visible.any():
            offsets[visible] = self._onto_target(closest[visible] + offsets[visible]) - closest[visible]
        return offsets

    def warp_points(self, points) -> np.ndarray:
        """Warp points anywhere in space: (N, 3) source frame, metres -> (N, 3) target frame.

        On the source surface this is the mesh warp itself (a contact point lands on the
        target surface); off it, the RBF-extrapolated field, blended within ``surface_band``.
        """
        p = _points_array(points, "points")
        if len(p) == 0:
            return np.zeros((0, 3))
        out = p + self._field(p)
        closest, tri, bary = self._source_query.closest(p)
        d = np.linalg.norm(closest - p, axis=1)
        near = np.nonzero(d < self.surface_band)[0]
        if len(near):
            mesh = self._mesh_offsets(closest[near], tri[near], bary[near])
            correction = mesh - self._field(closest[near])
            out[near] += _smoothstep_fade(d[near], self.surface_band)[:, None] * correction
        return out

    def warp_poses(self, poses, lengths) -> np.ndarray:
        """Warp segment poses through three points each (thesis 5.4.2).

        poses : (N, 4, 4) float, segment -> source object frame, metres
        lengths : (N,) or scalar, metres, each segment's length along its +Y axis
        Returns (N, 4, 4) segment -> target object frame: proper, orthonormal, same lengths.
        """
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise InvalidInputError(f"poses must be an array (N, 4, 4), got shape {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise InvalidInputError("poses: some matrices are NaN or infinite")
        n = len(poses)
        lengths = np.broadcast_to(np.asarray(lengths, dtype=float), (n,)) if np.ndim(lengths) == 0 \
            else np.asarray(lengths, dtype=float)
        if lengths.shape != (n,):
            raise InvalidInputError(f"lengths must be (N,) = ({n},) metres, got shape {lengths.shape}")
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise InvalidInputError("lengths must be positive, finite metres")
        if n == 0:
            return np.zeros((0, 4, 4))
        origin, y, z = poses[:, :3, 3], poses[:, :3, 1], poses[:, :3, 2]
        half = 0.5 * lengths[:, None]
        centre = origin + half * y
        end = origin + 2.0 * half * y
        roll = centre + half * z
        warped = self.warp_points(np.concatenate([centre, end, roll])).reshape(3, n, 3)
        c, e, r = warped
        y_new = e - c
        y_norm = np.linalg.norm(y_new, axis=1, keepdims=True)
        z_new = r - c
        z_new = z_new - np.sum(z_new * y_new, axis=1, keepdims=True) * y_new / np.maximum(y_norm, 1e-300) ** 2
        z_norm = np.linalg.norm(z_new, axis=1, keepdims=True)
        bad = (y_norm[:, 0] < 1e-9 * lengths) | (z_norm[:, 0] < 1e-9 * lengths)
        y_new = np.where(bad[:, None], y, y_new / np.maximum(y_norm, 1e-300))
        z_new = np.where(bad[:, None], z, z_new / np.maximum(z_norm, 1e-300))
        x_new = np.cross(y_new, z_new)
        out = np.zeros((n, 4, 4))
        out[:, :3, 0], out[:, :3, 1], out[:, :3, 2] = x_new, y_new, z_new
        out[:, :3, 3] = c - half * y_new
        out[:, 3, 3] = 1.0
        return out


def fit_from_files(source_mesh, target_mesh, correspondences_path, **kwargs) -> MeshWarp:
    """``MeshWarp.fit`` from a source mesh file, a target mesh file and a correspondence file
    (errors name the files)."""
    from .scanning import read_mesh

    sv, sf = read_mesh(source_mesh)
    tv, tf = read_mesh(target_mesh)
    corr = read_correspondences(correspondences_path)
    return MeshWarp.fit(sv, sf, tv, tf, corr, source_name=str(source_mesh),
                        target_name=str(target_mesh), **kwargs)


__all__ = ["CORRESPONDENCE_FORMAT", "CORRESPONDENCE_VERSION", "MIN_PAIRS", "Correspondences",
           "read_correspondences", "write_correspondences", "check_object_mesh", "MeshWarp",
           "fit_from_files"]
