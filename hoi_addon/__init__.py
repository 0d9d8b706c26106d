"""The Blender side of HOI Animator that is neither an operator nor a panel.

PropertyGroups (``Scene.hoi``), preferences, the rig and mesh builders, scene
readers and writers (Actions), FBX export and the progress runner. Imports
bpy and ``core``; ``core`` never imports this package.
"""

from . import preferences, properties

_MODULES = (preferences, properties)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
