"""Procedural object models with articulation (thesis 3.4, 5.6, 6.2; figures 3.6, 5.7, 6.3, 6.8, 6.10).

The thesis scans real objects in the hand (figure 5.7: three cups; figure
6.3: a camera with a zoom, a clamshell phone, a cup) and builds rough Maya
models from the scans (figure 6.8: the phone with a joint between body and
display, the camera with a cylinder for the lens). We have no scans, so the
objects are generated here, with the same structure: rigid parts, and for the
articulated objects one articulation each.

Objects (``make_object(name)``), all in metres, in the object frame (origin
at the base centre, where the object stands on a table, +Z up):

* ``cup_big``, ``cup_medium``, ``cup_tiny``: the thesis's cups 1, 3 and 2
  (section 5.6, figure 5.12: "two or three fingers in the handle", "mostly
  two fingers", "only one finger fits"). A mug of 80 mm diameter and 95 mm
  height with a D-shaped handle (an elliptical tube whose ends enter the
  wall) on +X; the inner opening of the handle, measured along the wall, is
  45, 37 and 20 mm tall (the medium one just fits two fingers' middle
  phalanges, about 34 mm together). ``ObjectModel.info`` holds the opening's height
  and width; ``features`` the handle's top, bottom and the opening's centre.
* ``phone``: a clamshell phone lying on its back: body (with a hinge barrel
  and 12 keys raised 1 mm on its inner face, ``features["key_0"]`` ..
  ``"key_9"``, ``"key_star"``, ``"key_hash"`` at the centres of the key
  tops) and a lid (with a screen on its inner face) joined by the hinge
  articulation ``lid`` (radians, 0 closed, 2.8 open) about an axis along X
  at the far end (+Y) of the body. ``features["lid_edge"]`` is the middle of
  the lid's free edge, ``"lid_push"`` a point low on its right side face
  where the thumb pushes it open; both move with the lid.
* ``camera``: a compact camera with its lens toward -Y: a fixed lens ring
  and a lens cylinder that travels out along -Y (prismatic articulation
  ``lens``, metres, 0 .. 0.02), a shutter button on the top face
  (``features["button"]`` its top centre; photographer's right, -X).
* ``pestle`` (grinding end at the origin, +Z toward the handle's end) and
  ``mortar`` (a bowl; ``features["bowl_bottom"]`` the inside bottom).

Every part is a closed, consistently wound (outward normals), watertight
triangle mesh, built with numpy alone (this module also runs inside
Blender). ``ObjectModel.mesh(articulation)`` poses the parts;
``state_meshes()`` gives the extreme states the object tracker registers one
mesh each of (thesis 6.2.1). ``python -m core.objects --write DIR`` writes
them as binary PLY files with vertex colours.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InvalidInputError

#: a small palette of object colours (linear-ish rgb 0..1); skin segmentation is
#: evaluated against red, green, blue and brown objects (thesis figure 3.5)
PALETTE = {
    "red": (0.70, 0.06, 0.05),
    "green": (0.10, 0.50, 0.15),
    "blue": (0.08, 0.18, 0.65),
    "brown": (0.42, 0.25, 0.12),
    "white": (0.85, 0.85, 0.82),
    "black": (0.06, 0.06, 0.07),
    "grey": (0.45, 0.46, 0.48),
    "silver": (0.70, 0.71, 0.73),
    "dark_grey": (0.18, 0.18, 0.20),
    "wood": (0.62, 0.45, 0.27),
    "stone": (0.55, 0.53, 0.50),
}

#: the cups: thesis name, default colour and handle dimensions (metres)
CUP_SPECS = {
    # opening_height: inner opening along the wall; opening_width: wall to the
    # handle's inner surface at mid height; tube: the handle's tube radius
    "cup_big": {"thesis": "cup 1", "color": "red", "opening_height": 0.045,
                "opening_width": 0.026, "tube": 0.0055},
    "cup_medium": {"thesis": "cup 3", "color": "blue", "opening_height": 0.037,
                   "opening_width": 0.021, "tube": 0.005},
    # the tiny handle takes one finger (middle and distal phalanges 14-17 mm thick and broad, front to
    # back, across the persons of core.scenarios) and not two (30 mm and more)
    "cup_tiny": {"thesis": "cup 2", "color": "green", "opening_height": 0.020,
                 "opening_width": 0.018, "tube": 0.0045},
}
CUP_RADIUS = 0.040
CUP_HEIGHT = 0.095
CUP_WALL = 0.004
CUP_BOTTOM = 0.006
CUP_HANDLE_CENTRE_Z = 0.055

OBJECT_NAMES = ("cup_big", "cup_medium", "cup_tiny", "phone", "camera", "pestle", "mortar")

# phone dimensions (metres)
PHONE_WIDTH = 0.046      # X
PHONE_LENGTH = 0.092     # Y, body and lid alike
PHONE_BODY_T = 0.011     # body thickness
PHONE_LID_T = 0.008
PHONE_KEY_H = 0.001      # keys raised above the body's inner face
PHONE_GAP = 0.0015       # body face to the closed lid's inner face (room for the keys)
PHONE_OPEN = 2.8         # radians, the open state
KEY_NAMES = ("key_1", "key_2", "key_3", "key_4", "key_5", "key_6",
             "key_7", "key_8", "key_9", "key_star", "key_0", "key_hash")

# camera dimensions (metres)
CAMERA_SIZE = (0.100, 0.035, 0.060)  # X width, Y depth, Z height
CAMERA_LENS_TRAVEL = 0.020


@dataclass
class Articulation:
    """One degree of freedom of an object.

    kind : "hinge" (value in radians, rotation about ``axis`` through ``origin``)
        or "prismatic" (value in metres, translation along ``axis``)
    axis : (3,) unit vector in the object frame; origin : (3,) metres
    limits : (lo, hi); rest : the value of the parts' rest geometry
    """

    name: str
    kind: str
    axis: np.ndarray
    origin: np.ndarray
    limits: tuple
    rest: float = 0.0

    def __post_init__(self):
        if self.kind not in ("hinge", "prismatic"):
            raise InvalidInputError(f"articulation {self.name!r}: kind must be 'hinge' or 'prismatic'")
        axis = np.asarray(self.axis, dtype=float)
        self.axis = axis / np.linalg.norm(axis)
        self.origin = np.asarray(self.origin, dtype=float)
        self.limits = (float(self.limits[0]), float(self.limits[1]))

    def transform(self, value: float) -> np.ndarray:
        """(4, 4) motion of the articulated part from its rest geometry at ``value``."""
        d = float(value) - self.rest
        out = np.eye(4)
        if self.kind == "prismatic":
            out[:3, 3] = self.axis * d
            return out
        k = self.axis
        kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        r = np.eye(3) + np.sin(d) * kx + (1.0 - np.cos(d)) * (kx @ kx)
        out[:3, :3] = r
        out[:3, 3] = self.origin - r @ self.origin
        return out


@dataclass
class Part:
    """A rigid part: vertices (V, 3) metres in the object frame at rest, faces (T, 3),
    colour (3,) rgb 0..1, and the articulation that moves it (None: fixed)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray
    articulation: str | None = None
    #: the analytic shape the mesh was made from, for exact signed distances:
    #: ("revolve", profile (n, 2)), ("box", size (3,), centre (3,)),
    #: ("cylinder", radius, p0 (3,), p1 (3,)) or ("tube", path (n, 3), radius)
    shape: tuple | None = None

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) rest-frame points -> (N,) metres to the part's surface, negative inside."""
        if self.shape is None:
            raise InvalidInputError(f"part {self.name!r} has no analytic shape")
        kind = self.shape[0]
        p = np.asarray(points, dtype=float)
        if kind == "revolve":
            q = np.stack([np.hypot(p[:, 0], p[:, 1]), p[:, 2]], axis=1)
            return _polygon_sdf(self.shape[1], q)
        if kind == "box":
            size, centre = self.shape[1], self.shape[2]
            d = np.abs(p - centre) - 0.5 * np.asarray(size)
            return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
        if kind == "cylinder":
            radius, p0, p1 = self.shape[1], np.asarray(self.shape[2]), np.asarray(self.shape[3])
            axis = p1 - p0
            length = np.linalg.norm(axis)
            axis = axis / length
            t = (p - p0) @ axis
            radial = np.linalg.norm(p - p0 - t[:, None] * axis, axis=1)
            d = np.stack([radial - radius, np.abs(t - 0.5 * length) - 0.5 * length], axis=1)
            return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
        if kind == "tube":
            path, radius = np.asarray(self.shape[1]), self.shape[2]
            d = _polyline_distance(path, p) - radius
            # flat caps: beyond the end planes is outside
            t0 = (path[1] - path[0]) / np.linalg.norm(path[1] - path[0])
            t1 = (path[-1] - path[-2]) / np.linalg.norm(path[-1] - path[-2])
            return np.maximum(d, np.maximum((path[0] - p) @ t0, (p - path[-1]) @ t1))
        raise InvalidInputError(f"part {self.name!r}: unknown shape {kind!r}")


@dataclass
class ObjectModel:
    """An object: its parts, articulations and named feature points.

    features : {name: (3,) metres, object frame at rest}; ``feature_parts``
        names the part each feature moves with (``feature(name, articulation)``
        gives the posed point)
    info : dimensions and notes (e.g. a cup's handle opening, metres)
    """

    name: str
    parts: list
    articulations: dict = field(default_factory=dict)
    features: dict = field(default_factory=dict)
    feature_parts: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    # -- posing ---------------------------------------------------------------
    def articulation_values(self, articulation: dict | None = None) -> dict:
        """Every articulation's value: rest values updated by ``articulation``."""
        values = {name: a.rest for name, a in self.articulations.items()}
        for name, value in (articulation or {}).items():
            if name not in self.articulations:
                known = ", ".join(self.articulations) or "none"
                raise InvalidInputError(
                    f"object {self.name!r} has no articulation {name!r} (it has: {known})")
            value = float(value)
            if not np.isfinite(value):
                raise InvalidInputError(f"object {self.name!r}: articulation {name!r} is not finite")
            values[name] = value
        return values

    def part_transform(self, part: str | Part, articulation: dict | None = None) -> np.ndarray:
        """(4, 4) transform of a part's rest geometry to its posed place (object frame)."""
        if isinstance(part, str):
            part = self.part(part)
        if part.articulation is None:
            return np.eye(4)
        values = self.articulation_values(articulation)
        return self.articulations[part.articulation].transform(values[part.articulation])

    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise InvalidInputError(f"object {self.name!r} has no part {name!r}")

    def mesh(self, articulation: dict | None = None):
        """The posed object: vertices (V, 3) metres, faces (T, 3), part_of_face (T,) int."""
        values = self.articulation_values(articulation)
        verts, faces, owner = [], [], []
        offset = 0
        for i, p in enumerate(self.parts):
            t = self.part_transform(p, values)
            verts.append(p.vertices @ t[:3, :3].T + t[:3, 3])
            faces.append(p.faces + offset)
            owner.append(np.full(len(p.faces), i, dtype=int))
            offset += len(p.vertices)
        return np.concatenate(verts), np.concatenate(faces), np.concatenate(owner)

    def face_colors(self) -> np.ndarray:
        """(T, 3) rgb 0..1 of every face of ``mesh()``."""
        return np.concatenate([np.broadcast_to(p.color, (len(p.faces), 3)) for p in self.parts])

    def vertex_colors(self) -> np.ndarray:
        """(V, 3) rgb 0..1 of every vertex of ``mesh()``."""
        return np.concatenate([np.broadcast_to(p.color, (len(p.vertices), 3)) for p in self.parts])

    def feature(self, name: str, articulation: dict | None = None) -> np.ndarray:
        """(3,) posed position of a feature point (object frame, metres)."""
        if name not in self.features:
            raise InvalidInputError(f"object {self.name!r} has no feature {name!r}")
        point = np.asarray(self.features[name], dtype=float)
        part = self.feature_parts.get(name)
        if part is None:
            return point.copy()
        t = self.part_transform(part, articulation)
        return t[:3, :3] @ point + t[:3, 3]

    # -- states -----------------------------------------------------------------
    def states(self) -> dict:
        """{state name: articulation dict} of the extreme states."""
        if not self.articulations:
            return {"rigid": {}}
        return dict(self.info.get("states", {}))

    def state_meshes(self) -> dict:
        """{state name: (vertices, faces)} of the extreme states (thesis 6.2.1)."""
        out = {}
        for state, values in self.states().items():
            v, f, _ = self.mesh(values)
            out[state] = (v, f)
        return out

    def signed_distance(self, points: np.ndarray, articulation: dict | None = None,
                        parts=None) -> np.ndarray:
        """(N, 3) object-frame points -> (N,) metres to the posed object's surface
        (negative inside any part), from the parts' analytic shapes.

        parts : names of the parts to consider (default all)
        """
        points = np.asarray(points, dtype=float)
        values = self.articulation_values(articulation)
        best = np.full(len(points), np.inf)
        for p in self.parts:
            if parts is not None and p.name not in parts:
                continue
            t = self.part_transform(p, values)
            local = (points - t[:3, 3]) @ t[:3, :3]     # inverse rigid transform
            best = np.minimum(best, p.signed_distance(local))
        return best

    def bounds(self, articulation: dict | None = None) -> np.ndarray:
        """(2, 3) axis-aligned bounds of the posed mesh."""
        v, _, _ = self.mesh(articulation)
        return np.stack([v.min(axis=0), v.max(axis=0)])


# =====================================================================================
# mesh primitives (numpy only; closed, outward-wound)
# =====================================================================================
def _orient_outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return faces if vol > 0 else faces[:, ::-1].copy()


def revolve(profile: np.ndarray, sections: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution about +Z.

    profile : (n, 2) (radius, z) from a point on the axis to a point on the
    axis (first and last radius 0), the inner points at radius > 0.
    """
    profile = np.asarray(profile, dtype=float)
    if profile[0, 0] != 0.0 or profile[-1, 0] != 0.0 or np.any(profile[1:-1, 0] <= 0.0):
        raise InvalidInputError("revolve: the profile must start and end on the axis")
    inner = profile[1:-1]
    m = len(inner)
    phi = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    ring = np.stack([inner[:, 0, None] * np.cos(phi), inner[:, 0, None] * np.sin(phi),
                     np.broadcast_to(inner[:, 1, None], (m, sections))], axis=-1)
    vertices = np.concatenate([[[0.0, 0.0, profile[0, 1]]], ring.reshape(-1, 3),
                               [[0.0, 0.0, profile[-1, 1]]]])
    top = len(vertices) - 1
    faces = []
    j = np.arange(sections)
    jn = (j + 1) % sections
    faces.append(np.stack([np.zeros(sections, int), 1 + jn, 1 + j], axis=1))
    for i in range(m - 1):
        a = 1 + i * sections + j
        b = 1 + i * sections + jn
        c = 1 + (i + 1) * sections + jn
        d = 1 + (i + 1) * sections + j
        faces.append(np.stack([a, b, c], axis=1))
        faces.append(np.stack([a, c, d], axis=1))
    last = 1 + (m - 1) * sections
    faces.append(np.stack([last + j, last + jn, np.full(sections, top)], axis=1))
    faces = np.concatenate(faces)
    return vertices, _orient_outward(vertices, faces)


def box(size, centre=(0.0, 0.0, 0.0), divisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box of ``size`` (3,) about ``centre`` (3,); each face a
    ``divisions`` x ``divisions`` grid (finer for ray casting and proximity)."""
    size = np.asarray(size, dtype=float)
    centre = np.asarray(centre, dtype=float)
    n = max(1, int(divisions))
    verts, faces = [], []
    offset = 0
    t = np.linspace(-0.5, 0.5, n + 1)
    uu, vv = np.meshgrid(t, t, indexing="ij")
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            p = np.zeros(((n + 1) ** 2, 3))
            p[:, axis] = 0.5 * sign
            p[:, u_ax] = uu.ravel()
            p[:, v_ax] = vv.ravel()
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + offset
            a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                                np.stack([a, c, d], -1).reshape(-1, 3)])
            # orient each face outward: normal of (a, b, c) is e_u x e_v
            normal = np.cross(np.eye(3)[u_ax], np.eye(3)[v_ax])[axis] * sign
            if normal < 0:
                f = f[:, ::-1]
            verts.append(p)
            faces.append(f)
            offset += len(p)
    vertices = np.concatenate(verts)
    faces = np.concatenate(faces)
    vertices, faces = _weld(vertices, faces)
    return vertices * size + centre, faces


def _weld(vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-9):
    keys = np.round(vertices / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return vertices[first], inverse.ravel()[faces]


def cylinder(radius: float, p0, p1, sections: int = 32, rings: int = 1):
    """A closed cylinder of ``radius`` from point p0 to p1 (3,)."""
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    length = float(np.linalg.norm(p1 - p0))
    z = np.linspace(0.0, length, rings + 1)
    profile = np.concatenate([[[0.0, 0.0]], np.stack([np.full(len(z), radius), z], 1),
                              [[0.0, length]]])
    v, f = revolve(profile, sections)
    return _place_along(v, p0, (p1 - p0) / length), f


def _place_along(vertices: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Map +Z of ``vertices`` onto ``direction`` (a proper rotation), then shift to origin."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=1)
    return vertices @ r.T + origin


def tube(path: np.ndarray, radius: float, sections: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube of ``radius`` along an open planar polyline ``path`` (n, 3), capped flat.

    The path must lie in a plane; the ring frames use that plane's normal
    (no twist).
    """
    path = np.asarray(path, dtype=float)
    n = len(path)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    plane_n = np.cross(path[1] - path[0], path[-1] - path[0])
    if np.linalg.norm(plane_n) < 1e-12:
        plane_n = np.cross(tangents[0], [0.0, 0.0, 1.0])
    plane_n /= np.linalg.norm(plane_n)
    normals = np.cross(plane_n, tangents)
    phi = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    ring = (path[:, None, :] + radius * (np.cos(phi)[None, :, None] * normals[:, None, :]
                                         + np.sin(phi)[None, :, None] * plane_n[None, None, :]))
    vertices = np.concatenate([[path[0]], ring.reshape(-1, 3), [path[-1]]])
    j = np.arange(sections)
    jn = (j + 1) % sections
    faces = [np.stack([np.zeros(sections, int), 1 + jn, 1 + j], 1)]
    for i in range(n - 1):
        a, b = 1 + i * sections + j, 1 + i * sections + jn
        c, d = 1 + (i + 1) * sections + jn, 1 + (i + 1) * sections + j
        faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    last = 1 + (n - 1) * sections
    faces.append(np.stack([last + j, last + jn, np.full(sections, len(vertices) - 1)], 1))
    faces = np.concatenate(faces)
    return vertices, _orient_outward(vertices, faces)


def _polygon_sdf(polygon: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Signed distance of 2D points (N, 2) to a closed polygon (n, 2) (negative inside)."""
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    e = b - a                                            # (n, 2)
    w = q[:, None, :] - a[None]                          # (N, n, 2)
    t = np.clip(np.einsum("nij,ij->ni", w, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300), 0, 1)
    d2 = np.sum((w - t[..., None] * e) ** 2, axis=-1)
    # edges on the axis of revolution (r = 0 at both ends) are not surface
    d2[:, (a[:, 0] == 0.0) & (b[:, 0] == 0.0)] = np.inf
    d = np.sqrt(np.min(d2, axis=1))
    # crossing number for the sign
    y = q[:, 1, None]
    cond = (a[None, :, 1] <= y) != (b[None, :, 1] <= y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[None, :, 0] + (y - a[None, :, 1]) * e[None, :, 0] / e[None, :, 1]
    inside = np.sum(cond & (q[:, 0, None] < x_cross), axis=1) % 2 == 1
    return np.where(inside, -d, d)


def _polyline_distance(path: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distance of points (N, 3) to the polyline ``path`` (n, 3)."""
    a, b = path[:-1], path[1:]
    e = b - a
    w = p[:, None, :] - a[None]
    t = np.clip(np.einsum("nij,ij->ni", w, e) / np.einsum("ij,ij->i", e, e), 0.0, 1.0)
    return np.sqrt(np.min(np.sum((w - t[..., None] * e) ** 2, axis=-1), axis=1))


def _color(name) -> np.ndarray:
    if isinstance(name, str):
        if name not in PALETTE:
            raise InvalidInputError(f"unknown colour {name!r}; choose one of {', '.join(PALETTE)}")
        return np.array(PALETTE[name], dtype=float)
    c = np.asarray(name, dtype=float)
    if c.shape != (3,) or np.any(c < 0) or np.any(c > 1):
        raise InvalidInputError(f"a colour must be a palette name or 3 values in 0..1, not {name!r}")
    return c


# =====================================================================================
# the objects
# =====================================================================================
def _cup(name: str, color=None) -> ObjectModel:
    spec = CUP_SPECS[name]
    r, h, w, b = CUP_RADIUS, CUP_HEIGHT, CUP_WALL, CUP_BOTTOM
    # body: a mug with a slightly rounded foot and a rounded rim
    rim = np.array([(r - 0.5 * w + 0.5 * w * np.cos(a), h - 0.5 * w + 0.5 * w * np.sin(a))
                    for a in np.linspace(0.0, np.pi, 7)])
    foot = np.array([(r - 0.003 + 0.003 * np.cos(a), 0.003 + 0.003 * np.sin(a))
                     for a in np.linspace(-0.5 * np.pi, 0.0, 5)])
    wall_out = np.stack([np.full(6, r), np.linspace(0.006, h - 0.5 * w, 8)[1:-1]], 1)
    wall_in = np.stack([np.full(5, r - w), np.linspace(h - 0.5 * w, b, 6)[1:]], 1)
    inner_bottom = np.array([(0.5 * (r - w), b), (0.0, b)])
    profile = np.concatenate([[(0.0, 0.0)], foot, wall_out, rim, wall_in, inner_bottom])
    bv, bf = revolve(profile, sections=64)
    body_shape = ("revolve", profile)

    # handle: an elliptical tube in the XZ plane on +X, centred on the outer wall
    t = spec["tube"]
    semi_z = 0.5 * spec["opening_height"] + t        # centreline's vertical semi-axis
    semi_x = spec["opening_width"] + t               # centreline's horizontal semi-axis
    zc = CUP_HANDLE_CENTRE_Z
    end = np.arcsin(min(1.0, 0.5 * w / semi_x))      # ends half-way into the wall
    theta = np.linspace(-0.5 * np.pi - end, 0.5 * np.pi + end, 41)
    path = np.stack([r + semi_x * np.cos(theta), np.zeros_like(theta), zc + semi_z * np.sin(theta)], 1)
    hv, hf = tube(path, t, sections=20)
    col = _color(spec["color"] if color is None else color)
    parts = [Part("body", bv, bf, col, shape=body_shape), Part("handle", hv, hf, col, shape=("tube", path, t))]
    features = {
        "handle_top": np.array([r + semi_x * 0.25, 0.0, zc + semi_z]),
        "handle_bottom": np.array([r + semi_x * 0.25, 0.0, zc - semi_z]),
        "handle_outer": np.array([r + semi_x, 0.0, zc]),
        "handle_opening": np.array([r + 0.5 * (semi_x - t), 0.0, zc]),
        "rim_centre": np.array([0.0, 0.0, h]),
    }
    info = {"thesis": spec["thesis"], "radius": r, "height": h, "wall": w,
            "handle_tube_radius": t, "handle_semi_axes": (semi_x, semi_z),
            "handle_centre_z": zc,
            "handle_opening_height": 2.0 * (semi_z - t),
            "handle_opening_width": semi_x - t,
            "color": spec["color"] if color is None else color}
    return ObjectModel(name, parts, {}, features, {}, info)


def _phone(color=None) -> ObjectModel:
    wx, ly, tb, tl = PHONE_WIDTH, PHONE_LENGTH, PHONE_BODY_T, PHONE_LID_T
    col = _color("silver" if color is None else color)
    bv, bf = box((wx, ly, tb), (0.0, 0.0, 0.5 * tb), divisions=6)
    hinge_y = 0.5 * ly
    hinge_z = tb + 0.5 * PHONE_GAP
    barrel_v, barrel_f = cylinder(0.0045, (-0.5 * wx + 0.004, hinge_y, hinge_z),
                                  (0.5 * wx - 0.004, hinge_y, hinge_z), sections=20)
    lid_z0 = tb + PHONE_GAP
    lv, lf = box((wx, ly, tl), (0.0, 0.0, lid_z0 + 0.5 * tl), divisions=6)
    # the screen: on the lid's inner (lower, when closed) face, toward the hinge
    sv, sf = box((0.034, 0.040, 0.0006), (0.0, 0.018, lid_z0 - 0.0003 + 1e-5))
    parts = [Part("body", bv, bf, col, shape=("box", (wx, ly, tb), (0.0, 0.0, 0.5 * tb))),
             Part("hinge", barrel_v, barrel_f, _color("grey"),
                  shape=("cylinder", 0.0045, (-0.5 * wx + 0.004, hinge_y, hinge_z),
                         (0.5 * wx - 0.004, hinge_y, hinge_z))),
             Part("lid", lv, lf, col, "lid", shape=("box", (wx, ly, tl), (0.0, 0.0, lid_z0 + 0.5 * tl))),
             Part("screen", sv, sf, _color("black"), "lid",
                  shape=("box", (0.034, 0.040, 0.0006), (0.0, 0.018, lid_z0 - 0.0003 + 1e-5)))]
    features, feature_parts = {}, {}
    key_size = (0.010, 0.0065, PHONE_KEY_H)
    xs = (-0.0125, 0.0, 0.0125)
    ys = (-0.008, -0.017, -0.026, -0.035)
    key_col = _color("white")
    for k, key in enumerate(KEY_NAMES):
        row, column = divmod(k, 3)
        centre = np.array([xs[column], ys[row], tb + 0.5 * PHONE_KEY_H])
        kv, kf = box(key_size, centre)
        parts.append(Part(key, kv, kf, key_col, shape=("box", key_size, centre)))
        features[key] = centre + np.array([0.0, 0.0, 0.5 * PHONE_KEY_H])
    # where the thumb pushes the lid open: the lid's free edge, outer side when closed
    features["lid_edge"] = np.array([0.0, -0.5 * ly, lid_z0 + 0.5 * tl])
    feature_parts["lid_edge"] = "lid"
    # where the thumb pushes the lid up to flick it open: the lid's right (+X) side face,
    # low, beside the keypad's upper rows
    features["lid_push"] = np.array([0.5 * wx, 0.004, lid_z0 + 0.0015])
    feature_parts["lid_push"] = "lid"
    features["screen"] = np.array([0.0, 0.018, lid_z0 - 0.0006])
    feature_parts["screen"] = "lid"
    lid = Articulation("lid", "hinge", axis=(-1.0, 0.0, 0.0), origin=(0.0, hinge_y, hinge_z),
                       limits=(0.0, PHONE_OPEN), rest=0.0)
    info = {"size_closed": (wx, ly, lid_z0 + tl), "body_thickness": tb, "lid_thickness": tl,
            "hinge": (0.0, hinge_y, hinge_z), "states": {"closed": {"lid": 0.0},
                                                         "open": {"lid": PHONE_OPEN}}}
    return ObjectModel("phone", parts, {"lid": lid}, features, feature_parts, info)


def _camera(color=None) -> ObjectModel:
    sx, sy, sz = CAMERA_SIZE
    col = _color("dark_grey" if color is None else color)
    bv, bf = box((sx, sy, sz), (0.0, 0.0, 0.5 * sz), divisions=6)
    front = -0.5 * sy
    lens_x, lens_z = 0.012, 0.5 * sz
    ring_v, ring_f = cylinder(0.021, (lens_x, front + 0.002, lens_z), (lens_x, front - 0.006, lens_z),
                              sections=40)
    # the lens: 30 mm long, mostly inside the body at rest, its front 10 mm out
    lens_v, lens_f = cylinder(0.016, (lens_x, front + 0.020, lens_z), (lens_x, front - 0.010, lens_z),
                              sections=40, rings=3)
    glass_v, glass_f = cylinder(0.010, (lens_x, front - 0.0095, lens_z), (lens_x, front - 0.0108, lens_z),
                                sections=32)
    button = np.array([-0.032, 0.002, sz])
    btn_v, btn_f = cylinder(0.0055, button - (0, 0, 0.001), button + (0, 0, 0.003), sections=24)
    parts = [Part("body", bv, bf, col, shape=("box", (sx, sy, sz), (0.0, 0.0, 0.5 * sz))),
             Part("lens_ring", ring_v, ring_f, _color("black"),
                  shape=("cylinder", 0.021, (lens_x, front + 0.002, lens_z), (lens_x, front - 0.006, lens_z))),
             Part("lens", lens_v, lens_f, _color("silver"), "lens",
                  shape=("cylinder", 0.016, (lens_x, front + 0.020, lens_z), (lens_x, front - 0.010, lens_z))),
             Part("glass", glass_v, glass_f, _color("black"), "lens",
                  shape=("cylinder", 0.010, (lens_x, front - 0.0095, lens_z), (lens_x, front - 0.0108, lens_z))),
             Part("button", btn_v, btn_f, _color("silver"),
                  shape=("cylinder", 0.0055, button - (0, 0, 0.001), button + (0, 0, 0.003)))]
    features = {"button": button + np.array([0.0, 0.0, 0.003]),
                "lens_front": np.array([lens_x, front - 0.0108, lens_z])}
    feature_parts = {"lens_front": "lens"}
    lens = Articulation("lens", "prismatic", axis=(0.0, -1.0, 0.0),
                        origin=(lens_x, front, lens_z), limits=(0.0, CAMERA_LENS_TRAVEL), rest=0.0)
    info = {"size": CAMERA_SIZE, "lens_axis": (0.0, -1.0, 0.0),
            "states": {"lens_in": {"lens": 0.0}, "lens_out": {"lens": CAMERA_LENS_TRAVEL}}}
    return ObjectModel("camera", parts, {"lens": lens}, features, feature_parts, info)


def _pestle(color=None) -> ObjectModel:
    # grinding end (a rounded bulb, radius 17 mm) at the bottom, a tapered
    # handle to a rounded top at 150 mm
    length, r_end, r_neck, r_top = 0.150, 0.017, 0.010, 0.013
    bulb = [(r_end * np.sin(a), r_end - r_end * np.cos(a)) for a in np.linspace(0.0, 0.5 * np.pi, 8)]
    shaft = [(r_end + (r_neck - r_end) * s, r_end + (0.075 - r_end) * s) for s in np.linspace(0.15, 1.0, 5)]
    handle = [(r_neck + (r_top - r_neck) * s, 0.075 + (length - r_top - 0.075) * s)
              for s in np.linspace(0.2, 1.0, 5)]
    cap = [(r_top * np.cos(a), length - r_top + r_top * np.sin(a)) for a in np.linspace(0.2, 0.5 * np.pi, 6)]
    profile = np.array(bulb + shaft + handle + cap)
    profile[0] = (0.0, 0.0)
    profile[-1] = (0.0, length)
    v, f = revolve(profile, sections=40)
    col = _color("wood" if color is None else color)
    features = {"grip": np.array([0.0, 0.0, 0.105]), "tip": np.array([0.0, 0.0, 0.0]),
                "top": np.array([0.0, 0.0, length])}
    return ObjectModel("pestle", [Part("pestle", v, f, col, shape=("revolve", profile))], {}, features, {},
                       {"length": length, "radius_end": r_end, "radius_neck": r_neck})


def _mortar(color=None) -> ObjectModel:
    r_base, r_top, height, r_in, floor = 0.050, 0.060, 0.065, 0.048, 0.015
    outer = [(r_base, 0.0), (r_base + (r_top - r_base) * 0.5, 0.5 * height), (r_top, height)]
    # the bowl: a spherical cap from the rim down to the floor
    radius = (r_in ** 2 + (height - floor) ** 2) / (2.0 * (height - floor))
    centre = floor + radius
    inner = []
    for s in np.linspace(0.0, 1.0, 10):
        x = r_in * (1.0 - s)
        inner.append((x, centre - np.sqrt(max(radius ** 2 - x ** 2, 0.0))))
    profile = np.array([(0.0, 0.0)] + outer + [(r_in + 0.5 * (r_top - r_in), height)] + inner)
    profile[-1, 0] = 0.0
    v, f = revolve(profile, sections=56)
    col = _color("stone" if color is None else color)
    features = {"bowl_bottom": np.array([0.0, 0.0, floor])}
    return ObjectModel("mortar", [Part("mortar", v, f, col, shape=("revolve", profile))], {}, features, {},
                       {"radius": r_top, "height": height, "bowl_radius": r_in, "floor": floor})


def make_object(name: str, color=None) -> ObjectModel:
    """The procedural model ``name`` (one of OBJECT_NAMES); ``color`` a PALETTE name or rgb."""
    if name in CUP_SPECS:
        return _cup(name, color)
    makers = {"phone": _phone, "camera": _camera, "pestle": _pestle, "mortar": _mortar}
    if name not in makers:
        raise InvalidInputError(f"unknown object {name!r}; choose one of {', '.join(OBJECT_NAMES)}")
    return makers[name](color)


# =====================================================================================
# PLY output
# =====================================================================================
def write_ply(path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY with optional (V, 3) 0..1 vertex colours, written atomically."""
    vertices = np.asarray(vertices, dtype="<f4")
    faces = np.asarray(faces, dtype="<i4")
    header = ["ply", "format binary_little_endian 1.0", "comment HOI Animator procedural object, metres",
              f"element vertex {len(vertices)}", "property float x", "property float y", "property float z"]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    vdtype = [("p", "<f4", 3)] + ([("c", "u1", 3)] if colors is not None else [])
    vrec = np.empty(len(vertices), dtype=vdtype)
    vrec["p"] = vertices
    if colors is not None:
        vrec["c"] = np.clip(np.round(np.asarray(colors) * 255.0), 0, 255).astype("u1")
    frec = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    frec["n"] = 3
    frec["i"] = faces
    from .files import write_atomic

    def write(fh):
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vrec.tobytes())
        fh.write(frec.tobytes())

    write_atomic(path, write)


def write_sample_meshes(directory) -> list:
    """Write every object's state meshes as ``<object>[_<state>].ply``; returns the paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in OBJECT_NAMES:
        model = make_object(name)
        colors = model.vertex_colors()
        for state, values in model.states().items():
            v, f, _ = model.mesh(values)
            path = directory / (f"{name}.ply" if state == "rigid" else f"{name}_{state}.ply")
            write_ply(path, v, f, colors)
            paths.append(path)
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m core.objects",
                                     description="Write the procedural object meshes as PLY files.")
    parser.add_argument("--write", metavar="DIR", required=True, help="output folder")
    args = parser.parse_args(argv)
    for path in write_sample_meshes(args.write):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
