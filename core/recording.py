"""HOI recordings: the MCAP format of ``shared/spec/recording.md``, read and written.

A recording is one MCAP file of Foxglove protobuf messages (written through
mcap-protobuf-support): camera calibration, depth and color images, and
optional ground-truth or tracked channels of the object and the hand. Every
message of one frame carries the frame's timestamp as its log time and as its
own ``timestamp``; readers pair messages by that timestamp.

Reading streams. :func:`open_recording` reads the summary section and the
per-chunk message indexes (no image is decompressed for that, only the first
frame as a check), so it knows every frame's timestamp and where each of its
messages lies. :meth:`Recording.frame` then decompresses only the chunks that
hold that frame, and :meth:`Recording.iter_frames` walks the chunks in time
order keeping at most :data:`CHUNK_CACHE` of them. A file without a usable
summary (cut short, unfinished, or damaged at its end) is read by one
streaming pass over its records instead, one chunk at a time, with a
:class:`~core.errors.RecordingWarning` that names the file and where it ends.

Every problem the reader finds is a :class:`~core.errors.RecordingError`
that names the file, and where it applies the topic and the frame; nothing is
skipped silently.

Units: metres, radians, nanoseconds; the camera frame follows OpenCV (x right,
y down, z forward).
"""

from __future__ import annotations

import io
import math
import struct
import warnings
import zlib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import ExportError, InvalidInputError, RecordingError, RecordingWarning

# ----------------------------------------------------------------------------
# The format's names (shared/spec/recording.md)

FORMAT_VERSION = "1"
METADATA_NAME = "hoi.recording"
MESH_ATTACHMENT = "object.ply"
MESH_MEDIA_TYPE = "model/ply"
CAMERA_FRAME = "camera"
OBJECT_FRAME = "object"

CALIBRATION = "/camera/calibration"
DEPTH = "/camera/depth"
COLOR = "/camera/color"
OBJECT_POSE = "/object/pose"
ARTICULATION = "/object/articulation"
HAND_SEGMENTS = "/hand/segments"
HAND_KEYPOINTS = "/hand/keypoints"
HAND_JOINTS = "/hand/joints"
#: per-frame statistics of a tracking result (an extension of the spec, optional):
#: "gap_<segment>" metres between a segment's origin and its parent's attachment
#: point, "occluded_<segment>" the fraction of the segment's model pixels occluded
HAND_TRACKING = "/hand/tracking"
ANATOMY_ATTACHMENT = "hand_anatomy.json"
ANATOMY_MEDIA_TYPE = "application/json"

#: topic -> Foxglove schema name
SCHEMAS = {
    CALIBRATION: "foxglove.CameraCalibration",
    DEPTH: "foxglove.RawImage",
    COLOR: "foxglove.RawImage",
    OBJECT_POSE: "foxglove.FrameTransform",
    ARTICULATION: "foxglove.JointStates",
    HAND_SEGMENTS: "foxglove.PosesInFrame",
    HAND_KEYPOINTS: "foxglove.PosesInFrame",
    HAND_JOINTS: "foxglove.JointStates",
    HAND_TRACKING: "foxglove.JointStates",
}
REQUIRED_TOPICS = (CALIBRATION, DEPTH)
#: the topics that belong to a frame (paired by timestamp with /camera/depth)
FRAME_TOPICS = (DEPTH, COLOR, OBJECT_POSE, ARTICULATION, HAND_SEGMENTS, HAND_KEYPOINTS, HAND_JOINTS,
                HAND_TRACKING)

DEPTH_ENCODINGS = ("16UC1", "32FC1")
COLOR_ENCODING = "rgb8"
N_SEGMENTS = 16
N_KEYPOINTS = 21
MAX_DEPTH_M = 65.535          # the largest depth 16-bit millimetres hold
CHUNK_SIZE = 1024 * 1024      # bytes of uncompressed messages per chunk (writer)
CHUNK_CACHE = 2               # decompressed chunks a reader keeps (a frame spans at most two)

_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT = 0x06, 0x07, 0x08, 0x09
_OP_ATTACHMENT_INDEX, _OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX = 0x0A, 0x0B, 0x0C, 0x0D
_OP_DATA_END = 0x0F
_RECORD_NAMES = {_OP_HEADER: "header", _OP_FOOTER: "footer", _OP_SCHEMA: "schema",
                 _OP_CHANNEL: "channel", _OP_MESSAGE: "message", _OP_CHUNK: "chunk",
                 _OP_MESSAGE_INDEX: "message index", _OP_CHUNK_INDEX: "chunk index",
                 _OP_ATTACHMENT: "attachment", _OP_ATTACHMENT_INDEX: "attachment index",
                 _OP_STATISTICS: "statistics", _OP_METADATA: "metadata",
                 _OP_METADATA_INDEX: "metadata index", _OP_DATA_END: "data end"}
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4


def _pb():
    """The Foxglove protobuf message classes (imported on first use)."""
    global _PB
    if _PB is None:
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as Cal
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.JointState_pb2 import JointState
        from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
        from foxglove_schemas_protobuf.Pose_pb2 import Pose
        from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
        from google.protobuf.message import DecodeError

        _PB = {"foxglove.CameraCalibration": Cal, "foxglove.RawImage": RawImage,
               "foxglove.FrameTransform": FrameTransform, "foxglove.JointStates": JointStates,
               "foxglove.PosesInFrame": PosesInFrame, "JointState": JointState, "Pose": Pose,
               "DecodeError": DecodeError}
    return _PB


_PB = None


# ----------------------------------------------------------------------------
# Plain data


@dataclass
class CameraCalibration:
    """Pinhole intrinsics of the depth camera (color is registered to it).

    K : (3, 3) float, pixels (fx, fy on the diagonal, cx, cy in the last column)
    width, height : image size in pixels
    distortion : (D,) float, the distortion coefficients (may be empty);
        ``distortion_model`` names them ("plumb_bob" for 5, as Foxglove and ROS do).
        :meth:`project` and :meth:`backproject` are pinhole only and ignore them.
    """

    K: np.ndarray
    width: int
    height: int
    distortion: np.ndarray = ()
    frame_id: str = CAMERA_FRAME
    distortion_model: str = ""

    def __post_init__(self):
        self.K = np.array(self.K, dtype=np.float64)
        self.distortion = np.array(self.distortion, dtype=np.float64).reshape(-1)
        if self.K.shape != (3, 3) or not np.all(np.isfinite(self.K)):
            raise InvalidInputError(f"camera matrix K must be a finite 3x3 matrix, not {self.K.tolist()}")
        if not (self.K[0, 0] > 0 and self.K[1, 1] > 0):
            raise InvalidInputError(f"camera focal lengths must be positive, not fx={self.K[0, 0]}, "
                                    f"fy={self.K[1, 1]}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise InvalidInputError(f"camera image {name} must be a positive whole number of pixels, "
                                        f"not {value!r}")
            setattr(self, name, int(value))
        if not np.all(np.isfinite(self.distortion)):
            raise InvalidInputError("camera distortion coefficients must be finite")
        if not self.distortion_model and len(self.distortion):
            self.distortion_model = {5: "plumb_bob", 8: "rational_polynomial"}.get(len(self.distortion), "")

    @classmethod
    def from_intrinsics(cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                        **kwargs) -> "CameraCalibration":
        """A calibration from focal lengths and principal point (pixels)."""
        return cls(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), width, height, **kwargs)

    fx = property(lambda self: float(self.K[0, 0]))
    fy = property(lambda self: float(self.K[1, 1]))
    cx = property(lambda self: float(self.K[0, 2]))
    cy = property(lambda self: float(self.K[1, 2]))

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the images."""
        return self.height, self.width

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points, metres -> (..., 2) pixel coordinates (u, v)."""
        p = np.asarray(points, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = p[..., 0] / z, p[..., 1] / z
        K = self.K
        return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) depth, metres -> (H, W, 3) camera-frame points; NaN where there is no data (NaN or 0)."""
        d = np.asarray(depth, dtype=np.float64)
        if d.shape != self.shape:
            raise InvalidInputError(f"depth image is {d.shape[::-1]} (width, height) but the calibration "
                                    f"is {self.width}x{self.height}")
        d = np.where(d > 0, d, np.nan)
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        K = self.K
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x * d, y * d, d], axis=-1)


@dataclass
class Frame:
    """One captured frame; every field but ``depth`` is None where the recording lacks it.

    depth : (H, W) float32, metres, NaN = no data
    color : (H, W, 3) uint8 rgb, registered to depth
    object_pose : (4, 4) float, object frame -> camera frame
    articulation : {name: value} radians or metres, e.g. {"lid": 1.2}
    hand_segments : (16, 4, 4) float, segment frame -> camera frame (hand-model.md order)
    hand_keypoints : (21, 3) float, metres, camera frame (hand-model.md order)
    hand_joints : {"<joint>_<dof>": radians}
    hand_tracking : {"gap_<segment>": metres, "occluded_<segment>": fraction} (tracking results)
    """

    index: int
    timestamp_ns: int
    depth: np.ndarray
    color: np.ndarray | None = None
    object_pose: np.ndarray | None = None
    articulation: dict | None = None
    hand_segments: np.ndarray | None = None
    hand_keypoints: np.ndarray | None = None
    hand_joints: dict | None = None
    hand_tracking: dict | None = None


# ----------------------------------------------------------------------------
# Helpers: time stamps, quaternions, PLY


def _stamp(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _ns(stamp) -> int:
    return int(stamp.seconds) * 1_000_000_000 + int(stamp.nanos)


def _rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (x, y, z, w), w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # the largest of 4w^2, 4x^2, 4y^2, 4z^2 decides which formula is stable
    t = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                  1 - m00 - m11 + m22], axis=-1)
    best = np.argmax(t, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(np.take_along_axis(t, best[..., None], -1)[..., 0], 1e-300)) * 2
    w = np.stack([s / 4, (R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
                  (R[..., 1, 0] - R[..., 0, 1]) / s], axis=-1)               # (w, x, y, z)
    x = np.stack([(R[..., 2, 1] - R[..., 1, 2]) / s, s / 4, (R[..., 0, 1] + R[..., 1, 0]) / s,
                  (R[..., 0, 2] + R[..., 2, 0]) / s], axis=-1)
    y = np.stack([(R[..., 0, 2] - R[..., 2, 0]) / s, (R[..., 0, 1] + R[..., 1, 0]) / s, s / 4,
                  (R[..., 1, 2] + R[..., 2, 1]) / s], axis=-1)
    z = np.stack([(R[..., 1, 0] - R[..., 0, 1]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
                  (R[..., 1, 2] + R[..., 2, 1]) / s, s / 4], axis=-1)
    wxyz = np.choose(best[..., None], [w, x, y, z])
    wxyz = wxyz / np.linalg.norm(wxyz, axis=-1, keepdims=True)
    wxyz = np.where(wxyz[..., :1] < 0, -wxyz, wxyz)
    q[..., :3], q[..., 3] = wxyz[..., 1:], wxyz[..., 0]
    return q


def _quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w), normalised here -> (..., 3, 3) rotations."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def _check_rigid(T: np.ndarray, what: str, shape: tuple) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != shape:
        raise InvalidInputError(f"{what} must have shape {shape}, not {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidInputError(f"{what} contains NaN or infinite values")
    R = T[..., :3, :3]
    off = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
    if off > 1e-6 or np.any(np.linalg.det(R) < 0) or np.abs(T[..., 3, :] - [0, 0, 0, 1]).max() > 1e-9:
        raise InvalidInputError(f"{what} must be rigid transforms (rotation and translation), "
                                f"not a scaled, sheared or mirrored matrix")
    return T


def ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A binary little-endian PLY of a triangle mesh (vertices float32, faces int32)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not len(v):
        raise InvalidInputError(f"mesh vertices must be (V, 3), not {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InvalidInputError("mesh vertices contain NaN or infinite values")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise InvalidInputError(f"mesh faces must be (T, 3) vertex indices, not {f.shape} {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise InvalidInputError(f"mesh faces refer to vertices outside 0..{len(v) - 1}")
    header = ("ply\nformat binary_little_endian 1.0\n"
              "comment HOI Animator object mesh: object frame, metres\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    tri = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    tri["n"], tri["i"] = 3, f
    return header.encode("ascii") + v.astype("<f4").tobytes() + tri.tobytes()


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def parse_ply(data: bytes, what: str = "PLY") -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (T, 3) int64) of a triangle-mesh PLY (binary or ascii).

    Vertex properties other than x, y, z are allowed and ignored; faces must be
    triangles. Raises InvalidInputError naming ``what``.
    """
    try:
        return _parse_ply(data, what)
    except (ValueError, IndexError, TypeError, OverflowError, MemoryError) as exc:
        if isinstance(exc, InvalidInputError):
            raise
        # a safety net: damage the checks below did not foresee is still the user's file's fault
        raise InvalidInputError(f"{what}: damaged PLY ({type(exc).__name__}: {exc})") from None


def _parse_ply(data: bytes, what: str) -> tuple[np.ndarray, np.ndarray]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InvalidInputError(f"{what}: not a PLY file (no 'ply' ... 'end_header' header)")
    body_start = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt, elements = None, []
    for line in data[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1] if len(words) > 1 else None
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and (len(words) == 3 or words[1:2] == ["list"]):
            elements[-1][2].append(words[1:])
        else:
            raise InvalidInputError(f"{what}: unreadable PLY header line {line!r}")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise InvalidInputError(f"{what}: unsupported PLY format {fmt!r}")
    vertices = faces = None
    if fmt == "ascii":
        rows = iter(data[body_start:].decode("ascii", "replace").splitlines())
        for name, count, props in elements:
            table = []
            for _ in range(count):
                row = next(rows, None)
                if row is None:
                    raise InvalidInputError(f"{what}: the PLY ends inside its {name} element")
                table.append(row.split())
            if name == "vertex":
                names = [p[-1] for p in props]
                try:
                    cols = [names.index(c) for c in "xyz"]
                    vertices = np.array([[float(r[c]) for c in cols] for r in table], dtype=np.float64)
                except (ValueError, IndexError):
                    raise InvalidInputError(f"{what}: PLY vertices without numeric x, y, z") from None
            elif name == "face":
                if any(len(r) < 1 or r[0] != "3" or len(r) < 4 for r in table):
                    raise InvalidInputError(f"{what}: only triangle faces are supported")
                try:
                    faces = np.array([[int(v) for v in r[1:4]] for r in table], dtype=np.int64)
                except (ValueError, OverflowError):
                    raise InvalidInputError(f"{what}: PLY faces with vertex indices that are not whole "
                                            f"numbers") from None
        return _checked_mesh(vertices, faces, what)
    order = "<" if fmt == "binary_little_endian" else ">"
    pos = body_start
    for name, count, props in elements:
        fields = []
        for p in props:
            if p[0] == "list":
                if len(p) != 4 or p[1] not in _PLY_TYPES or p[2] not in _PLY_TYPES:
                    raise InvalidInputError(f"{what}: unreadable PLY list property {' '.join(p)}")
                if name != "face" or len(props) != 1:
                    raise InvalidInputError(f"{what}: unsupported PLY list property in element {name}")
                fields = [("n", order + _PLY_TYPES[p[1]]), ("i", order + _PLY_TYPES[p[2]], (3,))]
            elif len(p) == 2 and p[0] in _PLY_TYPES:
                fields.append((p[1], order + _PLY_TYPES[p[0]]))
            else:
                raise InvalidInputError(f"{what}: unreadable PLY property {' '.join(p)}")
        try:
            dtype = np.dtype(fields)
        except (ValueError, TypeError):      # e.g. a property named twice
            raise InvalidInputError(f"{what}: unreadable PLY properties of element {name} "
                                    f"({', '.join(' '.join(p) for p in props)})") from None
        size = dtype.itemsize * count
        if pos + size > len(data):
            raise InvalidInputError(f"{what}: the PLY ends inside its {name} element")
        table = np.frombuffer(data, dtype=dtype, count=count, offset=pos)
        pos += size
        if name == "vertex":
            if not all(c in dtype.names for c in "xyz"):
                raise InvalidInputError(f"{what}: PLY vertices without x, y, z")
            vertices = np.stack([table[c].astype(np.float64) for c in "xyz"], axis=-1)
        elif name == "face":
            if "n" not in dtype.names or np.any(table["n"] != 3):
                raise InvalidInputError(f"{what}: only triangle faces are supported")
            faces = table["i"].astype(np.int64)
    return _checked_mesh(vertices, faces, what)


def _checked_mesh(vertices, faces, what):
    if vertices is None or faces is None:
        raise InvalidInputError(f"{what}: the PLY needs a vertex and a face element")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InvalidInputError(f"{what}: faces refer to vertices outside 0..{len(vertices) - 1}")
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


# ----------------------------------------------------------------------------
# Writer


class RecordingWriter:
    """Write a recording: chunked (zstd), indexed MCAP with a summary, as the spec says.

    A context manager. The file appears at ``path`` only when the writer closes
    without an error (it is written beside it as ``.NAME.partial`` and then
    renamed); an exception inside the ``with`` block removes the partial file.

    path : the .mcap to write
    calibration : CameraCalibration of the depth (and registered color) images
    hand_side : "right" or "left"
    source : free text, the sensor or the program that wrote the file
    ground_truth : True where /hand/* and /object/* are exact (synthetic captures)
    """

    def __init__(self, path, calibration: CameraCalibration, hand_side: str = "right",
                 source: str = "HOI Animator", ground_truth: bool = False,
                 chunk_size: int = CHUNK_SIZE):
        from mcap.writer import CompressionType
        from mcap_protobuf.writer import Writer

        if not isinstance(calibration, CameraCalibration):
            raise InvalidInputError(f"calibration must be a CameraCalibration, not {type(calibration).__name__}")
        if hand_side not in ("right", "left"):
            raise InvalidInputError(f"hand side must be 'right' or 'left', not {hand_side!r}")
        self.path = str(path)
        self.calibration = calibration
        self.frames_written = 0
        self._last_ns = None
        self._mesh_written = False
        self._closed = False
        target = Path(path)
        if not target.parent.is_dir():
            raise ExportError(f"{path}: the folder {target.parent} does not exist; create it or choose another path")
        self._partial = target.with_name(f".{target.name}.partial")
        try:
            self._stream = open(self._partial, "wb")
        except OSError as exc:
            raise ExportError(f"{path}: cannot be written ({exc.strerror})") from None
        # Chunks end at frame ends: the writer never closes a chunk by itself (its size limit
        # is out of reach); write_frame closes it after the frame that fills it. So every
        # frame lies in one chunk (reading a frame decompresses one chunk) and a cut file
        # loses whole frames only.
        self._chunk_size, self._chunk_bytes = int(chunk_size), 0
        self._writer = Writer(self._stream, chunk_size=2 ** 62, compression=CompressionType.ZSTD,
                              enable_crcs=True)
        self._writer.add_metadata(METADATA_NAME, {
            "format_version": FORMAT_VERSION, "hand_side": hand_side, "source": str(source),
            "ground_truth": "true" if ground_truth else "false"})

    # --- the frame --------------------------------------------------------
    def write_frame(self, timestamp_ns: int, depth: np.ndarray, color: np.ndarray | None = None,
                    object_pose: np.ndarray | None = None, articulation: dict | None = None,
                    hand_segments: np.ndarray | None = None, hand_keypoints: np.ndarray | None = None,
                    hand_joints: dict | None = None, hand_tracking: dict | None = None) -> None:
        """Write one frame; every message gets ``timestamp_ns`` as log time and own timestamp.

        depth : (H, W) float, metres; NaN or 0 = no data; stored as 16UC1 millimetres (rounded)
        color : (H, W, 3) uint8 rgb, registered to depth
        object_pose : (4, 4) object frame -> camera frame
        articulation, hand_joints, hand_tracking : {name: value}
        hand_segments : (16, 4, 4) segment frame -> camera frame
        hand_keypoints : (21, 3) metres, camera frame
        """
        if self._closed:
            raise RecordingError(f"{self.path}: the writer is closed", path=self.path)
        frame = self.frames_written
        try:
            t = self._check_time(timestamp_ns)
            messages = [(DEPTH, self._depth_message(depth, t))]
            if color is not None:
                messages.append((COLOR, self._color_message(color, t)))
            if object_pose is not None:
                messages.append((OBJECT_POSE, self._pose_message(object_pose, t)))
            if articulation is not None:
                messages.append((ARTICULATION, self._joints_message(articulation, t, "articulation")))
            if hand_segments is not None:
                T = _check_rigid(hand_segments, "hand_segments", (N_SEGMENTS, 4, 4))
                messages.append((HAND_SEGMENTS, self._poses_message(T[:, :3, 3], T[:, :3, :3], t)))
            if hand_keypoints is not None:
                k = np.asarray(hand_keypoints, dtype=np.float64)
                if k.shape != (N_KEYPOINTS, 3) or not np.all(np.isfinite(k)):
                    raise InvalidInputError(f"hand_keypoints must be finite with shape (21, 3), not {k.shape}")
                messages.append((HAND_KEYPOINTS, self._poses_message(k, None, t)))
            if hand_joints is not None:
                messages.append((HAND_JOINTS, self._joints_message(hand_joints, t, "hand_joints")))
            if hand_tracking is not None:
                messages.append((HAND_TRACKING, self._joints_message(hand_tracking, t, "hand_tracking")))
        except InvalidInputError as exc:
            raise RecordingError(f"{self.path}: frame {frame}: {exc}", path=self.path, frame=frame) from None
        if frame == 0:
            self._write(CALIBRATION, self._calibration_message(t), t, 0)
        for topic, message in messages:
            self._write(topic, message, t, frame)
        self._last_ns = t
        self.frames_written += 1
        if self._chunk_bytes >= self._chunk_size:
            self._writer._writer.flush()    # mcap's Writer.flush: finish the chunk, write its index
            self._chunk_bytes = 0

    def _write(self, topic, message, t, sequence):
        self._writer.write_message(topic, message, log_time=t, publish_time=t, sequence=sequence)
        self._chunk_bytes += message.ByteSize() + 31     # + the message record's header

    def _check_time(self, timestamp_ns) -> int:
        if isinstance(timestamp_ns, (bool, np.bool_)) or not isinstance(timestamp_ns, (int, np.integer)):
            raise InvalidInputError(f"timestamp_ns must be a whole number of nanoseconds, not {timestamp_ns!r}")
        t = int(timestamp_ns)
        if t < 0 or t >= 2 ** 63:
            raise InvalidInputError(f"timestamp {t} ns is out of range")
        if self._last_ns is not None and t <= self._last_ns:
            raise InvalidInputError(f"timestamp {t} ns is not after the previous frame's {self._last_ns} ns "
                                    f"(frames must be written in time order, one timestamp each)")
        return t

    def _calibration_message(self, t):
        c = self.calibration
        K = c.K.reshape(-1).tolist()
        P = np.hstack([c.K, np.zeros((3, 1))]).reshape(-1).tolist()
        return _pb()["foxglove.CameraCalibration"](
            timestamp=_stamp(t), frame_id=c.frame_id, width=c.width, height=c.height,
            distortion_model=c.distortion_model, D=c.distortion.tolist(), K=K,
            R=np.eye(3).reshape(-1).tolist(), P=P)

    def _depth_message(self, depth, t):
        c = self.calibration
        d = np.asarray(depth)
        if d.shape != c.shape:
            raise InvalidInputError(f"depth must have the calibration's shape (H, W) = {c.shape}, not {d.shape}")
        if not np.issubdtype(d.dtype, np.floating):
            raise InvalidInputError(f"depth must be float metres, not {d.dtype} (convert millimetres first)")
        d = d.astype(np.float64, copy=False)
        with np.errstate(invalid="ignore"):
            bad = (d < 0) | (d == np.inf)
            if bad.any():
                raise InvalidInputError(f"depth has {int(bad.sum())} negative or infinite pixels "
                                        f"(use NaN or 0 for no data)")
            valid = d > 0                       # NaN compares False: no data
            largest = np.max(d, where=valid, initial=0.0)
        if largest > MAX_DEPTH_M:
            raise InvalidInputError(f"depth {largest:.3f} m is beyond {MAX_DEPTH_M} m, the largest "
                                    f"16-bit millimetres hold")
        mm = np.where(valid, np.rint(d * 1000.0), 0.0).astype("<u2")
        return _pb()["foxglove.RawImage"](timestamp=_stamp(t), frame_id=c.frame_id, width=c.width,
                                          height=c.height, encoding="16UC1", step=2 * c.width,
                                          data=mm.tobytes())

    def _color_message(self, color, t):
        c = self.calibration
        rgb = np.asarray(color)
        if rgb.shape != c.shape + (3,) or rgb.dtype != np.uint8:
            raise InvalidInputError(f"color must be uint8 with shape {c.shape + (3,)} (registered to depth), "
                                    f"not {rgb.dtype} {rgb.shape}")
        return _pb()["foxglove.RawImage"](timestamp=_stamp(t), frame_id=c.frame_id, width=c.width,
                                          height=c.height, encoding=COLOR_ENCODING, step=3 * c.width,
                                          data=np.ascontiguousarray(rgb).tobytes())

    def _pose_message(self, pose, t):
        from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

        T = _check_rigid(pose, "object_pose", (4, 4))
        q = _rotation_to_quaternion(T[:3, :3])
        return _pb()["foxglove.FrameTransform"](
            timestamp=_stamp(t), parent_frame_id=CAMERA_FRAME, child_frame_id=OBJECT_FRAME,
            translation=Vector3(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))

    def _poses_message(self, positions, rotations, t):
        pb = _pb()
        if rotations is None:
            quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(positions), 1))
        else:
            quats = _rotation_to_quaternion(rotations)
        poses = []
        for p, q in zip(positions.tolist(), quats.tolist()):
            pose = pb["Pose"]()
            pose.position.x, pose.position.y, pose.position.z = p
            pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
            poses.append(pose)
        return pb["foxglove.PosesInFrame"](timestamp=_stamp(t), frame_id=CAMERA_FRAME, poses=poses)

    def _joints_message(self, values, t, what):
        pb = _pb()
        if not isinstance(values, dict):
            raise InvalidInputError(f"{what} must be a dict of name -> value, not {type(values).__name__}")
        joints = []
        for name, value in values.items():
            if not isinstance(name, str) or not name:
                raise InvalidInputError(f"{what} names must be non-empty strings, not {name!r}")
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise InvalidInputError(f"{what} {name!r} must be a number, not {value!r}") from None
            if not math.isfinite(value):
                raise InvalidInputError(f"{what} {name!r} is not finite ({value})")
            joints.append(pb["JointState"](name=name, position=value))
        return pb["foxglove.JointStates"](timestamp=_stamp(t), joints=joints)

    # --- the mesh and the end ---------------------------------------------
    def attach_object_mesh(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        """Attach the object's mesh as "object.ply" (binary PLY, object frame, metres, float32)."""
        if self._mesh_written:
            raise RecordingError(f"{self.path}: the object mesh is already attached", path=self.path)
        try:
            data = ply_bytes(vertices, faces)
        except InvalidInputError as exc:
            raise RecordingError(f"{self.path}: object mesh: {exc}", path=self.path) from None
        self._writer.add_attachment(create_time=0, log_time=self._last_ns or 0, name=MESH_ATTACHMENT,
                                    media_type=MESH_MEDIA_TYPE, data=data)
        self._mesh_written = True

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        """Attach a file (e.g. ANATOMY_ATTACHMENT, the tracked hand's anatomy as JSON)."""
        if name == MESH_ATTACHMENT:
            raise RecordingError(f"{self.path}: attach the object mesh with attach_object_mesh",
                                 path=self.path)
        if self._closed:
            raise RecordingError(f"{self.path}: the writer is closed", path=self.path)
        self._writer.add_attachment(create_time=0, log_time=self._last_ns or 0, name=str(name),
                                    media_type=str(media_type), data=bytes(data))

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and move it to ``path``."""
        if self._closed:
            return
        if self.frames_written == 0:
            self.abort()
            raise RecordingError(f"{self.path}: no frame was written; a recording needs at least one "
                                 f"depth image, so no file was made", path=self.path, topic=DEPTH)
        self._closed = True
        try:
            self._writer.finish()
            self._stream.close()
            self._partial.replace(self.path)
        except OSError as exc:
            self._partial.unlink(missing_ok=True)
            raise ExportError(f"{self.path}: cannot be written ({exc.strerror})") from None

    def abort(self) -> None:
        """Stop writing and remove the partial file; ``path`` is left as it was."""
        if self._closed:
            return
        self._closed = True
        try:
            self._stream.close()
        finally:
            self._partial.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


# ----------------------------------------------------------------------------
# Reader


class _Short(Exception):
    """The file ends inside the record that starts at ``offset``."""

    def __init__(self, offset: int, opcode: int | None = None):
        super().__init__(offset)
        self.offset, self.opcode = offset, opcode


class _Corrupt(Exception):
    """A record that cannot be parsed (its reason in the message)."""


@dataclass
class _Chunk:
    offset: int                 # file offset of the chunk record
    start_ns: int
    end_ns: int
    topics: set = field(default_factory=set)


@dataclass
class _Attachment:
    name: str
    media_type: str
    size: int
    offset: int


def _parse(cls_name: str, body: bytes):
    """Parse a record body with the mcap package's record class ``cls_name``."""
    from mcap import records
    from mcap.data_stream import ReadDataStream

    try:
        return getattr(records, cls_name).read(ReadDataStream(io.BytesIO(body)))
    except Exception as exc:  # struct.error, EndOfFile, UnicodeDecodeError: all mean damage
        raise _Corrupt(f"unreadable {cls_name} record ({type(exc).__name__})") from None


class Recording:
    """An open recording (see :func:`open_recording`); streams its frames from the file.

    path, calibration, metadata (the "hoi.recording" entries), hand_side, ground_truth, source
    frame_count, timestamps_ns (F,) int64, duration_s, fps, resolution (width, height)
    channels {topic: message count}, schemas {topic: schema name}
    attachments [(name, media type, bytes)], warnings [str], indexed (read through the summary)
    messages_decoded : how many protobuf messages were decoded so far (streaming checks)
    """

    def __init__(self, path):
        self.path = str(path)
        self.warnings: list[str] = []
        self.metadata: dict = {}
        self.messages_decoded = 0
        self.chunks_decompressed = 0
        self.indexed = False
        self._file = None
        self._chunks: list[_Chunk] = []
        self._cache: OrderedDict = OrderedDict()
        self._schemas: dict = {}            # schema id -> (name, encoding)
        self._channels: dict = {}           # channel id -> (topic, schema id, message encoding)
        self._at: dict = {}                 # topic -> {log_time: (chunk slot | -1, offset)}
        self._counts: dict = {}             # topic -> messages
        self._attachments: list[_Attachment] = []
        self._metadata_offsets: list = []   # (name, file offset) of metadata records
        self._duplicates: dict = {}         # topic -> a log time with two messages
        self._end_note = None               # why the file was scanned, where a cut file ends
        self._end_complete = False          # the scan reached the data end
        self._cut_frame = None              # (log time, topics) of an incomplete last frame
        self._open()

    # --- opening ------------------------------------------------------------
    def _error(self, message, topic=None, frame=None):
        return RecordingError(f"{self.path}: {message}", path=self.path, topic=topic, frame=frame)

    def _warn(self, message):
        """Note a problem that leaves the complete frames usable (issued by open_recording)."""
        self.warnings.append(f"{self.path}: {message}")

    def _open(self):
        p = Path(self.path)
        if not p.exists():
            raise self._error("no such file")
        if p.is_dir():
            raise self._error("is a folder, not a recording")
        try:
            self._file = open(p, "rb")
        except OSError as exc:
            raise self._error(f"cannot be read ({exc.strerror})") from None
        try:
            self._size = p.stat().st_size
            self._load()
        except BaseException:
            self.close()
            raise

    def _load(self):
        if self._size == 0:
            raise self._error("empty file (0 bytes), not an MCAP recording")
        head = self._read_at(0, min(8, self._size))
        if head != _MAGIC[:len(head)] or self._size < len(_MAGIC):
            if head == _MAGIC[:len(head)]:
                raise self._error(f"truncated at byte {self._size}, inside the MCAP magic; "
                                  f"no frame can be read")
            raise self._error(f"not an MCAP file (it starts with {head!r}, not the MCAP magic "
                              f"{_MAGIC!r})")
        try:
            opcode, _, _ = self._record_at(8)
        except _Short:
            raise self._error(f"truncated at byte {self._size}, inside the MCAP header; "
                              f"no frame can be read") from None
        if opcode != _OP_HEADER:
            raise self._error(f"corrupt record: the MCAP header is missing (record type {opcode:#04x} "
                              f"at byte 8)")
        reason = self._load_summary()
        if reason is not None:
            self._scan(reason)
        self._check_channels()
        self._read_metadata()
        self._pair()
        self._read_calibration()
        if self.frame_count:
            self.frame(0)   # checks encodings and image sizes up front
        self._cache.clear()

    # raw file access
    def _read_at(self, offset: int, size: int) -> bytes:
        if self._file is None:
            raise self._error("the recording is closed")
        self._file.seek(offset)
        return self._file.read(size)

    def _record_at(self, offset: int) -> tuple[int, bytes, int]:
        """(opcode, body, offset after the record); _Short if the file ends inside it."""
        prefix = self._read_at(offset, 9)
        if len(prefix) < 9:
            raise _Short(offset, prefix[0] if prefix else None)
        opcode, length = prefix[0], struct.unpack_from("<Q", prefix, 1)[0]
        if offset + 9 + length > self._size:
            raise _Short(offset, opcode)
        return opcode, self._read_at(offset + 9, length), offset + 9 + length

    # the summary section
    def _load_summary(self) -> str | None:
        """Read the index from the summary; None when done, else why a scan is needed."""
        if self._size < 8 + _FOOTER_SIZE + 8 or self._read_at(self._size - 8, 8) != _MAGIC:
            return "cut"
        footer_at = self._size - 8 - _FOOTER_SIZE
        foot = self._read_at(footer_at, _FOOTER_SIZE)
        if foot[0] != _OP_FOOTER or struct.unpack_from("<Q", foot, 1)[0] != _FOOTER_SIZE - 9:
            return "bad footer"
        summary_start, _, summary_crc = struct.unpack_from("<QQI", foot, 9)
        if summary_start == 0:
            return "no summary"
        if not 8 < summary_start <= footer_at:
            return "bad footer"
        section = self._read_at(summary_start, footer_at - summary_start)
        if summary_crc and zlib.crc32(foot[:-4], zlib.crc32(section)) != summary_crc:
            return "bad summary crc"
        chunk_indexes, statistics = [], None
        pos, meta_indexes = 0, []
        try:
            while pos < len(section):
                if pos + 9 > len(section):
                    raise _Corrupt("a summary record is cut")
                opcode, length = section[pos], struct.unpack_from("<Q", section, pos + 1)[0]
                body = section[pos + 9:pos + 9 + length]
                if len(body) != length:
                    raise _Corrupt("a summary record is cut")
                pos += 9 + length
                if opcode == _OP_SCHEMA:
                    s = _parse("Schema", body)
                    self._schemas[s.id] = (s.name, s.encoding)
                elif opcode == _OP_CHANNEL:
                    c = _parse("Channel", body)
                    self._channels[c.id] = (c.topic, c.schema_id, c.message_encoding)
                elif opcode == _OP_CHUNK_INDEX:
                    chunk_indexes.append(_parse("ChunkIndex", body))
                elif opcode == _OP_ATTACHMENT_INDEX:
                    a = _parse("AttachmentIndex", body)
                    self._attachments.append(_Attachment(a.name, a.media_type, a.data_size, a.offset))
                elif opcode == _OP_METADATA_INDEX:
                    meta_indexes.append(_parse("MetadataIndex", body))
                elif opcode == _OP_STATISTICS:
                    statistics = _parse("Statistics", body)
        except _Corrupt:
            self._schemas, self._channels, self._attachments = {}, {}, []
            return "bad summary"
        if statistics is not None and statistics.message_count and not chunk_indexes:
            self._schemas, self._channels, self._attachments = {}, {}, []
            return "no chunk index"
        self._metadata_offsets = [(m.name, m.offset) for m in meta_indexes]
        for ci in sorted(chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)):
            self._index_chunk(ci)
        if statistics is not None:
            for cid, count in statistics.channel_message_counts.items():
                topic = self._channels.get(cid, ("?",))[0]
                if count and self._counts.get(topic, 0) != count:
                    raise self._error(f"corrupt index: the summary counts {count} messages on {topic} but "
                                      f"the chunk indexes list {self._counts.get(topic, 0)}", topic=topic)
        self.indexed = True
        return None

    def _index_chunk(self, ci):
        slot = len(self._chunks)
        chunk = _Chunk(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time)
        self._chunks.append(chunk)
        if not ci.message_index_offsets:   # a writer that wrote no message index: read the chunk
            try:
                for cid, log_time, offset in self._chunk_messages(self._decompress(slot), slot):
                    self._add_message(cid, log_time, slot, offset)
            except _Corrupt as exc:
                raise self._error(f"corrupt record: {exc}") from None
            return
        start = ci.chunk_start_offset + ci.chunk_length
        region = self._read_at(start, ci.message_index_length)
        where = f"the message index of the chunk at byte {ci.chunk_start_offset}"
        for cid, offset in ci.message_index_offsets.items():
            at = offset - start
            if not 0 <= at <= len(region) - 15 or region[at] != _OP_MESSAGE_INDEX:
                raise self._error(f"corrupt index: {where} is damaged")
            length = struct.unpack_from("<Q", region, at + 1)[0]
            try:
                mi = _parse("MessageIndex", region[at + 9:at + 9 + length])
            except _Corrupt:
                raise self._error(f"corrupt index: {where} is damaged") from None
            if mi.channel_id != cid or cid not in self._channels:
                raise self._error(f"corrupt index: {where} names an unknown channel {mi.channel_id}")
            for log_time, msg_offset in mi.records:
                if not (ci.message_start_time <= log_time <= ci.message_end_time
                        and msg_offset < ci.uncompressed_size):
                    raise self._error(f"corrupt index: {where} points outside its chunk")
                self._add_message(cid, log_time, slot, msg_offset)

    def _add_message(self, cid, log_time, slot, offset):
        topic = self._channels[cid][0]
        at = self._at.setdefault(topic, {})
        self._counts[topic] = self._counts.get(topic, 0) + 1
        if slot >= 0:
            self._chunks[slot].topics.add(topic)
        if log_time in at:
            self._duplicates.setdefault(topic, log_time)
            return
        at[log_time] = (slot, offset)

    # the streaming scan (no or unusable summary)
    def _scan(self, reason: str):
        self._schemas, self._channels, self._at, self._counts = {}, {}, {}, {}
        self._chunks, self._attachments, self._metadata_offsets = [], [], []
        self._duplicates, self._cache = {}, OrderedDict()
        pos, end_kind = 8, None
        try:
            while True:
                try:
                    opcode, body, after = self._record_at(pos)
                except _Short as short:
                    end_kind = ("short", short)
                    break
                if opcode == _OP_HEADER:
                    pass
                elif opcode == _OP_SCHEMA:
                    s = _parse("Schema", body)
                    self._schemas[s.id] = (s.name, s.encoding)
                elif opcode == _OP_CHANNEL:
                    c = _parse("Channel", body)
                    self._channels.setdefault(c.id, (c.topic, c.schema_id, c.message_encoding))
                elif opcode == _OP_MESSAGE:
                    if len(body) < 22:
                        raise _Corrupt(f"a message record at byte {pos} is too short")
                    cid, _, log_time = struct.unpack_from("<HIQ", body)
                    if cid not in self._channels:
                        raise _Corrupt(f"the message at byte {pos} names an unknown channel {cid}")
                    self._add_message(cid, log_time, -1, pos)
                elif opcode == _OP_CHUNK:
                    slot = len(self._chunks)
                    start_ns, end_ns = struct.unpack_from("<QQ", body) if len(body) >= 16 else (0, 0)
                    self._chunks.append(_Chunk(pos, start_ns, end_ns))
                    records = self._decompress(slot, body)
                    for cid, log_time, offset in self._chunk_messages(records, slot):
                        self._add_message(cid, log_time, slot, offset)
                    del records
                elif opcode == _OP_ATTACHMENT:
                    name, media, size = self._attachment_header(body)
                    self._attachments.append(_Attachment(name, media, size, pos))
                elif opcode == _OP_METADATA:
                    m = _parse("Metadata", body)
                    self._metadata_offsets.append((m.name, pos))
                elif opcode in (_OP_DATA_END, _OP_FOOTER):
                    end_kind = ("complete", opcode)
                    break
                pos = after
        except _Corrupt as exc:
            raise self._error(f"corrupt record: {exc}") from None
        self._cache.clear()
        if end_kind[0] == "complete":
            self._end_complete = True
            self._end_note = {
                "no summary": "has no summary section (index)",
                "cut": f"truncated at byte {self._size}, inside its summary section after the data end, "
                       f"so it has no usable index",
            }.get(reason, f"its summary section (index) is damaged ({_SUMMARY_PROBLEMS.get(reason, reason)})")
            self._end_note += "; read by scanning the whole file"
            return
        short = end_kind[1]
        if short.offset == self._size:
            where = "right after a complete record"
        else:
            kind = _RECORD_NAMES.get(short.opcode, "unknown") if short.opcode is not None else "unknown"
            where = f"inside {'an' if kind[0] in 'aeiou' else 'a'} {kind} record that starts at byte {short.offset}"
        self._end_note = (f"truncated at byte {self._size}, {where} (cut short or never finished: no "
                          f"summary, no index); read by scanning")
        next_start = None
        if short.opcode == _OP_CHUNK and short.offset + 9 + 8 <= self._size:
            (next_start,) = struct.unpack("<Q", self._read_at(short.offset + 9, 8))
        self._drop_partial_frame(next_start)
        if not self._at.get(DEPTH):
            raise self._error(f"{self._end_note}: no complete frame comes before that point", topic=DEPTH,
                              frame=0)

    def _drop_partial_frame(self, next_start: int | None):
        """A cut file: leave out the messages of a frame that may be incomplete.

        Messages are written in time order, so the last frame is complete when the
        cut chunk starts later (``next_start``, its first log time, when the cut
        left it readable). Otherwise it is kept when it has every topic of the frame
        before it (or, alone, whatever it has: HOI writers end chunks at frame ends).
        Messages after the last depth image belong to a frame whose depth was lost.
        """
        depth_times = sorted(self._at.get(DEPTH, {}))
        if not depth_times:
            return
        last = depth_times[-1]
        later = {t for topic in FRAME_TOPICS for t in self._at.get(topic, {}) if t > last}
        if later:
            cut_from = min(later)
        elif next_start is not None:
            if next_start > last:
                return
            cut_from = last
        else:
            have = {topic for topic in FRAME_TOPICS if last in self._at.get(topic, {})}
            if len(depth_times) == 1 or have >= {topic for topic in FRAME_TOPICS
                                                 if depth_times[-2] in self._at.get(topic, {})}:
                return
            cut_from = last
        self._cut_frame = (cut_from, [topic for topic in FRAME_TOPICS if cut_from in self._at.get(topic, {})])
        for topic in FRAME_TOPICS:
            at = self._at.get(topic, {})
            for t in [t for t in at if t >= cut_from]:
                del at[t]
                self._counts[topic] -= 1

    def _attachment_header(self, body):
        try:
            pos = 16
            (n,) = struct.unpack_from("<I", body, pos)
            name = body[pos + 4:pos + 4 + n].decode()
            pos += 4 + n
            (n,) = struct.unpack_from("<I", body, pos)
            media = body[pos + 4:pos + 4 + n].decode()
            pos += 4 + n
            (size,) = struct.unpack_from("<Q", body, pos)
        except (struct.error, UnicodeDecodeError):
            raise _Corrupt("an attachment record is damaged") from None
        return name, media, size

    # chunks
    def _chunk_messages(self, records: bytes, slot=None) -> Iterator[tuple[int, int, int]]:
        """(channel id, log time, offset) of every message record in decompressed chunk records;
        schema and channel records inside the chunk are registered."""
        pos = 0
        while pos < len(records):
            if pos + 9 > len(records):
                raise _Corrupt(self._chunk_where(slot) + " ends inside a record")
            opcode, length = records[pos], struct.unpack_from("<Q", records, pos + 1)[0]
            body = records[pos + 9:pos + 9 + length]
            if len(body) != length:
                raise _Corrupt(self._chunk_where(slot) + " ends inside a record")
            if opcode == _OP_MESSAGE:
                if length < 22:
                    raise _Corrupt(self._chunk_where(slot) + " holds a damaged message record")
                cid, _, log_time = struct.unpack_from("<HIQ", body)
                if cid not in self._channels:
                    raise _Corrupt(self._chunk_where(slot) + f" holds a message on unknown channel {cid}")
                yield cid, log_time, pos
            elif opcode == _OP_SCHEMA:
                s = _parse("Schema", body)
                self._schemas.setdefault(s.id, (s.name, s.encoding))
            elif opcode == _OP_CHANNEL:
                c = _parse("Channel", body)
                self._channels.setdefault(c.id, (c.topic, c.schema_id, c.message_encoding))
            pos += 9 + length

    def _chunk_where(self, slot):
        return "a chunk" if slot is None else f"the chunk at byte {self._chunks[slot].offset}"

    def _frames_of_chunk(self, slot) -> tuple[list, list]:
        chunk = self._chunks[slot]
        times = sorted({t for topic in chunk.topics for t, (s, _) in self._at.get(topic, {}).items()
                        if s == slot})
        frames = sorted({self._frame_of.get(t, None) for t in times} - {None})
        if not frames and getattr(self, "timestamps_ns", None) is not None:
            # not yet indexed (scan): the frames from the chunk's start time on
            frames = [int(np.searchsorted(self.timestamps_ns, chunk.start_ns))]
        return _format_order(chunk.topics), frames

    def _decompress(self, slot: int, body: bytes | None = None) -> bytes:
        """The decompressed, CRC-checked records of chunk ``slot`` (cached)."""
        if slot in self._cache:
            self._cache.move_to_end(slot)
            return self._cache[slot]
        chunk = self._chunks[slot]
        try:
            if body is None:
                try:
                    opcode, body, _ = self._record_at(chunk.offset)
                except _Short:
                    raise _Corrupt("it runs past the end of the file") from None
                if opcode != _OP_CHUNK:
                    raise _Corrupt(f"the index points at a {_RECORD_NAMES.get(opcode, 'unknown')} record")
            records = self._decode_chunk(body)
        except _Corrupt as exc:
            if self.indexed or getattr(self, "_frame_of", None):
                topics, frames = self._frames_of_chunk(slot)
            else:
                topics, frames = [], [len(self._at.get(DEPTH, {}))]
            what = (", ".join(topics) or "its messages") + " of " + _frames_text(frames)
            raise RecordingError(
                f"{self.path}: corrupt record: the chunk at byte {chunk.offset} cannot be read ({exc}); "
                f"it holds {what}, which cannot be read (the file is damaged)",
                path=self.path, topic=topics[0] if topics else None,
                frame=frames[0] if frames else None) from None
        self.chunks_decompressed += 1
        self._cache[slot] = records
        while len(self._cache) > CHUNK_CACHE:
            self._cache.popitem(last=False)
        return records

    @staticmethod
    def _decode_chunk(body: bytes) -> bytes:
        if len(body) < 8 + 8 + 8 + 4 + 4:
            raise _Corrupt("its header is cut")
        _, _, usize, crc, n = struct.unpack_from("<QQQII", body)
        compression = body[32:32 + n]
        pos = 32 + n
        if len(body) < pos + 8:
            raise _Corrupt("its header is damaged")
        (size,) = struct.unpack_from("<Q", body, pos)
        data = body[pos + 8:pos + 8 + size]
        if len(data) != size:
            raise _Corrupt("its length fields are damaged")
        try:
            if compression == b"zstd":
                import zstandard
                records = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            elif compression == b"lz4":
                import lz4.frame
                records = lz4.frame.decompress(data)
            elif compression == b"":
                records = data
            else:
                raise _Corrupt(f"unknown compression {compression[:20]!r}")
        except _Corrupt:
            raise
        except Exception as exc:   # zstandard.ZstdError, lz4's RuntimeError
            raise _Corrupt(f"{compression.decode(errors='replace')} decompression failed: {exc}") from None
        if len(records) != usize:
            raise _Corrupt(f"it decompresses to {len(records)} bytes, not {usize}")
        if crc and zlib.crc32(records) != crc:
            raise _Corrupt(f"CRC mismatch: {zlib.crc32(records):#010x}, expected {crc:#010x}")
        return records

    # channels, metadata, pairing
    def _check_channels(self):
        for cid, (topic, schema_id, encoding) in sorted(self._channels.items()):
            expected = SCHEMAS.get(topic)
            if expected is None:
                if self._counts.get(topic):
                    self._warn(f"topic {topic} is not part of the HOI recording format; its "
                               f"{self._counts[topic]} messages are not read")
                continue
            schema = self._schemas.get(schema_id, (None, None))
            if schema[0] != expected or schema[1] != "protobuf" or encoding != "protobuf":
                raise self._error(f"{topic} has schema {schema[0]!r} ({schema[1] or 'no'} encoding, "
                                  f"messages {encoding!r}); the format needs {expected} in protobuf",
                                  topic=topic)
        for topic in REQUIRED_TOPICS:
            if not self._counts.get(topic):
                kind = "the camera intrinsics" if topic == CALIBRATION else "the depth images"
                cut = f" ({self._end_note})" if self._end_note else ""
                raise self._error(f"missing required channel {topic} ({SCHEMAS[topic]}): a recording "
                                  f"needs {kind}{cut}", topic=topic)

    def _read_metadata(self):
        found = [offset for name, offset in self._metadata_offsets if name == METADATA_NAME]
        if not found:
            self._warn(f"has no '{METADATA_NAME}' metadata; assuming a right hand, not ground truth")
            meta = {}
        else:
            try:
                opcode, body, _ = self._record_at(found[0])
                if opcode != _OP_METADATA:
                    raise _Corrupt("not a metadata record")
                meta = _parse("Metadata", body).metadata
            except (_Short, _Corrupt):
                raise self._error(f"corrupt record: the '{METADATA_NAME}' metadata at byte {found[0]} "
                                  f"is damaged") from None
        self.metadata = dict(meta)
        version = meta.get("format_version", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise self._error(f"recording format version {version!r}; this HOI Animator reads version "
                              f"{FORMAT_VERSION}")
        self.hand_side = meta.get("hand_side", "right")
        if self.hand_side not in ("right", "left"):
            raise self._error(f"metadata hand_side must be 'right' or 'left', not {self.hand_side!r}")
        self.source = meta.get("source", "")
        gt = meta.get("ground_truth", "false")
        if gt not in ("true", "false"):
            raise self._error(f"metadata ground_truth must be 'true' or 'false', not {gt!r}")
        self.ground_truth = gt == "true"

    def _pair(self):
        for topic, t in self._duplicates.items():
            frame = self._frame_near(t)
            raise self._error(f"timestamps do not pair: {topic} has two messages at {t} ns "
                              f"(frame {frame}); a frame has one message per topic", topic=topic,
                              frame=frame)
        times = np.array(sorted(self._at[DEPTH]), dtype=np.int64)
        self.timestamps_ns = times
        self._frame_of = {int(t): i for i, t in enumerate(times)}
        for topic in FRAME_TOPICS[1:]:
            for t in sorted(self._at.get(topic, {})):
                if t not in self._frame_of:
                    before = int(np.searchsorted(times, t)) - 1
                    where = (f"after frame {before} at {times[before]} ns" if before >= 0
                             else f"before frame 0 at {times[0]} ns")
                    raise self._error(f"timestamps do not pair: {topic} has a message at {t} ns with no "
                                      f"{DEPTH} image at that timestamp ({where}); every message of a "
                                      f"frame carries the frame's timestamp", topic=topic,
                                      frame=max(before, 0))
        self.frame_count = len(times)
        self.duration_s = float(times[-1] - times[0]) / 1e9 if len(times) else 0.0
        self.fps = (len(times) - 1) / self.duration_s if self.duration_s > 0 else 0.0
        self.channels = {topic: self._counts[topic] for topic in _format_order(self._counts)
                         if self._counts[topic]}
        self.schemas = {topic: self._schemas.get(sid, ("?",))[0] for topic, sid, _ in self._channels.values()}
        names = [a.name for a in self._attachments]
        if names.count(MESH_ATTACHMENT) > 1:
            self._warn(f"has {names.count(MESH_ATTACHMENT)} '{MESH_ATTACHMENT}' attachments; the first is used")
        self.attachments = [(a.name, a.media_type, a.size) for a in self._attachments]
        if self._end_note and self._end_complete:
            self._warn(f"{self._end_note}: all {self.frame_count} frames are complete")
        elif self._end_note:
            if self._cut_frame is not None:
                t, have = self._cut_frame
                note = (f"; the incomplete frame {self.frame_count} at {t} ns after them (only "
                        f"{', '.join(have) or 'no message'} of it survive) is left out")
            else:
                note = ""
            n = self.frame_count
            span = f"{n} complete frame (frame 0)" if n == 1 else f"{n} complete frames (frames 0-{n - 1})"
            self._warn(f"{self._end_note}: {span}{note}")

    def _frame_near(self, t):
        times = sorted(self._at.get(DEPTH, {}))
        return max(int(np.searchsorted(times, t, side="right")) - 1, 0)

    def _read_calibration(self):
        first = min(self._at[CALIBRATION])
        frame = self._frame_near(first)
        msg = self._message(CALIBRATION, first, frame)
        if len(msg.K) != 9:
            raise self._error(f"{CALIBRATION} has {len(msg.K)} entries in K, not 9 (3x3 row-major)",
                              topic=CALIBRATION, frame=frame)
        try:
            self.calibration = CameraCalibration(np.array(msg.K).reshape(3, 3), msg.width, msg.height,
                                                 np.array(msg.D), msg.frame_id or CAMERA_FRAME,
                                                 msg.distortion_model)
        except InvalidInputError as exc:
            raise self._error(f"{CALIBRATION}: {exc}", topic=CALIBRATION, frame=frame) from None
        self.resolution = (self.calibration.width, self.calibration.height)

    # --- messages -------------------------------------------------------------
    def _message(self, topic: str, t: int, frame: int):
        """The decoded protobuf message of ``topic`` at log time ``t``."""
        slot, offset = self._at[topic][t]
        try:
            if slot < 0:
                opcode, body, _ = self._record_at(offset)
                record = bytes([opcode]) + struct.pack("<Q", len(body)) + body
                offset = 0
            else:
                record = self._decompress(slot)
            if offset + 9 + 22 > len(record) or record[offset] != _OP_MESSAGE:
                raise _Corrupt("the index points at no message")
            length = struct.unpack_from("<Q", record, offset + 1)[0]
            cid, _, log_time = struct.unpack_from("<HIQ", record, offset + 9)
            if self._channels.get(cid, ("",))[0] != topic or log_time != t or offset + 9 + length > len(record):
                raise _Corrupt("the index does not match the message it points at")
        except (_Short, _Corrupt) as exc:
            reason = exc if isinstance(exc, _Corrupt) else "it runs past the end of the file"
            raise self._error(f"corrupt record: {topic} at frame {frame} ({t} ns): {reason}",
                              topic=topic, frame=frame) from None
        pb = _pb()
        cls = pb[SCHEMAS[topic]]
        try:
            message = cls.FromString(record[offset + 31:offset + 9 + length])
        except pb["DecodeError"]:
            raise self._error(f"corrupt record: the {topic} message of frame {frame} ({t} ns) is not a "
                              f"valid {SCHEMAS[topic]}", topic=topic, frame=frame) from None
        self.messages_decoded += 1
        if not message.HasField("timestamp") or _ns(message.timestamp) != t:
            own = _ns(message.timestamp) if message.HasField("timestamp") else "no timestamp"
            raise self._error(f"timestamps do not pair: the {topic} message of frame {frame} is logged at "
                              f"{t} ns but carries timestamp {own}{' ns' if isinstance(own, int) else ''}; "
                              f"both must be the frame's timestamp", topic=topic, frame=frame)
        return message

    def _image(self, msg, topic, frame, encodings):
        cal = self.calibration
        if msg.encoding not in encodings:
            what = "depth" if topic == DEPTH else "color"
            raise self._error(f"unknown {what} encoding {msg.encoding!r} on {topic} at frame {frame}; "
                              f"expected {' or '.join(encodings)}", topic=topic, frame=frame)
        if (msg.width, msg.height) != (cal.width, cal.height):
            if topic == DEPTH:
                other = f"the calibration's {cal.width}x{cal.height}"
            else:
                other = f"the depth image's {cal.width}x{cal.height} (color must be registered to depth)"
            raise self._error(f"{topic} image of frame {frame} is {msg.width}x{msg.height}, not {other}",
                              topic=topic, frame=frame)
        bpp = {"16UC1": 2, "32FC1": 4, "rgb8": 3}[msg.encoding]
        row = cal.width * bpp
        if msg.step < row or len(msg.data) < msg.step * (cal.height - 1) + row:
            raise self._error(f"{topic} image of frame {frame} has {len(msg.data)} bytes of data with a row "
                              f"step of {msg.step}; {cal.width}x{cal.height} {msg.encoding} needs "
                              f"{row * cal.height}", topic=topic, frame=frame)
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(msg.data, dtype=np.uint8), shape=(cal.height, row), strides=(msg.step, 1))
        return rows

    def _depth(self, msg, frame):
        rows = self._image(msg, DEPTH, frame, DEPTH_ENCODINGS)
        if msg.encoding == "16UC1":
            mm = np.ascontiguousarray(rows).view("<u2")
            depth = (mm / 1000.0).astype(np.float32)
            depth[mm == 0] = np.nan
        else:
            depth = np.ascontiguousarray(rows).view("<f4").astype(np.float32)
            bad = np.isinf(depth) | (depth < 0)
            if bad.any():
                raise self._error(f"{DEPTH} image of frame {frame} has {int(bad.sum())} negative or infinite "
                                  f"32FC1 depths", topic=DEPTH, frame=frame)
            depth[depth == 0] = np.nan
        return depth

    def _poses(self, msg, topic, frame, count):
        if msg.frame_id != CAMERA_FRAME:
            raise self._error(f"{topic} of frame {frame} is in frame {msg.frame_id!r}, not "
                              f"{CAMERA_FRAME!r}", topic=topic, frame=frame)
        if len(msg.poses) != count:
            raise self._error(f"{topic} of frame {frame} has {len(msg.poses)} poses, not {count}",
                              topic=topic, frame=frame)
        p = np.array([[q.position.x, q.position.y, q.position.z, q.orientation.x, q.orientation.y,
                       q.orientation.z, q.orientation.w] for q in msg.poses], dtype=np.float64)
        return p[:, :3], self._quaternions(p[:, 3:], topic, frame)

    def _quaternions(self, q, topic, frame):
        norm = np.linalg.norm(q, axis=-1)
        if not np.all(np.isfinite(q)) or np.any(norm < 1e-6):
            raise self._error(f"{topic} of frame {frame} has a zero or non-finite orientation quaternion",
                              topic=topic, frame=frame)
        return _quaternion_to_rotation(q)

    def _joints(self, msg, topic, frame):
        values = {}
        for joint in msg.joints:
            if joint.name in values or not joint.HasField("position"):
                problem = "twice" if joint.name in values else "without a position"
                raise self._error(f"{topic} of frame {frame} names joint {joint.name!r} {problem}",
                                  topic=topic, frame=frame)
            values[joint.name] = float(joint.position)
        return values

    def _read_frame(self, index: int) -> Frame:
        t = int(self.timestamps_ns[index])
        here = sorted((self._at[topic][t], topic) for topic in FRAME_TOPICS if t in self._at.get(topic, {}))
        msgs = {topic: self._message(topic, t, index) for _, topic in here}
        frame = Frame(index=index, timestamp_ns=t, depth=self._depth(msgs[DEPTH], index))
        if COLOR in msgs:
            rows = self._image(msgs[COLOR], COLOR, index, (COLOR_ENCODING,))
            frame.color = np.array(rows).reshape(self.calibration.height, self.calibration.width, 3)
        if OBJECT_POSE in msgs:
            m = msgs[OBJECT_POSE]
            if (m.parent_frame_id, m.child_frame_id) != (CAMERA_FRAME, OBJECT_FRAME):
                raise self._error(f"{OBJECT_POSE} of frame {index} goes from {m.child_frame_id!r} to "
                                  f"{m.parent_frame_id!r}, not from 'object' to 'camera'",
                                  topic=OBJECT_POSE, frame=index)
            q = np.array([m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w])
            pose = np.eye(4)
            pose[:3, :3] = self._quaternions(q[None], OBJECT_POSE, index)[0]
            pose[:3, 3] = m.translation.x, m.translation.y, m.translation.z
            frame.object_pose = pose
        if ARTICULATION in msgs:
            frame.articulation = self._joints(msgs[ARTICULATION], ARTICULATION, index)
        if HAND_SEGMENTS in msgs:
            position, rotation = self._poses(msgs[HAND_SEGMENTS], HAND_SEGMENTS, index, N_SEGMENTS)
            poses = np.tile(np.eye(4), (N_SEGMENTS, 1, 1))
            poses[:, :3, :3], poses[:, :3, 3] = rotation, position
            frame.hand_segments = poses
        if HAND_KEYPOINTS in msgs:
            frame.hand_keypoints = self._poses(msgs[HAND_KEYPOINTS], HAND_KEYPOINTS, index, N_KEYPOINTS)[0]
        if HAND_JOINTS in msgs:
            frame.hand_joints = self._joints(msgs[HAND_JOINTS], HAND_JOINTS, index)
        if HAND_TRACKING in msgs:
            frame.hand_tracking = self._joints(msgs[HAND_TRACKING], HAND_TRACKING, index)
        return frame

    # --- the public reading API --------------------------------------------
    def frame(self, index: int) -> Frame:
        """Frame ``index`` (negative counts from the end), read through the index alone."""
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
            raise InvalidInputError(f"frame index must be a whole number, not {index!r}")
        i = int(index) + (self.frame_count if index < 0 else 0)
        if not 0 <= i < self.frame_count:
            raise self._error(f"frame {index} is out of range: the recording has {self.frame_count} frames "
                              f"(0-{self.frame_count - 1})", frame=int(index))
        return self._read_frame(i)

    def iter_frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> Iterator[Frame]:
        """Frames start, start + step, ... before stop (as ``range``), in time order, streamed."""
        try:
            if step is not None and step <= 0:
                raise ValueError("step must be positive (frames are read forward in time)")
            indices = range(self.frame_count)[slice(start, stop, step)]
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"iter_frames(start={start!r}, stop={stop!r}, step={step!r}): {exc}") from None
        return (self._read_frame(i) for i in indices)

    def verify(self) -> Iterator[tuple[int, int, str]]:
        """Decode every message of every frame, the calibration messages and the attachments,
        checking CRCs, encodings, sizes and timestamps; yields (step, total, label) progress.
        Raises RecordingError on the first problem."""
        total = self.frame_count
        for t in sorted(self._at[CALIBRATION]):
            self._message(CALIBRATION, t, self._frame_near(t))
        for frame in self.iter_frames():
            yield frame.index + 1, total, f"checked frame {frame.index + 1} of {total}"
        for attachment in self._attachments:
            self._attachment_data(attachment)
        if any(a.name == MESH_ATTACHMENT for a in self._attachments):
            self.object_mesh()

    def _attachment_data(self, attachment: _Attachment) -> bytes:
        what = f"corrupt record: the attachment {attachment.name!r} at byte {attachment.offset}"
        try:
            opcode, body, _ = self._record_at(attachment.offset)
        except _Short:
            raise self._error(f"{what} runs past the end of the file") from None
        if opcode != _OP_ATTACHMENT:
            raise self._error(f"{what} is not there (the index is damaged)")
        try:
            name, _, size = self._attachment_header(body)
        except _Corrupt:
            raise self._error(f"{what} is damaged") from None
        start = 16 + 4 + len(name.encode()) + 4 + len(attachment.media_type.encode()) + 8
        if start + size + 4 != len(body):
            raise self._error(f"{what} is damaged (its lengths do not add up)")
        (crc,) = struct.unpack_from("<I", body, start + size)
        if crc and zlib.crc32(body[:-4]) != crc:
            raise self._error(f"{what} is damaged (CRC mismatch)")
        return body[start:start + size]

    def attachment(self, name: str) -> bytes | None:
        """The bytes of the first attachment called ``name`` (CRC checked), or None."""
        for attachment in self._attachments:
            if attachment.name == name:
                return self._attachment_data(attachment)
        return None

    def object_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(vertices (V, 3) float64 metres, faces (T, 3) int64) of the "object.ply" attachment, or None."""
        for attachment in self._attachments:
            if attachment.name == MESH_ATTACHMENT:
                data = self._attachment_data(attachment)
                try:
                    return parse_ply(data, f"attachment {MESH_ATTACHMENT!r}")
                except InvalidInputError as exc:
                    raise self._error(str(exc)) from None
        return None

    def __len__(self) -> int:
        return self.frame_count

    def close(self) -> None:
        """Close the file; frames can no longer be read."""
        self._cache.clear()
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return (f"<Recording {self.path}: {getattr(self, 'frame_count', '?')} frames, "
                f"{'%dx%d' % self.resolution if hasattr(self, 'resolution') else '?'}>")


def _format_order(topics) -> list:
    """Topics in the order of the spec's channel table, other topics after them by name."""
    order = list(SCHEMAS)
    return sorted(topics, key=lambda t: (order.index(t) if t in order else len(order), t))


_SUMMARY_PROBLEMS = {"bad footer": "its footer is damaged", "bad summary crc": "summary CRC mismatch",
                     "bad summary": "a summary record is damaged", "no chunk index": "it lists no chunk"}


def _frames_text(frames: list) -> str:
    if not frames:
        return "unknown frames"
    if len(frames) == 1:
        return f"frame {frames[0]}"
    return f"frames {frames[0]}-{frames[-1]}"


def write_derived(in_path, out_path, per_frame, count: int, start: int = 0, source: str = "",
                  keep_color: bool = True, mesh=None, attachments=(), what: str = "result"):
    """Write a result computed from a recording (a tracked object, a tracked hand) as a recording.

    The input's calibration and /camera/depth (a required channel of
    ``shared/spec/recording.md``) and, unless ``keep_color`` is False, its
    /camera/color are copied for frames ``start .. start + count``; frame ``i``
    of the output also gets the ``write_frame`` keyword arguments
    ``per_frame(i)`` returns (e.g. ``hand_segments``, ``object_pose``). ``mesh``
    (vertices, faces) is attached as "object.ply", ``attachments`` are (name,
    media type, bytes). Written to a temporary file beside ``out_path`` and
    renamed when complete, so an existing file is replaced only by a complete
    one. A generator yielding (step, total, label).
    """
    import os

    target = Path(out_path)
    if not target.parent.is_dir():
        raise ExportError(f"{out_path}: the folder {target.parent} does not exist; create it or "
                          f"choose another path")
    if target.exists() and target.resolve() == Path(in_path).resolve():
        raise ExportError(f"{out_path}: is the input recording; choose another output file")
    temporary = target.with_name(f".{target.name}.tmp")
    try:
        with open_recording(in_path) as recording:
            with RecordingWriter(str(temporary), recording.calibration, hand_side=recording.hand_side,
                                 source=source or f"HOI Animator {what} of {in_path}",
                                 ground_truth=False) as writer:
                if mesh is not None:
                    writer.attach_object_mesh(np.asarray(mesh[0]), np.asarray(mesh[1]))
                for name, media_type, data in attachments:
                    writer.attach(name, media_type, data)
                for i, frame in enumerate(recording.iter_frames(start, start + count)):
                    writer.write_frame(frame.timestamp_ns, frame.depth,
                                       color=frame.color if keep_color else None, **per_frame(i))
                    yield i + 1, count, f"writing frame {start + i}"
        os.replace(temporary, target)
    except OSError as exc:
        raise ExportError(f"{out_path}: cannot be written ({exc.strerror or exc})") from None
    finally:
        if temporary.exists():
            temporary.unlink()


def open_recording(path) -> Recording:
    """Open a recording for streaming; a context manager (``with open_recording(p) as rec:``).

    Reads the summary and message indexes (or, without them, scans the file
    once, one chunk at a time), checks the channels, the metadata, that every
    message pairs with a depth image by timestamp, the calibration, and frame 0.
    Raises RecordingError naming the file (and topic, frame); warnings (e.g. a
    cut file) are RecordingWarnings, also kept in ``Recording.warnings``.
    """
    recording = Recording(path)
    for text in recording.warnings:
        warnings.warn(text, RecordingWarning, stacklevel=2)
    return recording


__all__ = ["CameraCalibration", "Frame", "Recording", "RecordingWriter", "open_recording",
           "parse_ply", "ply_bytes", "SCHEMAS", "FRAME_TOPICS", "REQUIRED_TOPICS", "FORMAT_VERSION",
           "METADATA_NAME", "MESH_ATTACHMENT", "CALIBRATION", "DEPTH", "COLOR", "OBJECT_POSE",
           "ARTICULATION", "HAND_SEGMENTS", "HAND_KEYPOINTS", "HAND_JOINTS",
           "HAND_TRACKING", "ANATOMY_ATTACHMENT", "write_derived", "ANATOMY_MEDIA_TYPE"]
