"""Blender tests through the bpy module (Blender 5.0 as a Python module).

The repository is loaded as the package ``hoi_animator`` (as Blender does for
an extension, minus the ``bl_ext.<repo>.`` prefix) and registered once per
session; every test starts from a fresh empty file.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "hoi_animator"


def load_addon():
    """Import the repository as the package ``hoi_animator`` and return it."""
    if PACKAGE in sys.modules:
        return sys.modules[PACKAGE]
    spec = importlib.util.spec_from_file_location(
        PACKAGE, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def addon():
    module = load_addon()
    module.register()
    yield module
    module.unregister()


@pytest.fixture
def fresh_file(addon):
    """A fresh empty Blender file with the add-on registered; returns bpy.context."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context
