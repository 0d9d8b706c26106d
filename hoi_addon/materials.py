"""Materials the add-on shares across objects of a file (skin, depth points, prior samples)."""

import bpy


def principled_material(name: str, color, roughness: float):
    """``(material, bsdf)``: the file's material ``name``, made once as a Principled BSDF.

    color : (4,) linear RGBA. On a new material ``bsdf`` is its Principled BSDF
    node (None if the node tree has none) for the caller to refine; on an
    existing one (the user may have edited it) ``bsdf`` is None and nothing is
    touched.
    """
    material = bpy.data.materials.get(name)
    if material is not None:
        return material, None
    material = bpy.data.materials.new(name)
    material.diffuse_color = color
    material.roughness = roughness
    if bpy.app.version < (5, 0, 0) and not material.use_nodes:
        material.use_nodes = True
    tree = material.node_tree
    bsdf = None if tree is None else next((n for n in tree.nodes if n.type == 'BSDF_PRINCIPLED'), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = color
        bsdf.inputs["Roughness"].default_value = roughness
    return material, bsdf


def attribute_color_material(name: str, attribute: str, roughness: float):
    """The file's material ``name`` (made once) whose base colour is the geometry's colour attribute
    ``attribute`` (point clouds: the depth points, the prior's samples); an existing one is kept."""
    material, bsdf = principled_material(name, (0.8, 0.8, 0.8, 1.0), roughness)
    if bsdf is not None:
        node = material.node_tree.nodes.new("ShaderNodeAttribute")
        node.attribute_name = attribute
        node.location = (bsdf.location.x - 300, bsdf.location.y)
        material.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    return material
