"""UI only: the HOI sidebar and menu entries; draw functions, no logic."""

from . import menus, sidebar

_MODULES = (sidebar, menus)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
