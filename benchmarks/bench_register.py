"""Benchmark: how long registering the HOI Animator add-on takes.

Issue 2 asks for under 0.3 s, with scipy and open3d imported lazily. Each run
is a fresh Python process that imports bpy (timed, for reference), then
imports the repository as the package ``hoi_animator`` (as Blender imports an
extension, minus the ``bl_ext.<repo>.`` prefix) and calls its ``register()``
(timed together: that is what enabling the add-on costs), then checks which
heavy modules are loaded, and unregisters. One untimed warm-up run first
writes the bytecode caches, as a user's first start of Blender would.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT, bench_main, run_python, statistics, summary  # noqa: E402

RUNS = 7
GOAL_S = 0.3
# Imported only when a job needs them, never by registering.
HEAVY = ("scipy", "open3d", "trimesh", "mcap", "skimage", "matplotlib")

CHILD = r"""
import importlib.util, json, sys, time
root = sys.argv[1] if len(sys.argv) > 1 else {root!r}
t0 = time.perf_counter()
import bpy
t1 = time.perf_counter()
heavy = {heavy!r}
after_bpy = [m for m in heavy if m in sys.modules]
spec = importlib.util.spec_from_file_location(
    "hoi_animator", root + "/__init__.py", submodule_search_locations=[root])
module = importlib.util.module_from_spec(spec)
sys.modules["hoi_animator"] = module
spec.loader.exec_module(module)
module.register()   # the root __init__ imports its submodules here
t2 = time.perf_counter()
after_register = [m for m in heavy if m in sys.modules]
registered = hasattr(bpy.types.Scene, "hoi") and "add_hand" in dir(bpy.ops.hoi)
t3 = time.perf_counter()
module.unregister()
t4 = time.perf_counter()
print(json.dumps({{"import_bpy": t1 - t0, "register": t2 - t1, "unregister": t4 - t3,
                  "after_bpy": after_bpy, "after_register": after_register,
                  "registered": registered, "hoi_modules": sorted(
                      m for m in sys.modules if m.startswith("hoi_animator"))}}))
"""


INSTALLED_CHILD = r"""
import json, sys, time
import bpy, addon_utils
heavy = {heavy!r}
module = "bl_ext.user_default.hoi_animator"
preloaded = module in sys.modules or module in bpy.context.preferences.addons
t0 = time.perf_counter()
mod = addon_utils.enable(module, default_set=True)
t1 = time.perf_counter()
ok = mod is not None and not preloaded and hasattr(bpy.types.Scene, "hoi")
print(json.dumps({{"enable": t1 - t0, "ok": ok,
                  "file": getattr(mod, "__file__", None),
                  "after_enable": [m for m in heavy if m in sys.modules]}}))
"""

INSTALL = r"""
import json, bpy
bpy.ops.extensions.package_install_files(repo="user_default", filepath={zip!r},
                                         enable_on_install=False)
print(json.dumps({{"ok": True}}))
"""


def ms(values):
    return summary([v * 1000 for v in values], unit="ms", digits=1)


def installed_runs(tmp):
    """Time enabling the installed extension zip, or return (None, reason)."""
    import subprocess
    build = subprocess.run([sys.executable, str(ROOT / ".ci" / "build_extension.py"),
                            "--out", "dist", "--if-stale"], cwd=ROOT,
                           capture_output=True, text=True, timeout=900)
    if build.returncode != 0:
        return None, "the extension zip could not be built: " + build.stderr.strip()[-300:]
    zip_path = build.stdout.strip().splitlines()[-1]
    env = {"BLENDER_USER_RESOURCES": str(tmp)}
    run_python(INSTALL.format(zip=zip_path), env=env)
    code = INSTALLED_CHILD.format(heavy=HEAVY)
    run_python(code, env=env)  # warm-up: bytecode caches, wheel sync
    runs = [run_python(code, env=env) for _ in range(RUNS)]
    if not all(r["ok"] for r in runs):
        return None, "enabling the installed extension failed"
    return runs, zip_path


def run():
    import tempfile
    code = CHILD.format(root=str(ROOT), heavy=HEAVY)
    run_python(code)  # warm-up: bytecode caches
    runs = [run_python(code) for _ in range(RUNS)]
    register = [r["register"] for r in runs]
    import_bpy = [r["import_bpy"] for r in runs]
    unregister = [r["unregister"] for r in runs]
    median = statistics.median(register)
    loaded = sorted({m for r in runs for m in r["after_register"]})
    by_bpy = sorted({m for r in runs for m in r["after_bpy"]})
    goal = f"< {GOAL_S * 1000:.0f} ms"
    rows = [
        ("register the add-on from the repository (import package + `register()`)",
         goal, f"{ms(register)}, {'met' if median < GOAL_S else 'MISSED'}"),
    ]
    notes = []
    with tempfile.TemporaryDirectory(prefix="hoi-bench-user-") as tmp:
        installed, detail = installed_runs(tmp)
    enable_ok = True
    if installed is None:
        notes.append(f"Enabling the installed zip was not measured: {detail}.")
    else:
        enable = [r["enable"] for r in installed]
        enable_ok = statistics.median(enable) < GOAL_S
        loaded = sorted(set(loaded) | {m for r in installed for m in r["after_enable"]})
        rows.append(("enable the installed extension zip (`addon_utils.enable`)", goal,
                     f"{ms(enable)}, {'met' if enable_ok else 'MISSED'}"))
    rows += [
        ("`import bpy` itself (reference, not part of the goal)", "-", ms(import_bpy)),
        ("`unregister()`", "-", ms(unregister)),
        ("heavy modules in `sys.modules` after registering (" + ", ".join(HEAVY) + ")",
         "none", ", ".join(loaded) if loaded else "none"),
        ("operators and `Scene.hoi` registered", "yes",
         "yes" if all(r["registered"] for r in runs) else "NO"),
    ]
    notes.insert(0,
        f"Each run is a fresh `python` process with the bpy module; median of {RUNS} runs after "
        f"one untimed warm-up run (bytecode caches). Registering imports "
        f"{len(runs[0]['hoi_modules'])} modules of the add-on. The installed-zip figure "
        f"installs `dist/` into a temporary `BLENDER_USER_RESOURCES` once, then times "
        f"`addon_utils.enable(\"bl_ext.user_default.hoi_animator\")`, which also checks the "
        f"bundled wheels.")
    if by_bpy:
        notes.append("Already loaded by `import bpy` alone: " + ", ".join(by_bpy) + ".")
    ok_heavy = not [m for m in loaded if m not in by_bpy]
    return {"title": "Registering the add-on", "rows": rows, "notes": notes,
            "ok": median < GOAL_S and enable_ok and ok_heavy}


if __name__ == "__main__":
    bench_main("register", run)
