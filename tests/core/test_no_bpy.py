"""core/ is plain Python: importing any of its modules never imports Blender."""

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORE = ROOT / "core"
BLENDER_MODULES = {"bpy", "mathutils", "bmesh", "bpy_extras", "bl_math", "gpu", "aud"}


def core_modules():
    return sorted("core." + m.name for m in pkgutil.walk_packages([str(CORE)]))


def test_core_has_modules():
    assert "core.kinematics" in core_modules()
    assert "core.anatomy" in core_modules()


def test_importing_every_core_module_imports_no_blender_module():
    code = (
        "import importlib, json, sys\n"
        f"mods = {core_modules()!r}\n"
        "for m in mods: importlib.import_module(m)\n"
        f"print(json.dumps(sorted(set(sys.modules) & set({sorted(BLENDER_MODULES)!r}))))\n"
        "print(json.dumps(sorted(m for m in mods if m not in sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    blender_loaded, not_loaded = (json.loads(line) for line in out.stdout.splitlines()[-2:])
    assert blender_loaded == []
    assert not_loaded == []


def test_no_core_source_mentions_a_blender_import():
    offenders = []
    for path in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.relative_to(ROOT)}: {n}" for n in names
                          if n.split(".")[0] in BLENDER_MODULES]
    assert offenders == []
