"""``hoi report``: a page for each kind of run (recording with a tracking error, training, prior, shot) from
small data, the pictures it links exist relative to the page, and bad input gives one clear line."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core import report
from core.errors import FileFormatError, InvalidInputError

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"
MODELS = ROOT / "sample_scenes" / "models"


def hoi(*args):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def links(page: Path) -> list:
    """The picture links of a Markdown or HTML page, each checked to exist relative to the page."""
    text = page.read_text()
    found = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text) + re.findall(r'<img src="([^"]+)"', text)
    for link in found:
        assert not os.path.isabs(link) and not link.startswith(".."), link
        assert (page.parent / link).is_file(), link
    return found


# -- small runs ------------------------------------------------------------------------------------------------
def write_recordings(folder: Path, frames: int = 4, offset_m: float = 0.003):
    """A ground-truth recording and a 'track' of it whose keypoints are ``offset_m`` beside the truth."""
    from core.recording import CameraCalibration, RecordingWriter

    rng = np.random.default_rng(3)
    calibration = CameraCalibration.from_intrinsics(57.5, 58.25, 31.75, 23.5, 64, 48)
    truth_path, track_path = folder / "gt.mcap", folder / "track.mcap"
    keypoints = rng.normal(0, 0.05, (frames, 21, 3)) + [0, 0, 0.5]
    segments = np.tile(np.eye(4), (16, 1, 1))
    with RecordingWriter(truth_path, calibration, ground_truth=True, source="report test") as truth, \
            RecordingWriter(track_path, calibration, source=f"hoi track {truth_path}") as track:
        for i in range(frames):
            t = 1_700_000_000_000_000_000 + i * 33_333_333
            depth = np.full((48, 64), 0.6)
            truth.write_frame(t, depth, hand_keypoints=keypoints[i])
            track.write_frame(t, depth, hand_segments=segments, hand_keypoints=keypoints[i] + [offset_m, 0, 0])
    return truth_path, track_path


def write_shot(folder: Path, stem: str = "shot"):
    from PIL import Image

    from core.shotmetrics import ShotMetrics, plot_shot_metrics, write_shot_metrics

    metrics = ShotMetrics(penetration_mm=np.array([0.0, 1.5, 2.5, 0.25]),
                          contact_mm={0: np.array([np.nan, 0.75, 1.25, np.nan])}, contact_segments={0: "thumb_dp"},
                          joint_step_deg=np.array([1.0, 6.5, 2.0]))
    write_shot_metrics(folder / f"{stem}_metrics.json", metrics, shot=f"{stem}.blend")
    plot_shot_metrics(metrics, folder / f"{stem}_metrics.png")
    Image.new("RGB", (32, 24), (200, 10, 10)).save(folder / f"{stem}_contact_sheet.png")
    return folder / f"{stem}_metrics.json"


# -- the kinds -------------------------------------------------------------------------------------------------
def test_a_track_reports_its_error_against_the_recording_it_came_from(tmp_path):
    truth, track = write_recordings(tmp_path)
    page = tmp_path / "out" / "track.md"
    page.parent.mkdir()
    result = report.write_report([track], page)
    text = page.read_text()
    assert result["kinds"] == ["recording"]
    assert "| frames | 4 |" in text and "| resolution (pixels) | 64 x 48 |" in text
    assert "| /hand/segments | foxglove.PosesInFrame | 4 |" in text
    # every end point 3 mm off: the frame error is 3 mm on every frame
    assert "Tracking error against gt.mcap over 4 frames" in text
    from core.handmetrics import THESIS_FIST_MM

    for key in ("mean", "median", "min", "max"):
        assert f"| {key} | 3.00 | {THESIS_FIST_MM[key]:.2f} |" in text
    (curve,) = links(page)
    assert curve == "track_pictures/track_error.png"


def test_two_runs_of_the_same_name_keep_their_own_pictures(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_recordings(tmp_path / "a", offset_m=0.003)
    write_recordings(tmp_path / "b", offset_m=0.005)
    page = tmp_path / "both.md"
    report.write_report([tmp_path / "a" / "track.mcap", tmp_path / "b" / "track.mcap"], page)
    assert links(page) == ["both_pictures/track_error.png", "both_pictures/track_error_2.png"]
    text = page.read_text()
    assert "| mean | 3.00 |" in text and "| mean | 5.00 |" in text


def test_a_ground_truth_recording_is_described_without_an_error_curve(tmp_path):
    truth, _ = write_recordings(tmp_path)
    page = tmp_path / "gt.html"
    report.write_report([truth], page)
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>") and "<th>ground truth</th><td>yes</td>" in text
    assert "its hand channels are the truth" in text and links(page) == []


def test_a_training_links_its_plots_copied_beside_the_page_and_draws_missing_state_plots(tmp_path):
    model = tmp_path / "pestle.hoimodel"
    shutil.copy(MODELS / "pestle.hoimodel", model)  # no plots beside it
    page = tmp_path / "site" / "models.md"
    page.parent.mkdir()
    result = report.write_report([MODELS / "phone.hoimodel", model], page)
    text = page.read_text()
    assert result["kinds"] == ["training", "training"]
    assert "| states | 2 |" in text and "| lid=0.032 | lid 0.032 |" in text
    assert "| lid=0.032 -> lid=2.796 | articulation |" in text and "hand start (s)" in text
    assert "no transitions: a single-state model" in text and "no training plots of pestle found" in text
    found = links(page)
    assert "models_pictures/phone_distance_matrix.png" in found and "models_pictures/phone_hand_states.png" in found
    assert "models_pictures/pestle_state0_poses.png" in found  # drawn for the page
    copied = page.parent / "models_pictures" / "phone_column_std.png"
    assert copied.read_bytes() == (MODELS / "plots" / "phone_column_std.png").read_bytes()


def test_a_picture_inside_the_pages_folder_is_linked_where_it_is(tmp_path):
    shot = write_shot(tmp_path)
    page = tmp_path / "shot.md"
    report.write_report([shot], page)
    assert sorted(links(page)) == ["shot_contact_sheet.png", "shot_metrics.png"]
    assert not (tmp_path / "shot_pictures").exists()


def test_a_prior_has_its_kernel_widths_and_a_density_picture(tmp_path):
    from core.animation import TrainedObject

    prior = TrainedObject.load(MODELS / "camera.hoimodel").states[0].prior
    prior.save(tmp_path / "camera_prior.npz")
    page = tmp_path / "prior.md"
    report.write_report([tmp_path / "camera_prior.npz"], page)
    text = page.read_text()
    assert f"| samples | {len(prior.samples)} |" in text
    assert f"| palm | {1e3 * prior.sigma[0]:.1f} | {len(prior.contacts[0])} |" in text
    assert "kernel width (mm)" in text and "hand length (mm)" in text
    assert links(page) == ["prior_pictures/camera_prior_prior_density.png"]


def test_a_shot_from_its_metrics_and_from_a_batch_manifest(tmp_path):
    from core import cli, cli_batch

    out = tmp_path / "out"
    out.mkdir()
    write_shot(out)
    blend = tmp_path / "shot.blend"
    blend.write_bytes(b"BLENDER stand-in")
    (shot,) = cli_batch.plan(cli.build_parser().parse_args(["batch", str(blend), "--render", str(out),
                                                            "--metrics", str(out)]))
    shot.manifest.parent.mkdir()
    cli_batch.write_manifest(shot, {"action": "HOI_Cup_1", "frames": [1, 4]}, 12.5)
    page = tmp_path / "pages" / "shot.md"
    page.parent.mkdir()
    report.write_report([out / "shot_metrics.json", shot.manifest], page)
    text = page.read_text()
    assert text.count("| max penetration of the hand into the object (mm) | 2.50 |") == 2
    assert "| frames with more than 2 mm penetration | 1 |" in text
    assert "| max joint step between frames (degrees) | 6.5 |" in text
    assert "| 0 | thumb_dp | 2 | 1.25 | 1.00 | 2 |" in text
    assert "| action | HOI_Cup_1 |" in text and "| batch time (s) | 12.5 |" in text
    assert sorted(set(links(page))) == ["shot_pictures/shot_contact_sheet.png", "shot_pictures/shot_metrics.png"]


def test_the_command_writes_one_page_per_run_into_a_folder(tmp_path):
    _, track = write_recordings(tmp_path)
    shot = write_shot(tmp_path)
    pages = tmp_path / "pages"
    pages.mkdir()
    result = hoi("report", track, shot, "-o", pages, "--format", "html")
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in pages.glob("*.html")) == ["shot_metrics.html", "track.html"]
    assert len(links(pages / "track.html")) == 1 and len(links(pages / "shot_metrics.html")) == 2
    assert f"{pages / 'track.html'}: recording, 1 pictures" in result.stdout


# -- bad input -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make, out, message", [
    (lambda d: d / "missing.mcap", "r.md", "missing.mcap: no such file"),
    (lambda d: d, "r.md", "is a folder; give the run's file"),
    (lambda d: (d / "notes.txt").write_text("x") and d / "notes.txt", "r.md",
     "notes.txt: hoi report does not know this kind of run; give a recording (.mcap)"),
    (lambda d: (d / "other.json").write_text('{"format": "x"}') and d / "other.json", "r.md",
     "other.json: hoi report does not know this kind of run"),
    (lambda d: (d / "bad.json").write_text("{oops") and d / "bad.json", "r.md", "bad.json: not readable as JSON"),
    (lambda d: (d / "broken.hoimodel").write_bytes(b"PK\x03\x04 not a model") and d / "broken.hoimodel", "r.md",
     "broken.hoimodel: not an object model (a .hoimodel written by 'hoi train')"),
    (lambda d: (d / "broken.npz").write_bytes(b"garbage") and d / "broken.npz", "r.md",
     "broken.npz: not a prior file (a .npz written by 'hoi prior build')"),
    (lambda d: (d / "broken.mcap").write_bytes(b"\x89MCAP0\r\n garbage") and d / "broken.mcap", "r.md",
     "broken.mcap: truncated at byte 16, inside the MCAP header"),
    (lambda d: (d / "s_metrics.json").write_text('{"format": "hoi.shot-metrics", "summary": {}}')
     and d / "s_metrics.json", "r.md", "s_metrics.json: its summary lacks 'frames'; write the metrics again"),
    (lambda d: (d / "m.json").write_text(json.dumps({"format": "hoi-batch-shot", "outputs": {
        "metrics_json": {"path": str(d / "gone_metrics.json")}}})) and d / "m.json", "r.md",
     "m.json: its metrics " + "{d}/gone_metrics.json are missing; run the shot again"),
    (lambda d: shutil.copy(MODELS / "pestle.hoimodel", d / "p.hoimodel") and d / "p.hoimodel", "r.pdf",
     "r.pdf: name the report OUT.md (Markdown) or OUT.html (HTML)"),
    (lambda d: shutil.copy(MODELS / "pestle.hoimodel", d / "p.hoimodel") and d / "p.hoimodel", "nowhere/r.md",
     "nowhere/r.md: the folder {d}/nowhere does not exist; create it or choose another"),
])
def test_bad_input_is_one_clear_line_and_writes_nothing(tmp_path, make, out, message):
    run = make(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    result = hoi("report", run, "-o", tmp_path / out)
    assert result.returncode == 2, result.stdout + result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("hoi report: error: ") and message.format(d=tmp_path) in line, line
    assert sorted(tmp_path.rglob("*")) == before


def test_the_run_kind_is_told_before_anything_is_drawn(tmp_path):
    model = tmp_path / "pestle.hoimodel"
    shutil.copy(MODELS / "pestle.hoimodel", model)
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(InvalidInputError, match="does not know this kind"):
        report.write_report([model, tmp_path / "x.txt"], tmp_path / "r.md")
    assert not (tmp_path / "r_pictures").exists() and not (tmp_path / "r.md").exists()
    with pytest.raises(FileFormatError, match="ground-truth recording not found"):
        report.write_report([model], tmp_path / "r.md", truth=tmp_path / "nowhere.mcap")


def test_twin_run_names_into_one_folder_are_refused(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for folder in ("a", "b"):
        shutil.copy(MODELS / "pestle.hoimodel", tmp_path / folder / "pestle.hoimodel")
    result = hoi("report", tmp_path / "a" / "pestle.hoimodel", tmp_path / "b" / "pestle.hoimodel", "-o", tmp_path)
    assert result.returncode == 2 and "several runs named pestle would write the same page" in result.stderr
