"""``hoi batch``: refusals before any child starts, the manifest that --resume trusts, the pool with a
stand-in child, and the real thing on the four sample shots (Blender children through the bpy module):
a shot that fails on purpose, --resume after fixing it, and a batch stopped by SIGTERM midway.
"""

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core import cli, cli_animate, cli_batch

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"
SAMPLES = ("cup_pour", "phone_dial", "camera_zoom", "mortar_pestle")
# the cheapest settings that still do every step: Workbench, 2 small tiles kept as frames too
CHEAP = ("--engine", "workbench", "--frames", "2", "--tile", "64x48", "--render-frames")
needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="the bpy module is not installed")


def hoi_command():
    return [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]


def hoi(*args, timeout=300):
    return subprocess.run(hoi_command() + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, PYTHONHASHSEED="0"))


def stamps(folder):
    """{relative path: (size, mtime_ns)} of every file below ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


# -- refused before any child starts ---------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["{blend}"], "needs at least one output: --export DIR, --render DIR or --metrics DIR"),
    (["{blend}", "--export", "{folder}/nowhere"], "--export {folder}/nowhere: the folder does not exist"),
    (["{blend}", "--export", "{blend}"], "is a file; hoi batch writes every shot's outputs into a folder"),
    (["{blend}", "--metrics", "{folder}", "--render-frames"], "--render-frames keeps the rendered frames of --render"),
    (["{blend}", "--render", "{folder}", "--jobs", "0"], "--jobs 0: at least 1 shot at a time"),
    (["{blend}", "--render", "{folder}", "--tile", "big"], "--tile big: give the tile size as WIDTHxHEIGHT"),
    (["{folder}/missing.blend", "--render", "{folder}"], "missing.blend: no such .blend file"),
    (["{folder}/shot.txt", "--render", "{folder}"], "shot.txt: not a .blend file"),
    (["{blend}", "{folder}/other/shot.blend", "--render", "{folder}"], "have the same name"),
    (["{blend}", "--render", "{folder}", "--logs", "{folder}/a/b"], "--logs {folder}/a/b: the folder {folder}/a does not exist"),
])
def test_bad_arguments_are_refused_with_status_2_before_any_shot(tmp_path, args, message):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(b"BLENDER-v500 stand-in")
    (tmp_path / "shot.txt").write_text("x")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "shot.blend").write_bytes(b"x")
    before = stamps(tmp_path)
    result = hoi("batch", *(a.format(blend=blend, folder=tmp_path) for a in args))
    assert result.returncode == 2, result.stdout + result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("hoi batch: error: ") and message.format(folder=tmp_path) in line, line
    assert result.stdout == ""
    assert stamps(tmp_path) == before  # no log folder, no staging folder, nothing


# -- the manifest ---------------------------------------------------------------------------------------------------
def parse(*args):
    return cli.build_parser().parse_args(["batch", *map(str, args)])


@pytest.fixture
def finished(tmp_path):
    """A shot whose (stand-in) outputs exist and whose manifest was written."""
    blend = tmp_path / "shot.blend"
    blend.write_bytes(b"BLENDER-v500 stand-in")
    out = tmp_path / "out"
    out.mkdir()
    (shot,) = cli_batch.plan(parse(blend, "--export", out, "--render", out, "--render-frames"))
    for kind, path in shot.outputs.items():
        if kind == "frames_dir":
            path.mkdir()
            (path / "frame_0001.png").write_bytes(b"png")
        else:
            path.write_bytes(kind.encode())
    shot.manifest.parent.mkdir()
    cli_batch.write_manifest(shot, {"action": "HOI_Cup_1"}, 1.0)
    return shot


def test_a_matching_manifest_says_done(finished):
    done, why = cli_batch.done_reason(finished)
    assert done and "finished before with the same input and options" in why
    assert set(finished.outputs) == {"fbx", "png", "frames_dir"}
    manifest = json.loads(finished.manifest.read_text())
    assert manifest["format"] == "hoi-batch-shot" and manifest["input"]["size"] == finished.blend.stat().st_size


@pytest.mark.parametrize("change, reason", [
    (lambda s: s.blend.write_bytes(b"BLENDER-v500 another shot"), "the .blend changed"),
    (lambda s: s.options.update(frames=5), "the options differ"),
    (lambda s: s.outputs["fbx"].unlink(), "is missing or changed"),
    (lambda s: s.outputs["png"].write_bytes(b"half"), "is missing or changed"),
    (lambda s: (s.outputs["frames_dir"] / "frame_0002.png").write_bytes(b"x"), "is missing or changed"),
    (lambda s: s.outputs.pop("png"), "other outputs were asked for"),
    (lambda s: s.manifest.write_text("{not json"), "is unreadable"),
    (lambda s: s.manifest.unlink(), "not finished before"),
])
def test_anything_changed_means_redo(finished, change, reason):
    change(finished)
    done, why = cli_batch.done_reason(finished)
    assert not done and reason in why


def test_the_same_bytes_copied_anew_are_still_done(finished):
    data = finished.blend.read_bytes()
    finished.blend.unlink()
    finished.blend.write_bytes(data)  # new modification time, same content
    assert cli_batch.done_reason(finished)[0]


# -- the pool, with a stand-in child ----------------------------------------------------------------------------
STAND_IN = r'''
import json, os, sys, time
job = json.loads(sys.argv[1])
stem = os.path.splitext(os.path.basename(job["blend_path"]))[0]
def send(kind, value): print(json.dumps({kind: value}), flush=True)
send("progress", "hoi animate: open " + job["blend_path"])
if "bad" in stem:
    for i in range(30):
        print("Blender says line", i, file=sys.stderr)
    send("error", stem + ".blend: object 'Cup': its model file //models/cup.hoimodel does not exist")
    sys.exit(2)
if "crash" in stem:
    print("Blender's last words", file=sys.stderr, flush=True)
    os._exit(9)
if job["export"]:
    open(job["export"], "w").write("fbx of " + stem)
if job["render_dir"]:
    open(os.path.join(job["render_dir"], stem + "_contact_sheet.png"), "w").write("png")
send("result", {"action": "HOI_" + stem, "frames": [1, 10], "metrics": None})
'''


@pytest.fixture
def stand_in(tmp_path, monkeypatch):
    script = tmp_path / "child.py"
    script.write_text(STAND_IN)
    monkeypatch.setattr(cli_animate, "CHILD_SCRIPT", script)
    shots = tmp_path / "shots"
    shots.mkdir()
    for name in ("a", "b", "bad", "c"):
        (shots / f"{name}.blend").write_bytes(f"BLENDER {name}".encode())
    out = tmp_path / "out"
    out.mkdir()
    return shots, out


def test_a_failed_shot_is_reported_with_its_log_and_does_not_stop_the_others(stand_in, capsys):
    shots, out = stand_in
    args = parse(*sorted(shots.glob("*.blend")), "--export", out, "--render", out, "--jobs", "2")
    assert cli_batch.cmd_batch(args) == cli_batch.EXIT_FAILED
    text = capsys.readouterr().out
    for name in ("a", "b", "c"):
        assert f"{name}.blend: finished in" in text
        assert (out / f"{name}.fbx").read_text() == f"fbx of {name}"
        assert (out / f"{name}_contact_sheet.png").is_file()
        assert (out / "hoi_batch" / f"{name}.json").is_file()
    log = out / "hoi_batch" / "bad.log"
    assert "bad.blend: failed after" in text and "its model file //models/cup.hoimodel does not exist" in text
    assert f"  log: {log}" in text
    assert "  | Blender says line 29" in text and "Blender says line 2\n" not in text  # only the last lines
    assert "Blender says line 0" in log.read_text()  # the whole log is kept
    assert "hoi batch: 3 finished, 1 failed of 4 shots" in text
    assert not (out / "bad.fbx").exists() and not (out / "hoi_batch" / "bad.json").exists()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []  # no staging folder left

    # --resume: the three finished shots are skipped, the failed one runs again (and fails again)
    before = stamps(out)
    assert cli_batch.cmd_batch(parse(*sorted(shots.glob("*.blend")), "--export", out, "--render", out,
                                     "--resume")) == cli_batch.EXIT_FAILED
    text = capsys.readouterr().out
    assert text.count("skipped, finished before") == 3 and text.count(": started") == 1
    assert "[3/4] bad.blend: started" in text
    assert {k: v for k, v in stamps(out).items() if not k.startswith("hoi_batch/bad")} == \
        {k: v for k, v in before.items() if not k.startswith("hoi_batch/bad")}


def test_a_crashed_child_is_a_failure_with_blenders_output_in_its_log(stand_in, capsys):
    shots, out = stand_in
    (shots / "crash.blend").write_bytes(b"BLENDER crash")
    assert cli_batch.cmd_batch(parse(shots / "a.blend", shots / "crash.blend", "--export", out)) == cli_batch.EXIT_FAILED
    text = capsys.readouterr().out
    assert "[2/2] crash.blend: failed after" in text and "the Blender child process ended with exit status 9" in text
    assert "  | Blender's last words" in text and (out / "a.fbx").is_file() and not (out / "crash.fbx").exists()
    assert (out / "hoi_batch" / "crash.log").read_text().count("Blender's last words") == 1


def test_leftovers_of_a_killed_batch_are_cleared(stand_in, capsys):
    shots, out = stand_in
    staging = out / ".hoi_batch_a.tmp"
    staging.mkdir()
    (staging / "a.fbx").write_text("half")
    assert cli_batch.cmd_batch(parse(shots / "a.blend", "--export", out)) == 0
    assert not staging.exists() and (out / "a.fbx").read_text() == "fbx of a"
    capsys.readouterr()


# -- the real thing: Blender children ---------------------------------------------------------------------------
def broken_copy(tmp_path, name="pestle_copy"):
    """A copy of mortar_pestle.blend whose model path (//models/pestle.hoimodel) leads nowhere: it fails."""
    folder = tmp_path / "shots"
    folder.mkdir(exist_ok=True)
    shutil.copy2(ROOT / "sample_scenes" / "mortar_pestle.blend", folder / f"{name}.blend")
    return folder / f"{name}.blend"


def fix(blend):
    """The broken copy finds its model again."""
    models = blend.parent / "models"
    if not models.exists():
        models.symlink_to(ROOT / "sample_scenes" / "models")


@needs_bpy
def test_four_sample_shots_two_at_a_time_then_resume_redoes_only_the_failed_one(tmp_path):
    broken = broken_copy(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    shots = [ROOT / "sample_scenes" / f"{name}.blend" for name in SAMPLES] + [broken]
    options = ["--export", out, "--render", out, "--metrics", out, "--jobs", "2", *CHEAP]
    first = hoi("batch", *shots, *options)
    assert first.returncode == 1, first.stdout + first.stderr
    for name in SAMPLES:
        assert f"{name}.blend: started" in first.stdout and f"{name}.blend: finished in" in first.stdout
        for output in (f"{name}.fbx", f"{name}_contact_sheet.png", f"{name}_metrics.json", f"{name}_metrics.png"):
            assert (out / output).stat().st_size > 0, output
        frames = sorted(p.name for p in (out / f"{name}_frames").iterdir())
        assert len(frames) == 2 and all(re.fullmatch(r"frame_\d{4}\.png", f) for f in frames), frames
        manifest = json.loads((out / "hoi_batch" / f"{name}.json").read_text())
        assert manifest["action"].startswith("HOI_") and set(manifest["outputs"]) == \
            {"fbx", "png", "frames_dir", "metrics_json", "metrics_png"}
    assert "[5/5] pestle_copy.blend: failed after" in first.stdout
    assert "pestle.hoimodel" in first.stdout and f"log: {out / 'hoi_batch' / 'pestle_copy.log'}" in first.stdout
    assert "hoi batch: 4 finished, 1 failed of 5 shots" in first.stdout
    assert not list(out.glob("pestle_copy*")) and not (out / "hoi_batch" / "pestle_copy.json").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]

    fix(broken)
    before = stamps(out)
    second = hoi("batch", *shots, *options, "--resume")
    assert second.returncode == 0, second.stdout + second.stderr
    assert second.stdout.count(": started") == 1 and "[5/5] pestle_copy.blend: started" in second.stdout
    assert second.stdout.count("skipped, finished before with the same input and options") == 4
    assert "1 finished, 4 skipped, 0 failed of 5 shots" in second.stdout
    after = stamps(out)
    for path, stamp in before.items():
        if not path.startswith("hoi_batch/pestle_copy"):
            assert after[path] == stamp, f"{path} was written again"
    for output in ("pestle_copy.fbx", "pestle_copy_contact_sheet.png", "pestle_copy_metrics.json"):
        assert (out / output).stat().st_size > 0


@needs_bpy
def test_a_batch_stopped_by_sigterm_leaves_no_partial_outputs_and_resume_finishes_it(tmp_path):
    shots = [broken_copy(tmp_path, name) for name in ("first", "second", "third")]
    fix(shots[0])  # the three copies share the folder: all find their model
    out = tmp_path / "out"
    out.mkdir()
    options = ["--export", out, "--render", out, "--jobs", "1", *CHEAP]
    # -v: the shots' own progress lines, so that the signal comes while the second shot's Blender works
    process = subprocess.Popen(hoi_command() + ["batch", *map(str, shots), *map(str, options), "-v"],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=dict(os.environ, PYTHONHASHSEED="0"))
    lines = []
    for line in process.stdout:
        lines.append(line)
        if line.startswith("second: hoi animate: open"):  # opening, synthesis, export and render to come
            process.send_signal(signal.SIGTERM)
    process.wait(timeout=60)
    text = "".join(lines)
    assert process.returncode == 128 + signal.SIGTERM, text
    assert "[1/3] first.blend: finished in" in text and "stopping (SIGTERM)" in text
    assert "[2/3] second.blend: stopped after" in text
    assert "third.blend: started" not in text
    # only the finished shot has outputs under final names, complete and named by its manifest
    finished = {p.name for p in out.iterdir()}
    assert finished == {"first.fbx", "first_contact_sheet.png", "first_frames", "hoi_batch"}, finished
    assert cli_batch.done_reason(cli_batch.plan(parse(shots[0], *options))[0])[0]
    assert not (out / "hoi_batch" / "second.json").exists()
    before = stamps(out)

    resumed = hoi("batch", *shots, *options, "--resume")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "[1/3] first.blend: skipped" in resumed.stdout and resumed.stdout.count(": started") == 2
    after = stamps(out)
    assert all(after[p] == s for p, s in before.items() if p.startswith("first")), "the first shot was redone"
    for name in ("second", "third"):
        assert (out / f"{name}.fbx").stat().st_size > 0 and (out / f"{name}_contact_sheet.png").is_file()
