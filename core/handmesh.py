"""The synthetic hand: a procedural, watertight, skinned hand mesh (thesis 3.5, 4.2.2).

The thesis's synthetic hand (3.5.2) is a 3d scan bound to a forward-kinematics
skeleton in Maya, with skin weights that bind the scan to the phalanges
(figure 3.8). We download no scan: the mesh is generated once, at
development time, from an implicit model of the default right hand
(``default_anatomy()``) and committed as ``core/data/hand_template.npz``.
At run time the template is adapted to any anatomy and deformed by linear
blend skinning with numpy alone (it runs inside Blender).

Template (``python -m core.handmesh --build-template``; scipy, scikit-image and
open3d are used there only; deterministic on one machine, while another CPU rounds
differently and gives the same surface with a few more or fewer vertices, so the
committed template is what every machine loads):

* Signed distance field in the palm frame of the rest pose. Each phalanx
  (and the thumb's metacarpal) is a tapered capsule along its segment's +Y
  whose front-to-back radius is half the segment's thickness at the proximal
  end and half the next segment's at the distal end; its side-to-side radius
  is the same but clipped so that neighbouring fingers keep a gap of
  ``FINGER_GAP`` (the fingers touch in the rest pose, a fused mesh could not
  spread them). Fingertips are rounded, end exactly at the tip keypoint and
  are flattened front-to-back. The palm is a rounded slab (the rounded box of
  a convex polygon through the wrist, thumb_cmc and the four MCPs) about the
  palm's thickness, with a carpus ellipsoid that rounds the (closed) wrist end
  and hypothenar and thenar bulges; the thenar lies along thumb_mc.
* The pieces are joined by a polynomial smooth minimum (a few mm blend
  radius): phalanges of one finger with each other and each finger with the
  palm. Different fingers are joined by a hard minimum so that no blend
  bridges the gaps between them.
* Marching cubes (Lewiner) at ``VOXEL`` spacing (fine enough to keep the
  finger gaps open), Taubin smoothing, quadric decimation (open3d), then
  isotropic remeshing (Botsch and Kobbelt 2004: split long edges, collapse
  short ones under the link condition, flip edges toward valence 6,
  tangential relaxation, projection onto the implicit surface, each vertex
  onto its own finger's field) to about ``TARGET_VERTICES`` evenly sized,
  well-shaped triangles, which deform better than decimation's slivers. The
  result is checked to be one watertight, manifold, consistently wound
  component with outward normals and no edge joining two fingers away from
  the webs.
* Skin weights: "bone heat" (Baran and Popovic, "Automatic rigging and
  animation of 3D characters", SIGGRAPH 2007; the method of Blender's
  automatic weights). Every vertex is given its segment: the finger (or the
  palm) whose primitive is nearest decides the chain, the joint planes (the
  child's rest XZ plane through the joint) decide the phalanx, so no finger's
  weights leak onto its neighbour's skin; the palm is a region (the slab's
  core polygon), not a line. For every segment s the weights solve
  ``(C + M H) w_s = M H p_s`` with C the cotangent stiffness matrix
  (negative cotangents clipped, which keeps the solution non-negative), M
  the lumped vertex areas, H = HEAT / d^2 with d the vertex's distance to its
  segment's bone (or palm region) and p_s the indicator of the vertices of s.
  The blend across a joint is thus about as wide as the limb is thick,
  smooth, and the weights sum to one. They are then cut to the
  ``MAX_INFLUENCES`` = 4 largest, weights under ``MIN_WEIGHT`` dropped, and
  renormalised.

Adapting to an anatomy (thesis 4.2.2: "elongate or shorten each phalanx and
the associated mesh", "the scale of a mesh includes not only its elongation
but also its thickness"): every vertex is expressed in the rest frame of each
segment that influences it in the template hand, scaled along +Y by the
segment's length ratio and across (X and Z) by its thickness ratio, and
mapped into the target anatomy's rest frame; the palm's map is instead an
affine map of the palm plane fitted to its six keypoints (wrist, thumb_cmc,
the four MCPs) with the thickness ratio across the plane, plus a smooth
(Gaussian) correction that makes it exact at those keypoints. The images are
blended with the skin weights. A left hand is the mirror image of the right
one (x -> -x) with the faces' winding flipped so that normals stay outward.

Skinning is plain linear blend skinning, the same as Blender's Armature
modifier (no preserve volume) for bones whose rest matrices are the
anatomy's ``rest_frames``::

    v' = sum_s w_s  T_s @ inverse(rest_frame_s) @ v

Only numpy is imported at module level and by the run-time functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .anatomy import Anatomy
from .errors import FileFormatError, InvalidInputError
from .handmodel import FINGER_SEGMENTS, N_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_NAMES

TEMPLATE_PATH = Path(__file__).resolve().parent / "data" / "hand_template.npz"
TEMPLATE_FORMAT = "hoi.hand_template"
TEMPLATE_VERSION = 1

#: skinning limits (the Blender side and game engines expect at most 4 bones a vertex)
MAX_INFLUENCES = 4
MIN_WEIGHT = 0.01

# -- template generation parameters (metres) ----------------------------------------
VOXEL = 0.0010            # marching-cubes grid spacing
FINGER_GAP = 0.0016       # least gap between neighbouring fingers in the rest pose
BLEND_PHALANX = 0.002     # smooth-min radius between phalanges of one finger
BLEND_PALM = 0.005        # between a finger and the palm
BLEND_THUMB = 0.007       # between the thumb (with the thenar) and the palm
BLEND_PALM_PARTS = 0.010  # between the slab, the carpus and the hypothenar
BREADTH_RATIO = 1.04      # side-to-side / front-to-back radius before clipping
TIP_FLATTEN = 0.82        # front-to-back squash of the fingertip's cap
TARGET_VERTICES = 7500
WEB_DISTANCE = 0.004     # skin this near the palm's surface is web, not finger
HEAT = 5.0                # bone-heat constant (Baran & Popovic use 1; 5 narrows the blends)
PALM_INDICES = np.array([0, 1, 5, 9, 13, 17])  # wrist, thumb_cmc, four MCPs

_MIRROR_X = np.array([-1.0, 1.0, 1.0])


# =====================================================================================
# run time (numpy only)
# =====================================================================================
@dataclass
class HandMesh:
    """A skinned hand mesh in the rest pose of one anatomy.

    vertices : (V, 3) float, metres, palm frame of the anatomy's rest pose
    faces : (T, 3) int, counter-clockwise seen from outside (outward normals)
    weights : (V, 16) float, skin weight of every segment (SEGMENT_NAMES
        order); non-negative, at most 4 non-zero per row, rows sum to 1
    side : "right" or "left"
    """

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    side: str = "right"

    def vertex_groups(self, names=None) -> dict:
        """{group name: (indices (n,) int, weights (n,) float)} for every segment.

        names : 16 names in SEGMENT_NAMES order (e.g. ``naming.bone_names(...)``);
        the segment names by default. Every segment has a non-empty group.
        """
        names = SEGMENT_NAMES if names is None else tuple(names)
        if len(names) != N_SEGMENTS:
            raise InvalidInputError(f"vertex_groups needs 16 names, not {len(names)}")
        groups = {}
        for s, name in enumerate(names):
            idx = np.flatnonzero(self.weights[:, s] > 0.0)
            groups[name] = (idx, self.weights[idx, s])
        return groups

    def influences(self) -> tuple[np.ndarray, np.ndarray]:
        """(V, 4) segment indices and (V, 4) weights, largest first (unused slots weight 0)."""
        order = np.argsort(-self.weights, axis=1, kind="stable")[:, :MAX_INFLUENCES]
        return order, np.take_along_axis(self.weights, order, axis=1)

    def face_normals(self) -> np.ndarray:
        """(T, 3) unit outward normals of the faces."""
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def volume(self) -> float:
        """Enclosed volume, m^3 (positive for outward normals)."""
        tri = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` of the rest mesh (trimesh is imported here only)."""
        import trimesh

        return trimesh.Trimesh(vertices=np.array(self.vertices), faces=np.array(self.faces),
                               process=False)


_TEMPLATE_CACHE: dict = {}


def load_template(path: str | Path | None = None) -> dict:
    """The committed template (cached): vertices, faces, influences and its anatomy.

    Returns a dict with ``vertices`` (V, 3) float64 m, ``faces`` (T, 3) int64,
    ``weights`` (V, 16) float64, ``anatomy`` (the right-hand Anatomy the
    template was built for), ``inf_index``/``inf_weight`` (V, 4) and
    ``local`` (V, 4, 3): every vertex in the template rest frame of each of
    its influences.
    """
    path = Path(TEMPLATE_PATH if path is None else path)
    key = str(path)
    if key in _TEMPLATE_CACHE:
        return _TEMPLATE_CACHE[key]
    try:
        with np.load(path, allow_pickle=False) as data:
            fmt = str(data["format"])
            version = int(data["format_version"])
            vertices = data["vertices"].astype(np.float64)
            faces = data["faces"].astype(np.int64)
            inf_index = data["influence_index"].astype(np.int64)
            inf_weight = data["influence_weight"].astype(np.float64)
            kp = data["rest_keypoints"].astype(np.float64)
            thickness = data["thickness"].astype(np.float64)
    except (OSError, KeyError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable hand template ({exc}); "
                              "rebuild it with `python -m core.handmesh --build-template`") from None
    if fmt != TEMPLATE_FORMAT or version != TEMPLATE_VERSION:
        raise FileFormatError(f"{path}: format {fmt!r} version {version} is not "
                              f"{TEMPLATE_FORMAT!r} version {TEMPLATE_VERSION}")
    template = _prepare_template(vertices, faces, inf_index, inf_weight, Anatomy(kp, thickness, "right"))
    _TEMPLATE_CACHE[key] = template
    return template


def _prepare_template(vertices, faces, inf_index, inf_weight, anatomy) -> dict:
    inf_weight = inf_weight / inf_weight.sum(axis=1, keepdims=True)
    weights = np.zeros((len(vertices), N_SEGMENTS))
    # zero-weight slots repeat an index: accumulate
    np.add.at(weights, (np.repeat(np.arange(len(vertices)), inf_index.shape[1]), inf_index.ravel()),
              inf_weight.ravel())
    frames = anatomy.rest_frames
    inv = _invert(frames)
    r = inv[inf_index, :3, :3]                     # (V, 4, 3, 3)
    t = inv[inf_index, :3, 3]                      # (V, 4, 3)
    local = np.einsum("vkij,vj->vki", r, vertices) + t
    # the palm's map works in the palm's rest frame on all vertices
    palm_local = vertices @ inv[0, :3, :3].T + inv[0, :3, 3]
    for arr in (vertices, faces, weights, inf_index, inf_weight, local, palm_local):
        arr.setflags(write=False)
    return {"vertices": vertices, "faces": faces, "weights": weights, "anatomy": anatomy,
            "inf_index": inf_index, "inf_weight": inf_weight, "local": local,
            "palm_local": palm_local}


def _invert(frames: np.ndarray) -> np.ndarray:
    rt = np.swapaxes(frames[..., :3, :3], -1, -2)
    out = np.zeros_like(frames)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ frames[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def hand_mesh(anatomy: Anatomy, template: dict | None = None) -> HandMesh:
    """The synthetic hand adapted to ``anatomy`` (thesis 4.2.2), in its rest pose.

    Each template vertex is moved by the length and thickness ratios of the
    segments that influence it (see the module docstring); a left anatomy
    gets the mirror image of the right hand built for ``anatomy.mirrored()``.
    Returns a HandMesh with vertices in the palm frame of the anatomy's rest
    pose, metres.
    """
    if not isinstance(anatomy, Anatomy):
        raise InvalidInputError(f"hand_mesh needs an Anatomy, not {type(anatomy).__name__}")
    template = load_template() if template is None else template
    left = anatomy.side == "left"
    target = anatomy.mirrored() if left else anatomy
    source = template["anatomy"]

    length_ratio = target.segment_lengths / source.segment_lengths
    thick_ratio = target.thickness / source.thickness
    scale = np.stack([thick_ratio, length_ratio, thick_ratio], axis=1)  # (16, 3) x, y, z

    idx = template["inf_index"]
    w = template["inf_weight"]
    local = template["local"] * scale[idx]                              # (V, 4, 3)
    palm_mapped = _palm_map(source, target, template["palm_local"])    # (V, 3) in target palm frame
    frames = target.rest_frames
    mapped = np.einsum("vkij,vkj->vki", frames[idx, :3, :3], local) + frames[idx, :3, 3]
    palm_world = palm_mapped @ frames[0, :3, :3].T + frames[0, :3, 3]
    is_palm = idx == 0
    mapped[is_palm] = np.broadcast_to(palm_world[:, None, :], mapped.shape)[is_palm]
    vertices = np.einsum("vk,vki->vi", w, mapped)

    faces = template["faces"]
    if left:
        vertices = vertices * _MIRROR_X
        faces = faces[:, ::-1]
    return HandMesh(vertices=vertices, faces=np.array(faces), weights=np.array(template["weights"]),
                    side=anatomy.side)


def _palm_map(source: Anatomy, target: Anatomy, palm_local: np.ndarray) -> np.ndarray:
    """Map points in the source palm's rest frame to the target palm's rest frame.

    An affine map of the palm plane (x, y) fitted to the six palm keypoints,
    z scaled by the palm thickness ratio, plus a Gaussian radial-basis
    correction that is exact at the six keypoints.
    """
    inv_s = _invert(source.rest_frames[0])
    inv_t = _invert(target.rest_frames[0])
    ps = source.rest_keypoints[PALM_INDICES] @ inv_s[:3, :3].T + inv_s[:3, 3]
    pt = target.rest_keypoints[PALM_INDICES] @ inv_t[:3, :3].T + inv_t[:3, 3]
    tz = target.thickness[0] / source.thickness[0]
    design = np.column_stack([ps[:, 0], ps[:, 1], np.ones(len(ps))])
    coef, *_ = np.linalg.lstsq(design, pt[:, :2], rcond=None)          # (3, 2)

    def affine(p):
        xy = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))]) @ coef
        return np.column_stack([xy, p[:, 2] * tz])

    residual = pt - affine(ps)
    if not np.any(np.abs(residual) > 1e-12):
        return affine(palm_local)
    sigma = 0.5 * source.segment_lengths[0]
    gram = np.exp(-np.sum((ps[:, None] - ps[None]) ** 2, axis=-1) / sigma ** 2)
    alpha = np.linalg.solve(gram, residual)
    kernel = np.exp(-np.sum((palm_local[:, None] - ps[None]) ** 2, axis=-1) / sigma ** 2)
    return affine(palm_local) + kernel @ alpha


def skinning_matrices(anatomy: Anatomy, segment_poses: np.ndarray) -> np.ndarray:
    """(..., 16, 4, 4) segment poses -> (..., 16, 4, 4) T_s @ inverse(rest_frame_s)."""
    poses = np.asarray(segment_poses, dtype=float)
    if poses.shape[-3:] != (N_SEGMENTS, 4, 4):
        raise InvalidInputError(f"segment poses must be (..., 16, 4, 4), not {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InvalidInputError("segment poses contain NaN or infinite values")
    return poses @ _invert(anatomy.rest_frames)


def skin_vertices(mesh: HandMesh, anatomy: Anatomy, segment_poses: np.ndarray) -> np.ndarray:
    """Linear blend skinning: (..., 16, 4, 4) segment poses -> (..., V, 3) vertices, metres.

    ``mesh`` must be ``hand_mesh(anatomy)`` (its vertices in the anatomy's
    rest pose). v' = sum_s w_s (T_s @ inverse(rest_frame_s)) v, as Blender's
    Armature modifier without preserve volume. Computed as one product
    (V, 16*4) @ (..., 16*4, 3) of the weighted homogeneous rest vertices and
    the skinning matrices.
    """
    if mesh.side != anatomy.side:
        raise InvalidInputError(f"a {mesh.side} hand mesh cannot be skinned with a {anatomy.side} anatomy")
    m = skinning_matrices(anatomy, segment_poses)
    lead = m.shape[:-3]
    v = np.asarray(mesh.vertices, dtype=float)
    w = np.asarray(mesh.weights, dtype=float)
    if w.shape != (len(v), N_SEGMENTS):
        raise InvalidInputError(f"hand mesh weights must be ({len(v)}, 16), not {w.shape}")
    homogeneous = np.concatenate([v, np.ones((len(v), 1))], axis=1)              # (V, 4)
    weighted = (w[:, :, None] * homogeneous[:, None, :]).reshape(len(v), 4 * N_SEGMENTS)
    # (..., 16, 3, 4) -> (..., 16, 4, 3) -> (..., 64, 3): row (s, j), column i = M_s[i, j]
    mats = np.swapaxes(m[..., :3, :], -1, -2).reshape(lead + (4 * N_SEGMENTS, 3))
    return weighted @ mats


# =====================================================================================
# template generation (development time: scipy, scikit-image, open3d)
# =====================================================================================
def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance fields with blend radius k."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of points (..., 3) to the segment a-b and the clamped parameter t."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - a - t[..., None] * ab, axis=-1), t


class _HandShape:
    """The implicit model of one right hand's rest pose (see the module docstring)."""

    def __init__(self, anatomy: Anatomy):
        if anatomy.side != "right":
            raise InvalidInputError("the template is built for a right hand")
        self.anatomy = anatomy
        kp = anatomy.rest_keypoints
        self.kp = kp
        self.frames = anatomy.rest_frames
        self.inv = _invert(self.frames)
        th = anatomy.thickness
        lengths = anatomy.segment_lengths
        self.caps = {}
        axes = {}
        for f in range(5):
            for k in range(3):
                s = FINGER_SEGMENTS[f, k]
                axes[s] = (kp[SEGMENT_KEYPOINTS[s, 0]], kp[SEGMENT_KEYPOINTS[s, 1]], f)
        for f in range(5):
            for k in range(3):
                s = int(FINGER_SEGMENTS[f, k])
                rz0 = 0.5 * th[s]
                rz1 = 0.5 * th[FINGER_SEGMENTS[f, k + 1]] if k < 2 else 0.5 * th[s] * 0.88
                end = lengths[s] - rz1 if k == 2 else lengths[s]
                # side-to-side radius: keep FINGER_GAP to the other fingers' bones,
                # sharing the free space in proportion to the two fingers' thickness
                a, b, _ = axes[s]
                ts = np.linspace(0.0, 1.0, 21)
                pts = a + ts[:, None] * (b - a)
                rz = rz0 + (rz1 - rz0) * ts
                half = np.full(len(ts), np.inf)
                for s2, (a2, b2, f2) in axes.items():
                    if f2 != f:
                        d, _ = _segment_distance(pts, a2, b2)
                        share = rz / (rz + 0.5 * th[s2])
                        half = np.minimum(half, share * (d - FINGER_GAP))
                rx0 = min(BREADTH_RATIO * rz0, half[ts <= 0.5].min())
                rx1 = min(BREADTH_RATIO * rz1, half[ts >= 0.5].min())
                self.caps[s] = (end, rz0, rz1, rx0, rx1, k == 2)
        # palm slab: the core polygon (palm plane) and its rounding
        self.palm_half = 0.45 * th[0]
        self.palm_round = 0.40 * th[0]
        hl = anatomy.hand_length
        wrist = kp[0]
        poly = np.array([
            wrist[:2] + np.array([-0.085, -0.03]) * hl,
            wrist[:2] + np.array([0.070, -0.03]) * hl,
            kp[1, :2], kp[5, :2], kp[9, :2], kp[13, :2], kp[17, :2],
        ])
        self.polygon = _convex_hull_2d(poly)
        self.hl = hl

    # -- primitives: each maps points (..., 3) to a signed distance (negative inside)
    def phalanx(self, s: int, p: np.ndarray) -> np.ndarray:
        end, rz0, rz1, rx0, rx1, distal = self.caps[s]
        q = p @ self.inv[s, :3, :3].T + self.inv[s, :3, 3]
        t = np.clip(q[..., 1] / end, 0.0, 1.0)
        rz = rz0 + (rz1 - rz0) * t
        rx = rx0 + (rx1 - rx0) * t
        x = q[..., 0] * (rz / rx)
        z = q[..., 2]
        if distal:  # flatten the tip front-to-back, the pad slightly fuller than the nail side
            beyond = np.clip((q[..., 1] - 0.5 * end) / (0.5 * end + rz1), 0.0, 1.0)
            squash = 1.0 + (1.0 / TIP_FLATTEN - 1.0) * beyond ** 2
            z = z * squash
        y = q[..., 1] - t * end
        return np.sqrt(x * x + y * y + z * z) - rz

    def slab(self, p: np.ndarray) -> np.ndarray:
        d2 = _polygon_sdf(self.polygon, p[..., 0], p[..., 1])
        qx = d2
        qz = np.abs(p[..., 2]) - (self.palm_half - self.palm_round)
        outside = np.sqrt(np.maximum(qx, 0.0) ** 2 + np.maximum(qz, 0.0) ** 2)
        return outside + np.minimum(np.maximum(qx, qz), 0.0) - self.palm_round

    def _ellipsoid(self, p, centre, axes3, semi):
        q = (p - centre) @ axes3  # coordinates along the ellipsoid's axes
        k0 = np.linalg.norm(q / semi, axis=-1)
        k1 = np.linalg.norm(q / semi ** 2, axis=-1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    def carpus(self, p):
        hl = self.hl
        return self._ellipsoid(p, self.kp[0] + np.array([-0.005, 0.025, 0.0]) * hl / 0.187,
                               np.eye(3), np.array([0.025, 0.030, 0.0185]) * hl / 0.187)

    def hypothenar(self, p):
        hl = self.hl / 0.187
        a = np.array([-0.026, 0.012, 0.006]) * hl
        b = self.kp[17] + np.array([0.004, -0.018, 0.006]) * hl
        y = (b - a) / np.linalg.norm(b - a)
        z = np.array([0.0, 0.0, 1.0]) - y[2] * y
        z /= np.linalg.norm(z)
        axes3 = np.column_stack([np.cross(y, z), y, z])
        semi = np.array([0.012, 0.5 * np.linalg.norm(b - a) + 0.006 * hl, 0.0125 * hl])
        return self._ellipsoid(p, 0.5 * (a + b), axes3, semi)

    def thenar(self, p):
        s = 1
        f = self.frames[s]
        length = self.anatomy.segment_lengths[s]
        centre = f[:3, 3] + f[:3, :3] @ np.array([-0.0045, 0.42 * length, 0.0040])
        semi = np.array([0.0150, 0.58 * length, 0.0120])
        return self._ellipsoid(p, centre, f[:3, :3], semi)

    def palm(self, p):
        d = _smin(self.slab(p), self.carpus(p), BLEND_PALM_PARTS)
        return _smin(d, self.hypothenar(p), BLEND_PALM_PARTS)

    def chain(self, f: int, p: np.ndarray) -> np.ndarray:
        segs = FINGER_SEGMENTS[f]
        d = self.phalanx(int(segs[0]), p)
        if f == 0:
            d = _smin(d, self.thenar(p), BLEND_PALM)
        for s in segs[1:]:
            d = _smin(d, self.phalanx(int(s), p), BLEND_PHALANX)
        return d

    def parts(self, p: np.ndarray) -> np.ndarray:
        """(6, ...) distances of the palm and the five finger chains."""
        return np.stack([self.palm(p)] + [self.chain(f, p) for f in range(5)])

    def part_sdf(self, p: np.ndarray, owner: int) -> np.ndarray:
        """The field of the palm (owner 0: the whole hand) or of one finger joined to the palm."""
        if owner == 0:
            return self.sdf(p)
        return _smin(self.palm(p), self.chain(owner - 1, p), BLEND_THUMB if owner == 1 else BLEND_PALM)

    def sdf(self, p: np.ndarray, parts: np.ndarray | None = None) -> np.ndarray:
        parts = self.parts(p) if parts is None else parts
        out = None
        for f in range(5):
            g = _smin(parts[0], parts[1 + f], BLEND_THUMB if f == 0 else BLEND_PALM)
            out = g if out is None else np.minimum(out, g)
        return out

    # -- labels for the weights
    def owners(self, vertices: np.ndarray) -> np.ndarray:
        """(V,) 0 for the palm or 1 + finger index: the part nearest to every vertex."""
        return np.argmin(self.parts(vertices), axis=0)

    def labels(self, vertices: np.ndarray) -> np.ndarray:
        """(V,) segment of every vertex: nearest chain, then the joint planes."""
        owner = self.owners(vertices)
        label = np.zeros(len(vertices), dtype=np.int64)
        local_y = np.einsum("sj,vj->sv", self.inv[:, 1, :3], vertices) + self.inv[:, 1, 3][:, None]
        for f in range(5):
            mine = owner == 1 + f
            segs = FINGER_SEGMENTS[f]
            lab = np.zeros(len(vertices), dtype=np.int64)
            for s in segs:
                lab = np.where(local_y[s] >= 0.0, s, lab)
            label[mine] = lab[mine]
        # the palm's skin beyond a finger's MCP plane goes with that finger's pp
        palm_owned = np.flatnonzero(owner == 0)
        roots = FINGER_SEGMENTS[1:, 0]
        dist = np.stack([_segment_distance(vertices[palm_owned], self.kp[SEGMENT_KEYPOINTS[s, 0]],
                                           self.kp[SEGMENT_KEYPOINTS[s, 1]])[0] for s in roots])
        nearest = roots[np.argmin(dist, axis=0)]
        beyond = local_y[nearest, palm_owned] > 0.0
        label[palm_owned[beyond]] = nearest[beyond]
        return label

    def bone_distance(self, vertices: np.ndarray, label: np.ndarray) -> np.ndarray:
        """(V,) distance of every vertex to its segment's bone (the palm: its core polygon)."""
        d = np.empty(len(vertices))
        palm = label == 0
        pv = vertices[palm]
        d2 = np.maximum(_polygon_sdf(self.polygon, pv[:, 0], pv[:, 1]), 0.0)
        d[palm] = np.hypot(d2, pv[:, 2])
        for s in range(1, N_SEGMENTS):
            sel = label == s
            d[sel], _ = _segment_distance(vertices[sel], self.kp[SEGMENT_KEYPOINTS[s, 0]],
                                          self.kp[SEGMENT_KEYPOINTS[s, 1]])
        return np.maximum(d, 1e-3)


def _convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (monotone chain) of (n, 2) points."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _polygon_sdf(poly: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance (negative inside) to a convex counter-clockwise polygon."""
    dist = np.full(np.shape(x), np.inf)
    inside = np.ones(np.shape(x), dtype=bool)
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        px, py = x - a[0], y - a[1]
        t = np.clip((px * e[0] + py * e[1]) / (e @ e), 0.0, 1.0)
        dx, dy = px - t * e[0], py - t * e[1]
        dist = np.minimum(dist, np.hypot(dx, dy))
        inside &= (e[0] * py - e[1] * px) >= 0.0
    return np.where(inside, -dist, dist)


def _grid_sdf(shape: _HandShape, voxel: float):
    """Sample the field on a regular grid covering the hand (with a closed border)."""
    kp = shape.kp
    margin = 0.03
    lo = kp.min(axis=0) - margin
    hi = kp.max(axis=0) + margin
    lo[1] = min(lo[1], -0.06 * shape.hl / 0.187)
    n = np.ceil((hi - lo) / voxel).astype(int) + 1
    axes = [lo[i] + voxel * np.arange(n[i]) for i in range(3)]
    values = np.empty(tuple(n), dtype=np.float64)
    for ix in range(0, n[0], 16):  # slabs along x bound the memory
        xs = axes[0][ix:ix + 16]
        p = np.stack(np.meshgrid(xs, axes[1], axes[2], indexing="ij"), axis=-1)
        values[ix:ix + 16] = shape.sdf(p)
    # the border must be outside so that the surface closes
    values[[0, -1], :, :] = values[:, [0, -1], :] = 1.0
    values[:, :, [0, -1]] = 1.0
    return values, lo


def _cotangent_system(vertices: np.ndarray, faces: np.ndarray):
    """Cotangent stiffness (negative cotangents clipped) and lumped vertex areas."""
    from scipy import sparse

    v = vertices
    n = len(v)
    rows, cols, vals = [], [], []
    areas = np.zeros(n)
    tri = v[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    for k in range(3):
        np.add.at(areas, faces[:, k], area / 3.0)
    for k in range(3):
        i, j, o = faces[:, (k + 1) % 3], faces[:, (k + 2) % 3], faces[:, k]
        u = v[i] - v[o]
        w = v[j] - v[o]
        cot = np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(np.cross(u, w), axis=1), 1e-18)
        cot = 0.5 * np.maximum(cot, 1e-3)
        rows += [i, j]
        cols += [j, i]
        vals += [cot, cot]
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    vals = np.concatenate(vals)
    off = sparse.coo_matrix((-vals, (rows, cols)), shape=(n, n)).tocsr()
    diag = -np.asarray(off.sum(axis=1)).ravel()
    return off + sparse.diags(diag), areas


def bone_heat_weights(vertices: np.ndarray, faces: np.ndarray, label: np.ndarray,
                      distance: np.ndarray, heat: float = HEAT) -> np.ndarray:
    """(V, 16) bone-heat weights (Baran & Popovic 2007) before the influence cut."""
    from scipy import sparse
    from scipy.sparse.linalg import splu

    stiffness, areas = _cotangent_system(vertices, faces)
    h = areas * heat / distance ** 2
    system = (stiffness + sparse.diags(h)).tocsc()
    lu = splu(system)
    rhs = np.zeros((len(vertices), N_SEGMENTS))
    rhs[np.arange(len(vertices)), label] = h
    weights = lu.solve(rhs)
    return np.clip(weights, 0.0, None)


def limit_influences(weights: np.ndarray, max_influences: int = MAX_INFLUENCES,
                     min_weight: float = MIN_WEIGHT) -> np.ndarray:
    """Keep the ``max_influences`` largest weights of each row, drop small ones, renormalise."""
    w = np.asarray(weights, dtype=float).copy()
    order = np.argsort(-w, axis=1, kind="stable")
    w[np.arange(len(w))[:, None], order[:, max_influences:]] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    w[w < min_weight] = 0.0
    return w / w.sum(axis=1, keepdims=True)


def build_template(anatomy: Anatomy | None = None, voxel: float = VOXEL,
                   target_vertices: int = TARGET_VERTICES, verbose: bool = False) -> dict:
    """Generate the template (deterministic on one machine; see the module docstring). Returns the
    arrays saved by :func:`save_template`."""
    import open3d as o3d
    from skimage import measure

    from .anatomy import default_anatomy

    anatomy = default_anatomy() if anatomy is None else anatomy
    shape = _HandShape(anatomy)
    values, origin = _grid_sdf(shape, voxel)
    # a tiny offset keeps grid values off the level (no degenerate triangles)
    verts, faces, _, _ = measure.marching_cubes(values, level=1e-9, spacing=(voxel,) * 3,
                                                method="lewiner", allow_degenerate=False)
    verts = verts + origin
    if verbose:
        print(f"marching cubes: {len(verts)} vertices, {len(faces)} faces")
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts.astype(np.float64)),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    mesh = mesh.filter_smooth_taubin(number_of_iterations=10)
    # quadric decimation first (fast, keeps the shape), then isotropic remeshing
    # for even, well-shaped triangles that deform well (decimation leaves slivers)
    mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=int(2 * target_vertices))
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_duplicated_vertices()
    mesh.remove_unreferenced_vertices()
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.triangles, dtype=np.int64)
    _check_closed(verts, faces, "decimated")
    verts, faces = remesh(verts, faces, shape.owners(verts), shape.part_sdf, target_vertices)
    verts, faces = _canonical_order(verts, faces)
    _check_closed(verts, faces, "template")
    if _signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    verts32 = verts.astype(np.float32)
    _check_fingers_apart(shape, verts, faces)
    label = shape.labels(verts32.astype(np.float64))
    dist = shape.bone_distance(verts32.astype(np.float64), label)
    weights = limit_influences(bone_heat_weights(verts32.astype(np.float64), faces, label, dist))
    order = np.argsort(-weights, axis=1, kind="stable")[:, :MAX_INFLUENCES]
    inf_w = np.take_along_axis(weights, order, axis=1)
    order = np.where(inf_w > 0, order, order[:, :1])  # unused slots repeat the first segment
    if verbose:
        print(f"template: {len(verts)} vertices, {len(faces)} faces, volume "
              f"{_signed_volume(verts, faces) * 1e6:.1f} cm^3")
    return {
        "format": np.array(TEMPLATE_FORMAT), "format_version": np.array(TEMPLATE_VERSION),
        "vertices": verts32, "faces": faces.astype(np.int32),
        "influence_index": order.astype(np.uint8), "influence_weight": inf_w.astype(np.float32),
        "labels": label.astype(np.uint8),
        "rest_keypoints": anatomy.rest_keypoints.astype(np.float64),
        "thickness": anatomy.thickness.astype(np.float64),
        "voxel": np.array(voxel),
    }


# -- isotropic remeshing (Botsch & Kobbelt 2004: split, collapse, flip, relax, project) --
def _edge_table(faces: np.ndarray, n_vertices: int):
    """Unique edges of a closed manifold mesh with their two half-edges.

    Returns (edges (E, 2), half (E, 2, 2) of (face, corner) with the edge
    running corner -> corner + 1 in that face). Raises if an edge has not
    exactly two faces.
    """
    f = np.repeat(np.arange(len(faces)), 3)
    k = np.tile(np.arange(3), len(faces))
    a = faces[f, k]
    b = faces[f, (k + 1) % 3]
    key = np.minimum(a, b) * n_vertices + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    key = key[order]
    if len(key) % 2 or np.any(key[0::2] != key[1::2]) or np.any(key[1:-1:2] == key[2::2]):
        raise InvalidInputError("remeshing needs a closed, edge-manifold mesh")
    first, second = order[0::2], order[1::2]
    edges = np.stack([np.minimum(a, b)[first], np.maximum(a, b)[first]], axis=1)
    half = np.stack([np.stack([f[first], k[first]], 1), np.stack([f[second], k[second]], 1)], axis=1)
    return edges, half


def _neighbours(faces: np.ndarray, n_vertices: int) -> list:
    nb = [set() for _ in range(n_vertices)]
    for a, b, c in faces.tolist():
        nb[a].update((b, c))
        nb[b].update((a, c))
        nb[c].update((a, b))
    return nb


def _split_long(verts, faces, owner, high):
    while True:
        edges, half = _edge_table(faces, len(verts))
        length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
        cand = np.flatnonzero(length > high)
        if len(cand) == 0:
            return verts, faces, owner
        cand = cand[np.argsort(-length[cand], kind="stable")]
        used = np.zeros(len(faces), dtype=bool)
        chosen = []
        for e in cand.tolist():
            f0, f1 = half[e, 0, 0], half[e, 1, 0]
            if not (used[f0] or used[f1]):
                used[f0] = used[f1] = True
                chosen.append(e)
        chosen = np.array(chosen)
        m = len(verts) + np.arange(len(chosen))
        verts = np.concatenate([verts, 0.5 * (verts[edges[chosen, 0]] + verts[edges[chosen, 1]])])
        oa, ob = owner[edges[chosen, 0]], owner[edges[chosen, 1]]
        owner = np.concatenate([owner, np.where(oa == ob, oa, 0)])
        new_faces = []
        faces = faces.copy()
        for side in range(2):
            fi, ki = half[chosen, side, 0], half[chosen, side, 1]
            a = faces[fi, ki]
            b = faces[fi, (ki + 1) % 3]
            c = faces[fi, (ki + 2) % 3]
            faces[fi] = np.stack([a, m, c], axis=1)
            new_faces.append(np.stack([m, b, c], axis=1))
        faces = np.concatenate([faces] + new_faces)


def _face_normals(verts, faces):
    n = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


def _normal(p0, p1, p2):
    """Unit normal of a triangle of three (x, y, z) tuples, or None if degenerate (plain floats)."""
    ux, uy, uz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    vx, vy, vz = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    norm = (nx * nx + ny * ny + nz * nz) ** 0.5
    if norm < 1e-30:
        return None
    return nx / norm, ny / norm, nz / norm


def _collapse_short(verts, faces, owner, low, high):
    edges, _ = _edge_table(faces, len(verts))
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    cand = np.flatnonzero(length < low)
    cand = cand[np.argsort(length[cand], kind="stable")]
    nb = _neighbours(faces, len(verts))
    vf = [[] for _ in range(len(verts))]
    face_list = faces.tolist()
    for fi, (a, b, c) in enumerate(face_list):
        vf[a].append(fi)
        vf[b].append(fi)
        vf[c].append(fi)
    normals = _face_normals(verts, faces).tolist()
    pts = verts.tolist()
    high2 = high * high
    locked = np.zeros(len(verts), dtype=bool)
    removed_f = np.zeros(len(faces), dtype=bool)
    for e in cand.tolist():
        a, b = int(edges[e, 0]), int(edges[e, 1])
        if locked[a] or locked[b]:
            continue
        if len(nb[a] & nb[b]) != 2 or len(nb[a]) < 4 or len(nb[b]) < 4:
            continue
        pa, pb = pts[a], pts[b]
        mid = ((pa[0] + pb[0]) * 0.5, (pa[1] + pb[1]) * 0.5, (pa[2] + pb[2]) * 0.5)
        ring = (nb[a] | nb[b]) - {a, b}
        if any((pts[x][0] - mid[0]) ** 2 + (pts[x][1] - mid[1]) ** 2 + (pts[x][2] - mid[2]) ** 2 > high2
               for x in ring):
            continue
        both = set(vf[a]) & set(vf[b])
        changed = [fi for fi in set(vf[a]) | set(vf[b]) if fi not in both]
        ok = True
        for fi in changed:
            tri = [mid if x == a or x == b else pts[x] for x in face_list[fi]]
            n = _normal(*tri)
            old = normals[fi]
            if n is None or n[0] * old[0] + n[1] * old[1] + n[2] * old[2] < 0.3:
                ok = False
                break
        if not ok:
            continue
        for fi in both:
            removed_f[fi] = True
        for fi in changed:
            face_list[fi] = [a if x == b else x for x in face_list[fi]]
        pts[a] = mid
        if owner[a] != owner[b]:
            owner[a] = 0
        locked[a] = locked[b] = True
        locked[list(ring)] = True
    faces = np.array(face_list, dtype=np.int64)[~removed_f]
    return _compact(np.array(pts), faces, owner)


def _compact(verts, faces, owner):
    used = np.unique(faces)
    remap = np.full(len(verts), -1)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces], owner[used]


def _flip_for_valence(verts, faces):
    edges, half = _edge_table(faces, len(verts))
    n = len(verts)
    valence = np.bincount(edges.ravel(), minlength=n).astype(np.int64)
    existing = set((edges[:, 0] * n + edges[:, 1]).tolist())
    normals = _face_normals(verts, faces).tolist()
    pts = verts.tolist()
    faces = faces.copy()
    used = np.zeros(len(faces), dtype=bool)
    fi0, ki0 = half[:, 0, 0], half[:, 0, 1]
    fi1, ki1 = half[:, 1, 0], half[:, 1, 1]
    c_all = faces[fi0, (ki0 + 2) % 3]
    d_all = faces[fi1, (ki1 + 2) % 3]
    for e in range(len(edges)):
        f0, f1 = int(fi0[e]), int(fi1[e])
        if used[f0] or used[f1]:
            continue
        k0 = int(ki0[e])
        a, b = int(faces[f0, k0]), int(faces[f0, (k0 + 1) % 3])
        c, d = int(c_all[e]), int(d_all[e])
        if valence[a] <= 4 or valence[b] <= 4 or c == d:
            continue
        before = sum((valence[x] - 6) ** 2 for x in (a, b, c, d))
        after = ((valence[a] - 7) ** 2 + (valence[b] - 7) ** 2
                 + (valence[c] - 5) ** 2 + (valence[d] - 5) ** 2)
        if after >= before:
            continue
        key = min(c, d) * n + max(c, d)
        if key in existing:
            continue
        new0, new1 = (c, a, d), (d, b, c)
        n0, n1 = normals[f0], normals[f1]
        avg = (n0[0] + n1[0], n0[1] + n1[1], n0[2] + n1[2])
        good = True
        for tri in (new0, new1):
            nrm = _normal(pts[tri[0]], pts[tri[1]], pts[tri[2]])
            if nrm is None or nrm[0] * avg[0] + nrm[1] * avg[1] + nrm[2] * avg[2] < 1.4:
                good = False
        if not good:
            continue
        faces[f0] = new0
        faces[f1] = new1
        used[f0] = used[f1] = True
        existing.discard(min(a, b) * n + max(a, b))
        existing.add(key)
        valence[a] -= 1
        valence[b] -= 1
        valence[c] += 1
        valence[d] += 1
    return faces


def _relax_and_project(verts, faces, owner, part_sdf, iterations=1, step=0.5):
    edges, _ = _edge_table(faces, len(verts))
    n = len(verts)
    for _ in range(iterations):
        total = np.zeros((n, 3))
        np.add.at(total, edges[:, 0], verts[edges[:, 1]])
        np.add.at(total, edges[:, 1], verts[edges[:, 0]])
        count = np.bincount(edges.ravel(), minlength=n)[:, None]
        move = total / count - verts
        fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
        vn = np.zeros((n, 3))
        for k in range(3):
            np.add.at(vn, faces[:, k], fn)
        vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)
        move -= np.sum(move * vn, axis=1, keepdims=True) * vn
        verts = verts + step * move
    out = verts.copy()
    for o in np.unique(owner):  # each vertex onto the surface of its own part
        sel = owner == o
        out[sel] = _project(verts[sel], lambda p, o=o: part_sdf(p, int(o)))
    return out


def _project(verts, sdf, steps=3, h=1e-4):
    offsets = np.array([[h, 0, 0], [-h, 0, 0], [0, h, 0], [0, -h, 0], [0, 0, h], [0, 0, -h]])
    for _ in range(steps):
        d = sdf(verts)
        around = sdf((verts[:, None, :] + offsets[None]).reshape(-1, 3)).reshape(-1, 6)
        grad = np.stack([around[:, 0] - around[:, 1], around[:, 2] - around[:, 3],
                         around[:, 4] - around[:, 5]], axis=1) / (2 * h)
        g2 = np.maximum(np.sum(grad * grad, axis=1, keepdims=True), 1e-12)
        verts = verts - (d[:, None] * grad) / g2
    return verts


def remesh(verts, faces, owner, part_sdf, target_vertices: int, iterations: int = 5):
    """Isotropic remeshing of a closed mesh to about ``target_vertices``.

    owner : (V,) part of every vertex (0 the palm, 1 + finger); ``part_sdf(p, o)``
    is the field whose zero set vertices of part o are projected onto (a
    finger's own field keeps its skin from jumping onto a neighbour's).
    """
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    # edge length of an ideal mesh of that many vertices; 1.19 corrects for the
    # edges the collapses cannot remove (measured on the hand)
    target = 1.19 * np.sqrt(2.0 * area / (np.sqrt(3.0) * target_vertices))
    low, high = 0.8 * target, 4.0 / 3.0 * target
    for _ in range(iterations):
        verts, faces, owner = _split_long(verts, faces, owner, high)
        verts, faces, owner = _collapse_short(verts, faces, owner.copy(), low, high)
        faces = _flip_for_valence(verts, faces)
        verts = _relax_and_project(verts, faces, owner, part_sdf, iterations=2)
    return verts, faces


def _canonical_order(verts: np.ndarray, faces: np.ndarray):
    """Drop unreferenced vertices; order vertices by position and faces by their vertices."""
    used = np.unique(faces)
    remap = np.full(len(verts), -1)
    remap[used] = np.arange(len(used))
    verts, faces = verts[used], remap[faces]
    order = np.lexsort((verts[:, 2], verts[:, 0], verts[:, 1]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    verts, faces = verts[order], rank[faces]
    # rotate each face so that its smallest index comes first (keeps the winding)
    first = np.argmin(faces, axis=1)
    faces = np.stack([faces[np.arange(len(faces)), (first + k) % 3] for k in range(3)], axis=1)
    faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    return verts, faces


def _signed_volume(verts, faces) -> float:
    tri = verts[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def _check_closed(verts: np.ndarray, faces: np.ndarray, what: str) -> None:
    """Raise unless the mesh is one closed, edge-manifold, consistently wound component."""
    import trimesh

    mesh = trimesh.Trimesh(verts, faces, process=False)
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("winding inconsistent")
    if len(mesh.split(only_watertight=False)) != 1:
        problems.append("more than one component")
    if problems:
        raise InvalidInputError(f"{what} mesh: {', '.join(problems)}")


def _check_fingers_apart(shape: _HandShape, verts: np.ndarray, faces: np.ndarray) -> None:
    """Raise if an edge joins the skin of two different fingers away from the webs (fused fingers)."""
    owner = shape.owners(verts)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a, b = owner[edges[:, 0]], owner[edges[:, 1]]
    fused = (a > 0) & (b > 0) & (a != b)
    # at the webs the skin of two fingers meets on the palm's edge: allowed there
    web = np.zeros(len(edges), dtype=bool)
    if np.any(fused):
        near_palm = shape.palm(verts) < WEB_DISTANCE
        web = near_palm[edges[:, 0]] & near_palm[edges[:, 1]]
    fused &= ~web
    if np.any(fused):
        pairs = sorted({(int(min(x, y)), int(max(x, y))) for x, y in zip(a[fused], b[fused])})
        raise InvalidInputError(f"template mesh: fingers fused ({pairs}); lower VOXEL or raise FINGER_GAP")


def save_template(arrays: dict, path: str | Path = TEMPLATE_PATH) -> Path:
    from .files import write_atomic

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # a file handle keeps np.savez from renaming the suffix; atomic, so a failed build keeps the old one
    write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))
    _TEMPLATE_CACHE.pop(str(path), None)
    return path


def render_preview(meshes, path: str | Path, title: str = "", colour_by_segment: bool = True) -> None:
    """A matplotlib picture of one or more (vertices, faces, weights) meshes.

    meshes : list of (label, vertices (V, 3), faces (T, 3), weights (V, 16),
    view direction (3,) from the mesh toward the viewer, up (3,)). Orthographic
    views drawn back to front with Lambert shading; colours by dominant segment.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    cmap = plt.get_cmap("tab20")
    fig, axes = plt.subplots(1, len(meshes), figsize=(3.2 * len(meshes), 4.6), dpi=110)
    axes = np.atleast_1d(axes)
    for ax, (label, verts, faces, weights, view, up) in zip(axes, meshes):
        view = np.asarray(view, float) / np.linalg.norm(view)
        right = np.cross(np.asarray(up, float), view)
        right /= np.linalg.norm(right)
        up = np.cross(view, right)
        tri = verts[faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        facing = n @ view > 0
        light = np.clip(n @ (view + 0.4 * up + 0.3 * right) / np.linalg.norm(view + 0.4 * up + 0.3 * right),
                        0.0, 1.0)
        if colour_by_segment:
            base = cmap(np.argmax(weights, axis=1) % 20)[:, :3][faces].mean(axis=1)
        else:
            base = np.tile([0.93, 0.76, 0.66], (len(faces), 1))
        col = base * (0.3 + 0.7 * light[:, None])
        depth = tri.mean(axis=1) @ view
        order = np.argsort(depth)
        order = order[facing[order]]
        xy = np.stack([tri @ right, tri @ up], axis=-1)[order] * 1000.0
        ax.add_collection(PolyCollection(xy, facecolors=col[order], edgecolors=col[order] * 0.85,
                                         linewidths=0.1))
        pts = np.stack([verts @ right, verts @ up], axis=-1) * 1000.0
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c, r = 0.5 * (lo + hi), 0.55 * np.max(hi - lo)
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=9)
        ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def preview_views(anatomy: Anatomy | None = None, template: dict | None = None) -> list:
    """The standard preview: rest pose from four sides and two skinned poses."""
    from .anatomy import default_anatomy
    from .kinematics import HandPose, forward_kinematics

    anatomy = default_anatomy() if anatomy is None else anatomy
    mesh = hand_mesh(anatomy, template)
    v, f, w = mesh.vertices, mesh.faces, mesh.weights
    y, z = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    views = [("dorsal", v, f, w, -z, y), ("palmar", v, f, w, z, y),
             ("radial side", v, f, w, np.array([1.0, 0, 0]), y),
             ("ulnar side", v, f, w, np.array([-1.0, 0, 0]), y)]
    fist = np.zeros((15, 3))
    fist[3:, 0] = np.radians(np.tile([75.0, 95.0, 60.0], 4))
    fist[0] = np.radians([35.0, -20.0, 0.0])
    fist[1:3, 0] = np.radians([35.0, 40.0])
    spread = np.zeros((15, 3))
    spread[[3, 9, 12], 1] = np.radians([-15.0, 10.0, 20.0])
    spread[0, 1] = np.radians(-50.0)
    spread[3:, 0] = np.radians(np.tile([20.0, 15.0, 5.0], 4))
    for name, angles, view in (("fist (LBS)", fist, np.array([0.6, -0.3, 0.75])),
                               ("spread (LBS)", spread, -z)):
        posed = skin_vertices(mesh, anatomy, forward_kinematics(anatomy, HandPose(np.eye(4), angles)))
        views.append((name, posed, f, w, view, y))
    return views


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m core.handmesh",
                                     description="Regenerate the synthetic hand's template mesh.")
    parser.add_argument("--build-template", action="store_true",
                        help=f"build and write {TEMPLATE_PATH.relative_to(TEMPLATE_PATH.parents[2])}")
    parser.add_argument("--output", default=str(TEMPLATE_PATH))
    parser.add_argument("--preview", metavar="PNG", help="also render a preview picture")
    args = parser.parse_args(argv)
    if not args.build_template and not args.preview:
        parser.error("nothing to do: give --build-template and/or --preview PNG")
    if args.build_template:
        arrays = build_template(verbose=True)
        path = save_template(arrays, args.output)
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    if args.preview:
        from .anatomy import default_anatomy

        template = load_template(args.output)
        render_preview(preview_views(default_anatomy(), template), args.preview,
                       f"synthetic hand: {len(template['vertices'])} vertices, "
                       f"{len(template['faces'])} faces (colour: dominant segment)")
        print(f"wrote {args.preview}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
