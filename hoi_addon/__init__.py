"""The Blender side of HOI Animator that is neither an operator nor a panel.

PropertyGroups (``Scene.hoi``), preferences, the rig and mesh builders, scene
readers and writers (Actions), FBX export and the progress runner. Imports
bpy and ``core``; ``core`` never imports this package.
"""

from . import pointcloud, preferences, properties
from .registration import modules_registrar

register, unregister = modules_registrar((preferences, properties, pointcloud))
