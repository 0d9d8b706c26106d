"""HOI Animator: hand animation from the object an artist keys.

This file makes the repository a Blender extension (see blender_manifest.toml).
It only registers and unregisters; bpy is imported inside those functions so
that plain Python (tests, the ``hoi`` command line) can import the package's
``core`` without Blender.
"""


def register():
    from . import hoi_addon, operators, panels

    hoi_addon.register()
    operators.register()
    panels.register()


def unregister():
    from . import hoi_addon, operators, panels

    panels.unregister()
    operators.unregister()
    hoi_addon.unregister()
