"""The hand rig in Blender: an Armature and a skinned mesh built from an Anatomy.

The rig speaks the core's language without a conversion layer (see
``shared/spec/hand-model.md``):

* armature space is the palm frame of the rest pose, and every bone's rest
  matrix (``Bone.matrix_local``) equals ``anatomy.rest_frames[s]``: head at
  the segment's proximal keypoint, tail at its distal one, +Y along the
  segment, +Z palmar, so flexion is local X on every finger;
* pose bones: the palm in 'QUATERNION' mode, every finger bone in Euler
  'YZX' with ``rotation_euler = (flex, twist, abd)``, which is the core's
  ``Rx(flex) Rz(abd) Ry(twist)``;
* the rig object carries ``hoi_hand`` (side) and ``hoi_anatomy`` (JSON) as
  in ``shared/spec/scene.md``.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Vector

from ..core.anatomy import Anatomy
from ..core.errors import HoiError, SceneError
from ..core.handmodel import (
    ABD, JOINT_HAS_DOF, N_SEGMENTS, ROOT_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_PARENT, SIDES,
)
from ..core.naming import bone_names
from .materials import principled_material

#: custom property names on the rig object (shared/spec/scene.md)
PROP_HAND = "hoi_hand"
PROP_ANATOMY = "hoi_anatomy"

#: name of the skin material shared by every HOI hand of a file
SKIN_MATERIAL = "HOI Skin"
SKIN_COLOR = (0.80, 0.57, 0.46, 1.0)


# -- reading the scene ----------------------------------------------------------------
def is_hoi_hand(obj) -> bool:
    """True for an armature object carrying the ``hoi_hand`` property."""
    return (obj is not None and getattr(obj, "type", None) == 'ARMATURE'
            and obj.get(PROP_HAND) is not None)


def find_hands(scene) -> list:
    """The HOI hands (armature objects with ``hoi_hand``) of ``scene``, by name."""
    return sorted((obj for obj in scene.objects if is_hoi_hand(obj)), key=lambda o: o.name)


def side_of(rig) -> str:
    """``"right"`` or ``"left"`` from the rig's ``hoi_hand``; SceneError otherwise."""
    side = rig.get(PROP_HAND)
    if side not in SIDES:
        raise SceneError(f"object {rig.name!r}: custom property {PROP_HAND!r} must be 'right' or "
                         f"'left', not {side!r}")
    return side


def anatomy_of(rig) -> Anatomy:
    """The Anatomy stored in the rig's ``hoi_anatomy`` property.

    Raises SceneError naming the object when the property is missing, is not
    valid anatomy JSON, or disagrees with ``hoi_hand``.
    """
    if rig is None:
        raise SceneError("no hand object given")
    text = rig.get(PROP_ANATOMY)
    if text is None:
        raise SceneError(f"object {rig.name!r} is not a HOI hand: it has no {PROP_ANATOMY!r} "
                         "custom property (make hands with Add > HOI Hand)")
    if not isinstance(text, str):
        raise SceneError(f"object {rig.name!r}: custom property {PROP_ANATOMY!r} must be a JSON "
                         f"string, not {type(text).__name__}")
    try:
        anatomy = Anatomy.from_json(text, source=f"object {rig.name!r} property {PROP_ANATOMY!r}")
    except HoiError as exc:
        raise SceneError(f"malformed hand anatomy: {exc}") from None
    side = rig.get(PROP_HAND)
    if side is not None and side != anatomy.side:
        raise SceneError(f"object {rig.name!r}: {PROP_HAND!r} is {side!r} but its anatomy is a "
                         f"{anatomy.side} hand")
    return anatomy


def rig_bone_names(rig) -> tuple[str, ...]:
    """The rig's 16 bone names in SEGMENT_NAMES order; SceneError if one is missing."""
    names = bone_names("RIGIFY", side_of(rig))
    missing = [n for n in names if n not in rig.pose.bones]
    if missing:
        raise SceneError(f"hand {rig.name!r} lacks the bones {', '.join(missing)}")
    return names


# -- building ---------------------------------------------------------------------------
def build_hand(context, anatomy: Anatomy, name: str = "HOI Hand", location=(0.0, 0.0, 0.0)):
    """Build a rigged, skinned hand for ``anatomy``; return ``(rig_object, mesh_object)``.

    A new collection (unique name, a child of the scene collection) holds the
    armature object (at ``location``, world metres, no rotation) and the mesh
    object, which is parented to the rig, has one vertex group per bone with
    the weights of ``core.handmesh`` and an Armature modifier. The new rig is
    selected and made active; the mode is left as it was. On any failure
    nothing is left behind.
    """
    from ..core.handmesh import hand_mesh  # the mesh generator (numpy only)

    scene = context.scene
    view_layer = context.view_layer
    mesh_data = hand_mesh(anatomy)
    names = bone_names("RIGIFY", anatomy.side)

    created = []  # (collection of bpy.data, datablock) to remove on failure
    prev_active = view_layer.objects.active
    prev_mode = context.mode
    try:
        if prev_mode != 'OBJECT' and prev_active is not None:
            bpy.ops.object.mode_set(mode='OBJECT')

        collection = bpy.data.collections.new(name)
        created.append((bpy.data.collections, collection))
        scene.collection.children.link(collection)

        arm = bpy.data.armatures.new(name)
        created.append((bpy.data.armatures, arm))
        rig = bpy.data.objects.new(name, arm)
        created.append((bpy.data.objects, rig))
        collection.objects.link(rig)
        rig.location = Vector(location)
        rig.rotation_mode = 'QUATERNION'
        arm.display_type = 'OCTAHEDRAL'
        rig.show_in_front = True

        _build_bones(context, rig, anatomy, names)
        _setup_pose_bones(rig, names)
        rig[PROP_HAND] = anatomy.side
        rig[PROP_ANATOMY] = anatomy.to_json()

        mesh_obj = _build_mesh(rig, collection, mesh_data, names, name, created)

        for obj in view_layer.objects:
            if obj.select_get():
                obj.select_set(False)
        rig.select_set(True)
        view_layer.objects.active = rig
    except BaseException:
        _remove_created(created)
        if prev_active is not None and prev_active.name in view_layer.objects:
            view_layer.objects.active = prev_active
        raise
    finally:
        if prev_mode != 'OBJECT' and prev_active is not None:
            # back to the object that was being edited, in its mode
            if prev_active.name in view_layer.objects:
                view_layer.objects.active = prev_active
                _restore_mode(context, prev_mode)
    return rig, mesh_obj


def _build_bones(context, rig, anatomy: Anatomy, names) -> None:
    """Edit bones whose rest matrices equal ``anatomy.rest_frames``."""
    frames = anatomy.rest_frames
    kp = anatomy.rest_keypoints
    view_layer = context.view_layer
    view_layer.objects.active = rig
    with context.temp_override(active_object=rig, object=rig, selected_objects=[rig],
                               selected_editable_objects=[rig]):
        bpy.ops.object.mode_set(mode='EDIT')
        try:
            edit_bones = rig.data.edit_bones
            bones = []
            for s in range(N_SEGMENTS):
                bone = edit_bones.new(names[s])
                bone.head = Vector(kp[SEGMENT_KEYPOINTS[s, 0]])
                bone.tail = Vector(kp[SEGMENT_KEYPOINTS[s, 1]])
                bone.align_roll(Vector(frames[s, :3, 2]))
                bone.use_deform = True
                bones.append(bone)
            roots = set(int(r) for r in ROOT_SEGMENTS)
            for s in range(1, N_SEGMENTS):
                bones[s].parent = bones[SEGMENT_PARENT[s]]
                # phalanges hang on their parent's tail; roots may move (root offsets)
                bones[s].use_connect = s not in roots
        finally:
            bpy.ops.object.mode_set(mode='OBJECT')


def _setup_pose_bones(rig, names) -> None:
    roots = set(int(r) for r in ROOT_SEGMENTS)
    for s, bone_name in enumerate(names):
        pbone = rig.pose.bones[bone_name]
        if s == 0:
            pbone.rotation_mode = 'QUATERNION'
            continue
        pbone.rotation_mode = 'YZX'
        # rotation_euler = (flex, twist, abd): a hinge has no abduction (local Z)
        pbone.lock_rotation[2] = not bool(JOINT_HAS_DOF[s - 1, ABD])
        if s not in roots:
            pbone.lock_location = (True, True, True)


def _build_mesh(rig, collection, mesh_data, names, name, created):
    vertices = np.asarray(mesh_data.vertices, dtype=np.float64)
    faces = np.asarray(mesh_data.faces, dtype=np.int64)
    weights = np.asarray(mesh_data.weights, dtype=np.float64)
    n_vertices, n_faces = len(vertices), len(faces)

    mesh = bpy.data.meshes.new(name + " Mesh")
    created.append((bpy.data.meshes, mesh))
    mesh.vertices.add(n_vertices)
    mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
    mesh.loops.add(3 * n_faces)
    mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
    mesh.polygons.add(n_faces)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n_faces, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    if hasattr(mesh, "shade_smooth"):
        mesh.shade_smooth()
    else:  # Blender < 4.1
        mesh.polygons.foreach_set("use_smooth", np.ones(n_faces, dtype=bool))

    mesh.materials.append(_skin_material())

    obj = bpy.data.objects.new(name + " Mesh", mesh)
    created.append((bpy.data.objects, obj))
    collection.objects.link(obj)
    obj.parent = rig  # identity parent inverse: mesh coordinates are armature space

    for s, bone_name in enumerate(names):
        group = obj.vertex_groups.new(name=bone_name)
        column = weights[:, s]
        for v in np.flatnonzero(column > 0.0):
            group.add((int(v),), float(column[v]), 'REPLACE')

    modifier = obj.modifiers.new("Armature", 'ARMATURE')
    modifier.object = rig
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False
    modifier.use_deform_preserve_volume = False
    return obj


def _skin_material():
    material, bsdf = principled_material(SKIN_MATERIAL, SKIN_COLOR, 0.6)
    if bsdf is not None and "Subsurface Weight" in bsdf.inputs:
        bsdf.inputs["Subsurface Weight"].default_value = 0.1
    return material


def _remove_created(created) -> None:
    for collection, block in reversed(created):
        try:
            collection.remove(block)
        except (ReferenceError, RuntimeError):
            pass


def _restore_mode(context, mode: str) -> None:
    """Return to ``mode`` (a ``context.mode`` value) if the active object allows it."""
    if context.mode == mode:
        return
    target = {'EDIT_MESH': 'EDIT', 'EDIT_ARMATURE': 'EDIT', 'EDIT_CURVE': 'EDIT',
              'EDIT_SURFACE': 'EDIT', 'EDIT_TEXT': 'EDIT', 'EDIT_METABALL': 'EDIT',
              'EDIT_LATTICE': 'EDIT', 'PAINT_WEIGHT': 'WEIGHT_PAINT',
              'PAINT_VERTEX': 'VERTEX_PAINT', 'PAINT_TEXTURE': 'TEXTURE_PAINT'}.get(mode, mode)
    try:
        bpy.ops.object.mode_set(mode=target)
    except (RuntimeError, TypeError):
        pass  # the new active object may not support the old mode; object mode is fine


def rest_matrices(rig) -> np.ndarray:
    """(16, 4, 4) the rig's bone rest matrices (armature space) in SEGMENT_NAMES order."""
    names = rig_bone_names(rig)
    return np.array([np.array(rig.data.bones[n].matrix_local) for n in names])


__all__ = ["build_hand", "find_hands", "anatomy_of", "is_hoi_hand", "side_of", "rig_bone_names",
           "rest_matrices", "PROP_HAND", "PROP_ANATOMY"]
