"""Depth, color and label images of the skinned hand and objects (thesis 3.5.2, figure 3.9).

The thesis rendered its synthetic hand into an OpenGL depth texture "by
mimicking the external and internal camera parameters of the structured-light
setup". Here a pinhole camera (``CameraCalibration``: K, width, height, no
distortion) casts one ray through the centre of every pixel with open3d's
``RaycastingScene`` (Embree), all rays of an image in one call. The scene is
built anew for every frame from the meshes given, already in the camera frame
(OpenCV: x right, y down, z forward, metres).

A ray through pixel (u, v) (pixel centres at integer coordinates, OpenCV's
convention) has direction ``((u - cx) / fx, (v - cy) / fy, 1)``; its hit
distance in units of that direction is the hit's z, i.e. the depth a range
camera reports (not the distance along the ray).

Outputs (:class:`RenderedFrame`), all on the depth image's pixel grid (the
color image is registered to the depth image):

* depth (H, W) float32, metres (z), NaN where no surface is hit;
* label (H, W) int16: 0 background, 1 hand, 2 + i for ``objects[i]``;
* normals (H, W, 3) float32, unit, camera frame, turned towards the camera;
  the mesh's area-weighted vertex normals interpolated with the hit's
  barycentric coordinates (smooth shading); zeros on the background;
* color (H, W, 3) uint8 sRGB: albedo (linear rgb 0..1, per vertex, per face
  or one colour per mesh, interpolated like the normals) times Lambert
  shading ``ambient + (1 - ambient) * max(0, n . l)`` for a point light near
  the camera (``light_position``, default 5 cm above its centre), then
  encoded to sRGB; the background gets ``background_color``;
* geometry (H, W) int16 (-1 background, 0 hand, 1 + i object i), triangle
  (H, W) int32 and barycentric (H, W, 2) float32 for each hit, from which
  :func:`image_motion` computes where the same surface point was in the
  previous frame; view_dirs (H, W, 3), the unit viewing rays.

Barycentric convention (Embree's, as open3d returns ``primitive_uvs``): the
hit point is ``(1 - u - v) p0 + u p1 + v p2`` for triangle (p0, p1, p2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError

#: label of the hand; objects get OBJECT_LABEL + their index
HAND_LABEL = 1
OBJECT_LABEL = 2
#: linear-light albedo given to background pixels (dark neutral grey), sRGB-encoded on output
BACKGROUND_COLOR = (0.02, 0.02, 0.022)
AMBIENT = 0.3
#: the point light, in the camera frame (metres): 5 cm above the lens (y points down)
LIGHT_POSITION = (0.0, -0.05, 0.0)


@dataclass
class RenderedFrame:
    """One rendered image set (see the module docstring for units and conventions)."""

    depth: np.ndarray        # (H, W) float32 metres, NaN = nothing hit
    color: np.ndarray        # (H, W, 3) uint8 sRGB
    label: np.ndarray        # (H, W) int16: 0 background, 1 hand, 2+ objects
    normals: np.ndarray      # (H, W, 3) float32 unit, towards the camera; 0 on background
    geometry: np.ndarray     # (H, W) int16: -1 background, 0 hand, 1+i objects[i]
    triangle: np.ndarray     # (H, W) int32 face index within its mesh, -1 background
    barycentric: np.ndarray  # (H, W, 2) float32 (u, v) of the hit in its triangle
    faces: tuple = ()        # faces of each geometry index (None where absent), for image_motion
    view_dirs: np.ndarray | None = None  # (H, W, 3) float32 unit viewing rays (shared, do not modify)

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: a surface was hit."""
        return self.geometry >= 0


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear rgb 0..1 (any shape) -> sRGB uint8 (IEC 61966-2-1 transfer curve)."""
    x = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3), (T, 3) -> (V, 3) unit area-weighted vertex normals (zeros for unused vertices)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    out = np.zeros_like(v)
    for k in range(3):
        out[:, k] = np.bincount(f.ravel(), weights=np.repeat(face_n[:, k], 3), minlength=len(v))
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    np.divide(out, norm, out=out, where=norm > 0)
    return out


def _check_mesh(vertices, faces, albedo, what: str):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidInputError(f"{what}: vertices must be (V, 3), not {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise InvalidInputError(f"{what}: faces must be (T, 3) integers, not {f.shape} {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise InvalidInputError(f"{what}: a face refers to a vertex that does not exist")
    if not np.all(np.isfinite(v)):
        raise InvalidInputError(f"{what}: vertices contain NaN or infinite values")
    a = np.asarray(albedo, dtype=np.float32)
    if a.shape == (3,):
        mode = "mesh"
    elif a.ndim == 2 and a.shape[1] == 3 and len(a) == len(v):
        mode = "vertex"
    elif a.ndim == 2 and a.shape[1] == 3 and len(a) == len(f):
        mode = "face"
    else:
        raise InvalidInputError(f"{what}: albedo must be (3,), (V, 3) per vertex or (T, 3) per face, "
                                f"not {a.shape} for {len(v)} vertices and {len(f)} faces")
    return v, f, a, mode


class Renderer:
    """A pinhole range and color camera that renders meshes by ray casting.

    calibration : anything with ``K`` (3, 3), ``width``, ``height`` (a
        ``core.recording.CameraCalibration``); distortion is ignored.
    ambient : share of ambient light in the shading (0..1).
    light_position : (3,) point light in the camera frame, metres.
    background_color : (3,) linear rgb of pixels where nothing is hit.
    nthreads : ray-casting threads (0: open3d chooses, all cores).
    """

    def __init__(self, calibration, ambient: float = AMBIENT, light_position=LIGHT_POSITION,
                 background_color=BACKGROUND_COLOR, nthreads: int = 0):
        K = np.asarray(calibration.K, dtype=np.float64)
        width, height = int(calibration.width), int(calibration.height)
        if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InvalidInputError(f"camera matrix K must be (3, 3) with positive focal lengths, not {K.tolist()}")
        if width < 1 or height < 1:
            raise InvalidInputError(f"image size must be positive, not {width}x{height}")
        if not 0.0 <= ambient <= 1.0:
            raise InvalidInputError(f"ambient must lie in 0..1, not {ambient}")
        self.calibration = calibration
        self.K, self.width, self.height = K, width, height
        self.ambient = float(ambient)
        self.light_position = np.asarray(light_position, dtype=np.float32)
        self.background = srgb_encode(np.asarray(background_color, dtype=np.float32))
        self.nthreads = int(nthreads)
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        # ray directions with z = 1 (skew K[0, 1] honoured)
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        self.directions = np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)  # (H, W, 3)
        self.view_dirs = self.directions / np.linalg.norm(self.directions, axis=-1, keepdims=True)
        self.view_dirs.setflags(write=False)
        import open3d as o3d

        self._o3d = o3d
        self._invalid = int(o3d.t.geometry.RaycastingScene.INVALID_ID)

    def _image_box(self, vertex_sets):
        """(row0, row1, col0, col1) of the pixels the meshes may cover, or None if none.

        The whole image when a vertex lies at or behind the camera's plane
        (its projection would be meaningless)."""
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for v in vertex_sets:
            if len(v) == 0:
                continue
            z = v[:, 2]
            if z.min() <= 1e-6:
                return 0, self.height, 0, self.width
            K = self.K
            x = (K[0, 0] * v[:, 0] + K[0, 1] * v[:, 1]) / z + K[0, 2]
            y = K[1, 1] * v[:, 1] / z + K[1, 2]
            lo = np.minimum(lo, [x.min(), y.min()])
            hi = np.maximum(hi, [x.max(), y.max()])
        if not np.all(np.isfinite(lo)):
            return None
        c0 = int(np.clip(np.floor(lo[0]) - 1, 0, self.width))
        c1 = int(np.clip(np.ceil(hi[0]) + 2, 0, self.width))
        r0 = int(np.clip(np.floor(lo[1]) - 1, 0, self.height))
        r1 = int(np.clip(np.ceil(hi[1]) + 2, 0, self.height))
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    def render(self, hand_vertices, hand_faces, hand_albedo, objects=()) -> RenderedFrame:
        """Render the hand and ``objects`` (list of (vertices, faces, albedo)), all in the camera frame.

        hand_vertices : (V, 3) metres; hand_faces : (T, 3); hand_albedo : (3,),
        (V, 3) or (T, 3) linear rgb 0..1 (per mesh, vertex or face; when V == T
        per vertex). Either mesh list may be empty: pass ``hand_vertices=None``
        to render objects only.
        """
        meshes = []
        if hand_vertices is not None:
            meshes.append(_check_mesh(hand_vertices, hand_faces, hand_albedo, "hand mesh"))
        for i, item in enumerate(objects):
            if len(item) != 3:
                raise InvalidInputError(f"objects[{i}] must be (vertices, faces, albedo)")
            meshes.append(_check_mesh(*item, f"objects[{i}]"))
        labels = ([HAND_LABEL] if hand_vertices is not None else []) + \
            [OBJECT_LABEL + i for i in range(len(objects))]
        geometry_index = ([0] if hand_vertices is not None else []) + [1 + i for i in range(len(objects))]
        faces = [None] * (1 + len(objects))
        for (_, f, _, _), g in zip(meshes, geometry_index):
            faces[g] = f
        return self._cast(meshes, labels, geometry_index, tuple(faces))

    def _cast(self, meshes, labels, geometry_index, faces) -> RenderedFrame:
        o3d = self._o3d
        h, w = self.height, self.width
        scene = o3d.t.geometry.RaycastingScene()
        ids = []
        for v, f, _, _ in meshes:
            if len(f) == 0:
                ids.append(None)
                continue
            ids.append(scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)),
                                           o3d.core.Tensor(f.astype(np.uint32))))
        # Only rays inside the image box of the projected vertices can hit (a triangle in
        # front of the camera projects inside the projections of its corners): cast those.
        box = self._image_box([m[0] for m in meshes])
        n_pix = h * w
        depth = np.full(n_pix, np.nan, dtype=np.float32)
        label = np.zeros(n_pix, dtype=np.int16)
        geometry = np.full(n_pix, -1, dtype=np.int16)
        triangle = np.full(n_pix, -1, dtype=np.int32)
        bary = np.zeros((n_pix, 2), dtype=np.float32)
        normals = np.zeros((n_pix, 3), dtype=np.float32)
        color = np.empty((n_pix, 3), dtype=np.uint8)
        color[:] = self.background
        dirs = self.directions.reshape(-1, 3)
        if box is not None:
            r0, r1, c0, c1 = box
            rays = np.zeros((r1 - r0, c1 - c0, 6), dtype=np.float32)
            rays[..., 3:] = self.directions[r0:r1, c0:c1]
            hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
            box_index = (np.arange(r0, r1)[:, None] * w + np.arange(c0, c1)[None, :]).reshape(-1)
            t = hit["t_hit"].numpy().reshape(-1)
            gid = hit["geometry_ids"].numpy().reshape(-1)
            prim = hit["primitive_ids"].numpy().reshape(-1)
            uvs = hit["primitive_uvs"].numpy().reshape(-1, 2)
        else:
            meshes = []     # nothing can be seen

        for k, (v, f, albedo, mode) in enumerate(meshes):
            if ids[k] is None:
                continue
            in_box = np.flatnonzero(gid == ids[k])
            if len(in_box) == 0:
                continue
            pix = box_index[in_box]
            tri = prim[in_box].astype(np.int64)
            uv = uvs[in_box]
            w0 = (1.0 - uv[:, 0] - uv[:, 1])[:, None]
            corners = f[tri]                                               # (n, 3)
            vn = vertex_normals(v, f).astype(np.float32)
            n = w0 * vn[corners[:, 0]] + uv[:, :1] * vn[corners[:, 1]] + uv[:, 1:] * vn[corners[:, 2]]
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            d = dirs[pix]
            facing = np.einsum("ij,ij->i", n, d)
            n[facing > 0] *= -1.0                                          # turn towards the camera
            if mode == "mesh":
                alb = np.broadcast_to(albedo, (len(pix), 3))
            elif mode == "vertex":
                alb = (w0 * albedo[corners[:, 0]] + uv[:, :1] * albedo[corners[:, 1]]
                       + uv[:, 1:] * albedo[corners[:, 2]])
            else:
                alb = albedo[tri]
            z = t[in_box]
            points = d * z[:, None]
            to_light = self.light_position - points
            to_light /= np.maximum(np.linalg.norm(to_light, axis=1, keepdims=True), 1e-12)
            lambert = np.maximum(np.einsum("ij,ij->i", n, to_light), 0.0)
            shade = self.ambient + (1.0 - self.ambient) * lambert
            color[pix] = srgb_encode(alb * shade[:, None])
            depth[pix] = z
            label[pix] = labels[k]
            geometry[pix] = geometry_index[k]
            triangle[pix] = tri
            bary[pix] = uv
            normals[pix] = n
        return RenderedFrame(depth=depth.reshape(h, w), color=color.reshape(h, w, 3),
                             label=label.reshape(h, w), normals=normals.reshape(h, w, 3),
                             geometry=geometry.reshape(h, w), triangle=triangle.reshape(h, w),
                             barycentric=bary.reshape(h, w, 2), faces=faces,
                             view_dirs=self.view_dirs)


def image_motion(calibration, rendered: RenderedFrame, previous_vertices) -> np.ndarray:
    """Image-space motion of the visible surface since the previous frame, pixels.

    previous_vertices : list indexed like ``rendered.geometry`` (0 the hand,
        1 + i objects[i]) of the (V, 3) camera-frame vertices of the same
        meshes (same faces) one frame earlier; an entry may be None (no
        motion known: 0).
    Returns (H, W) float32: for every hit pixel, the distance between the
    pixel and the projection of the same surface point (same triangle, same
    barycentric coordinates) in the previous frame; 0 on the background.
    """
    K = np.asarray(calibration.K, dtype=np.float64)
    h, w = rendered.depth.shape
    out = np.zeros(h * w, dtype=np.float32)
    geometry = rendered.geometry.reshape(-1)
    triangle = rendered.triangle.reshape(-1)
    bary = rendered.barycentric.reshape(-1, 2)
    faces_of = rendered.faces
    for g, prev in enumerate(previous_vertices):
        if prev is None:
            continue
        pix = np.flatnonzero(geometry == g)
        if len(pix) == 0:
            continue
        if g >= len(faces_of) or faces_of[g] is None:
            raise InvalidInputError(f"image_motion: the rendered frame has no mesh {g}")
        faces = faces_of[g]
        if len(prev) <= faces.max():
            raise InvalidInputError(f"image_motion: previous vertices of mesh {g} ({len(prev)}) "
                                    f"do not match its faces")
        prev = np.asarray(prev, dtype=np.float64)
        corners = faces[triangle[pix]]
        uv = bary[pix].astype(np.float64)
        p = ((1.0 - uv[:, 0] - uv[:, 1])[:, None] * prev[corners[:, 0]]
             + uv[:, :1] * prev[corners[:, 1]] + uv[:, 1:] * prev[corners[:, 2]])
        z = np.maximum(p[:, 2], 1e-6)
        x = K[0, 0] * p[:, 0] / z + K[0, 1] * p[:, 1] / z + K[0, 2]
        y = K[1, 1] * p[:, 1] / z + K[1, 2]
        u0, v0 = pix % w, pix // w
        out[pix] = np.hypot(x - u0, y - v0)
    return out.reshape(h, w)
