"""Per-frame metrics of a synthesized shot (issue #6 "What it must show"; thesis 6.3-6.4).

The thesis shows its synthesized animations as film strips (figures 6.10-6.13) and judges
them by eye. Issue #6 asks for numbers on every frame of a shot, with #5's metrics
(core.graspmetrics) as the yardstick:

``penetration_mm`` (F,)
    core.graspmetrics.max_penetration of the skinned hand against the object's surface on that
    frame (the object's mesh in its articulation on that frame for articulated objects):
    the deepest point of either surface inside the other, millimetres.
``contact_mm`` {wish index: (F,)}
    for every contact wish (core.synthesis.ContactWish), on its active frames, the distance
    from the wish point to the named segment's skin: the triangles of the skinned hand mesh
    whose vertices all belong (largest skin weight) to that segment, closest point on a
    triangle (open3d's RaycastingScene over those triangles), millimetres; NaN where the wish
    is inactive.
``joint_step_deg`` (F - 1,)
    the largest change of any joint angle between consecutive frames, degrees (the blending
    goal: no jump above 5 degrees at transition boundaries).

Surfaces: one ObjectSurface for a rigid object, or a callable ``frame -> ObjectSurface`` for
an articulated one (e.g. core.objects.ObjectModel.mesh of that frame's articulation, cached by
value: :func:`articulated_surfaces`).

Units: millimetres and degrees in the results (as #5's metrics), metres and radians in.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .anatomy import Anatomy
from .errors import InvalidInputError
from .files import write_atomic
from .graspmetrics import ObjectSurface, _hand, _scene, _tensor, max_penetration
from .handmodel import SEGMENT_NAMES
from .kinematics import HandPose, forward_kinematics

SHOT_METRICS_FORMAT = "hoi.shot-metrics"
SHOT_METRICS_VERSION = 1
#: articulated surfaces kept alive at once (see articulated_surfaces)
SURFACE_CACHE = 8


@dataclass
class ShotMetrics:
    """Per-frame metrics of one shot (module docstring); frames are 0-based shot frames.

    penetration_mm : (F,) float; contact_mm : {index: (F,) float, NaN inactive};
    contact_segments : {index: segment name}; joint_step_deg : (F - 1,) float
    """

    penetration_mm: np.ndarray
    contact_mm: dict = field(default_factory=dict)
    contact_segments: dict = field(default_factory=dict)
    joint_step_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def frame_count(self) -> int:
        return len(self.penetration_mm)

    def worst_contact_mm(self) -> float:
        """The largest contact distance over all active frames of all wishes (0 without wishes)."""
        values = [v[np.isfinite(v)] for v in self.contact_mm.values()]
        values = [v for v in values if len(v)]
        return float(max(v.max() for v in values)) if values else 0.0

    def summary(self) -> dict:
        """Plain numbers for reports: worst and mean per quantity, with the frames of the worst."""
        pen = self.penetration_mm
        out = {"frames": int(self.frame_count),
               "max_penetration_mm": round(float(pen.max()), 3) if len(pen) else 0.0,
               "max_penetration_frame": int(np.argmax(pen)) if len(pen) else -1,
               "frames_over_2mm": int(np.count_nonzero(pen > 2.0)),
               "max_joint_step_deg": round(float(self.joint_step_deg.max()), 3) if len(self.joint_step_deg) else 0.0,
               "contacts": {}}
        for i, values in self.contact_mm.items():
            active = np.flatnonzero(np.isfinite(values))
            if not len(active):
                continue
            out["contacts"][str(i)] = {
                "segment": self.contact_segments[i], "active_frames": int(len(active)),
                "max_mm": round(float(values[active].max()), 3), "mean_mm": round(float(values[active].mean()), 3),
                "worst_frame": int(active[np.argmax(values[active])])}
        out["max_contact_mm"] = round(self.worst_contact_mm(), 3)
        return out


def articulated_surfaces(object_model, articulation: dict | None, what: str | None = None):
    """``frame -> ObjectSurface`` of a core.objects.ObjectModel posed by ``articulation``
    ({name: (F,) values}) on that frame; surfaces are cached by the values (to 0.1 mm / mrad),
    the last SURFACE_CACHE of them: open3d (Embree) crashes the process when about a thousand
    raycasting scenes are alive at once (a phone surface holds 17: one per shell and one for all),
    measured on the phone's opening lid: a segmentation fault after about 50 kept surfaces."""
    articulation = {k: np.asarray(v, float).reshape(-1) for k, v in (articulation or {}).items()}
    name = what or f"object {getattr(object_model, 'name', '?')!r}"
    cache: dict = {}

    def surface(frame: int) -> ObjectSurface:
        values = {k: float(v[frame]) for k, v in articulation.items()}
        key = tuple(sorted((k, round(v, 4)) for k, v in values.items()))
        if key not in cache:
            while len(cache) >= SURFACE_CACHE:
                cache.pop(next(iter(cache)))
            vertices, faces, _ = object_model.mesh(values)
            cache[key] = ObjectSurface(vertices, faces, what=f"{name} at {dict(key)}")
        return cache[key]

    return surface


def _segment_faces(anatomy: Anatomy) -> dict:
    mesh, owner = _hand(anatomy)
    faces = np.asarray(mesh.faces)
    owners = owner[faces]                                   # (T, 3)
    return {s: faces[np.all(owners == s, axis=1)] for s in range(len(SEGMENT_NAMES))}


def contact_distance(anatomy: Anatomy, segment_poses: np.ndarray, segment: int, point) -> float:
    """Distance (metres) from ``point`` (3,) to segment ``segment``'s skin on the posed hand.

    segment_poses : (16, 4, 4) segment -> the frame of ``point``, metres
    """
    from .handmesh import skin_vertices

    mesh, _ = _hand(anatomy)
    verts = skin_vertices(mesh, anatomy, segment_poses)
    faces = _segment_faces(anatomy)[segment]
    if not len(faces):
        raise InvalidInputError(f"segment {SEGMENT_NAMES[segment]} owns no triangle of the hand mesh")
    scene = _scene(verts, faces)
    return float(scene.compute_distance(_tensor(np.asarray(point, float).reshape(1, 3))).numpy()[0])


def shot_metrics(anatomy: Anatomy, palm_object, angles, surfaces, contacts=(), progress=None) -> ShotMetrics:
    """Metrics of a shot, every frame (module docstring): :func:`iter_shot_metrics` run to the end.

    progress : optional callable(done, total, label)
    """
    from .jobs import run_with

    return run_with(iter_shot_metrics(anatomy, palm_object, angles, surfaces, contacts), progress)


def iter_shot_metrics(anatomy: Anatomy, palm_object, angles, surfaces, contacts=()):
    """Metrics of a shot, every frame (module docstring); a job: yields (frames done, frames,
    label) every 10 frames and returns the ShotMetrics.

    anatomy : the animated hand; palm_object : (F, 4, 4) palm -> object, metres;
    angles : (F, 15, 3) radians; surfaces : ObjectSurface, or a callable frame -> ObjectSurface
    (object frame), or a list of core.intersection.Part (the object's rigid parts as the scene
    animates them: the deepest penetration over the parts); contacts : core.synthesis.ContactWish
    list (points in the object frame)
    """
    if not isinstance(anatomy, Anatomy):
        raise InvalidInputError(f"shot_metrics needs an Anatomy, not {type(anatomy).__name__}")
    palm_object = np.asarray(palm_object, float)
    angles = np.asarray(angles, float)
    if palm_object.ndim != 3 or palm_object.shape[1:] != (4, 4) or angles.shape != (len(palm_object), 15, 3):
        raise InvalidInputError(f"shot_metrics: palm_object must be (F, 4, 4) and angles (F, 15, 3), not "
                                f"{palm_object.shape} and {angles.shape}")
    frames = len(palm_object)
    if isinstance(surfaces, (list, tuple)):
        parts = list(surfaces)
        for i, part in enumerate(parts):
            if part.poses is not None and np.shape(part.poses) != (frames, 4, 4):
                raise InvalidInputError(f"shot_metrics: part {i} has poses {np.shape(part.poses)}, expected "
                                        f"({frames}, 4, 4) part -> object")

        def surface_of(f):
            return [(part.surface, None if part.poses is None else part.poses[f]) for part in parts]
    else:
        single = surfaces if callable(surfaces) else (lambda f: surfaces)

        def surface_of(f):
            return [(single(f), None)]
    segment_poses = forward_kinematics(anatomy, HandPose(palm_object, angles))      # (F, 16, 4, 4)
    pen = np.zeros(frames)
    contact_mm, names = {}, {}
    for i, wish in enumerate(contacts):
        if len(wish.active) != frames:
            raise InvalidInputError(f"shot_metrics: contact wish {i} ({wish.segment}) covers {len(wish.active)} "
                                    f"frames, the shot {frames}")
        contact_mm[i] = np.full(frames, np.nan)
        names[i] = wish.segment
    for f in range(frames):
        for surface, pose in surface_of(f):
            if not isinstance(surface, ObjectSurface):
                raise InvalidInputError(f"shot_metrics: the surface of frame {f} is a {type(surface).__name__}, "
                                        f"not an ObjectSurface")
            local = segment_poses[f] if pose is None else np.linalg.inv(pose) @ segment_poses[f]
            pen[f] = max(pen[f], max_penetration(anatomy, local, surface) * 1000.0)
        for i, wish in enumerate(contacts):
            if wish.active[f]:
                seg = SEGMENT_NAMES.index(wish.segment)
                contact_mm[i][f] = contact_distance(anatomy, segment_poses[f], seg, wish.point[f]) * 1000.0
        if f % 10 == 9 or f == frames - 1:
            yield f + 1, frames, f"metrics of frame {f + 1} of {frames}"
    step = np.degrees(np.abs(np.diff(angles, axis=0)).reshape(max(frames - 1, 0), -1).max(axis=1)) \
        if frames > 1 else np.zeros(0)
    return ShotMetrics(pen, contact_mm, names, step)


def write_shot_metrics(path, metrics: ShotMetrics, shot: str = "") -> None:
    """The metrics as JSON (atomically): the summary and the per-frame arrays (NaN as null)."""
    def listed(values):
        return [None if not np.isfinite(v) else round(float(v), 4) for v in values]

    data = {"format": SHOT_METRICS_FORMAT, "version": SHOT_METRICS_VERSION, "shot": shot,
            "units": {"penetration": "mm", "contact": "mm", "joint_step": "deg"},
            "summary": metrics.summary(),
            "per_frame": {"penetration_mm": listed(metrics.penetration_mm),
                          "joint_step_deg": listed(metrics.joint_step_deg),
                          "contact_mm": {str(i): {"segment": metrics.contact_segments[i], "values": listed(v)}
                                         for i, v in metrics.contact_mm.items()}}}
    text = json.dumps(data, indent=1)
    write_atomic(path, lambda fh: fh.write(text), mode="w")


def plot_shot_metrics(metrics: ShotMetrics, path, title: str = "shot metrics", first_frame: int = 1) -> None:
    """A PNG: penetration per frame (with the 2 mm goal), contact distances on active frames
    (with the 2 mm goal) and the joint step per frame (with the 5 degree goal)."""
    from .plots import pyplot, save_png

    plt = pyplot()
    frames = np.arange(metrics.frame_count) + first_frame
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    axes[0].plot(frames, metrics.penetration_mm, color="tab:red", lw=1.2)
    axes[0].axhline(2.0, color="0.4", ls="--", lw=0.8, label="goal 2 mm")
    axes[0].set_ylabel("penetration (mm)")
    axes[0].legend(loc="upper right", fontsize=8)
    for i, values in metrics.contact_mm.items():
        axes[1].plot(frames, values, lw=1.2, marker=".", ms=3, label=f"{metrics.contact_segments[i]} #{i}")
    axes[1].axhline(2.0, color="0.4", ls="--", lw=0.8)
    axes[1].set_ylabel("contact (mm)")
    if metrics.contact_mm:
        axes[1].legend(loc="upper right", fontsize=7, ncol=3)
    else:
        axes[1].text(0.5, 0.5, "no contact empties", ha="center", va="center", transform=axes[1].transAxes)
    axes[2].plot(frames[1:], metrics.joint_step_deg, color="tab:blue", lw=1.0)
    axes[2].axhline(5.0, color="0.4", ls="--", lw=0.8, label="goal 5 deg")
    axes[2].set_ylabel("joint step (deg)")
    axes[2].set_xlabel("frame")
    axes[2].legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    save_png(fig, path)


__all__ = ["ShotMetrics", "articulated_surfaces", "contact_distance", "iter_shot_metrics", "shot_metrics", "write_shot_metrics",
           "plot_shot_metrics"]
