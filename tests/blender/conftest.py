"""Blender tests through the bpy module (Blender 5.0 as a Python module).

The repository is loaded as the package ``hoi_animator`` (as Blender does for
an extension, minus the ``bl_ext.<repo>.`` prefix) and registered once per
session; every test starts from a fresh empty file.
"""

import bpy  # the bpy module is part of the environment: a missing one must fail, not skip
import pytest

from sample_scenes._bootstrap import load_addon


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
