"""Learned and written files are safe (issue #7): atomic, versioned, never half-written.

For each kind of file the project writes (priors, object models, grasp JSON, shot metrics,
recordings and derived recordings, correspondences, anatomies, scanned and procedural meshes,
the hand template), a failure is injected in the middle of the write (the disk filling up after
a few bytes, or the serializer raising half way): the previous file at the path must survive
byte for byte and no temporary file may be left in the folder. Each versioned kind's reader
refuses the same file with another version.
"""

from __future__ import annotations

import errno
import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from core import files
from core.errors import ExportError, FileFormatError, HoiError

ROOT = Path(__file__).resolve().parents[2]
PESTLE = ROOT / "sample_scenes" / "models" / "pestle.hoimodel"
W, H = 16, 12


class Boom(RuntimeError):
    """The serializer failing half way (not an OSError: write_atomic must clean up after it too)."""


@pytest.fixture(scope="module")
def pestle():
    from core.animation import TrainedObject

    return TrainedObject.load(PESTLE)


@pytest.fixture(scope="module")
def prior(pestle):
    found = [s.prior for s in pestle.states if s.prior is not None]
    assert found, "the sample pestle model carries a prior"
    return found[0]


def disk_full_after(monkeypatch, limit: int = 100):
    """Make core.files' temporary file refuse every byte after the first ``limit`` (ENOSPC)."""
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, fh):
            self._fh, self._written = fh, 0

        def write(self, data):
            room = limit - self._written
            if len(data) > room:
                self._fh.write(data[:max(room, 0)])
                self._written = limit
                raise OSError(errno.ENOSPC, "No space left on device")
            self._written += len(data)
            return self._fh.write(data)

        def __getattr__(self, name):
            return getattr(self._fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._fh.close()
            return False

    monkeypatch.setattr(files, "os", OsOf(fdopen=lambda fd, *a, **k: Full(real_fdopen(fd, *a, **k))))


class OsOf:
    """A module as one project module sees it, some functions replaced (the real module untouched:
    pytest itself uses os and json)."""

    def __init__(self, module=os, **replaced):
        self.__dict__.update(replaced, _module=module)

    @classmethod
    def of(cls, module, **replaced):
        return cls(module, **replaced)

    def __getattr__(self, name):
        return getattr(self._module, name)


def collect_failed_zipfile():
    """np.savez leaves its ZipFile open when a write fails; collect it now (its __del__ then
    seeks the closed temporary file: an ignored ValueError) rather than at a random later point."""
    import gc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gc.collect()


def writers(pestle, prior):
    """name -> write(path) of every kind of file written through core.files.write_atomic."""
    from core.anatomy import default_anatomy
    from core.graspmetrics import write_grasp
    from core.handmesh import save_template
    from core.objects import write_ply
    from core.scanning import write_mesh_ply
    from core.shotmetrics import ShotMetrics, write_shot_metrics
    from core.warp import Correspondences, write_correspondences
    from core.cli_common import write_text_atomically

    anatomy = default_anatomy("right")
    metrics = {"max_penetration_mm": 1.0, "penetration_volume_cm3": 0.1, "voxel_mm": 2.0,
               "contact_mm": {"thumb_dp": 0.5}, "anatomical_violation_deg": 0.0}
    source = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]], float)
    shot = ShotMetrics(np.zeros(3), {0: np.ones(3)}, {0: "palm"}, np.zeros(2))
    return {
        "prior_npz": prior.save,
        "object_model_hoimodel": pestle.save,
        "grasp_json": lambda p: write_grasp(p, anatomy, np.tile(np.eye(4), (16, 1, 1)), metrics),
        "shot_metrics_json": lambda p: write_shot_metrics(p, shot, shot="test"),
        "correspondences_json": lambda p: write_correspondences(
            p, Correspondences(source, source * 1.1, ["a", "b", "c", "d"], str(p))),
        "anatomy_json": lambda p: write_text_atomically(str(p), anatomy.to_json() + "\n"),
        "scanned_mesh_ply": lambda p: write_mesh_ply(p, source, [[0, 1, 2], [0, 2, 3]]),
        "procedural_mesh_ply": lambda p: write_ply(p, source, np.array([[0, 1, 2], [0, 2, 3]])),
        "hand_template_npz": lambda p: save_template({"format": np.array("x"), "v": np.zeros(9)}, p),
    }


KINDS = ["prior_npz", "object_model_hoimodel", "grasp_json", "shot_metrics_json",
         "correspondences_json", "anatomy_json", "scanned_mesh_ply", "procedural_mesh_ply",
         "hand_template_npz"]
SUFFIX = {"prior_npz": ".npz", "object_model_hoimodel": ".hoimodel", "hand_template_npz": ".npz",
          "scanned_mesh_ply": ".ply", "procedural_mesh_ply": ".ply"}


def previous_file(tmp_path, kind) -> tuple[Path, bytes]:
    path = tmp_path / f"learned{SUFFIX.get(kind, '.json')}"
    old = b"the previous file, which must survive " * 20
    path.write_bytes(old)
    return path, old


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")   # collect_failed_zipfile
@pytest.mark.parametrize("kind", KINDS)
def test_a_write_that_fails_half_way_keeps_the_previous_file(kind, pestle, prior, tmp_path, monkeypatch):
    write = writers(pestle, prior)[kind]
    path, old = previous_file(tmp_path, kind)
    disk_full_after(monkeypatch)
    with pytest.raises(ExportError, match=r"cannot be written \(No space left on device\)") as info:
        write(path)
    assert str(path) in str(info.value)
    del info
    collect_failed_zipfile()
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name], "a temporary file was left"
    monkeypatch.undo()
    write(path)                                            # and without the failure it is replaced
    assert path.read_bytes() != old
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.parametrize("kind", ["prior_npz", "object_model_hoimodel"])
def test_the_npz_serializer_raising_keeps_the_previous_file(kind, pestle, prior, tmp_path, monkeypatch):
    path, old = previous_file(tmp_path, kind)
    real = np.savez

    def savez(fh, **arrays):
        real(fh, **dict(list(arrays.items())[:2]))         # half the arrays reach the file
        raise Boom("the serializer failed half way")

    monkeypatch.setattr(np, "savez", savez)
    with pytest.raises(Boom):
        writers(pestle, prior)[kind](path)
    collect_failed_zipfile()
    assert path.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_the_json_serializer_raising_keeps_the_previous_grasp(pestle, prior, tmp_path, monkeypatch):
    from core import graspmetrics

    path, old = previous_file(tmp_path, "grasp_json")

    def dump(data, fh, **kwargs):
        fh.write('{"format": "hoi.grasp", ')
        raise Boom("the serializer failed half way")

    monkeypatch.setattr(graspmetrics, "json", OsOf.of(json, dump=dump))
    with pytest.raises(Boom):
        writers(pestle, prior)["grasp_json"](path)
    assert path.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_write_atomic_itself(tmp_path, monkeypatch):
    target = tmp_path / "a.bin"
    files.write_atomic(target, lambda fh: fh.write(b"first"))
    assert target.read_bytes() == b"first" and oct(target.stat().st_mode & 0o777) != "0o600"
    with pytest.raises(Boom):
        files.write_atomic(target, lambda fh: (fh.write(b"half"), (_ for _ in ()).throw(Boom("x"))))
    assert target.read_bytes() == b"first" and [p.name for p in tmp_path.iterdir()] == ["a.bin"]

    def refuse(src, dst):
        raise OSError(errno.EXDEV, "Invalid cross-device link")

    monkeypatch.setattr(files, "os", OsOf(replace=refuse))     # the rename itself failing
    with pytest.raises(ExportError, match="cannot be written"):
        files.write_atomic(target, lambda fh: fh.write(b"second"))
    monkeypatch.undo()
    assert target.read_bytes() == b"first" and [p.name for p in tmp_path.iterdir()] == ["a.bin"]
    with pytest.raises(ExportError, match="does not exist"):
        files.write_atomic(tmp_path / "missing" / "a.bin", lambda fh: fh.write(b"x"))


# -- recordings (RecordingWriter's own partial file, write_derived's temporary) ------------------

def _calibration():
    from core.recording import CameraCalibration

    return CameraCalibration.from_intrinsics(15.0, 15.0, 7.5, 5.5, W, H)


def test_a_recording_that_fails_half_way_keeps_the_previous_file(tmp_path):
    from core.recording import RecordingWriter

    path, old = previous_file(tmp_path, "recording")
    path = path.rename(tmp_path / "rec.mcap")
    with pytest.raises(Boom):
        with RecordingWriter(path, _calibration()) as writer:
            writer.write_frame(1_000_000_000, np.full((H, W), 0.8))
            raise Boom("the capture failed after a frame")
    assert path.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == ["rec.mcap"]


def test_a_derived_recording_that_fails_half_way_keeps_the_previous_file(tmp_path):
    from core.recording import RecordingWriter, open_recording, write_derived

    source = tmp_path / "source.mcap"
    with RecordingWriter(source, _calibration()) as writer:
        for i in range(3):
            writer.write_frame(1_000_000_000 + i * 33_333_333, np.full((H, W), 0.8))
    out = tmp_path / "track.mcap"
    out.write_bytes(b"the previous track")

    def per_frame(i):
        if i == 2:
            raise Boom("the tracker failed at frame 2")
        return {"hand_joints": {"index_mcp_flex": 0.1 * i}}

    with pytest.raises(Boom):
        for _ in write_derived(source, out, per_frame, 3):
            pass
    assert out.read_bytes() == b"the previous track"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["source.mcap", "track.mcap"]
    for _ in write_derived(source, out, lambda i: {"hand_joints": {"index_mcp_flex": 0.1 * i}}, 3):
        pass
    with open_recording(out) as rec:
        assert rec.frame_count == 3 and rec.metadata["format_version"] == "1"


# -- versions: each versioned reader refuses another version ----------------------------------

def test_versioned_readers_refuse_another_version(pestle, prior, tmp_path):
    from core.animation import TrainedObject
    from core.anatomy import Anatomy, default_anatomy
    from core.graspmetrics import read_grasp
    from core.prior import HandPrior
    from core.warp import read_correspondences

    def bumped_npz(path, key="format_version"):
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        arrays[key] = np.array(99)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    prior.save(tmp_path / "p.npz")
    bumped_npz(tmp_path / "p.npz")
    with pytest.raises(FileFormatError, match="version 99"):
        HandPrior.load(tmp_path / "p.npz")
    pestle.save(tmp_path / "m.hoimodel")
    bumped_npz(tmp_path / "m.hoimodel")
    with pytest.raises(FileFormatError, match="version 99"):
        TrainedObject.load(tmp_path / "m.hoimodel")
    kinds = writers(pestle, prior)
    for kind, read in (("grasp_json", read_grasp), ("correspondences_json", read_correspondences),
                       ("anatomy_json", lambda p: Anatomy.from_json(p.read_text(), source=str(p)))):
        path = tmp_path / f"{kind}.json"
        kinds[kind](path)
        read(path)                                          # the file as written reads back
        data = json.loads(path.read_text())
        data["format_version"] = 99
        path.write_text(json.dumps(data))
        with pytest.raises(HoiError, match="99"):
            read(path)
    assert default_anatomy("right") is not None
