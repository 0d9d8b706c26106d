"""Bad inputs of docs/robustness.md that had no test of their own (Blender side): an FBX target
that cannot be written (read-only file, a folder without write permission: simulated, since CI
runs as root and root may write anywhere) and a recording whose lens distortion Blender's camera
does not model."""

import re

import numpy as np
import pytest

from sample_scenes._bootstrap import load_addon

pytestmark = pytest.mark.blender
addon_package = load_addon()

from hoi_animator.core.errors import ExportError  # noqa: E402
from hoi_animator.core.recording import CameraCalibration, RecordingWriter  # noqa: E402
from hoi_animator.hoi_addon import fbx_export, recording_import, runner  # noqa: E402


def test_fbx_target_read_only_or_folder_not_writable(fresh_file, tmp_path, monkeypatch):
    existing = tmp_path / "hand.fbx"
    existing.write_bytes(b"old export")
    real_access = fbx_export.os.access
    monkeypatch.setattr(fbx_export.os, "access",
                        lambda p, mode: False if str(p) == str(existing) else real_access(p, mode))
    with pytest.raises(ExportError, match=re.escape(f"cannot export to {existing}: the existing file is "
                                                    "read-only; make it writable or choose another name")):
        fbx_export._reserve_temporary(str(existing))
    monkeypatch.undo()

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(fbx_export.tempfile, "mkstemp", refuse)
    target = tmp_path / "new.fbx"
    with pytest.raises(ExportError, match=re.escape(f"cannot export to {target}: cannot write in the folder "
                                                    f"{tmp_path} (Permission denied); choose a folder you "
                                                    "can write to")):
        fbx_export._reserve_temporary(str(target))
    assert existing.read_bytes() == b"old export" and sorted(p.name for p in tmp_path.iterdir()) == ["hand.fbx"]


def test_lens_distortion_is_a_warning(fresh_file, tmp_path):
    path = tmp_path / "distorted.mcap"
    cal = CameraCalibration.from_intrinsics(15.0, 15.0, 7.5, 5.5, 16, 12, distortion=[0.1, -0.02, 0, 0, 0])
    with RecordingWriter(path, cal) as writer:
        writer.write_frame(1_000_000_000, np.full((12, 16), 0.8))
    plan = runner.run_job(recording_import.read_recording_job(str(path)), out=lambda line: None)
    assert f"{path}: the camera's lens distortion (5 coefficients) is not modelled by the Blender camera" \
        in plan.warnings
    plain = tmp_path / "plain.mcap"
    with RecordingWriter(plain, CameraCalibration.from_intrinsics(15.0, 15.0, 7.5, 5.5, 16, 12)) as writer:
        writer.write_frame(1_000_000_000, np.full((12, 16), 0.8))
    plan = runner.run_job(recording_import.read_recording_job(str(plain)), out=lambda line: None)
    assert not any("distortion" in w for w in plan.warnings)
