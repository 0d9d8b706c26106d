"""Thin operators: read settings, call core through hoi_addon, report."""

from . import add_hand, export_fbx

_MODULES = (add_hand, export_fbx)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
