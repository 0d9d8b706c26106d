"""Importing a HOI recording (.mcap) and scanned meshes (PLY/OBJ) into Blender.

What one recording import makes (issue #3 item 6), all in ONE new collection:

* a camera whose projection equals the recording's pinhole K;
* the depth point cloud of the current frame, colored, streamed from the
  file by the frame-change handler of :mod:`hoi_addon.pointcloud`;
* the object (mesh from the recording's ``object.ply`` attachment or a chosen
  PLY/OBJ file; an Empty when there is no mesh) with its pose keyed per frame
  and its articulation keyed as ``hoi_articulation_<name>`` (scene.md);
* the hand rig of :func:`hoi_addon.rig.build_hand`, anatomy fitted from the
  first frame's /hand/keypoints, animated from /hand/* when present, carrying
  the recording's path and the scene frame of its frame 0 like the point
  cloud (``hoi_recording``, ``hoi_recording_frame_start``);
* the scene's frame range and fps follow the recording (recording frame i is
  scene frame 1 + i).

Camera convention. The recording's camera frame is OpenCV's (x right, y
down, z forward); a Blender camera looks along its local -Z with +Y up, so
``camera local = OpenCV frame @ diag(1, -1, -1)`` (180 degrees about x). The
camera object stands at the world origin with the FIXED rotation
``CAMERA_ROTATION_EULER`` = (90, 0, 0) degrees XYZ: it looks along world +Y
with world +Z up, so

    world_from_opencv = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]

(OpenCV x -> world +X, y (down) -> world -Z, z (forward) -> world +Y), and
every camera-frame pose P of the recording becomes ``camera.matrix_world @
OPENCV_TO_CAMERA @ P`` in the world. The point cloud object and the hand rig
carry exactly that transform (their local space IS the OpenCV camera frame);
the object's keys are composed with it at import time.

Intrinsics: sensor fit horizontal, sensor width ``SENSOR_WIDTH_MM``, focal
length ``fx * sensor_width / width``, non-square pixels through the render
pixel aspect (fx / fy), and lens shift from the principal point, with OpenCV
pixel centres at integer coordinates (pixel (0, 0) covers [-0.5, 0.5]^2):

    shift_x = (width / 2 - (cx + 0.5)) / width
    shift_y = a * ((cy + 0.5) - height / 2) / width,    a = fx / fy

so ``world_to_camera_view`` of a point gives ((u + 0.5) / W, 1 - (v + 0.5) / H)
for its OpenCV pixel (u, v). Lens distortion is not modelled (a warning says
so when the calibration has non-zero coefficients).

A failed import changes nothing: the recording is read completely (every
frame's small data; depth and color images are dropped as they are read)
before the scene is touched, and the building step removes every datablock
it created and restores the scene settings if anything raises.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix

from ..core.errors import FileFormatError, HoiError, InvalidInputError, RecordingError
from ..core.handmodel import N_SEGMENTS
from .actions import continuous_quaternions, matrix_to_quaternion, uses_layered_actions
from .materials import attribute_color_material
# custom properties of the point cloud object: path, scene frame of frame 0, pixel stride
from .pointcloud import COLOR_ATTRIBUTE as POINT_COLOR_ATTRIBUTE
from .pointcloud import PROP_FRAME_START, PROP_POINT_STRIDE, PROP_RECORDING, suspended, update_point_cloud

#: articulation properties on the object (shared/spec/scene.md)
ARTICULATION_PREFIX = "hoi_articulation_"

SENSOR_WIDTH_MM = 36.0
#: the camera object's fixed rotation (Euler XYZ, radians): looks along world +Y, +Z up
CAMERA_ROTATION_EULER = (math.pi / 2.0, 0.0, 0.0)
#: OpenCV camera frame -> Blender camera local frame (x kept, y and z flipped)
OPENCV_TO_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
#: world_from_opencv for the camera at the origin with CAMERA_ROTATION_EULER
WORLD_FROM_OPENCV = np.array([[1.0, 0.0, 0.0, 0.0],
                              [0.0, 0.0, 1.0, 0.0],
                              [0.0, -1.0, 0.0, 0.0],
                              [0.0, 0.0, 0.0, 1.0]])

POINT_MATERIAL = "HOI Depth Points"
POINT_GEOMETRY_NODES = "HOI Depth Points"
RADIUS_INPUT = "Radius per Metre"  # the geometry nodes' input: point radius / depth

UNIT_SCALE = {"METRES": 1.0, "CENTIMETRES": 0.01, "MILLIMETRES": 0.001}


# -- the camera -------------------------------------------------------------------------
def camera_settings(calibration) -> dict:
    """Blender camera and render settings reproducing ``calibration``'s K (plain numbers).

    Returns ``{"lens", "sensor_width", "sensor_fit", "shift_x", "shift_y",
    "resolution_x", "resolution_y", "pixel_aspect_x", "pixel_aspect_y"}``.
    Raises InvalidInputError for a K that no pinhole camera has.
    """
    K = np.asarray(calibration.K, dtype=float)
    width, height = int(calibration.width), int(calibration.height)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InvalidInputError(f"camera calibration: K must be a finite 3x3 matrix, not {K.tolist()}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0 or width <= 0 or height <= 0:
        raise InvalidInputError(f"camera calibration: focal lengths ({fx:g}, {fy:g}) and image size "
                                f"({width}x{height}) must be positive")
    if abs(K[0, 1]) > 1e-9 * fx:
        raise InvalidInputError("camera calibration: skewed pixels (K[0, 1] != 0) are not supported")
    aspect = fx / fy  # Blender's pixel aspect y/x: a pixel is `aspect` times taller than wide
    if aspect >= 1.0:
        pixel_aspect_x, pixel_aspect_y = 1.0, aspect
    else:
        pixel_aspect_x, pixel_aspect_y = 1.0 / aspect, 1.0
    return {
        "lens": fx * SENSOR_WIDTH_MM / width,
        "sensor_width": SENSOR_WIDTH_MM,
        "sensor_fit": 'HORIZONTAL',
        "shift_x": (width / 2.0 - (cx + 0.5)) / width,
        "shift_y": aspect * ((cy + 0.5) - height / 2.0) / width,
        "resolution_x": width,
        "resolution_y": height,
        "pixel_aspect_x": pixel_aspect_x,
        "pixel_aspect_y": pixel_aspect_y,
    }


def world_from_opencv(camera_object) -> np.ndarray:
    """(4, 4) the OpenCV camera frame of ``camera_object`` in world space."""
    return np.array(camera_object.matrix_world) @ OPENCV_TO_CAMERA


def scene_fps(timestamps_ns) -> tuple[int, float] | None:
    """(fps, fps_base) with fps / fps_base = the recording's frame rate; None for < 2 frames."""
    t = np.asarray(timestamps_ns, dtype=np.int64)
    if t.size < 2:
        return None
    dt = np.diff(t)
    dt = dt[dt > 0]
    if dt.size == 0:
        return None
    rate = 1e9 / float(np.median(dt))
    fps = int(min(max(round(rate), 1), 1000))
    base = fps / rate
    if abs(base - 1.0) < 1e-3:
        base = 1.0
    return fps, base


# -- reading (no bpy) -------------------------------------------------------------------
@dataclass
class RecordingPlan:
    """Everything an import needs, read from a recording (depth/color images excluded).

    path : absolute path of the recording
    calibration : the recording's CameraCalibration
    frame_count : F complete frames
    timestamps_ns : (F,) int64
    hand_side : "right" or "left"
    object_poses : {frame index: (4, 4) object -> camera}
    articulation : {name: {frame index: value}}
    hand_segments : {frame index: (16, 4, 4) segment -> camera}
    hand_keypoints : {frame index: (21, 3) camera frame}
    hand_joints : {frame index: {name: radians}}
    object_mesh : (vertices (V, 3), faces (T, 3)) or None
    object_mesh_source : "object.ply attachment", a file path, or None
    warnings : messages for the user
    """

    path: str
    calibration: object
    frame_count: int
    timestamps_ns: np.ndarray
    hand_side: str = "right"
    source: str = ""
    object_poses: dict = field(default_factory=dict)
    articulation: dict = field(default_factory=dict)
    hand_segments: dict = field(default_factory=dict)
    hand_keypoints: dict = field(default_factory=dict)
    hand_joints: dict = field(default_factory=dict)
    object_mesh: tuple | None = None
    object_mesh_source: str | None = None
    warnings: list = field(default_factory=list)


def _reader_error(path, exc) -> HoiError:
    """A HoiError for an unexpected exception of the reader (the user gets a message, not a traceback)."""
    if isinstance(exc, HoiError):
        return exc
    if isinstance(exc, OSError):
        return RecordingError(f"{path}: cannot read the file ({exc.strerror or exc})", path=path)
    return RecordingError(f"{path}: not a readable HOI recording ({type(exc).__name__}: {exc})",
                          path=path)


def check_recording_path(path) -> str:
    """The absolute path of an existing, non-empty file; RecordingError otherwise."""
    if not path:
        raise RecordingError("no recording file chosen")
    path = os.path.abspath(bpy.path.abspath(str(path)))
    if not os.path.exists(path):
        raise RecordingError(f"{path}: no such file", path=path)
    if os.path.isdir(path):
        raise RecordingError(f"{path}: is a folder, not a recording", path=path)
    if os.path.getsize(path) == 0:
        raise RecordingError(f"{path}: the file is empty (0 bytes), not an MCAP recording", path=path)
    return path


def read_recording_job(path, object_mesh_path: str | None = None, with_object_mesh: bool = True):
    """Read what an import needs; a job yielding (step, total, label), returning a RecordingPlan.

    Streams the frames once and keeps only the poses, articulation and hand
    data (small); depth and color images are dropped as they are read.
    Raises RecordingError (naming the file) for anything unreadable and for a
    recording without a complete frame.
    """
    from ..core.recording import open_recording  # mcap and protobuf load only when needed

    path = check_recording_path(path)
    yield 0, None, f"opening {os.path.basename(path)}"
    try:
        recording = open_recording(path)
    except Exception as exc:  # the reader's own errors are HoiErrors; anything else is made one
        raise _reader_error(path, exc) from None
    with recording:
        try:
            calibration = recording.calibration
            frame_count = int(recording.frame_count)
            timestamps = np.asarray(recording.timestamps_ns, dtype=np.int64)
            side = getattr(recording, "hand_side", None) or "right"
            source = getattr(recording, "source", None) or ""
        except Exception as exc:
            raise _reader_error(path, exc) from None
        if calibration is None:
            raise RecordingError(f"{path}: no /camera/calibration message; the recording cannot "
                                 "be placed in Blender", path=path, topic="/camera/calibration")
        if frame_count <= 0:
            raise RecordingError(f"{path}: the recording holds no complete frame (nothing to import)",
                                 path=path)
        plan = RecordingPlan(path, calibration, frame_count, timestamps, side, source)
        camera_settings(calibration)  # refuse an unusable K before any frame is read
        distortion = getattr(calibration, "distortion", None)
        distortion = np.zeros(0) if distortion is None else np.asarray(distortion, dtype=float).ravel()
        if distortion.size and np.any(np.abs(distortion) > 0):
            plan.warnings.append(f"{path}: the camera's lens distortion ({distortion.size} "
                                 "coefficients) is not modelled by the Blender camera")
        try:
            frames = recording.iter_frames()
            for i, frame in enumerate(frames):
                index = int(frame.index)
                if frame.object_pose is not None:
                    plan.object_poses[index] = np.array(frame.object_pose, dtype=float)
                if frame.articulation:
                    for name, value in frame.articulation.items():
                        plan.articulation.setdefault(str(name), {})[index] = float(value)
                if frame.hand_segments is not None:
                    plan.hand_segments[index] = np.array(frame.hand_segments, dtype=float)
                if frame.hand_keypoints is not None:
                    plan.hand_keypoints[index] = np.array(frame.hand_keypoints, dtype=float)
                if frame.hand_joints:
                    plan.hand_joints[index] = dict(frame.hand_joints)
                del frame
                yield i + 1, frame_count, f"frame {i + 1}/{frame_count}"
            if with_object_mesh and not object_mesh_path:
                mesh = recording.object_mesh()
                if mesh is not None:
                    plan.object_mesh = (np.asarray(mesh[0], dtype=float), np.asarray(mesh[1], dtype=np.int64))
                    plan.object_mesh_source = "object.ply attachment"
            plan.warnings.extend(str(w) for w in (getattr(recording, "warnings", None) or ()))
        except Exception as exc:
            raise _reader_error(path, exc) from None
    if with_object_mesh and object_mesh_path:
        yield frame_count, frame_count, f"reading {os.path.basename(object_mesh_path)}"
        vertices, faces, _colors = read_mesh_file(object_mesh_path)
        plan.object_mesh = (vertices, faces)
        plan.object_mesh_source = os.path.abspath(bpy.path.abspath(object_mesh_path))
    return plan


# -- PLY and OBJ (numpy) ----------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_mesh_file(path):
    """Read a PLY (ascii or binary) or OBJ mesh: (vertices (V, 3) float, faces (T, 3) int, colors (V, 3) | None).

    Polygons are split into triangle fans; colors are 0..1 from a PLY's
    red/green/blue vertex properties. Coordinates are returned as stored.
    Raises FileFormatError naming the file.
    """
    if not path:
        raise FileFormatError("no mesh file chosen")
    path = os.path.abspath(bpy.path.abspath(str(path)))
    if not os.path.isfile(path):
        raise FileFormatError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    if not data:
        raise FileFormatError(f"{path}: the file is empty")
    if data.startswith(b"ply"):
        vertices, faces, colors = _read_ply(path, data)
    elif ext == ".obj":
        vertices, faces, colors = _read_obj(path, data)
    else:
        raise FileFormatError(f"{path}: not a PLY or OBJ mesh (a PLY starts with 'ply'; OBJ files "
                              "end in .obj)")
    if len(vertices) == 0:
        raise FileFormatError(f"{path}: the mesh has no vertices")
    if not np.all(np.isfinite(vertices)):
        raise FileFormatError(f"{path}: vertex coordinates hold NaN or infinite values")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise FileFormatError(f"{path}: a face refers to vertex {int(faces.max() if faces.max() >= len(vertices) else faces.min())}, "
                              f"but the mesh has {len(vertices)} vertices")
    return vertices, faces, colors


def _fan(polygons) -> np.ndarray:
    tris = [(p[0], p[k], p[k + 1]) for p in polygons for k in range(1, len(p) - 1)]
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _read_ply(path, data: bytes):
    end = data.find(b"end_header")
    if end < 0:
        raise FileFormatError(f"{path}: PLY header without end_header")
    nl = data.find(b"\n", end)
    if nl < 0:
        raise FileFormatError(f"{path}: PLY header without a line end after end_header")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[nl + 1:]
    fmt = None
    elements = []  # [name, count, [(prop name, dtype) | (name, ('list', count dtype, item dtype))]]
    for line in header[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1] if len(words) > 1 else None
        elif words[0] == "element" and len(words) == 3:
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and elements:
            try:
                if words[1] == "list":
                    elements[-1][2].append((words[4], ("list", _PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
                else:
                    elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            except (KeyError, IndexError):
                raise FileFormatError(f"{path}: unsupported PLY property line {line.strip()!r}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FileFormatError(f"{path}: unknown PLY format {fmt!r}")
    vertex_data, face_lists = None, []
    if fmt == "ascii":
        tokens = body.split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = []
                for _pname, kind in props:
                    if isinstance(kind, tuple):
                        n = int(tokens[pos]); pos += 1
                        row.append([int(t) for t in tokens[pos:pos + n]]); pos += n
                    else:
                        row.append(float(tokens[pos])); pos += 1
                rows.append(row)
            if pos > len(tokens):
                raise FileFormatError(f"{path}: the PLY file ends inside element {name!r}")
            if name == "vertex":
                names = [p[0] for p in props]
                vertex_data = {n: np.array([r[i] for r in rows], dtype=float) for i, n in enumerate(names)}
            elif name == "face":
                li = next((i for i, p in enumerate(props) if isinstance(p[1], tuple)), None)
                if li is not None:
                    face_lists = [r[li] for r in rows]
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        offset = 0
        for name, count, props in elements:
            if all(not isinstance(k, tuple) for _n, k in props):
                dtype = np.dtype([(n, order + k) for n, k in props])
                size = dtype.itemsize * count
                if offset + size > len(body):
                    raise FileFormatError(f"{path}: the PLY file ends inside element {name!r} "
                                          f"({len(body) - offset} of {size} bytes)")
                table = np.frombuffer(body, dtype=dtype, count=count, offset=offset)
                offset += size
                if name == "vertex":
                    vertex_data = {n: table[n].astype(float) for n in dtype.names}
                continue
            rows = []
            for _ in range(count):
                row = {}
                for pname, kind in props:
                    if isinstance(kind, tuple):
                        cdt, idt = np.dtype(order + kind[1]), np.dtype(order + kind[2])
                        if offset + cdt.itemsize > len(body):
                            raise FileFormatError(f"{path}: the PLY file ends inside element {name!r}")
                        n = int(np.frombuffer(body, cdt, 1, offset)[0]); offset += cdt.itemsize
                        if offset + n * idt.itemsize > len(body):
                            raise FileFormatError(f"{path}: the PLY file ends inside element {name!r}")
                        row[pname] = np.frombuffer(body, idt, n, offset).astype(np.int64).tolist()
                        offset += n * idt.itemsize
                    else:
                        dt = np.dtype(order + kind)
                        if offset + dt.itemsize > len(body):
                            raise FileFormatError(f"{path}: the PLY file ends inside element {name!r}")
                        row[pname] = np.frombuffer(body, dt, 1, offset)[0]; offset += dt.itemsize
                rows.append(row)
            if name == "face":
                key = next((p[0] for p in props if isinstance(p[1], tuple)), None)
                face_lists = [r[key] for r in rows] if key else []
    if vertex_data is None or not all(k in vertex_data for k in "xyz"):
        raise FileFormatError(f"{path}: the PLY file has no vertex element with x, y and z")
    vertices = np.stack([vertex_data["x"], vertex_data["y"], vertex_data["z"]], axis=1)
    colors = None
    if all(k in vertex_data for k in ("red", "green", "blue")):
        colors = np.stack([vertex_data["red"], vertex_data["green"], vertex_data["blue"]], axis=1)
        colors = colors / (255.0 if colors.max(initial=0.0) > 1.0 else 1.0)
    return vertices, _fan(face_lists), colors


def _read_obj(path, data: bytes):
    vertices, polygons = [], []
    try:
        for number, raw in enumerate(data.decode("utf-8", errors="replace").splitlines(), start=1):
            words = raw.split()
            if not words:
                continue
            if words[0] == "v":
                vertices.append([float(w) for w in words[1:4]])
            elif words[0] == "f":
                poly = []
                for w in words[1:]:
                    i = int(w.split("/")[0])
                    poly.append(i - 1 if i > 0 else len(vertices) + i)
                polygons.append(poly)
    except (ValueError, IndexError):
        raise FileFormatError(f"{path}: line {number}: not an OBJ vertex or face ({raw.strip()[:60]!r})") from None
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
    return vertices, _fan(polygons), None


# -- keeping the scene unchanged on failure -----------------------------------------------
def _id_collections():
    """(name, bpy.data collection) for every kind of datablock of the file."""
    for prop in bpy.types.BlendData.bl_rna.properties:
        if prop.type != 'COLLECTION' or prop.identifier in ("window_managers", "screens",
                                                                "workspaces", "libraries"):
            continue
        fixed = getattr(prop, "fixed_type", None)
        if fixed is None or not _is_id_type(fixed):
            continue
        yield prop.identifier, getattr(bpy.data, prop.identifier)


def _is_id_type(rna) -> bool:
    while rna is not None:
        if rna.identifier == "ID":
            return True
        rna = rna.base
    return False


class SceneSnapshot:
    """Remembers the datablocks and scene settings that an import may change; ``restore`` undoes it."""

    _SCENE = ("frame_start", "frame_end", "frame_current", "camera")
    _RENDER = ("fps", "fps_base", "resolution_x", "resolution_y", "resolution_percentage",
               "pixel_aspect_x", "pixel_aspect_y")

    def __init__(self, context):
        self.scene = context.scene
        self.view_layer = context.view_layer
        self.ids = {name: {block.session_uid for block in blocks} for name, blocks in _id_collections()}
        self.scene_values = {k: getattr(self.scene, k) for k in self._SCENE}
        self.render_values = {k: getattr(self.scene.render, k) for k in self._RENDER}
        self.active = self.view_layer.objects.active
        self.selected = [o for o in self.view_layer.objects if o.select_get()]

    def restore(self):
        with suspended():
            for name, blocks in _id_collections():
                before = self.ids.get(name, set())
                new = [b for b in blocks if b.session_uid not in before]
                if name == "objects":  # objects first, so their data lose their users
                    new.sort(key=lambda b: b.type != 'MESH')
                for block in new:
                    try:
                        blocks.remove(block)
                    except (ReferenceError, RuntimeError, TypeError):
                        pass
            # objects may have held the last users of other new blocks: sweep again
            for name, blocks in _id_collections():
                before = self.ids.get(name, set())
                for block in [b for b in blocks if b.session_uid not in before]:
                    try:
                        blocks.remove(block)
                    except (ReferenceError, RuntimeError, TypeError):
                        pass
            for key, value in self.render_values.items():
                setattr(self.scene.render, key, value)
            for key in ("frame_start", "frame_end"):
                setattr(self.scene, key, self.scene_values[key])
            camera = self.scene_values["camera"]
            try:
                self.scene.camera = camera
            except ReferenceError:
                self.scene.camera = None
            self.scene.frame_current = self.scene_values["frame_current"]
            for obj in self.view_layer.objects:
                obj.select_set(obj in self.selected)
            self.view_layer.objects.active = self.active


# -- keying objects -------------------------------------------------------------------------
class ObjectKeys:
    """A new Action on an object with LINEAR keys written from arrays (layered Actions in 4.4+)."""

    def __init__(self, obj, name: str):
        action = bpy.data.actions.new(name)
        anim = obj.animation_data or obj.animation_data_create()
        self.action = action
        if uses_layered_actions():
            slot = action.slots.new(id_type='OBJECT', name=obj.name)
            strip = action.layers.new("HOI").strips.new(type='KEYFRAME')
            bag = strip.channelbag(slot, ensure=True)
            self._new = lambda path, index, group: bag.fcurves.new(path, index=index, group_name=group)
            anim.action = action
            anim.action_slot = slot
        else:
            self._new = lambda path, index, group: action.fcurves.new(path, index=index, action_group=group)
            anim.action = action

    def add(self, data_path: str, frames, values, group: str = "Object Transforms") -> None:
        """Key ``values`` (F, k) on ``data_path[0..k-1]`` at ``frames`` (F,)."""
        frames = np.asarray(frames, dtype=np.float32)
        values = np.asarray(values, dtype=np.float32).reshape(len(frames), -1)
        linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
        for index in range(values.shape[1]):
            fcurve = self._new(data_path, index, group)
            fcurve.keyframe_points.add(len(frames))
            fcurve.keyframe_points.foreach_set("co", np.column_stack([frames, values[:, index]]).ravel())
            fcurve.keyframe_points.foreach_set("interpolation", np.full(len(frames), linear, np.int32))
            fcurve.update()


# -- building ----------------------------------------------------------------------------------
def _mesh_from_arrays(name, vertices, faces, colors=None):
    mesh = bpy.data.meshes.new(name)
    vertices = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.ravel())
    if len(faces):
        mesh.loops.add(3 * len(faces))
        mesh.loops.foreach_set("vertex_index", faces.ravel())
        mesh.polygons.add(len(faces))
        mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    if colors is not None:
        attr = mesh.color_attributes.new("Color", 'BYTE_COLOR', 'POINT')
        rgba = np.ones((len(vertices), 4), dtype=np.float32)
        rgba[:, :3] = np.clip(colors, 0.0, 1.0)
        attr.data.foreach_set("color_srgb", rgba.ravel())
    mesh.validate(clean_customdata=False)
    return mesh


def _point_geometry_nodes(material):
    """A node group turning the loose vertices into render points with the depth material.

    Inputs: the mesh, and "Radius per Metre": a point's radius is its depth
    (local z, the OpenCV frame) times this, so that points seen from the
    camera just cover their pixel.
    """
    group = bpy.data.node_groups.get(POINT_GEOMETRY_NODES)
    if group is not None and group.bl_idname == 'GeometryNodeTree' \
            and RADIUS_INPUT in {i.name for i in group.interface.items_tree}:
        return group
    group = bpy.data.node_groups.new(POINT_GEOMETRY_NODES, 'GeometryNodeTree')
    group.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    factor = group.interface.new_socket(RADIUS_INPUT, in_out='INPUT', socket_type='NodeSocketFloat')
    factor.default_value = 0.01
    factor.min_value = 0.0
    group.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    nodes, links = group.nodes, group.links
    source = nodes.new("NodeGroupInput")
    position = nodes.new("GeometryNodeInputPosition")
    separate = nodes.new("ShaderNodeSeparateXYZ")
    multiply = nodes.new("ShaderNodeMath")
    multiply.operation = 'MULTIPLY'
    to_points = nodes.new("GeometryNodeMeshToPoints")
    set_material = nodes.new("GeometryNodeSetMaterial")
    set_material.inputs["Material"].default_value = material
    sink = nodes.new("NodeGroupOutput")
    for x, node in enumerate((source, position, separate, multiply, to_points, set_material, sink)):
        node.location = (200 * x, 0)
    links.new(position.outputs["Position"], separate.inputs[0])
    links.new(separate.outputs["Z"], multiply.inputs[0])
    links.new(source.outputs[RADIUS_INPUT], multiply.inputs[1])
    links.new(source.outputs[0], to_points.inputs["Mesh"])
    links.new(multiply.outputs[0], to_points.inputs["Radius"])
    links.new(to_points.outputs["Points"], set_material.inputs["Geometry"])
    links.new(set_material.outputs["Geometry"], sink.inputs[0])
    return group


def set_point_radius(modifier, calibration, stride: int) -> float:
    """Set the points' radius per metre of depth: half a (strided) pixel's footprint."""
    K = np.asarray(calibration.K, dtype=float)
    value = 0.5 * stride / min(K[0, 0], K[1, 1])
    identifier = next(i.identifier for i in modifier.node_group.interface.items_tree
                      if getattr(i, "in_out", None) == 'INPUT' and i.name == RADIUS_INPUT)
    modifier[identifier] = value
    return value


def _set_matrix(obj, matrix: np.ndarray) -> None:
    obj.rotation_mode = 'QUATERNION'
    obj.matrix_world = Matrix(np.asarray(matrix, dtype=float).tolist())


def _frames_of(indices, frame_start: int) -> np.ndarray:
    return frame_start + np.asarray(sorted(indices), dtype=float)


def _hold_fill(data: dict, first: int, last: int) -> list:
    """Values for every index first..last, holding the previous one over gaps."""
    out, current = [], data[first]
    for i in range(first, last + 1):
        current = data.get(i, current)
        out.append(current)
    return out


def build_import(context, plan: RecordingPlan, *, import_hand: bool = True, import_object: bool = True,
                 point_stride: int = 1, name: str | None = None) -> dict:
    """Build the scene for ``plan`` in one new collection; return a summary dict.

    Changes nothing if it raises: every datablock it created is removed and
    the scene's frame range, fps, resolution, camera and selection restored.
    """
    snapshot = SceneSnapshot(context)
    try:
        return _build(context, plan, import_hand, import_object, max(1, int(point_stride)), name)
    except BaseException:
        snapshot.restore()
        raise


def _build(context, plan, import_hand, import_object, point_stride, name):

    scene = context.scene
    base = name or os.path.splitext(os.path.basename(plan.path))[0] or "HOI Recording"
    settings = camera_settings(plan.calibration)
    frame_start = 1
    summary = {"collection": None, "camera": None, "points": None, "object": None, "hand": None,
               "frames": (frame_start, frame_start + plan.frame_count - 1), "warnings": list(plan.warnings)}

    collection = bpy.data.collections.new(base)
    scene.collection.children.link(collection)
    summary["collection"] = collection.name

    # the camera ---------------------------------------------------------------------------
    cam_data = bpy.data.cameras.new(base + " Camera")
    cam_data.type = 'PERSP'
    cam_data.sensor_fit = settings["sensor_fit"]
    cam_data.sensor_width = settings["sensor_width"]
    cam_data.lens_unit = 'MILLIMETERS'
    cam_data.lens = settings["lens"]
    cam_data.shift_x = settings["shift_x"]
    cam_data.shift_y = settings["shift_y"]
    cam_data.clip_start = 0.01
    cam_data.clip_end = 100.0
    camera = bpy.data.objects.new(base + " Camera", cam_data)
    collection.objects.link(camera)
    camera.rotation_mode = 'XYZ'
    camera.location = (0.0, 0.0, 0.0)
    camera.rotation_euler = CAMERA_ROTATION_EULER
    camera["hoi_recording_camera"] = plan.path
    render = scene.render
    render.resolution_x = settings["resolution_x"]
    render.resolution_y = settings["resolution_y"]
    render.resolution_percentage = 100
    render.pixel_aspect_x = settings["pixel_aspect_x"]
    render.pixel_aspect_y = settings["pixel_aspect_y"]
    scene.camera = camera
    summary["camera"] = camera.name
    context.view_layer.update()
    cam_frame = world_from_opencv(camera)  # (4, 4) OpenCV camera frame -> world

    # the frame range and fps --------------------------------------------------------------
    scene.frame_start = frame_start
    scene.frame_end = frame_start + plan.frame_count - 1
    fps = scene_fps(plan.timestamps_ns)
    if fps is not None:
        render.fps, render.fps_base = fps

    # the point cloud (streamed; the handler fills it per frame) ------------------------------
    material = attribute_color_material(POINT_MATERIAL, POINT_COLOR_ATTRIBUTE, 0.9)
    points_mesh = bpy.data.meshes.new(base + " Depth")
    points_mesh.materials.append(material)
    points = bpy.data.objects.new(base + " Depth", points_mesh)
    collection.objects.link(points)
    _set_matrix(points, cam_frame)
    points[PROP_RECORDING] = plan.path
    points[PROP_FRAME_START] = frame_start
    points[PROP_POINT_STRIDE] = point_stride
    modifier = points.modifiers.new("HOI Points", 'NODES')
    modifier.node_group = _point_geometry_nodes(material)
    set_point_radius(modifier, plan.calibration, point_stride)
    summary["points"] = points.name

    # the object -------------------------------------------------------------------------------
    if import_object and (plan.object_mesh is not None or plan.object_poses or plan.articulation):
        obj_name = base + " Object"
        if plan.object_mesh is not None:
            vertices, faces = plan.object_mesh
            obj = bpy.data.objects.new(obj_name, _mesh_from_arrays(obj_name, vertices, faces))
        else:
            obj = bpy.data.objects.new(obj_name, None)
            obj.empty_display_type = 'ARROWS'
            obj.empty_display_size = 0.05
        collection.objects.link(obj)
        if plan.object_mesh_source:
            obj["hoi_mesh_source"] = plan.object_mesh_source
        first = min(plan.object_poses) if plan.object_poses else None
        _set_matrix(obj, cam_frame @ (plan.object_poses[first] if first is not None else np.eye(4)))
        keys = None
        if plan.object_poses:
            indices = sorted(plan.object_poses)
            world = cam_frame @ np.stack([plan.object_poses[i] for i in indices])
            rot = world[:, :3, :3]
            scale = np.linalg.norm(rot, axis=1)  # column norms
            if np.any(np.abs(scale - 1.0) > 1e-4):
                bad = indices[int(np.argmax(np.abs(scale - 1.0).max(axis=1)))]
                raise RecordingError(f"{plan.path}: /object/pose of frame {bad} is not a rigid transform",
                                     path=plan.path, topic="/object/pose", frame=bad)
            quats = continuous_quaternions(matrix_to_quaternion(rot))
            keys = ObjectKeys(obj, f"HOI_{obj.name}")
            frames = _frames_of(indices, frame_start)
            keys.add("location", frames, world[:, :3, 3])
            keys.add("rotation_quaternion", frames, quats)
        for art_name, values in sorted(plan.articulation.items()):
            prop = ARTICULATION_PREFIX + art_name
            indices = sorted(values)
            obj[prop] = float(values[indices[0]])
            if keys is None:
                keys = ObjectKeys(obj, f"HOI_{obj.name}")
            keys.add(f'["{prop}"]', _frames_of(indices, frame_start),
                     np.array([values[i] for i in indices])[:, None], group="HOI Articulation")
        summary["object"] = obj.name

    # the hand ------------------------------------------------------------------------------
    if import_hand and (plan.hand_segments or plan.hand_keypoints):
        summary["hand"] = _build_hand(context, plan, collection, cam_frame, frame_start, summary)

    # selection and the current frame ----------------------------------------------------------
    for o in context.view_layer.objects:
        if o.select_get():
            o.select_set(False)
    for o in collection.objects:
        if o.name in context.view_layer.objects and o.parent is None:
            o.select_set(True)
    # the hand rig, when there is one, is what the artist works on next (Track Hand, export)
    hand = bpy.data.objects.get(summary["hand"]) if summary.get("hand") else None
    context.view_layer.objects.active = hand or camera
    with suspended():
        scene.frame_set(frame_start)
    summary["point_count"] = update_point_cloud(points, scene.frame_current, strict=True)
    return summary


def _build_hand(context, plan, collection, cam_frame, frame_start, summary):
    """The rig in the camera frame, animated from /hand/*; returns the rig's name."""
    from ..core.anatomy import default_anatomy
    from ..core.fitting import fit_anatomy
    from ..core.handmodel import angles_from_dict
    from ..core.kinematics import HandPose, inverse_kinematics
    from .actions import write_pose_action
    from .rig import build_hand

    side = plan.hand_side if plan.hand_side in ("right", "left") else "right"
    if plan.hand_keypoints:
        first_kp = min(plan.hand_keypoints)
        fit = fit_anatomy(plan.hand_keypoints[first_kp], side,
                          source=f"{plan.path}: /hand/keypoints frame {first_kp}")
        anatomy = fit.anatomy
    else:
        anatomy = default_anatomy(side)
        summary["warnings"].append(f"{plan.path}: no /hand/keypoints, so the hand's anatomy is the "
                                   "default one; the rig may not match the recorded segments exactly")

    if plan.hand_segments:
        indices = sorted(plan.hand_segments)
        first, last = indices[0], indices[-1]
        segments = np.stack(_hold_fill(plan.hand_segments, first, last))
        if segments.shape[1:] != (N_SEGMENTS, 4, 4):
            raise RecordingError(f"{plan.path}: /hand/segments must hold 16 poses, not {segments.shape[1]}",
                                 path=plan.path, topic="/hand/segments", frame=first)
        pose = inverse_kinematics(anatomy, segments)
    else:
        indices = sorted(plan.hand_keypoints)
        first, last = indices[0], indices[-1]
        palms, angles = [], []
        for kp in _hold_fill(plan.hand_keypoints, first, last):
            f = fit_anatomy(kp, side, source=f"{plan.path}: /hand/keypoints")
            palms.append(f.pose.palm)
            angles.append(f.pose.angles)
        angles = np.stack(angles)
        if plan.hand_joints:
            for row, i in enumerate(range(first, last + 1)):
                if i in plan.hand_joints:
                    angles[row] = angles_from_dict(plan.hand_joints[i])
        pose = HandPose(np.stack(palms), angles)
    name = "HOI Hand." + ("R" if side == "right" else "L")
    rig, _mesh = build_hand(context, anatomy, name=name)
    # build_hand made its own collection: move its objects into the import's collection
    own = rig.users_collection[0]
    for obj in list(own.objects):
        collection.objects.link(obj)
        own.objects.unlink(obj)
    bpy.data.collections.remove(own)
    rig.matrix_world = Matrix(cam_frame.tolist())  # armature space = the OpenCV camera frame
    rig[PROP_RECORDING] = plan.path
    rig[PROP_FRAME_START] = frame_start  # the scene frame of recording frame 0 (hoi.track_hand keys by it)
    write_pose_action(rig, pose, frame_start=frame_start + first, name=f"HOI_{rig.name}_recording")
    return rig.name


# -- the scanned mesh ------------------------------------------------------------------------
def import_scan(context, path, unit: str = "METRES", name: str | None = None):
    """A mesh object of the scanned PLY/OBJ file in metres and in the object frame (identity transform).

    The object goes into the active collection and becomes active and selected.
    unit : what one unit of the file is ("METRES", "CENTIMETRES", "MILLIMETRES")
    Returns (object, largest extent in metres). Raises FileFormatError (nothing created) for a bad file.
    """
    if unit not in UNIT_SCALE:
        raise InvalidInputError(f"unknown unit {unit!r}; choose one of {', '.join(UNIT_SCALE)}")
    vertices, faces, colors = read_mesh_file(path)
    vertices = vertices * UNIT_SCALE[unit]
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    path = os.path.abspath(bpy.path.abspath(str(path)))
    base = name or os.path.splitext(os.path.basename(path))[0]
    snapshot = SceneSnapshot(context)
    try:
        mesh = _mesh_from_arrays(base, vertices, faces, colors)
        obj = bpy.data.objects.new(base, mesh)
        (context.collection or context.scene.collection).objects.link(obj)
        obj["hoi_mesh_source"] = path
        for o in context.view_layer.objects:
            if o.select_get():
                o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
    except BaseException:
        snapshot.restore()
        raise
    return obj, extent


__all__ = ["camera_settings", "world_from_opencv", "scene_fps", "RecordingPlan", "read_recording_job",
           "check_recording_path", "read_mesh_file", "build_import", "import_scan", "SceneSnapshot",
           "ObjectKeys", "PROP_RECORDING", "PROP_FRAME_START", "PROP_POINT_STRIDE",
           "ARTICULATION_PREFIX", "CAMERA_ROTATION_EULER", "OPENCV_TO_CAMERA", "WORLD_FROM_OPENCV",
           "UNIT_SCALE"]
