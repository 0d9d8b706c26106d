"""Fuzzing the recording reader (issue #7's bad-input suite): mutated recordings raise only HoiErrors.

A small valid recording (RecordingWriter: 4 frames of 16x12 pixels, every channel, the mesh and
an anatomy attachment, one chunk per frame) is mutated by hypothesis (1250 cases) in five ways:

- truncations at any byte;
- byte flips (1-8 bytes anywhere, or within the first or last 400 bytes: header and metadata,
  summary and footer);
- messages dropped and duplicated, the file re-written with mcap's own writer (chunked or not,
  compressed with zstd, lz4 or not at all, with or without index and summary);
- wrong sizes inside messages: depth and color images whose width, height, step, encoding or
  byte count disagree, calibrations with a wrong K or size, pose lists of the wrong length;
- the object.ply attachment damaged (ascii or binary PLY: header words replaced or dropped,
  lines dropped, cut, bytes flipped); the "hoi.recording" metadata's entries dropped or changed.

Each mutated file goes through everything ``hoi info`` does (open_recording, the description,
``verify``'s decoding of every frame and attachment, the text) plus iteration, indexed frame
access and the mesh; the only exceptions allowed are the project's own (HoiError). Each case
runs under a SIGALRM guard, so a hang fails the case instead of stalling CI. Reproducible:
``derandomize=True`` and no example database (nothing written into the repository).
"""

from __future__ import annotations

import io
import signal
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core import recording as recmod
from core.cli_recording import _describe, _text
from core.errors import HoiError
from core.recording import CameraCalibration, RecordingWriter, open_recording

W, H, FRAMES = 16, 12, 4
T0, PERIOD = 1_000_000_000, 33_333_333
#: seconds one case may take before it counts as a hang (a case takes milliseconds; generous so
#: a loaded CI machine never trips it, it only has to catch a reader that loops forever)
HANG_S = 20

FUZZ = dict(derandomize=True, database=None, deadline=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class Hang(BaseException):
    """A case ran past HANG_S (BaseException: no ``except Exception`` in the reader swallows it)."""


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """(the valid recording's bytes, a scratch path for the mutated files)."""
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / "valid.mcap"
    rng = np.random.default_rng(7)
    cal = CameraCalibration.from_intrinsics(15.0, 15.0, 7.5, 5.5, W, H, distortion=[0.01, 0, 0, 0, 0])
    with RecordingWriter(path, cal, source="fuzz base", chunk_size=1) as writer:   # a chunk per frame
        for i in range(FRAMES):
            pose = np.eye(4)
            pose[:3, 3] = [0.0, 0.0, 0.5 + 0.01 * i]
            writer.write_frame(T0 + i * PERIOD, rng.uniform(0.4, 1.2, (H, W)),
                               rng.integers(0, 256, (H, W, 3), dtype=np.uint8), object_pose=pose,
                               articulation={"lid": 0.1 * i}, hand_segments=np.tile(np.eye(4), (16, 1, 1)),
                               hand_keypoints=rng.normal(0, 0.05, (21, 3)) + [0, 0, 0.5],
                               hand_joints={"index_mcp_flex": 0.2}, hand_tracking={"gap_palm": 0.001})
        writer.attach_object_mesh(np.eye(3), [[0, 1, 2]])
        writer.attach(recmod.ANATOMY_ATTACHMENT, recmod.ANATOMY_MEDIA_TYPE, b'{"format": "hoi.anatomy"}')
    data = path.read_bytes()
    exercise_bytes(data, folder / "check.mcap", allowed=())      # the base itself reads cleanly
    return Base(data, folder / "case.mcap")


class Base(tuple):
    """(bytes of the valid recording, scratch path); a short repr keeps hypothesis's reports short."""

    def __new__(cls, data, path):
        return super().__new__(cls, (data, path))

    def __repr__(self):
        return f"Base(<{len(self[0])} bytes>, {self[1]})"


def _alarm(signum, frame):
    raise Hang(f"a case ran longer than {HANG_S} s")


def exercise(path) -> None:
    """Everything hoi info and a caller do with a recording; raises what the reader raises."""
    with open_recording(path) as rec:
        _text(_describe(rec, checked=False))
        for _ in rec.iter_frames():
            pass
        if rec.frame_count:
            rec.frame(-1)
        for _ in rec.verify():
            pass
        rec.object_mesh()
        rec.attachment(recmod.ANATOMY_ATTACHMENT)
        _text(_describe(rec, checked=True))


def exercise_bytes(data: bytes, path, allowed=(HoiError,)) -> None:
    """Write ``data`` to ``path`` and exercise it under the hang guard; HoiErrors are fine."""
    path.write_bytes(data)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")       # RecordingWarnings for cut files are expected
            exercise(path)
    except allowed:
        pass
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ----------------------------------------------------------------------------
# Re-writing a recording message by message (mcap's own reader and writer)


def read_records(data: bytes):
    """(messages [(topic, schema name, schema data, log time, publish time, bytes)],
    attachments [(name, media type, bytes)], metadata [(name, dict)]) of a valid recording."""
    from mcap.reader import make_reader

    reader = make_reader(io.BytesIO(data))
    messages = [(channel.topic, schema.name, schema.data, m.log_time, m.publish_time, m.data)
                for schema, channel, m in reader.iter_messages(log_time_order=False)]
    attachments = [(a.name, a.media_type, a.data) for a in reader.iter_attachments()]
    metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    return messages, attachments, metadata


def write_records(messages, attachments, metadata, chunked=True, compression="zstd", index=True,
                  summary_offsets=True, chunk_size=4000) -> bytes:
    from mcap.writer import CompressionType, IndexType, Writer

    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=chunk_size, use_chunking=chunked,
                    compression={"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                 "none": CompressionType.NONE}[compression],
                    index_types=IndexType.ALL if index else IndexType.NONE,
                    use_summary_offsets=summary_offsets)
    writer.start(profile="", library="fuzz")
    schemas, channels = {}, {}
    for name, values in metadata:
        writer.add_metadata(name, values)
    for topic, schema_name, schema_data, log_time, publish_time, payload in messages:
        if schema_name not in schemas:
            schemas[schema_name] = writer.register_schema(schema_name, "protobuf", schema_data)
        if topic not in channels:
            channels[topic] = writer.register_channel(topic, "protobuf", schemas[schema_name])
        writer.add_message(channels[topic], log_time, payload, publish_time)
    for name, media_type, payload in attachments:
        writer.add_attachment(0, 0, name, media_type, payload)
    writer.finish()
    return stream.getvalue()


@st.composite
def layouts(draw):
    """How a re-written file is laid out (kwargs of write_records)."""
    return dict(chunked=draw(st.booleans()), compression=draw(st.sampled_from(["zstd", "lz4", "none"])),
                index=draw(st.booleans()), summary_offsets=draw(st.booleans()),
                chunk_size=draw(st.sampled_from([1, 1500, 4000, 1 << 20])))


# ----------------------------------------------------------------------------
# The properties


@settings(max_examples=250, **FUZZ)
@given(cut=st.integers(0, 2 ** 20))
def test_truncations_raise_only_hoi_errors(base, cut):
    data, path = base
    exercise_bytes(data[:cut % len(data)], path)


@settings(max_examples=300, **FUZZ)
@given(region=st.sampled_from(["anywhere", "start", "end"]),
       flips=st.lists(st.tuples(st.integers(0, 2 ** 20), st.integers(1, 255)), min_size=1, max_size=8))
def test_byte_flips_raise_only_hoi_errors(base, region, flips):
    """Flips anywhere, or within the first or last 400 bytes (header and metadata; summary,
    footer and the records' lengths and opcodes there are denser than in the image data)."""
    data, path = base
    mutated = bytearray(data)
    lo, hi = {"anywhere": (0, len(data)), "start": (0, 400), "end": (len(data) - 400, len(data))}[region]
    for where, xor in flips:
        mutated[lo + where % (hi - lo)] ^= xor
    exercise_bytes(bytes(mutated), path)


@settings(max_examples=250, **FUZZ)
@given(layout=layouts(), edits=st.lists(
    st.tuples(st.sampled_from(["drop", "duplicate", "move"]), st.integers(0, 255), st.integers(0, 255)),
    min_size=1, max_size=6),
       drop_attachments=st.booleans(), drop_metadata=st.booleans(),
       meta_edit=st.none() | st.tuples(st.sampled_from(["format_version", "hand_side", "ground_truth", "source"]),
                                       st.none() | st.sampled_from(["", "2", "1 ", "left", "both", "true",
                                                                     "TRUE", "\x00", "1" * 200])))
def test_dropped_and_duplicated_messages_raise_only_hoi_errors(base, layout, edits, drop_attachments,
                                                               drop_metadata, meta_edit):
    """Messages dropped, duplicated (the copy at the same or another place) or moved, the
    metadata's entries dropped or changed, then the file re-written with mcap's writer in one of
    several layouts."""
    data, path = base
    messages, attachments, metadata = read_records(data)
    if meta_edit is not None:
        key, value = meta_edit
        for _, values in metadata:
            if value is None:
                values.pop(key, None)
            else:
                values[key] = value
    for kind, which, where in edits:
        if not messages:
            break
        i = which % len(messages)
        if kind == "drop":
            del messages[i]
        elif kind == "duplicate":
            messages.insert(where % (len(messages) + 1), messages[i])
        else:
            messages.insert(where % len(messages), messages.pop(i))
    exercise_bytes(write_records(messages, [] if drop_attachments else attachments,
                                 [] if drop_metadata else metadata, **layout), path)


def _mutate_image(msg, field, value):
    if field == "data":
        msg.data = msg.data[:value] if value >= 0 else msg.data + b"\0" * -value
    else:
        setattr(msg, field, value)


# (field, values) of a RawImage: sizes that disagree with the calibration, each other and the data
IMAGE_EDITS = st.one_of(
    st.tuples(st.just("width"), st.sampled_from([0, 1, W - 1, W + 1, H, 2 * W, 2 ** 31, 2 ** 32 - 1])),
    st.tuples(st.just("height"), st.sampled_from([0, 1, H - 1, H + 1, W, 2 * H, 2 ** 31, 2 ** 32 - 1])),
    st.tuples(st.just("step"), st.sampled_from([0, 1, W, 2 * W - 1, 2 * W + 1, 3 * W, 4 * W, 2 ** 32 - 1])),
    st.tuples(st.just("encoding"), st.sampled_from(["", "16UC1", "32FC1", "rgb8", "mono8", "bgr8", "8UC1",
                                                   "16uc1", "32FC1\0", "rgb8 "])),
    st.tuples(st.just("data"), st.sampled_from([0, 1, W, 2 * W * H - 1, 2 * W * H // 2, -1, -W, -2 * W * H])),
)
CALIBRATION_EDITS = st.one_of(
    st.tuples(st.just("width"), st.sampled_from([0, W - 1, W + 1, 2 ** 32 - 1])),
    st.tuples(st.just("height"), st.sampled_from([0, H - 1, H + 1, 2 ** 32 - 1])),
    st.tuples(st.just("K"), st.sampled_from([(), (1.0,) * 8, (1.0,) * 10, (0.0,) * 9, (float("nan"),) * 9,
                                            (-15, 0, 7.5, 0, 15, 5.5, 0, 0, 1), (1e308, 0, 0, 0, 1e308, 0, 0, 0, 1)])),
    st.tuples(st.just("D"), st.sampled_from([(), (float("inf"),), (0.0,) * 14])),
    st.tuples(st.just("frame_id"), st.sampled_from(["", "world", "camera\0"])),
)


@settings(max_examples=250, **FUZZ)
@given(layout=layouts(), edits=st.lists(st.tuples(
    st.sampled_from([recmod.DEPTH, recmod.COLOR, recmod.CALIBRATION, recmod.HAND_SEGMENTS,
                     recmod.HAND_KEYPOINTS]),
    st.integers(0, FRAMES - 1), IMAGE_EDITS, CALIBRATION_EDITS, st.integers(0, 40)), min_size=1, max_size=3))
def test_wrong_sizes_raise_only_hoi_errors(base, layout, edits):
    """Image, calibration and pose-list sizes that disagree, written as valid protobuf messages."""
    data, path = base
    pb = recmod._pb()
    messages, attachments, metadata = read_records(data)
    for topic, frame, image_edit, calibration_edit, poses in edits:
        found = [i for i, m in enumerate(messages) if m[0] == topic]
        if not found:
            continue
        i = found[min(frame, len(found) - 1)]
        record = list(messages[i])
        msg = pb[recmod.SCHEMAS[topic]].FromString(record[5])
        if topic in (recmod.DEPTH, recmod.COLOR):
            _mutate_image(msg, *image_edit)
        elif topic == recmod.CALIBRATION:
            field, value = calibration_edit
            if field in ("K", "D"):
                getattr(msg, field)[:] = value
            else:
                setattr(msg, field, value)
        else:
            del msg.poses[min(poses, len(msg.poses)):]
            while len(msg.poses) < poses:
                msg.poses.add().orientation.w = 1.0
        record[5] = msg.SerializeToString()
        messages[i] = tuple(record)
    exercise_bytes(write_records(messages, attachments, metadata, **layout), path)


def test_the_harness_catches_foreign_errors_and_hangs(base, monkeypatch):
    """The guard itself: a non-HoiError escapes, a reader that loops forever is stopped."""
    import sys
    import time

    data, path = base
    module = sys.modules[__name__]

    def broken(_path):
        raise ValueError("not one of the project's errors")

    monkeypatch.setattr(module, "open_recording", broken)
    with pytest.raises(ValueError):
        exercise_bytes(data, path)

    def endless(_path):
        while True:
            time.sleep(0.01)

    monkeypatch.setattr(module, "open_recording", endless)
    monkeypatch.setattr(module, "HANG_S", 0.2)
    with pytest.raises(Hang):
        exercise_bytes(data, path)


def ascii_ply(vertices, faces) -> bytes:
    header = ("ply\nformat ascii 1.0\ncomment fuzz\n"
              f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = [" ".join(f"{c:g}" for c in v) for v in vertices] + ["3 " + " ".join(map(str, f)) for f in faces]
    return (header + "\n".join(rows) + "\n").encode("ascii")


PLY_WORDS = ["x", "-1", "3.5", "nan", "inf", "", "list", "uchar", "float", "int", "99999999999", "0", "3",
             "vertex", "face", "property", "element", "end_header", "binary_big_endian", "ascii", "4"]


@settings(max_examples=200, **FUZZ)
@given(binary=st.booleans(), edits=st.lists(st.tuples(
    st.sampled_from(["word", "drop word", "drop line", "cut", "flip"]), st.integers(0, 2 ** 16),
    st.integers(0, 2 ** 16), st.sampled_from(PLY_WORDS)), min_size=1, max_size=4))
def test_mesh_attachments_raise_only_hoi_errors(base, binary, edits):
    """The object.ply attachment (ascii or binary PLY) with header words replaced or dropped,
    lines dropped, the file cut or its bytes flipped."""
    data, path = base
    messages, attachments, metadata = read_records(data)
    vertices, faces = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]), [[0, 1, 2], [0, 2, 3]]
    ply = recmod.ply_bytes(vertices, np.array(faces)) if binary else ascii_ply(vertices, faces)
    for kind, where, which, word in edits:
        end = ply.find(b"end_header") + len(b"end_header\n")
        lines = ply[:end].split(b"\n") if binary else ply.split(b"\n")
        line = where % len(lines)
        if kind == "word" or kind == "drop word":
            words = lines[line].split(b" ")
            i = which % len(words)
            words[i:i + 1] = [] if kind == "drop word" else [word.encode()]
            lines[line] = b" ".join(words)
        elif kind == "drop line":
            del lines[line]
        joined = b"\n".join(lines)
        ply = joined + (ply[end:] if binary else b"")
        if kind == "cut":
            ply = ply[:where % (len(ply) + 1)]
        elif kind == "flip" and ply:
            flipped = bytearray(ply)
            flipped[where % len(ply)] ^= (which % 255) + 1
            ply = bytes(flipped)
    attachments = [(n, m, ply if n == recmod.MESH_ATTACHMENT else d) for n, m, d in attachments]
    exercise_bytes(write_records(messages, attachments, metadata), path)


def test_the_mesh_damage_the_fuzzing_found_is_named():
    """What the attachment fuzzing found in parse_ply (each raised IndexError or ValueError)."""
    from core.errors import InvalidInputError

    vertices, faces = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]), [[0, 1, 2]]
    good = ascii_ply(vertices, faces)
    cases = {
        b"3 0 1 2\n": (b"3 0 1 x\n", "PLY faces with vertex indices that are not whole numbers"),
        b"property float x\n": (b"property\n", "unreadable PLY header line 'property'"),
    }
    for old, (new, message) in cases.items():
        with pytest.raises(InvalidInputError, match=f"attachment 'object.ply': {message}"):
            recmod.parse_ply(good.replace(old, new), "attachment 'object.ply'")
    twice = recmod.ply_bytes(vertices, np.array(faces)).replace(b"property float y", b"property float x")
    with pytest.raises(InvalidInputError, match="unreadable PLY properties of element vertex"):
        recmod.parse_ply(twice, "attachment 'object.ply'")
    assert recmod.parse_ply(good)[1].tolist() == faces
