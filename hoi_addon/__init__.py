"""The Blender side of HOI Animator that is neither an operator nor a panel.

PropertyGroups (``Scene.hoi``), preferences, the rig and mesh builders, scene
readers and writers (Actions), FBX export and the progress runner. Imports
bpy and ``core``; ``core`` never imports this package.
"""

from . import live_preview, pointcloud, preferences, properties
from .registration import modules_registrar

# the live preview's handler after the point cloud's: a frame shows its cloud before a re-synthesis
register, unregister = modules_registrar((preferences, properties, pointcloud, live_preview))
