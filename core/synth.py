"""Synthetic captures with exact ground truth (thesis 3.5.2, figure 3.9).

``synth_capture`` plays a scripted scenario (``core.scenarios``) and
observes it with a simulated range camera, as the thesis rendered its
synthetic hand "by mimicking the external and internal camera parameters of
the structured-light setup". Per frame:

1. the skinned synthetic hand (``core.handmesh``: the procedural mesh adapted
   to the scenario's anatomy, linear blend skinning of the forward-kinematics
   segment poses; never the tracker's primitives) in the camera frame;
   the object's posed mesh (``ObjectModel.mesh`` with the frame's
   articulation, moved by its object-to-camera pose) and any occluders;
2. ``core.render.Renderer``: depth, label, normals, shaded color (skin albedo
   from ``core.appearance.skin_tone`` / ``skin_albedo`` on the rest-pose
   vertices, so the pattern moves with the skin; object parts from
   ``object_albedo`` of each part's colour);
3. ``core.sensor.SensorModel``: working range, grazing-angle dropout, edge
   artefacts of fast lateral motion (the image-space motion since the
   previous frame from ``core.render.image_motion``), noise, millimetre
   quantisation, color noise;
4. ``core.recording.RecordingWriter``: /camera/depth (16UC1), /camera/color
   (rgb8, registered), /camera/calibration, and the ground truth:
   /hand/segments, /hand/keypoints, /hand/joints ("<joint>_<dof>"),
   /object/pose, /object/articulation; metadata ``ground_truth`` "true";
   the object's rest mesh attached as "object.ply".

The camera is Kinect-like: a 640x480 image with fx = fy = 525 px and the
principal point at the image centre ((w - 1) / 2, (h - 1) / 2), the
intrinsics commonly used for the Kinect (e.g. as the default calibration of
the TUM RGB-D benchmark's tools and of ROS's openni driver); other
resolutions scale the focal length with the width (320x240: 262.5 px), so
the field of view (about 63 x 49 degrees) stays the same. No distortion.

Determinism: the scenario, the person's skin tone and pattern, and the
sensor's random draws all derive from ``seed``; the same arguments give the
same decoded frames (frame by frame: a frame's noise depends only on the
seed and its index, so rendering frames ``start..stop`` gives exactly those
frames of the full capture).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ExportError, InvalidInputError

#: the focal length (pixels) of the Kinect-like camera at 640 px width
KINECT_FOCAL_640 = 525.0
#: resolutions offered by ``hoi synth-capture`` (any W x H within RESOLUTION_LIMITS works here)
RESOLUTIONS = ((320, 240), (640, 480))
RESOLUTION_LIMITS = (8, 4096)
OCCLUSION_LEVELS = range(0, 7)
#: colour of occluders (a name of core.appearance.OBJECT_COLORS, else this linear rgb)
OCCLUDER_COLOR = "blue"
_SEED_SKIN, _SEED_SENSOR = 101, 202
#: persons are core.scenarios.persons(n, PERSONS_SEED): the same person in every capture
PERSONS_SEED = 0
MAX_PERSONS = 100


@dataclass
class SynthSummary:
    """What ``synth_capture`` wrote."""

    path: str
    scenario: str
    frames: int                  # frames written
    scenario_frames: int         # frames of the scenario (frames written when start/stop cut it)
    resolution: tuple
    fps: float
    seed: int
    sensor: str                  # SensorModel.describe()
    occlusion_level: int
    object: str | None
    bytes: int
    seconds: float               # in all, set-up (imports, scenario, meshes) included
    timings: dict = field(default_factory=dict)   # seconds spent per stage, summed over frames
    missing_fraction: float = 0.0                 # share of rendered surface pixels without depth

    @property
    def frames_per_second(self) -> float:
        """Frames per second of the per-frame work (skinning to writing; set-up excluded)."""
        busy = sum(self.timings.values())
        return self.frames / busy if busy > 0 else float("inf")


def parse_resolution(text) -> tuple[int, int]:
    """"320x240" or (320, 240) -> (320, 240); a clear error otherwise."""
    if isinstance(text, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
        if not m:
            raise InvalidInputError(f"resolution {text!r}: expected WIDTHxHEIGHT, e.g. 320x240 or 640x480")
        width, height = int(m.group(1)), int(m.group(2))
    else:
        try:
            width, height = (int(v) for v in text)
        except (TypeError, ValueError):
            raise InvalidInputError(f"resolution {text!r}: expected (width, height), e.g. (320, 240)") from None
    lo, hi = RESOLUTION_LIMITS
    if not (lo <= width <= hi and lo <= height <= hi):
        raise InvalidInputError(f"resolution {width}x{height}: width and height must lie in {lo}..{hi} pixels "
                                f"(the usual ones: 320x240, 640x480)")
    return width, height


def kinect_calibration(resolution=(320, 240)):
    """The Kinect-like pinhole camera at ``resolution``: a core.recording.CameraCalibration."""
    from .recording import CameraCalibration

    width, height = parse_resolution(resolution)
    f = KINECT_FOCAL_640 * width / 640.0
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return CameraCalibration(K=K, width=width, height=height)


def _check_output(out_path) -> Path:
    path = Path(out_path)
    if str(out_path) == "" or path.is_dir():
        raise ExportError(f"{out_path}: the output must be a file name, e.g. capture.mcap")
    if not path.parent.is_dir():
        raise ExportError(f"{out_path}: the folder {path.parent} does not exist; create it or choose another path")
    probe = path.with_name(f".{path.name}.probe")
    try:                        # fail now, not after the scenario is built
        probe.open("wb").close()
        probe.unlink()
    except OSError as exc:
        raise ExportError(f"{out_path}: cannot be written ({exc.strerror or exc})") from None
    return path


def _check_occlusion(level) -> int:
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or level not in OCCLUSION_LEVELS:
        raise InvalidInputError(f"occlusion level {level!r}: must be an integer 0 (none) .. 6 (full)")
    return int(level)


class _Scene:
    """Per-frame meshes of a scenario in the camera frame."""

    def __init__(self, scenario, seed: int):
        from .appearance import OBJECT_COLORS, object_albedo, skin_albedo, skin_tone
        from .handmesh import hand_mesh, skinning_matrices
        from .kinematics import forward_kinematics, keypoints_from_segments

        self.scenario = scenario
        anatomy = scenario.anatomy
        self.anatomy = anatomy
        self.mesh = hand_mesh(anatomy)
        self.segments = forward_kinematics(anatomy, scenario.hand)                # (F, 16, 4, 4)
        self.keypoints = keypoints_from_segments(anatomy, self.segments)          # (F, 21, 3)
        self._skinning = skinning_matrices(anatomy, self.segments)                # (F, 16, 4, 4)
        v = np.asarray(self.mesh.vertices, dtype=float)
        w = np.asarray(self.mesh.weights, dtype=float)
        homogeneous = np.concatenate([v, np.ones((len(v), 1))], axis=1)
        self._weighted = (w[:, :, None] * homogeneous[:, None, :]).reshape(len(v), -1)
        self.hand_faces = np.asarray(self.mesh.faces)
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _SEED_SKIN])
        self.tone = skin_tone(rng)
        self.hand_albedo = skin_albedo(v, self.tone, seed=int(rng.integers(1 << 30)),
                                       keypoints=anatomy.rest_keypoints).astype(np.float32)
        self.object = scenario.object
        if self.object is not None:
            parts = self.object.parts
            self.object_albedo = np.concatenate(
                [object_albedo(np.clip(p.color, 0, 1), p.vertices, seed=int(seed) + 7 * i)
                 for i, p in enumerate(parts)]).astype(np.float32)
        self.extra = []
        for k, (model, poses) in enumerate(getattr(scenario, "extra_objects", None) or []):
            albedo = np.concatenate([object_albedo(np.clip(p.color, 0, 1), p.vertices, seed=int(seed) + 50 + 7 * i)
                                     for i, p in enumerate(model.parts)]).astype(np.float32)
            v, f, _ = model.mesh(None)
            self.extra.append((v, f, np.asarray(poses, float), albedo))
        occ_color = OBJECT_COLORS.get(OCCLUDER_COLOR, np.array([0.05, 0.1, 0.4]))
        self.occluders = [(np.asarray(v_, float), np.asarray(f_), np.asarray(p_, float),
                           np.asarray(occ_color, np.float32)) for v_, f_, p_ in (scenario.occluders or [])]

    @property
    def frames(self) -> int:
        return len(self.segments)

    def articulation(self, i: int) -> dict | None:
        art = self.scenario.articulation
        if not art:
            return None
        return {name: float(values[i]) for name, values in art.items()}

    def hand_vertices(self, i: int) -> np.ndarray:
        m = self._skinning[i]
        mats = np.swapaxes(m[:, :3, :], -1, -2).reshape(-1, 3)
        return self._weighted @ mats

    def object_vertices(self, i: int):
        """(vertices, faces, albedo) of the object, the passive objects and the occluders at frame i
        (camera frame), in that order: their labels are 2, 3, ..."""
        out = []
        if self.object is not None:
            v, f, _ = self.object.mesh(self.articulation(i))
            pose = self.scenario.object_pose[i]
            out.append((v @ pose[:3, :3].T + pose[:3, 3], f, self.object_albedo))
        for v, f, poses, albedo in self.extra + self.occluders:
            pose = poses[i]
            out.append((v @ pose[:3, :3].T + pose[:3, 3], f, albedo))
        return out


def synth_capture(scenario_name, out_path, frames=None, seed=0, resolution=(320, 240), noise="default",
                  occlusion_level=0, anatomy=None, *, person=None, options=None, start=0, stop=None,
                  source=None):
    """Render a scenario into a recording with ground truth; a job generator.

    scenario_name : a name of core.scenarios (fist, occlusion, cup, phone, camera, pestle, ...)
    out_path : the .mcap file to write (RecordingWriter writes it beside and renames it when complete)
    frames : number of frames of the scenario (None: its own length)
    seed : seeds the scenario, the skin and the sensor
    resolution : (width, height) or "WxH"; the Kinect-like camera of this module
    noise : a SensorModel, a preset name with optional overrides ("default",
        "none", "default,noise_mm=2,motion_artefacts=off"; see core.sensor)
        or a dict of overrides
    occlusion_level : 0 (none) .. 6 (full), for the occlusion scenario
    anatomy : a core.anatomy.Anatomy (None: the scenario's own)
    person : an index of core.scenarios.persons (0: the average hand), instead of ``anatomy``
    options : scenario options, e.g. {"cup": "cup_tiny"} (see core.scenarios.make_scenario)
    start, stop : render only frames start..stop-1 of the scenario (they equal those frames of the full capture)
    source : the recording's "source" text (default: the synth_capture call)

    Yields (step, total, label); returns a SynthSummary.
    """
    from .recording import RecordingWriter
    from .render import Renderer, image_motion
    from .sensor import SensorModel

    if not isinstance(scenario_name, str) or not scenario_name:
        raise InvalidInputError(f"scenario name must be a non-empty string, not {scenario_name!r}")
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1):
        raise InvalidInputError(f"frames {frames!r}: must be a positive integer (or None for the scenario's length)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed {seed!r}: must be an integer >= 0")
    seed = int(seed)
    width, height = parse_resolution(resolution)
    level = _check_occlusion(occlusion_level)
    sensor = SensorModel.from_spec(noise, seed=seed * 1000 + _SEED_SENSOR)
    path = _check_output(out_path)
    t_start = time.perf_counter()

    yield 0, None, f"building scenario {scenario_name}"
    scenario = _make_scenario(scenario_name, frames, anatomy, person, seed, level, options)
    scene = _Scene(scenario, seed)
    total = scene.frames
    start = int(start)
    stop = total if stop is None else min(int(stop), total)
    if not 0 <= start < stop:
        raise InvalidInputError(f"frame range {start}..{stop}: must lie within 0..{total}")
    calibration = kinect_calibration((width, height))
    renderer = Renderer(calibration)
    from .handmodel import angles_to_dict

    fps = float(scenario.fps)
    timings = {"skinning": 0.0, "scene build + ray casting": 0.0, "motion": 0.0, "sensor": 0.0, "writing": 0.0}
    source = source or (f"hoi synth-capture {scenario_name} (seed {seed}, {width}x{height}, "
                        f"occlusion level {level}, sensor: {sensor.describe()})")
    missing = surface = 0
    previous = None
    n = stop - start
    try:
        with RecordingWriter(str(path), calibration, hand_side=scenario.side, source=source,
                             ground_truth=True) as writer:
            if scene.object is not None:
                v, f, _ = scene.object.mesh(None)
                writer.attach_object_mesh(v, f)
            for i in range(start, stop):
                t0 = time.perf_counter()
                hand_v = scene.hand_vertices(i)
                t1 = time.perf_counter()
                objects = scene.object_vertices(i)
                rendered = renderer.render(hand_v, scene.hand_faces, scene.hand_albedo, objects)
                t2 = time.perf_counter()
                if i == 0:
                    motion = None
                else:
                    if previous is None or previous[0] != i - 1:
                        prev_vertices = [scene.hand_vertices(i - 1)] + [o[0] for o in scene.object_vertices(i - 1)]
                    else:
                        prev_vertices = previous[1]
                    motion = image_motion(calibration, rendered, prev_vertices)
                previous = (i, [hand_v] + [o[0] for o in objects])
                t3 = time.perf_counter()
                depth = sensor.apply(rendered, motion, frame=i)
                hit = rendered.valid
                color = sensor.apply_color(rendered.color, frame=i, mask=hit)
                surface += int(hit.sum())
                missing += int((hit & ~np.isfinite(depth)).sum())
                t4 = time.perf_counter()
                pose = None if scenario.object_pose is None else scenario.object_pose[i]
                writer.write_frame(int(round(i * 1e9 / fps)), depth, color=color, object_pose=pose,
                                   articulation=scene.articulation(i), hand_segments=scene.segments[i],
                                   hand_keypoints=scene.keypoints[i],
                                   hand_joints=angles_to_dict(scenario.hand.angles[i]))
                t5 = time.perf_counter()
                timings["skinning"] += t1 - t0
                timings["scene build + ray casting"] += t2 - t1
                timings["motion"] += t3 - t2
                timings["sensor"] += t4 - t3
                timings["writing"] += t5 - t4
                yield i - start + 1, n, f"frame {i + 1}/{total}"
        timings["writing"] += time.perf_counter() - t5   # closing: summary, indexes, rename
    except OSError as exc:
        raise ExportError(f"{out_path}: cannot be written ({exc.strerror or exc})") from None
    return SynthSummary(path=str(path), scenario=scenario.name, frames=n, scenario_frames=total,
                        resolution=(width, height), fps=fps, seed=seed, sensor=sensor.describe(),
                        occlusion_level=level, object=None if scene.object is None else scene.object.name,
                        bytes=path.stat().st_size, seconds=time.perf_counter() - t_start, timings=timings,
                        missing_fraction=missing / surface if surface else 0.0)


def person_anatomy(person: int):
    """The anatomy of person ``person`` (0 the default average hand) of ``core.scenarios.persons``."""
    from .scenarios import persons

    if isinstance(person, bool) or not isinstance(person, (int, np.integer)) or not 0 <= person < MAX_PERSONS:
        raise InvalidInputError(f"person {person!r}: must be an integer 0..{MAX_PERSONS - 1} (0: the average hand)")
    return persons(int(person) + 1, seed=PERSONS_SEED)[int(person)]


def _make_scenario(name, frames, anatomy, person, seed, level, options):
    from . import scenarios

    if person is not None:
        if anatomy is not None:
            raise InvalidInputError("give an anatomy or a person, not both")
        anatomy = person_anatomy(person)
    return scenarios.make_scenario(name, frames=frames, anatomy=anatomy, seed=seed, occlusion_level=level,
                                   **(options or {}))


