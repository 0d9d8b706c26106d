"""The ``hoi`` command line: subcommands, outputs, errors without tracebacks."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.anatomy import Anatomy, default_anatomy
from core.kinematics import pose_keypoints

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"


def hoi(*args):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True)


def test_help_lists_the_subcommands():
    result = hoi("--help")
    assert result.returncode == 0
    for name in ("anatomy", "fit-anatomy", "hand-mesh"):
        assert name in result.stdout


def test_anatomy_writes_a_readable_file(tmp_path):
    out = tmp_path / "large_left.json"
    result = hoi("anatomy", "--side", "left", "--preset", "large", "-o", out)
    assert result.returncode == 0, result.stderr
    anatomy = Anatomy.from_json(out.read_text(), str(out))
    assert anatomy.side == "left"
    assert anatomy.hand_length == pytest.approx(0.205, abs=1e-6)
    assert "index_dp" in result.stdout  # the length table


def test_fit_anatomy_from_posed_keypoints(tmp_path, rng, random_pose):
    anatomy = default_anatomy(preset="small")
    keypoints = pose_keypoints(anatomy, random_pose(rng, 1))[0]
    source = tmp_path / "init.json"
    source.write_text(json.dumps({"hand_side": "right", "keypoints": keypoints.tolist()}))
    out = tmp_path / "fitted.json"
    result = hoi("fit-anatomy", source, "-o", out)
    assert result.returncode == 0, result.stderr
    fitted = Anatomy.from_json(out.read_text())
    np.testing.assert_allclose(fitted.segment_lengths, anatomy.segment_lengths, atol=1e-6)


@pytest.mark.parametrize("content, message", [
    ("[[0, 0, 0]]", "shape (1, 3)"),
    ("{broken", "not valid JSON"),
])
def test_bad_keypoint_files_give_one_clear_line(tmp_path, content, message):
    source = tmp_path / "bad.json"
    source.write_text(content)
    result = hoi("fit-anatomy", source, "-o", tmp_path / "out.json")
    assert result.returncode == 2
    assert message in result.stderr and str(source) in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "out.json").exists()


def test_unwritable_output_is_reported(tmp_path):
    result = hoi("anatomy", "-o", tmp_path / "missing" / "a.json")
    assert result.returncode == 2
    assert "does not exist" in result.stderr and "Traceback" not in result.stderr


def test_hand_mesh_writes_a_watertight_mesh_of_the_anatomy(tmp_path):
    import trimesh

    out = tmp_path / "hand.ply"
    result = hoi("hand-mesh", "--preset", "small", "--side", "left", "-o", out)
    assert result.returncode == 0, result.stderr
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    # the left hand's thumb lies at -x and reaches farther out than the little finger at +x;
    # its length is the small preset's (wrist at y = 0)
    assert -mesh.vertices[:, 0].min() > mesh.vertices[:, 0].max() + 0.005
    assert 0.17 < mesh.vertices[:, 1].max() - min(mesh.vertices[:, 1].min(), 0.0) < 0.20
    bad = hoi("hand-mesh", "-o", tmp_path / "hand.txt")
    assert bad.returncode == 2 and ".ply, .obj" in bad.stderr
