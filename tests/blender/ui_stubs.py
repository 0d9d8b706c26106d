"""Stand-ins for what the bpy module lacks (a window, a UI layout), shared by the Blender tests.

Import as ``from tests.blender.ui_stubs import Layout, Recorder, Context`` (the repository root is
on the test path).
"""

import types

import bpy


class DrawnOperator(types.SimpleNamespace):
    """An operator button a draw function asked for: idname, text, props (what it set on the
    button's properties) and enabled (False when the layout, or one it came from, was disabled)."""


class Layout:
    """Records what a draw function asks of a layout (the bpy module cannot draw).

    ``log`` gets (method, args, kwargs) of every call; ``operators`` a DrawnOperator per button.
    Sub-layouts (row, column, box, ...) share both and inherit ``enabled``.
    """

    def __init__(self, log, operators=None, enabled=True):
        self.log = log
        self.operators = [] if operators is None else operators
        self.enabled = enabled

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)

        def call(*args, **kw):
            self.log.append((name, args, kw))
            if name == "operator":
                props = types.SimpleNamespace()
                idname = args[0] if args else kw.get("operator")
                self.operators.append(DrawnOperator(idname=idname, text=kw.get("text"), props=props,
                                                    enabled=bool(self.enabled)))
                return props
            return Layout(self.log, self.operators, self.enabled)
        return call

    def labels(self) -> list:
        """The text of every label drawn."""
        return [kw.get("text") for name, args, kw in self.log if name == "label"]


def draw_panels(context, panels=None) -> Layout:
    """Draw the HOI sidebar's panels (default: all, in order) that poll True into one Layout."""
    from hoi_animator.panels.sidebar import PANELS

    layout = Layout([])
    for panel in panels or PANELS:
        if panel.poll(context):
            panel.draw(types.SimpleNamespace(layout=layout), context)
    return layout


class Recorder:
    """Stands in for window_manager and workspace (the bpy module has no window)."""

    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        return lambda *args, **kw: self.calls.append((name,) + args)


class Context:
    """bpy.context with a recording window manager and workspace."""

    def __init__(self):
        self.window_manager, self.workspace = Recorder(), Recorder()

    def __getattr__(self, name):
        return getattr(bpy.context, name)
