"""Bad recordings: each gives the spec's clear error or warning (file, topic, frame), and
``hoi info`` shows it as one line without a traceback."""

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from core.errors import RecordingError, RecordingWarning
from core.recording import CameraCalibration, RecordingWriter, open_recording

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"
W, H = 64, 48
T0, PERIOD = 1_000_000_000, 33_333_333
MAGIC = b"\x89MCAP0\r\n"


def hoi(*args):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True)


def calibration():
    return CameraCalibration.from_intrinsics(60.0, 60.0, 31.5, 23.5, W, H)


def good_recording(path, frames=8, chunk_size=12_000, seed=1):
    """Every channel, one chunk per frame (each frame is about 17 kB)."""
    rng = np.random.default_rng(seed)
    with RecordingWriter(path, calibration(), source="bad-file tests", chunk_size=chunk_size) as w:
        for i in range(frames):
            pose = np.eye(4)
            pose[:3, 3] = [0.0, 0.0, 0.5 + 0.01 * i]
            w.write_frame(T0 + i * PERIOD, rng.uniform(0.4, 1.2, (H, W)),
                          rng.integers(0, 256, (H, W, 3), dtype=np.uint8), object_pose=pose,
                          articulation={"lid": 0.1 * i}, hand_segments=np.tile(np.eye(4), (16, 1, 1)),
                          hand_keypoints=rng.normal(0, 0.05, (21, 3)), hand_joints={"index_mcp_flex": 0.2})
        w.attach_object_mesh(np.eye(3), [[0, 1, 2]])
    return path


def raw_recording(path, frames=3, calibration_message=True, depth=True, depth_encoding="16UC1",
                  depth_values=None, color=False, color_size=(W, H), color_shift_ns=0, duplicate=None,
                  own_stamp_shift=None, metadata=None, depth_schema=None, depth_size=(W, H)):
    """A recording written message by message (bypassing RecordingWriter's checks).

    depth_encoding : str, or a function of the frame index
    duplicate : topic whose message of frame 1 is written twice
    own_stamp_shift : (topic, frame, ns) added to that message's own timestamp only
    depth_schema : a protobuf class to write /camera/depth with instead of RawImage
    """
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as Cal
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    def stamp(ns):
        return Timestamp(seconds=ns // 10 ** 9, nanos=ns % 10 ** 9)

    def shifted(topic, i, t):
        if own_stamp_shift and own_stamp_shift[:2] == (topic, i):
            return t + own_stamp_shift[2]
        return t

    with open(path, "wb") as stream, Writer(stream, chunk_size=20_000) as w:
        meta = {"format_version": "1", "hand_side": "right", "source": "raw", "ground_truth": "false"}
        if metadata is not False:
            w.add_metadata("hoi.recording", dict(meta, **(metadata or {})))
        for i in range(frames):
            t = T0 + i * PERIOD
            if calibration_message and i == 0:
                w.write_message("/camera/calibration", Cal(
                    timestamp=stamp(shifted("/camera/calibration", i, t)), frame_id="camera", width=W,
                    height=H, K=[60, 0, 31.5, 0, 60, 23.5, 0, 0, 1]), log_time=t, publish_time=t)
            if depth:
                enc = depth_encoding(i) if callable(depth_encoding) else depth_encoding
                if depth_schema is not None:
                    msg = depth_schema(timestamp=stamp(t), frame_id="camera", format="png", data=b"x")
                elif enc == "32FC1":
                    values = depth_values if depth_values is not None else np.full((H, W), 0.8, np.float32)
                    msg = RawImage(timestamp=stamp(shifted("/camera/depth", i, t)), frame_id="camera",
                                   width=W, height=H, encoding=enc, step=4 * W,
                                   data=values.astype("<f4").tobytes())
                else:
                    bpp = {"16UC1": 2, "mono8": 1, "8UC1": 1}.get(enc, 2)
                    dw, dh = depth_size
                    msg = RawImage(timestamp=stamp(shifted("/camera/depth", i, t)), frame_id="camera",
                                   width=dw, height=dh, encoding=enc, step=bpp * dw,
                                   data=np.full((dh, dw * bpp), 3, np.uint8).tobytes())
                for _ in range(2 if duplicate == "/camera/depth" and i == 1 else 1):
                    w.write_message("/camera/depth", msg, log_time=t, publish_time=t)
            if color:
                cw, ch = color_size
                tc = t + color_shift_ns
                msg = RawImage(timestamp=stamp(shifted("/camera/color", i, tc)), frame_id="camera",
                               width=cw, height=ch, encoding="rgb8", step=3 * cw,
                               data=np.zeros((ch, cw, 3), np.uint8).tobytes())
                for _ in range(2 if duplicate == "/camera/color" and i == 1 else 1):
                    w.write_message("/camera/color", msg, log_time=tc, publish_time=tc)
    return path


def chunk_layout(path):
    """[(start byte, end byte, first log time, last log time)] of the chunks, from mcap's own reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length, c.message_start_time,
             c.message_end_time) for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)]


def open_all(path):
    """Open and decode every frame; the frames' depth images."""
    with open_recording(path) as rec:
        return [f.depth for f in rec.iter_frames()]


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = good_recording(tmp_path_factory.mktemp("good") / "good.mcap")
    return path, path.read_bytes(), chunk_layout(path)


def assert_error(path, message, topic=None, frame=None, when="open"):
    with pytest.raises(RecordingError) as info:
        if when == "open":
            open_recording(path).close()
        else:
            open_all(path)
    assert str(info.value) == message
    assert info.value.path == str(path) and info.value.topic == topic and info.value.frame == frame
    result = hoi("info", path)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr == f"hoi info: error: {message}\n"
    return info.value


# --- empty, not MCAP ---------------------------------------------------------

def test_empty_file(tmp_path):
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    assert_error(path, f"{path}: empty file (0 bytes), not an MCAP recording")


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n" + bytes(100), b"depth,color\n1,2\n", b"\x89MC"])
def test_not_an_mcap_file(tmp_path, content):
    path = tmp_path / "other.mcap"
    path.write_bytes(content)
    if content == b"\x89MC":
        message = f"{path}: truncated at byte 3, inside the MCAP magic; no frame can be read"
    else:
        message = f"{path}: not an MCAP file (it starts with {content[:8]!r}, not the MCAP magic {MAGIC!r})"
    assert_error(path, message)


# --- cut at an arbitrary byte ------------------------------------------------

def cut_positions(data, layout):
    """Inside chunk headers, chunk data, right at chunk ends, inside message indexes, inside the summary."""
    (s0, e0, _, _), (s1, e1, _, _), (s2, e2, _, _), (s3, e3, _, _) = layout[:4]
    start_last, end_last = layout[-1][:2]
    return sorted({e0, e0 + 7, s1 + 12, s1 + 30, (s1 + e1) // 2, e2 - 1, e2 + 20, s3 + 9, (s3 + e3) // 2,
                   end_last - 3, end_last + 40, len(data) - 200, len(data) - 40, len(data) - 1})


def test_cut_file_yields_its_complete_frames_with_a_warning(tmp_path, good):
    path, data, layout = good
    with open_recording(path) as rec:
        reference = [f.depth for f in rec.iter_frames()]
    times = [T0 + i * PERIOD for i in range(len(reference))]
    for cut in cut_positions(data, layout):
        cut_path = tmp_path / f"cut_{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        # a frame is complete when every chunk holding its timestamp ends before the cut
        complete = 0
        for t in times:
            if all(end <= cut for _, end, first, last in layout if first <= t <= last):
                complete += 1
            else:
                break
        with pytest.warns(RecordingWarning) as caught:
            rec = open_recording(cut_path)
        with rec:
            assert rec.frame_count == complete, cut
            frames = list(rec.iter_frames())
            assert [f.index for f in frames] == list(range(complete))
            for got, want in zip(frames, reference):
                np.testing.assert_array_equal(got.depth, want)
            assert frames[-1].color is not None and frames[-1].hand_joints is not None
            assert len(rec.warnings) == 1 and [str(w.message) for w in caught] == rec.warnings
            text = rec.warnings[0]
        inside = [start for start, end, _, _ in layout if start < cut < end]
        if cut >= layout[-1][1] + 9 and complete == len(times) and not inside:
            if cut > len(data) - 300:   # inside the summary section, after the data end
                assert text == (f"{cut_path}: truncated at byte {cut}, inside its summary section after the "
                                f"data end, so it has no usable index; read by scanning the whole file: all "
                                f"{complete} frames are complete"), text
            continue
        where = f"inside a chunk record that starts at byte {inside[0]}" if inside else ""
        assert text.startswith(f"{cut_path}: truncated at byte {cut}, {where}"), text
        frames = "1 complete frame (frame 0)" if complete == 1 else \
            f"{complete} complete frames (frames 0-{complete - 1})"
        assert f"(cut short or never finished: no summary, no index); read by scanning: {frames}" in text, text
        if text.endswith("is left out"):
            assert f"the incomplete frame {complete} at {times[complete]} ns after them (only " in text
        result = hoi("info", cut_path)
        assert result.returncode == 0 and f"  frames       {complete}\n" in result.stdout
        assert f"    warning: {text}" in result.stdout and "Traceback" not in result.stderr


def test_cut_before_the_first_complete_frame(tmp_path, good):
    path, data, layout = good
    cut_path = tmp_path / "cut_early.mcap"
    cut_path.write_bytes(data[:layout[0][0] + 100])
    assert_error(cut_path, f"{cut_path}: truncated at byte {layout[0][0] + 100}, inside a chunk record that "
                           f"starts at byte {layout[0][0]} (cut short or never finished: no summary, no "
                           f"index); read by scanning: no complete frame comes before that point",
                 topic="/camera/depth", frame=0)
    cut_path.write_bytes(data[:20])
    assert_error(cut_path, f"{cut_path}: truncated at byte 20, inside the MCAP header; no frame can be read")


# --- flipped bytes inside a chunk --------------------------------------------

@pytest.mark.parametrize("which, delta", [(0, 300), (2, 120), (2, 2000), (-1, 500)])
def test_flipped_bytes_inside_a_chunk(tmp_path, good, which, delta):
    path, data, layout = good
    start, end, first, last = layout[which]
    damaged = bytearray(data)
    at = min(start + delta, end - 20)
    damaged[at:at + 8] = bytes(b ^ 0xA5 for b in damaged[at:at + 8])
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(damaged))
    frames = sorted({(t - T0) // PERIOD for t in (first, last)})
    with pytest.raises(RecordingError) as info:
        open_all(bad)
    text = str(info.value)
    assert text.startswith(f"{bad}: corrupt record: the chunk at byte {start} cannot be read ("), text
    assert ("CRC mismatch" in text or "zstd decompression failed" in text), text
    span = f"frame {frames[0]}" if len(frames) == 1 else f"frames {frames[0]}-{frames[-1]}"
    assert text.endswith(f" of {span}, which cannot be read (the file is damaged)"), text
    assert info.value.frame == frames[0] and info.value.topic.startswith("/")
    assert info.value.topic in text
    if which != 0:   # the frames in intact chunks before it still read, by index
        with open_recording(bad) as rec:
            for i in range(frames[0]):
                rec.frame(i)
    result = hoi("info", bad)
    assert result.returncode == 2 and result.stderr == f"hoi info: error: {text}\n"


# --- channels, encodings, sizes, timestamps ---------------------------------

def test_missing_calibration(tmp_path):
    path = raw_recording(tmp_path / "nocal.mcap", calibration_message=False)
    assert_error(path, f"{path}: missing required channel /camera/calibration (foxglove.CameraCalibration): "
                       f"a recording needs the camera intrinsics", topic="/camera/calibration")


def test_missing_depth(tmp_path):
    path = raw_recording(tmp_path / "nodepth.mcap", depth=False)
    assert_error(path, f"{path}: missing required channel /camera/depth (foxglove.RawImage): a recording "
                       f"needs the depth images", topic="/camera/depth")


def test_depth_with_another_schema(tmp_path):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    path = raw_recording(tmp_path / "schema.mcap", depth_schema=CompressedImage)
    assert_error(path, f"{path}: /camera/depth has schema 'foxglove.CompressedImage' (protobuf encoding, "
                       f"messages 'protobuf'); the format needs foxglove.RawImage in protobuf",
                 topic="/camera/depth")


def test_unknown_depth_encoding(tmp_path):
    path = raw_recording(tmp_path / "mono8.mcap", depth_encoding=lambda i: "mono8" if i == 2 else "16UC1")
    with open_recording(path) as rec:     # frames 0 and 1 are fine
        rec.frame(1)
    assert_error(path, f"{path}: unknown depth encoding 'mono8' on /camera/depth at frame 2; expected "
                       f"16UC1 or 32FC1", topic="/camera/depth", frame=2, when="read")
    first = raw_recording(tmp_path / "bgr.mcap", depth_encoding="bgr8")
    assert_error(first, f"{first}: unknown depth encoding 'bgr8' on /camera/depth at frame 0; expected "
                        f"16UC1 or 32FC1", topic="/camera/depth", frame=0)


def test_32fc1_depth_in_metres_is_read(tmp_path):
    depth = np.full((H, W), 0.75, dtype=np.float32)
    depth[0, 0], depth[0, 1] = 0.0, np.nan
    path = raw_recording(tmp_path / "f32.mcap", frames=1, depth_encoding="32FC1", depth_values=depth)
    with open_recording(path) as rec:
        got = rec.frame(0).depth
    assert got.dtype == np.float32 and np.isnan(got[0, 0]) and np.isnan(got[0, 1])
    np.testing.assert_array_equal(got[1:], depth[1:])
    depth[5, 5] = -1.0
    path = raw_recording(tmp_path / "neg.mcap", frames=1, depth_encoding="32FC1", depth_values=depth)
    assert_error(path, f"{path}: /camera/depth image of frame 0 has 1 negative or infinite 32FC1 depths",
                 topic="/camera/depth", frame=0)


def test_color_size_differs_from_depth(tmp_path):
    path = raw_recording(tmp_path / "color.mcap", color=True, color_size=(32, 24))
    assert_error(path, f"{path}: /camera/color image of frame 0 is 32x24, not the depth image's 64x48 "
                       f"(color must be registered to depth)", topic="/camera/color", frame=0)


def test_depth_size_differs_from_calibration(tmp_path):
    path = raw_recording(tmp_path / "depth.mcap", depth_size=(32, 24))
    assert_error(path, f"{path}: /camera/depth image of frame 0 is 32x24, not the calibration's 64x48",
                 topic="/camera/depth", frame=0)


def test_color_without_depth_at_its_timestamp(tmp_path):
    path = raw_recording(tmp_path / "async.mcap", color=True, color_shift_ns=1_000_000)
    assert_error(path, f"{path}: timestamps do not pair: /camera/color has a message at {T0 + 1_000_000} ns "
                       f"with no /camera/depth image at that timestamp (after frame 0 at {T0} ns); every "
                       f"message of a frame carries the frame's timestamp", topic="/camera/color", frame=0)


@pytest.mark.parametrize("topic", ["/camera/depth", "/camera/color"])
def test_duplicated_timestamps(tmp_path, topic):
    path = raw_recording(tmp_path / "dup.mcap", color=True, duplicate=topic)
    assert_error(path, f"{path}: timestamps do not pair: {topic} has two messages at {T0 + PERIOD} ns "
                       f"(frame 1); a frame has one message per topic", topic=topic, frame=1)


def test_own_timestamp_differs_from_log_time(tmp_path):
    path = raw_recording(tmp_path / "stamp.mcap", color=True, own_stamp_shift=("/camera/color", 2, 5))
    with open_recording(path) as rec:
        rec.frame(1)
    t = T0 + 2 * PERIOD
    assert_error(path, f"{path}: timestamps do not pair: the /camera/color message of frame 2 is logged at "
                       f"{t} ns but carries timestamp {t + 5} ns; both must be the frame's timestamp",
                 topic="/camera/color", frame=2, when="read")


def test_metadata_problems(tmp_path):
    path = raw_recording(tmp_path / "v2.mcap", metadata={"format_version": "2"})
    assert_error(path, f"{path}: recording format version '2'; this HOI Animator reads version 1")
    path = raw_recording(tmp_path / "side.mcap", metadata={"hand_side": "both"})
    assert_error(path, f"{path}: metadata hand_side must be 'right' or 'left', not 'both'")
    path = raw_recording(tmp_path / "nometa.mcap", metadata=False)
    with pytest.warns(RecordingWarning, match="has no 'hoi.recording' metadata; assuming a right hand"):
        with open_recording(path) as rec:
            assert rec.hand_side == "right" and not rec.ground_truth
    result = hoi("info", path)
    assert result.returncode == 0
    assert f"    warning: {path}: has no 'hoi.recording' metadata; assuming a right hand, not ground truth" \
        in result.stdout


def test_unknown_topics_are_reported_not_skipped_silently(tmp_path, good):
    from foxglove_schemas_protobuf.Log_pb2 import Log

    path = tmp_path / "extra.mcap"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with open_recording(good[0]) as rec:
            frames = list(rec.iter_frames())
    with RecordingWriter(path, calibration()) as w:
        for f in frames:
            w.write_frame(f.timestamp_ns, f.depth)
        w._writer.write_message("/debug/log", Log(message="hello"), log_time=T0, publish_time=T0)
    with pytest.warns(RecordingWarning, match=r"topic /debug/log is not part of the HOI recording format; "
                                              r"its 1 messages are not read"):
        open_recording(path).close()


def test_no_traceback_for_any_bad_file(tmp_path, good):
    """hoi info on a garbage variety: exit 2 and one line, never a traceback."""
    path, data, layout = good
    rng = np.random.default_rng(5)
    for k in range(12):
        damaged = bytearray(data)
        at = int(rng.integers(8, len(data) - 8))
        damaged[at:at + 4] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()
        bad = tmp_path / f"garbage_{k}.mcap"
        bad.write_bytes(bytes(damaged))
        result = hoi("info", bad)
        assert "Traceback" not in result.stderr, (at, result.stderr)
        assert result.returncode in (0, 2), (at, result.stderr)
        if result.returncode == 2:
            assert result.stderr.count("\n") == 1 and result.stderr.startswith(f"hoi info: error: {bad}: ")
