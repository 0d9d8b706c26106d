"""Tier (c): the extension zip, installed into Blender like a user would.

Builds ``dist/hoi_animator-<version>.zip`` with ``.ci/build_extension.py``
(reused when up to date), checks its listing, then installs it in a fresh
Python process with ``BLENDER_USER_RESOURCES`` pointing at a pytest temporary
folder (Blender reads it when bpy is imported, and the pytest process may
already have bpy imported by the Blender tests). That process
(``install_probe.py``) hides the venv's copies of the bundled packages, so
they can only come from the extension's wheels, and reports as JSON.
"""

import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

if importlib.util.find_spec("bpy") is None:  # bpy itself runs in a subprocess only
    pytest.skip("the bpy module is not installed (run `make setup`)", allow_module_level=True)

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / ".ci" / "build_extension.py"
PROBE = Path(__file__).with_name("install_probe.py")
MODULE = "bl_ext.user_default.hoi_animator"
# Anything under these never belongs in the zip.
EXCLUDED_PREFIXES = ("tests/", "docs/", "benchmarks/", "sample_scenes/", "out/", "dist/",
                     "build/", ".venv/", ".git/", ".ci/", ".pytest_cache/", "node_modules/")
EXCLUDED_NAMES = ("Makefile", "pyproject.toml", "requirements.lock", "requirements.in",
                  ".gitignore")
PACKAGE_DIRS = ("core/", "hoi_addon/", "operators/", "panels/")

pytestmark = pytest.mark.blender


def manifest():
    with (ROOT / "blender_manifest.toml").open("rb") as fh:
        return tomllib.load(fh)


@pytest.fixture(scope="module")
def built_zip():
    """Path of the extension zip, built (or reused when fresh) into dist/."""
    result = subprocess.run(
        [sys.executable, str(BUILD), "--out", "dist", "--if-stale"],
        cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"build failed:\n{result.stdout}\n{result.stderr}"
    path = Path(result.stdout.strip().splitlines()[-1])
    assert path.is_file(), f"the builder printed {path}, which does not exist"
    return path


@pytest.fixture(scope="module")
def report(built_zip, tmp_path_factory):
    """Install the zip in a fresh bpy process; return its JSON report and logs."""
    tmp = tmp_path_factory.mktemp("blender_user")
    user = tmp / "user"
    report_path = tmp / "report.json"
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTHON", "BLENDER_"))}
    env["BLENDER_USER_RESOURCES"] = str(user)
    proc = subprocess.run(
        [sys.executable, str(PROBE), str(built_zip), str(report_path)],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=300)
    logs = (f"--- probe exit code {proc.returncode}\n--- stdout:\n{proc.stdout[-6000:]}\n"
            f"--- stderr:\n{proc.stderr[-6000:]}")
    assert report_path.is_file(), f"the probe wrote no report\n{logs}"
    data = json.loads(report_path.read_text())
    data["_logs"] = logs
    data["_returncode"] = proc.returncode
    return data


def explain(report, what=None):
    errors = "\n".join(report.get("errors", [])) or "(none)"
    shown = json.dumps(what, indent=1) if what is not None else ""
    return f"{shown}\n--- errors in the probe:\n{errors}\n{report['_logs']}"


def test_zip_listing(built_zip):
    with zipfile.ZipFile(built_zip) as zf:
        names = [n for n in zf.namelist() if not n.endswith("/")]
        assert zf.testzip() is None
    wheels = {w.removeprefix("./") for w in manifest()["wheels"]}
    bad = [n for n in names
           if n.startswith(EXCLUDED_PREFIXES) or n in EXCLUDED_NAMES
           or "__pycache__/" in n or n.endswith((".pyc", ".blend1", ".zip"))
           or any(part.startswith(".") for part in n.split("/"))]
    assert not bad, f"files that must not ship: {bad}"
    assert "__init__.py" in names and "blender_manifest.toml" in names
    for folder in PACKAGE_DIRS:
        assert f"{folder}__init__.py" in names, f"{folder} is missing from the zip"
    zipped_wheels = {n for n in names if n.endswith(".whl")}
    assert zipped_wheels == wheels, "the zip's wheels differ from the manifest's"
    assert not [w for w in zipped_wheels if w.split("/")[-1].lower().startswith("numpy")]
    # Every tracked file of the package folders ships.
    tracked = subprocess.run(["git", "ls-files", "__init__.py", *PACKAGE_DIRS], cwd=ROOT,
                             capture_output=True, text=True).stdout.split()
    missing = [t for t in tracked if t.endswith(".py") and t not in names]
    assert not missing, f"tracked package files missing from the zip: {missing}"


def test_installed_and_enabled(report):
    assert report.get("install_result") == ["FINISHED"], explain(report)
    state = report["after_install"]
    assert state["enabled"] and state["loaded_state"], explain(report, state)
    assert report["module_under_user"], explain(report, report.get("module_file"))
    assert state["has_preferences"], explain(report, "no AddonPreferences for " + MODULE)
    assert state["scene_hoi"], explain(report, state)
    assert "add_hand" in state["hoi_operators"], explain(report, state)


def test_bundled_wheels_import_from_the_extension(report):
    assert report["bundled_preloaded"] == [], explain(report, report["bundled_preloaded"])
    imports = report.get("imports", {})
    bad = {name: info for name, info in imports.items() if not info.get("under_user")}
    assert imports and not bad, explain(report, bad)
    assert report.get("scipy_works"), explain(report)


def test_add_hand_makes_a_rig(report):
    made = report.get("add_hand", {})
    assert made.get("result") == ["FINISHED"], explain(report, made)
    assert made["hands"], explain(report, made)


def test_disable_enable_twice_is_clean(report):
    cycles = report.get("cycles", [])
    assert len(cycles) == 2, explain(report)
    enabled = report["after_install"]
    for number, cycle in enumerate(cycles, 1):
        off = cycle["after_disable"]
        leftovers = {key: off[key] for key in ("hoi_classes", "registered_classes",
                                               "hoi_operators", "draw_funcs",
                                               "handlers", "keymap_items") if off[key]}
        assert not off["enabled"] and not off["scene_hoi"] and not leftovers, \
            explain(report, {"cycle": number, "after_disable": off})
        on = cycle["after_enable"]
        assert cycle["enable_result"] == ["FINISHED"], explain(report, cycle)
        for key in ("enabled", "scene_hoi", "has_preferences", "hoi_classes",
                    "registered_classes", "hoi_operators", "draw_funcs", "handlers",
                    "keymap_items"):
            assert on[key] == enabled[key], explain(report, {"cycle": number, key: on[key],
                                                             "at install": enabled[key]})
        assert cycle["add_hand"]["result"] == ["FINISHED"] and cycle["add_hand"]["hands"], \
            explain(report, {"cycle": number, "add_hand": cycle["add_hand"]})


def test_no_errors_or_tracebacks(report):
    assert not report["errors"], explain(report)
    assert report["_returncode"] == 0, explain(report)
    assert "Traceback" not in report["_logs"], explain(report)
