"""The synthetic hand: a procedural, watertight, skinned hand mesh (thesis 3.5, 4.2.2).

The thesis's synthetic hand (3.5.2) is a 3d scan bound to a forward-kinematics
skeleton in Maya, with skin weights that bind the scan to the phalanges
(figure 3.8). We download no scan: the mesh is generated once, at
development time, from an implicit model of the default right hand
(``default_anatomy()``) and committed as ``core/data/hand_template.npz``.
At run time the template is adapted to any anatomy and deformed by linear
blend skinning with numpy alone (it runs inside Blender).

Template (``python -m core.handmesh --build-template``; scipy, scikit-image and
open3d are used there only, deterministic):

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
* Marching cubes (Lewiner) at ``VOXEL`` spacing, Taubin smoothing, quadric
  decimation to about ``TARGET_VERTICES`` and a last Taubin pass. The result
  is checked to be one watertight, manifold, consistently wound component
  with outward normals.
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
from .handmodel import (
    ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, N_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_NAMES,
    check_side,
)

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


def skin_vertices(mesh: HandMesh, anatomy: Anatomy, segment_poses: np.ndarray,
                  chunk: int = 32) -> np.ndarray:
    """Linear blend skinning: (..., 16, 4, 4) segment poses -> (..., V, 3) vertices, metres.

    ``mesh`` must be ``hand_mesh(anatomy)`` (its vertices in the anatomy's
    rest pose). v' = sum_s w_s (T_s @ inverse(rest_frame_s)) v, as Blender's
    Armature modifier without preserve volume. Frames are processed in
    chunks of ``chunk`` to bound memory.
    """
    if mesh.side != anatomy.side:
        raise InvalidInputError(f"a {mesh.side} hand mesh cannot be skinned with a {anatomy.side} anatomy")
    m = skinning_matrices(anatomy, segment_poses)
    lead = m.shape[:-3]
    flat = m.reshape((-1, N_SEGMENTS, 4, 4))[:, :, :3, :].reshape(-1, N_SEGMENTS, 12)
    v = np.asarray(mesh.vertices, dtype=float)
    w = np.asarray(mesh.weights, dtype=float)
    out = np.empty((flat.shape[0], len(v), 3))
    for start in range(0, flat.shape[0], max(1, int(chunk))):
        blend = (w @ flat[start:start + chunk]).reshape(-1, len(v), 3, 4)   # (f, V, 3, 4)
        out[start:start + chunk] = np.einsum("fvij,vj->fvi", blend[..., :3], v) + blend[..., 3]
    return out.reshape(lead + (len(v), 3))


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
                               np.eye(3), np.array([0.026, 0.030, 0.0175]) * hl / 0.187)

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
        centre = f[:3, 3] + f[:3, :3] @ np.array([-0.0045, 0.42 * length, 0.0050])
        semi = np.array([0.0150, 0.58 * length, 0.0135]) * np.array([1.0, 1.0, 1.0])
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

    def sdf(self, p: np.ndarray, parts: np.ndarray | None = None) -> np.ndarray:
        parts = self.parts(p) if parts is None else parts
        out = None
        for f in range(5):
            g = _smin(parts[0], parts[1 + f], BLEND_THUMB if f == 0 else BLEND_PALM)
            out = g if out is None else np.minimum(out, g)
        return out

    # -- labels for the weights
    def labels(self, vertices: np.ndarray) -> np.ndarray:
        """(V,) segment of every vertex: nearest chain, then the joint planes."""
        parts = self.parts(vertices)
        owner = np.argmin(parts, axis=0)          # 0 palm, 1..5 fingers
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
    """Generate the template (deterministic). Returns the arrays saved by :func:`save_template`."""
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
    target_faces = 2 * target_vertices - 4
    mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=int(target_faces))
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_duplicated_vertices()
    mesh.remove_unreferenced_vertices()
    mesh = mesh.filter_smooth_taubin(number_of_iterations=6)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.triangles, dtype=np.int64)
    verts, faces = _canonical_order(verts, faces)
    _check_closed(verts, faces, "template")
    if _signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    verts32 = verts.astype(np.float32)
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


def save_template(arrays: dict, path: str | Path = TEMPLATE_PATH) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:  # a file handle keeps np.savez from renaming the suffix
        np.savez_compressed(fh, **arrays)
    _TEMPLATE_CACHE.pop(str(path), None)
    return path


def render_preview(mesh: HandMesh, path: str | Path, title: str = "") -> None:
    """A small matplotlib picture (palmar, dorsal and side views, coloured by segment)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    cmap = plt.get_cmap("tab20")
    dominant = np.argmax(mesh.weights, axis=1)
    colours = cmap(dominant % 20)[:, :3]
    fig = plt.figure(figsize=(12, 5.2), dpi=90)
    views = [("dorsal", -90, -90), ("palmar", 90, -90), ("radial side", 0, 0), ("oblique", 35, -60)]
    tri = mesh.vertices[mesh.faces]
    normals = mesh.face_normals()
    face_col = colours[mesh.faces].mean(axis=1)
    for i, (name, elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), i + 1, projection="3d")
        e, a = np.radians(elev), np.radians(azim)
        view = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        shade = 0.35 + 0.65 * np.clip(normals @ view, 0.0, 1.0)
        coll = Poly3DCollection(tri, facecolors=face_col * shade[:, None], edgecolor="none")
        ax.add_collection3d(coll)
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        c, r = 0.5 * (lo + hi), 0.5 * np.max(hi - lo)
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
        ax.set_title(name)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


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

        mesh = hand_mesh(default_anatomy(), load_template(args.output))
        render_preview(mesh, args.preview, f"{len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
        print(f"wrote {args.preview}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
