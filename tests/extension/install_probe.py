"""Install the extension zip into a fresh bpy and report what happened as JSON.

Run by test_install.py in a fresh Python process (not imported by pytest):

    python install_probe.py ZIP REPORT.json

``BLENDER_USER_RESOURCES`` must point at a temporary folder before this
process starts: Blender reads it once, when bpy is imported. The bundled
packages are hidden from the venv's site-packages, so they can only come from
the wheels the extension installs.
"""

import importlib.machinery
import json
import os
import sys
import traceback

REPO = "user_default"
MODULE = f"bl_ext.{REPO}.hoi_animator"
OPERATOR = "add_hand"
# Top-level modules of the bundled wheels (protobuf lives in ``google``).
BUNDLED_MODULES = ("scipy", "mcap", "mcap_protobuf", "foxglove_schemas_protobuf",
                   "google", "zstandard", "lz4")
IMPORT_CHECKS = ("scipy", "scipy.spatial", "scipy.optimize", "mcap.reader",
                 "mcap_protobuf.decoder", "foxglove_schemas_protobuf.RawImage_pb2",
                 "google.protobuf", "zstandard", "lz4.frame")


class HideFromVenv:
    """Meta path finder: bundled top-level modules never come from the venv."""

    def __init__(self, names, hidden_dirs):
        self.names = set(names)
        self.hidden = {os.path.realpath(p) for p in hidden_dirs}

    def find_spec(self, name, path=None, target=None):
        if path is not None or name not in self.names:
            return None
        visible = [p for p in sys.path if os.path.realpath(p or ".") not in self.hidden]
        spec = importlib.machinery.PathFinder.find_spec(name, visible)
        if spec is None:
            raise ModuleNotFoundError(f"No module named {name!r} outside the venv", name=name)
        return spec


def under(path, root):
    if not path:
        return False
    path, root = os.path.realpath(path), os.path.realpath(root)
    return os.path.commonpath([path, root]) == root


def main():
    zip_path, report_path = sys.argv[1], sys.argv[2]
    user = os.environ["BLENDER_USER_RESOURCES"]
    report = {"errors": [], "zip": zip_path, "user_resources": user}

    def error(where, exc):
        text = "".join(traceback.format_exception(exc))
        report["errors"].append(f"{where}: {exc!r}\n{text}".rstrip())

    try:
        probe(zip_path, user, report, error)
    except BaseException as exc:
        error("probe", exc)
    finally:
        with open(report_path, "w") as fh:
            json.dump(report, fh, indent=1, default=str)


def probe(zip_path, user, report, error):
    import bpy
    import addon_utils

    hidden = [p for p in sys.path if p.rstrip("/").endswith("site-packages") and not under(p, user)]
    report["hidden_site_packages"] = hidden
    report["bundled_preloaded"] = [m for m in BUNDLED_MODULES if m in sys.modules]
    sys.meta_path.insert(0, HideFromVenv(BUNDLED_MODULES, hidden))

    def ours(func):
        return getattr(func, "__module__", "") and func.__module__.startswith(MODULE)

    def snapshot():
        """What the add-on has put into Blender right now."""
        hoi_ops = [n for n in dir(bpy.ops.hoi) if not n.startswith("_")]
        draw_funcs = []
        for name in dir(bpy.types):
            cls = getattr(bpy.types, name, None)
            for func in getattr(getattr(cls, "draw", None), "_draw_funcs", None) or ():
                if ours(func):
                    draw_funcs.append(f"{name}:{func.__qualname__}")
        handlers = []
        for name in dir(bpy.app.handlers):
            funcs = getattr(bpy.app.handlers, name)
            if isinstance(funcs, list):
                handlers += [f"{name}:{f.__qualname__}" for f in funcs if ours(f)]
        keymap_items = []
        addon_kc = bpy.context.window_manager.keyconfigs.addon
        if addon_kc is not None:
            for km in addon_kc.keymaps:
                keymap_items += [f"{km.name}:{k.idname}" for k in km.keymap_items
                                 if k.idname.startswith("hoi.")]
        registered, stack, seen = [], [bpy.types.bpy_struct], set()
        while stack:
            for sub in stack.pop().__subclasses__():
                if sub in seen:
                    continue
                seen.add(sub)
                stack.append(sub)
                if ours(sub) and getattr(sub, "is_registered", False):
                    registered.append(sub.__name__)
        addon = bpy.context.preferences.addons.get(MODULE)
        loaded_default, loaded_state = addon_utils.check(MODULE)
        return {
            "enabled": addon is not None,
            "loaded_state": bool(loaded_state),
            "loaded_default": bool(loaded_default),
            "has_preferences": addon is not None and addon.preferences is not None,
            "scene_hoi": hasattr(bpy.types.Scene, "hoi"),
            "hoi_classes": sorted(n for n in dir(bpy.types) if n.startswith("HOI_")),
            "registered_classes": sorted(registered),
            "hoi_operators": sorted(hoi_ops),
            "draw_funcs": sorted(draw_funcs),
            "handlers": sorted(handlers),
            "keymap_items": sorted(keymap_items),
        }

    def add_hand():
        """Run hoi.add_hand in an empty file; return what it made."""
        bpy.ops.wm.read_homefile(use_empty=True)
        out = {"result": None, "hands": [], "objects": 0}
        try:
            out["result"] = sorted(bpy.ops.hoi.add_hand())
        except Exception as exc:
            error("bpy.ops.hoi.add_hand()", exc)
        out["hands"] = sorted(f"{o.name}:{o.type}" for o in bpy.data.objects if "hoi_hand" in o.keys())
        out["objects"] = len(bpy.data.objects)
        return out

    # 1. Install and enable the zip, as Blender's "Install from Disk" does.
    try:
        result = bpy.ops.extensions.package_install_files(
            repo=REPO, filepath=zip_path, enable_on_install=True)
        report["install_result"] = sorted(result)
    except Exception as exc:
        error("package_install_files", exc)
    module = sys.modules.get(MODULE)
    report["module_file"] = getattr(module, "__file__", None)
    report["module_under_user"] = under(report["module_file"], user)
    report["after_install"] = snapshot()

    # 2. The bundled wheels import, from the extension's site-packages.
    imports = {}
    for name in IMPORT_CHECKS:
        try:
            mod = __import__(name, fromlist=["_"])
            path = getattr(mod, "__file__", None) or list(getattr(mod, "__path__", []))[:1]
            path = path[0] if isinstance(path, list) and path else path
            imports[name] = {"file": path, "under_user": under(path, user),
                             "version": getattr(mod, "__version__", None)}
        except Exception as exc:
            imports[name] = {"error": repr(exc)}
    report["imports"] = imports
    try:
        from scipy.spatial.transform import Rotation
        report["scipy_works"] = bool(abs(Rotation.from_euler("z", 90, degrees=True).as_quat()[3]
                                         - 0.5 ** 0.5) < 1e-12)
    except Exception as exc:
        error("scipy.spatial.transform", exc)

    # 3. The operator makes a HOI hand rig.
    report["add_hand"] = add_hand()

    # 4. Disable and re-enable twice: once like the Preferences UI, once
    #    through addon_utils with errors collected.
    def collect(where):
        return lambda exc: error(where, exc)

    cycles = []
    for cycle in range(2):
        entry = {}
        try:
            if cycle == 0:
                entry["disable_result"] = sorted(bpy.ops.preferences.addon_disable(module=MODULE))
            else:
                addon_utils.disable(MODULE, default_set=True, handle_error=collect("disable"))
        except Exception as exc:
            error(f"disable (cycle {cycle + 1})", exc)
        entry["after_disable"] = snapshot()
        try:
            if cycle == 0:
                entry["enable_result"] = sorted(bpy.ops.preferences.addon_enable(module=MODULE))
            else:
                mod = addon_utils.enable(MODULE, default_set=True, handle_error=collect("enable"))
                entry["enable_result"] = ["FINISHED"] if mod is not None else ["CANCELLED"]
        except Exception as exc:
            error(f"enable (cycle {cycle + 1})", exc)
        entry["after_enable"] = snapshot()
        entry["add_hand"] = add_hand()
        cycles.append(entry)
    report["cycles"] = cycles


if __name__ == "__main__":
    main()
