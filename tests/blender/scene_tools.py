"""Small scene builders shared by the Blender tests (the bpy module)."""

import bpy


def camera_object(name="Camera Body"):
    """The camera of core.objects as a mesh object linked to the scene (rest articulation)."""
    from hoi_animator.core.objects import make_object

    verts, faces, _ = make_object("camera").mesh()
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj
