"""``hoi animate``'s parent side, without Blender: path checks before any child starts, the child protocol.

The real child (Blender) runs in tests/blender/test_shots.py; here the child is a small stand-in
script, or the real one with a bpy that cannot be imported.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core import cli_animate
from core.errors import ExportError, FileFormatError, InvalidInputError

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"


def hoi(*args, env=None):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True, env=env,
                          timeout=120)


@pytest.fixture
def blend(tmp_path):
    path = tmp_path / "shot.blend"
    path.write_bytes(b"BLENDER-v500 stand-in")
    return path


def test_the_child_script_is_found_in_the_repository():
    assert cli_animate.CHILD_SCRIPT == ROOT / "hoi_addon" / "animate_child.py"
    assert cli_animate.CHILD_SCRIPT.is_file()
    command = cli_animate.child_command({"blend_path": "x.blend"})
    assert command[:2] == [sys.executable, str(cli_animate.CHILD_SCRIPT)]
    assert json.loads(command[2]) == {"blend_path": "x.blend"}


def test_the_presets_are_core_namings():
    from core.naming import PRESETS

    assert tuple(cli_animate.PRESETS) == tuple(PRESETS)


def test_check_shot_gives_absolute_outputs(blend, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    paths = cli_animate.check_shot("shot.blend", export="out.fbx", render_dir=".", save="animated.blend")
    assert paths == {"blend": str(blend), "export": str(tmp_path / "out.fbx"), "render_dir": str(tmp_path),
                     "sheet": str(tmp_path / "shot_contact_sheet.png"), "save": str(tmp_path / "animated.blend")}


@pytest.mark.parametrize("kwargs, error, message", [
    ({"blend": "nowhere.blend"}, FileFormatError, "nowhere.blend: no such .blend file"),
    ({"blend": "."}, FileFormatError, "is a folder, not a .blend file"),
    ({"export": "out.obj"}, InvalidInputError, "out.obj: the FBX export needs a file name ending in .fbx"),
    ({"export": "missing/out.fbx"}, ExportError, "missing/out.fbx: the folder missing does not exist"),
    ({"save": "shot.blend"}, InvalidInputError, "shot.blend: the saved scene would overwrite the input"),
    ({"save": "./sub/../shot.blend"}, InvalidInputError, "would overwrite the input"),
    ({"save": "copy.txt"}, InvalidInputError, "needs a file name ending in .blend"),
    ({"render_dir": "nodir"}, ExportError, "nodir: the contact sheet folder does not exist"),
    ({"render_dir": "shot.blend"}, ExportError, "shot.blend: is a file, not a folder for the contact sheet"),
])
def test_check_shot_refuses(blend, tmp_path, monkeypatch, kwargs, error, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    args = {"blend": "shot.blend"} | kwargs
    with pytest.raises(error) as info:
        cli_animate.check_shot(args.pop("blend"), **args)
    assert message in str(info.value)


@pytest.mark.parametrize("args, message", [
    (["nowhere.blend", "--export", "x.fbx"], "nowhere.blend: no such .blend file"),
    (["{blend}", "--save", "{blend}"], "would overwrite the input"),
    (["{blend}", "--save", "{folder}"], "would overwrite the input"),  # <folder>/shot.blend is the input
    (["{blend}", "--export", "{folder}/missing/x.fbx"], "missing does not exist; create it"),
    (["{blend}", "--render", "{folder}/nodir"], "the contact sheet folder does not exist"),
    (["{blend}", "--metrics", "{folder}/nodir"], "the metrics folder does not exist"),
    (["{blend}", "--frames", "0", "--render", "{folder}"], "--frames 0: the contact sheet needs at least 1 tile"),
    (["{blend}", "--tile", "big"], "--tile big: give the tile size as WIDTHxHEIGHT"),
    (["{blend}", "{folder}/other/shot.blend"], "have the same name"),
    (["{blend}", "{folder}/b.blend", "--export", "{folder}/x.fbx"], "with several scenes, give an existing folder"),
])
def test_bad_paths_fail_before_blender_starts(blend, tmp_path, args, message):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "shot.blend").write_bytes(b"x")
    (tmp_path / "b.blend").write_bytes(b"x")
    files = sorted(tmp_path.rglob("*"))
    started = time.monotonic()
    result = hoi("animate", *(a.format(blend=blend, folder=tmp_path) for a in args))
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("hoi animate: error: ") and message in line, line
    assert result.stdout == ""
    assert sorted(tmp_path.rglob("*")) == files
    assert time.monotonic() - started < 10  # no Blender was started


def test_without_bpy_the_error_says_how_to_install(blend, tmp_path):
    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / "bpy.py").write_text("raise ImportError('No module named bpy (simulated)')\n")
    env = dict(os.environ, PYTHONPATH=f"{fake}{os.pathsep}{ROOT}")
    result = hoi("animate", blend, "--export", tmp_path / "x.fbx", env=env)
    assert result.returncode == 2
    (line,) = result.stderr.splitlines()
    assert line.startswith("hoi animate: error: the bpy module (Blender 5.0 as a Python module) cannot be imported")
    assert "simulated" in line and "make setup" in line
    assert not (tmp_path / "x.fbx").exists()


# -- the protocol, with a stand-in child ---------------------------------------------------------------------------
def stand_in(tmp_path, monkeypatch, body: str):
    script = tmp_path / "child.py"
    script.write_text("import json, sys\n"
                      "def send(kind, value): print(json.dumps({kind: value}), flush=True)\n" + body)
    monkeypatch.setattr(cli_animate, "CHILD_SCRIPT", script)


def test_progress_lines_pass_through_and_the_result_comes_back(tmp_path, monkeypatch):
    stand_in(tmp_path, monkeypatch, "send('progress', 'hoi animate: open x.blend')\n"
                                    "print('a line that is not JSON', flush=True)\n"
                                    "print('Blender chatter', file=sys.stderr)\n"
                                    "send('result', json.loads(sys.argv[1]))\n")
    lines = []
    status, result = cli_animate.run_child({"blend_path": "x.blend"}, progress=lines.append)
    assert status == 0 and result == {"blend_path": "x.blend"}
    assert lines == ["hoi animate: open x.blend", "a line that is not JSON"]


def test_blenders_output_and_the_progress_lines_share_the_log_a_whole_line_at_a_time(tmp_path, monkeypatch):
    # an unbuffered child (PYTHONUNBUFFERED, as bpy's tests leave it, or C's stderr) writes a line in
    # pieces; a progress line arriving between them must not land inside it
    monkeypatch.setenv("PYTHONUNBUFFERED", "1")
    stand_in(tmp_path, monkeypatch, "import time\n"
                                    "sys.stderr.write('Blender says '); sys.stderr.flush()\n"
                                    "send('progress', 'hoi animate: open x.blend')\n"
                                    "time.sleep(0.3)\n"
                                    "sys.stderr.write('line 0\\n'); sys.stderr.write('its last words')\n"
                                    "send('result', {})\n")
    log_path = tmp_path / "shot.log"
    with open(log_path, "a+b", buffering=0) as log:
        def note(line):
            log.write((line + "\n").encode())
        status, _ = cli_animate.run_child({}, progress=note, log=log)
    assert status == 0
    assert log_path.read_text().splitlines() == ["hoi animate: open x.blend", "Blender says line 0", "its last words"]


def test_a_user_error_is_status_2_with_its_message(tmp_path, monkeypatch):
    stand_in(tmp_path, monkeypatch, "send('error', 'x.blend: the scene has no HOI hand')\nsys.exit(2)\n")
    assert cli_animate.run_child({}) == (2, "x.blend: the scene has no HOI hand")


def test_a_crash_is_status_1_with_the_traceback_or_blenders_last_lines(tmp_path, monkeypatch):
    stand_in(tmp_path, monkeypatch, "send('crash', 'Traceback (most recent call last): boom')\nsys.exit(1)\n")
    status, report = cli_animate.run_child({})
    assert status == 1 and "exit status 1" in report and "Traceback (most recent call last): boom" in report
    stand_in(tmp_path, monkeypatch, "print('segfault-ish last words', file=sys.stderr)\nimport os\nos._exit(3)\n")
    status, report = cli_animate.run_child({})
    assert status == 1 and "exit status 3" in report and "segfault-ish last words" in report
