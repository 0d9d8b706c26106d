"""core.fbxmotion and the checks of ``hoi fbx-import`` that need no Blender (issue #8).

The Blender side (Blender's importer, real FBX files, the child process) is tested in
tests/blender/test_fbx_import.py; here the conversion's mathematics on synthetic bones whose axes
and rolls are unlike our segments', and the refusals that happen before Blender starts.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.anatomy import default_anatomy
from core.errors import FileFormatError, InvalidInputError, MappingFileError
from core.fbxmotion import (
    FBX_MAGIC, check_fbx_file, hand_motion, has_bind_pose, load_mapping, rigid_part, segments_from_bones, timestamps_ns,
    write_motion_recording,
)
from core.handmodel import JOINT_HAS_DOF, SEGMENT_NAMES, angles_from_dict
from core.kinematics import HandPose, forward_kinematics, keypoints_from_segments
from core.recording import open_recording
from core.transforms import make_transform

ROOT = Path(__file__).resolve().parents[2]


def random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1).reshape(n, 3, 3)


def foreign_bones(rng, side="right", frames=6):
    """A hand whose rest pose is curled, bones rotated arbitrarily against our segments, over F frames.

    Returns (rest keypoints (21, 3), rest bones (16, 4, 4), posed bones (F, 16, 4, 4), the true angles
    (F, 15, 3), the rest angles (15, 3), the palm poses (F, 4, 4)); bones carry a scale of 0.01 (a
    centimetre rig) to check that only their rigid part counts.
    """
    anatomy = default_anatomy(side)
    rest_angles = np.zeros((15, 3))
    rest_angles[:, 0] = rng.uniform(0.05, 0.3, 15)           # slightly curled
    rest_angles[[0, 3, 12], 1] = [-0.3, -0.1, 0.15]          # spread; twist 0 (not observable at rest)
    rest_palm = make_transform(random_rotations(rng, 1)[0], [0.2, -0.1, 1.3])
    rest_segments = forward_kinematics(anatomy, HandPose(rest_palm, rest_angles))
    offset = make_transform(random_rotations(rng, 16), rng.normal(0, 0.01, (16, 3)))  # axes, rolls, heads
    rest_bones = rest_segments @ offset
    angles = rest_angles + rng.uniform(-0.4, 0.4, (frames, 15, 3)) * np.array([1.0, 0.5, 0.2])
    palm = make_transform(random_rotations(rng, frames), rng.normal(0, 0.1, (frames, 3)))
    segments = forward_kinematics(anatomy, HandPose(palm, angles))
    bones = segments @ offset
    bones[..., :3, :3] *= 0.01
    rest_kp = keypoints_from_segments(anatomy, rest_segments)
    return rest_kp, rest_bones, bones, angles, rest_angles, palm


def test_bones_of_any_axes_and_rest_pose_give_our_joint_angles():
    rng = np.random.default_rng(3)
    rest_kp, rest_bones, bones, angles, rest_angles, palm = foreign_bones(rng)
    motion = hand_motion(rest_kp, rest_bones, bones, np.arange(1, 7), "right")
    assert np.abs(motion.rest_angles - rest_angles).max() < 1e-9
    assert np.abs(motion.angles - angles).max() < 1e-9
    assert np.abs(motion.pose.palm - palm).max() < 1e-9
    assert np.all(motion.pose.root_offsets == 0.0)
    assert np.abs(motion.anatomy.rest_keypoints - default_anatomy().rest_keypoints).max() < 1e-9
    assert motion.segments.shape == (6, 16, 4, 4) and motion.keypoints.shape == (6, 21, 3)


def test_rectified_anatomy_keeps_the_angles():
    """--rectify: Hamilton & Dunsmuir's proportions move the joints, the orientations stay."""
    from core.anatomy import HAMILTON_DUNSMUIR_RATIO

    rng = np.random.default_rng(7)
    rest_kp, rest_bones, bones, angles, _, _ = foreign_bones(rng, frames=2)
    rest_kp = rest_kp.copy()
    rest_kp[8] += (rest_kp[8] - rest_kp[7]) * 0.3  # a longer index fingertip than the proportions allow
    motion = hand_motion(rest_kp, rest_bones, bones, [0, 1], "right", rectify=True)
    lengths = motion.anatomy.segment_lengths
    assert abs(lengths[5] / lengths[6] - HAMILTON_DUNSMUIR_RATIO["index"]) < 1e-9
    assert abs(lengths[4] - lengths[5] - lengths[6]) < 1e-9
    assert motion.fit_residual.max() > 1e-3  # the joints moved
    assert np.abs(motion.angles - angles).max() < 1e-6


def test_left_hand_and_the_carry_formula():
    rng = np.random.default_rng(4)
    rest_kp, rest_bones, bones, angles, _, _ = foreign_bones(rng, "left", frames=3)
    motion = hand_motion(rest_kp, rest_bones, bones, [0, 1, 2], "left")
    assert np.abs(motion.angles - angles).max() < 1e-9
    # every segment keeps its place on its bone: inverse(B(t)) S(t) is the same on every frame
    from core.transforms import invert_transform
    carried = invert_transform(rigid_part(bones)) @ motion.segments
    assert np.abs(carried - carried[:1]).max() < 1e-9
    assert np.abs(segments_from_bones(carried[0], np.eye(4), rigid_part(bones)) - motion.segments).max() < 1e-9


def test_a_hand_that_is_not_hand_sized_is_refused():
    rng = np.random.default_rng(5)
    rest_kp, rest_bones, bones, _, _, _ = foreign_bones(rng, frames=2)
    with pytest.raises(InvalidInputError, match="the rig's rest pose: the hand measures .* must be in metres"):
        hand_motion(rest_kp * 100.0, rest_bones, bones, [0, 1], "right")


def test_mirrored_bones_are_refused():
    m = np.tile(np.eye(4), (1, 16, 1, 1))
    m[0, 3, 0, 0] = -1.0
    with pytest.raises(InvalidInputError, match="mirrored"):
        rigid_part(m)


def test_recording_of_a_motion_reads_back(tmp_path):
    rng = np.random.default_rng(6)
    rest_kp, rest_bones, bones, angles, _, _ = foreign_bones(rng, frames=4)
    motion = hand_motion(rest_kp, rest_bones, bones, [10, 11, 12, 13], "right")
    objects = np.tile(np.eye(4), (4, 1, 1))
    objects[:, 2, 3] = [0.0, 0.01, 0.02, 0.03]
    mesh = (np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], float), np.array([[0, 1, 2]]))
    out = write_motion_recording(tmp_path / "m.mcap", motion, 30.0, objects, mesh, source="test")
    with open_recording(out) as rec:
        frames = list(rec.iter_frames())
        assert rec.hand_side == "right" and rec.attachment("hand_anatomy.json") is not None
        assert rec.object_mesh()[0].shape == (3, 3)
    assert [f.timestamp_ns for f in frames] == [0, 33333333, 66666667, 100000000]
    got = np.array([angles_from_dict(f.hand_joints) for f in frames])
    # /hand/joints names the real DoFs only (hinges have no abduction); /hand/segments keep it all
    assert np.abs(got - angles)[:, JOINT_HAS_DOF].max() < 1e-9
    assert np.abs(np.array([f.hand_segments for f in frames]) - motion.segments).max() < 1e-6
    assert np.abs(np.array([f.object_pose[2, 3] for f in frames]) - objects[:, 2, 3]).max() < 1e-9
    with pytest.raises(InvalidInputError, match="frame rate"):
        timestamps_ns([1, 2], 0.0)


# -- checks before Blender ------------------------------------------------------------------------------------
def test_fbx_file_check(tmp_path):
    good = tmp_path / "good.fbx"
    good.write_bytes(FBX_MAGIC + b"\x00" * 10)
    assert check_fbx_file(good) == good and not has_bind_pose(good)
    posed = tmp_path / "posed.fbx"
    posed.write_bytes(FBX_MAGIC + b"\x00Pose\x00BindPose\x00")
    assert has_bind_pose(posed)
    cases = {
        "missing.fbx": (None, "no such FBX file"),
        "text.fbx": (b"hello, I am not an FBX", "is not an FBX file .*Kaydara FBX Binary"),
        "ascii.fbx": (b"; FBX 7.4.0 project file\n", "is an ASCII FBX file; Blender's importer reads binary"),
        "empty.fbx": (b"", "is empty, not an FBX file"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        with pytest.raises(FileFormatError, match=message):
            check_fbx_file(path)
    with pytest.raises(FileFormatError, match="is a folder"):
        check_fbx_file(tmp_path)


def test_mapping_file_check(tmp_path):
    good = tmp_path / "map.json"
    good.write_text(json.dumps({"index_pp": "Finger1", "palm": "Hand"}))
    assert load_mapping(good) == {"palm": "Hand", "index_pp": "Finger1"}  # in segment order
    cases = {
        "bad.json": ("{not json", "bad.json: the bone mapping is not valid JSON"),
        "list.json": ("[1, 2]", "list.json: the bone mapping must be a JSON object"),
        "unknown.json": ('{"pinky_pp": "x", "palm": "Hand"}', "unknown.json: unknown segment names 'pinky_pp'"),
        "number.json": ('{"palm": 3, "thumb_mc": ""}', "number.json: the bone names of palm, thumb_mc must be"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(MappingFileError, match=message):
            load_mapping(tmp_path / name)
    with pytest.raises(MappingFileError, match="no such bone mapping file"):
        load_mapping(tmp_path / "none.json")
    assert len(SEGMENT_NAMES) == 16


def hoi(*args):
    return subprocess.run([sys.executable, "-m", "core.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_cli_refuses_bad_paths_before_blender_starts(tmp_path):
    good = tmp_path / "in.fbx"
    good.write_bytes(FBX_MAGIC + b"\x00" * 10)
    (tmp_path / "bad.json").write_text('{"wrist": "Hand"}')
    (tmp_path / "text.fbx").write_text("not an fbx")
    cases = [
        ((tmp_path / "none.fbx", "-o", tmp_path / "o.mcap"), f"{tmp_path / 'none.fbx'}: no such FBX file"),
        ((tmp_path / "text.fbx", "-o", tmp_path / "o.mcap"), "text.fbx: is not an FBX file"),
        ((good, "-o", tmp_path / "o.txt"), "the recording needs a file name ending in .mcap"),
        ((good, "-o", tmp_path / "nope" / "o.mcap"), "the folder .*nope does not exist"),
        ((good, "-o", tmp_path / "o.mcap", "--mapping", tmp_path / "bad.json"),
         "bad.json: unknown segment names 'wrist'"),
    ]
    for args, message in cases:
        result = hoi("fbx-import", *args)
        assert result.returncode == 2, result.stderr
        assert result.stderr.startswith("hoi fbx-import: error: ") and result.stderr.count("\n") == 1
        assert __import__("re").search(message, result.stderr), result.stderr
        assert not (tmp_path / "o.mcap").exists()
