"""Load the repository as the extension package ``hoi_animator`` with the bpy module.

Inside Blender the extension system imports the package as
``bl_ext.<repo>.hoi_animator``; scripts and tests that run with the bpy module
from PyPI use this loader instead, so both import the same files the same way
(relative imports, ``core`` a subpackage).
"""

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "hoi_animator"


def load_addon():
    """Import the repository as the package ``hoi_animator`` (once) and return it."""
    if PACKAGE in sys.modules:
        return sys.modules[PACKAGE]
    spec = importlib.util.spec_from_file_location(
        PACKAGE, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    spec.loader.exec_module(module)
    return module
