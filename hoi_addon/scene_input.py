"""Reading the artist's scene for hand synthesis (``shared/spec/scene.md``).

* :func:`find_pairing`: which hand animates which object (the hand's
  ``hoi_object``, else the scene's single hand and single object with
  ``hoi_model``);
* :func:`read_object_animation`: the object's motion, articulation and contact
  wishes over a frame range, as a ``core.synthesis.ObjectAnimation``, and the
  absolute path of its trained model.

The scene is evaluated frame by frame (``scene.frame_set`` and the evaluated
depsgraph), so drivers, constraints and parents count; the scene's current
frame is restored afterwards. Blender units are metres.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from ..core.errors import SceneError
from ..core.handmodel import SEGMENT_NAMES
from .rig import find_hands, is_hoi_hand

#: custom property names (shared/spec/scene.md)
PROP_MODEL = "hoi_model"
PROP_OBJECT = "hoi_object"
PROP_SEGMENT = "hoi_segment"
PROP_CONTACT = "hoi_contact"
ARTICULATION_PREFIX = "hoi_articulation_"

CONTACT_ON = 0.5     # hoi_contact >= this: the wish is active
SCALE_TOLERANCE = 1e-4


# -- pairing -----------------------------------------------------------------------------------
def has_model(obj) -> bool:
    """True for an object carrying the ``hoi_model`` property (any value)."""
    return obj is not None and obj.get(PROP_MODEL) is not None


def find_objects(scene) -> list:
    """The objects of ``scene`` with ``hoi_model``, by name."""
    return sorted((o for o in scene.objects if has_model(o)), key=lambda o: o.name)


def find_pairing(scene, active=None):
    """(hand rig, object) that synthesis animates in ``scene``.

    A hand's ``hoi_object`` names its object; without one, the scene's single
    HOI hand pairs with its single object with ``hoi_model``. ``active`` (e.g.
    the active object) picks among several: a hand, or an object with
    ``hoi_model`` that a hand names. Raises SceneError saying what is missing.
    """
    hands = find_hands(scene)
    if not hands:
        raise SceneError(f"scene {scene.name!r} has no HOI hand; add one with Add > HOI Hand")
    named = [h for h in hands if h.get(PROP_OBJECT)]
    if active is not None and is_hoi_hand(active) and active in hands:
        chosen = [active]
    elif active is not None and has_model(active):
        chosen = [h for h in named if h.get(PROP_OBJECT) == active.name] or named
    else:
        chosen = named
    if chosen and chosen[0].get(PROP_OBJECT):
        if len(chosen) > 1:
            raise SceneError(f"scene {scene.name!r}: hands {', '.join(repr(h.name) for h in chosen)} each name an "
                             "object (hoi_object); make the one to animate the active object")
        hand = chosen[0]
        name = hand.get(PROP_OBJECT)
        obj = scene.objects.get(str(name))
        if obj is None:
            raise SceneError(f"hand {hand.name!r}: its {PROP_OBJECT!r} names {name!r}, which is not an object "
                             f"of scene {scene.name!r}")
        if not has_model(obj):
            raise SceneError(f"object {obj.name!r} (the {PROP_OBJECT!r} of hand {hand.name!r}) has no "
                             f"{PROP_MODEL!r} custom property: set it to its trained model (.hoimodel)")
        return hand, obj
    objects = find_objects(scene)
    if not objects:
        raise SceneError(f"scene {scene.name!r} has no object with a {PROP_MODEL!r} custom property "
                         "(the path of its trained model, .hoimodel)")
    if len(hands) > 1 and not chosen:
        raise SceneError(f"scene {scene.name!r} has {len(hands)} HOI hands and none names its object: set "
                         f"{PROP_OBJECT!r} on the hand to animate, or make it the active object")
    if len(objects) > 1:
        raise SceneError(f"scene {scene.name!r} has {len(objects)} objects with {PROP_MODEL!r} "
                         f"({', '.join(o.name for o in objects)}); set {PROP_OBJECT!r} on hand "
                         f"{(chosen or hands)[0].name!r} to the one it animates")
    return (chosen or hands)[0], objects[0]


# -- the object's animation -------------------------------------------------------------------
def model_path(obj) -> str:
    """The absolute path of ``obj``'s ``hoi_model`` (``//`` relative to the .blend); SceneError if missing."""
    value = obj.get(PROP_MODEL)
    if value is None or not isinstance(value, str) or not value.strip():
        raise SceneError(f"object {obj.name!r} has no model path: set its {PROP_MODEL!r} custom property to "
                         "its trained model (.hoimodel, absolute or //relative to the .blend)")
    path = os.path.normpath(os.path.abspath(bpy.path.abspath(value)))
    if not os.path.isfile(path):
        raise SceneError(f"object {obj.name!r}: its {PROP_MODEL!r} {value!r} ({path}) does not exist; train the "
                         "object (hoi train) or fix the path")
    return path


def _is_animated(obj) -> bool:
    while obj is not None:
        anim = obj.animation_data
        if anim is not None and (anim.action is not None or len(anim.drivers) or len(anim.nla_tracks)):
            return True
        if obj.constraints and len(obj.constraints):
            return True
        obj = obj.parent
    return False


def contact_empties(obj) -> list:
    """The children of ``obj`` with ``hoi_segment`` (contact Empties), by name; SceneError for a bad segment."""
    empties = sorted((c for c in obj.children if c.get(PROP_SEGMENT) is not None), key=lambda c: c.name)
    for empty in empties:
        segment = empty.get(PROP_SEGMENT)
        if segment not in SEGMENT_NAMES:
            raise SceneError(f"contact empty {empty.name!r} (child of {obj.name!r}): {PROP_SEGMENT!r} is "
                             f"{segment!r}, not a hand segment; use one of {', '.join(SEGMENT_NAMES)}")
    return empties


def _articulation_names(obj) -> list:
    return sorted(k[len(ARTICULATION_PREFIX):] for k in obj.keys()
                  if k.startswith(ARTICULATION_PREFIX) and len(k) > len(ARTICULATION_PREFIX))


def _number(owner, key, frame, what) -> float:
    value = owner.get(key)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{what} {owner.name!r}: custom property {key!r} is {value!r} on frame {frame}, "
                         "not a number") from None
    if not np.isfinite(value):
        raise SceneError(f"{what} {owner.name!r}: custom property {key!r} is not finite on frame {frame}")
    return value


def _rigid(matrix: np.ndarray):
    """(rigid (4, 4), scale (3,)) of an object -> world matrix."""
    scale = np.linalg.norm(matrix[:3, :3], axis=0)
    rigid = matrix.copy()
    rigid[:3, :3] = matrix[:3, :3] / np.where(scale > 1e-12, scale, 1.0)
    return rigid, scale


def _evaluated_triangles(mesh, graph):
    """(vertices (V, 3) in the mesh object's local frame, triangles (T, 3)) of its evaluated mesh."""
    evaluated = mesh.evaluated_get(graph)
    data = evaluated.to_mesh()
    try:
        data.calc_loop_triangles()
        vertices = np.empty(len(data.vertices) * 3)
        data.vertices.foreach_get("co", vertices)
        triangles = np.empty(len(data.loop_triangles) * 3, dtype=np.int64)
        data.loop_triangles.foreach_get("vertices", triangles)
    finally:
        evaluated.to_mesh_clear()
    return vertices.reshape(-1, 3), triangles.reshape(-1, 3)


def _parts(meshes, shapes, mesh_world, object_pose, warnings):
    """[core.intersection.Part] of the object's meshes (read_object_animation), or None."""
    from ..core.errors import HoiError
    from ..core.graspmetrics import ObjectSurface
    from ..core.intersection import Part

    parts = []
    to_object0 = np.linalg.inv(object_pose[0])
    for mesh, (vertices, triangles), world in zip(meshes, shapes, mesh_world):
        if not len(triangles):
            continue
        # the part's frame: the object's frame on the first frame; vertices scaled as they appear
        first = to_object0 @ world[0]
        local = vertices @ first[:3, :3].T + first[:3, 3]
        try:
            surface = ObjectSurface(local, triangles, what=f"mesh {mesh.name!r}")
        except HoiError as exc:
            if warnings is not None:
                warnings.append(f"mesh {mesh.name!r} is left out of the intersection avoidance: {exc}")
            continue
        relative = np.linalg.inv(object_pose) @ world @ np.linalg.inv(world[0]) @ object_pose[0]
        still = np.allclose(relative, np.eye(4)[None], atol=1e-9)
        parts.append(Part(surface, None if still else relative))
    return parts or None


#: a rigid model whose mesh differs from the object's by more than this share per axis is another object's
MODEL_SIZE_TOLERANCE = 0.25


def check_model_fits(obj, model, animation) -> None:
    """Refuse a rigid object's model trained on another object: the trained mesh's extent (object
    frame, metres) against the object's closed meshes on the first frame, per axis within
    MODEL_SIZE_TOLERANCE. Articulated models are recognised by their articulation names instead
    (a missing ``hoi_articulation_<name>`` is refused by the synthesis); an object without a closed
    mesh is not checked. Raises SceneError."""
    if getattr(model, "articulation_names", None) or not animation.parts:
        return
    vertices = np.asarray(model.mesh_vertices, dtype=float)
    if vertices.ndim != 2 or len(vertices) == 0:
        return
    trained = vertices.max(axis=0) - vertices.min(axis=0)
    bounds = np.array([part.surface.bounds for part in animation.parts if part.poses is None]
                      or [part.surface.bounds for part in animation.parts])
    scene_extent = bounds[:, 1].max(axis=0) - bounds[:, 0].min(axis=0)
    off = np.abs(scene_extent - trained) / np.maximum(trained, 1e-6)
    if off.max() > MODEL_SIZE_TOLERANCE:
        size = " x ".join(f"{v:.3f}" for v in scene_extent)
        other = " x ".join(f"{v:.3f}" for v in trained)
        raise SceneError(f"object {obj.name!r} measures {size} m, but its model {getattr(model, 'name', '?')!r} "
                         f"was trained on an object of {other} m: 'hoi_model' names another object's model; point it "
                         f"at this object's model or train one (Train Object)")


def read_object_animation(scene, obj, frame_start: int, frame_end: int, warnings: list | None = None,
                          depsgraph=None):
    """The artist's object animation on frames ``frame_start..frame_end`` (both included).

    Returns (core.synthesis.ObjectAnimation, absolute model path):

    * object_pose (F, 4, 4): object -> world, metres (the evaluated world matrix, scale removed);
    * articulation {name: (F,)} from the evaluated ``hoi_articulation_<name>`` properties;
    * contacts: a ContactWish per child Empty with ``hoi_segment``, active where its evaluated
      ``hoi_contact`` >= 0.5, its point the Empty's world location in the object's frame;
    * parts: the object's geometry for the intersection avoidance (core.intersection.Part): the
      object itself if it is a mesh and every mesh object parented below it (e.g. a phone's lid
      rotated by a driver on ``hoi_articulation_lid``), each rigid: its evaluated mesh on the
      first frame and its pose relative to the object on every frame (deforming modifiers are
      not followed). A mesh that is not closed cannot have an inside: it is left out with a
      warning; without any closed mesh ``parts`` is None (a rigid model then uses its own mesh).

    warnings : a list to which warnings (strings) are appended (a scale other than 1 while a
    contact is active, meshes left out of the avoidance). Raises SceneError naming the object,
    Empty or frame.
    """
    from ..core.errors import HoiError
    from ..core.synthesis import ContactWish, ObjectAnimation

    frame_start, frame_end = int(frame_start), int(frame_end)
    if frame_end < frame_start:
        raise SceneError(f"scene {scene.name!r}: frame range {frame_start}-{frame_end} is empty")
    path = model_path(obj)
    if not _is_animated(obj):
        raise SceneError(f"object {obj.name!r} has no animation: key its location and rotation (and its "
                         f"{ARTICULATION_PREFIX}<name> properties) over frames {frame_start}-{frame_end}")
    empties = contact_empties(obj)
    names = _articulation_names(obj)
    frames = frame_end - frame_start + 1
    meshes = [o for o in [obj] + list(obj.children_recursive) if o.type == 'MESH' and not is_hoi_hand(o.parent)]
    mesh_world = np.empty((len(meshes), frames, 4, 4))
    poses = np.empty((frames, 4, 4))
    scales = np.empty((frames, 3))
    articulation = {n: np.empty(frames) for n in names}
    active = np.zeros((len(empties), frames), bool)
    points = np.full((len(empties), frames, 3), np.nan)

    current, subframe = scene.frame_current, scene.frame_subframe
    try:
        for i, frame in enumerate(range(frame_start, frame_end + 1)):
            scene.frame_set(frame)
            graph = depsgraph or (bpy.context.evaluated_depsgraph_get() if bpy.context.scene == scene
                                  else scene.view_layers[0].depsgraph)
            evaluated = obj.evaluated_get(graph)
            matrix = np.array(evaluated.matrix_world, dtype=float)
            poses[i], scales[i] = _rigid(matrix)
            for n in names:
                articulation[n][i] = _number(evaluated, ARTICULATION_PREFIX + n, frame, "object")
            inverse = np.linalg.inv(poses[i])
            for m, mesh in enumerate(meshes):
                mesh_world[m, i] = np.array(mesh.evaluated_get(graph).matrix_world, dtype=float)
            if i == 0:
                shapes = [_evaluated_triangles(mesh, graph) for mesh in meshes]
            for e, empty in enumerate(empties):
                ev = empty.evaluated_get(graph)
                value = ev.get(PROP_CONTACT)
                value = 0.0 if value is None else _number(ev, PROP_CONTACT, frame, "contact empty")
                if value >= CONTACT_ON:
                    active[e, i] = True
                    world = np.array(ev.matrix_world, dtype=float)[:3, 3]
                    points[e, i] = inverse[:3, :3] @ world + inverse[:3, 3]
    finally:
        scene.frame_set(current, subframe=subframe)

    any_active = active.any(axis=0)
    off = np.flatnonzero(any_active & np.any(np.abs(scales - 1.0) > SCALE_TOLERANCE, axis=1))
    if len(off) and warnings is not None:
        f = int(off[0])
        warnings.append(f"object {obj.name!r} has scale {tuple(np.round(scales[f], 4))} on frame "
                        f"{frame_start + f} while a contact is active; scale must stay 1 while a hand holds it "
                        "(the hand uses the unscaled object)")
    try:
        contacts = [ContactWish(str(empty[PROP_SEGMENT]), active[e], np.nan_to_num(points[e]))
                    for e, empty in enumerate(empties)]
        parts = _parts(meshes, shapes, mesh_world, poses, warnings) if meshes else None
        animation = ObjectAnimation(scene.render.fps / scene.render.fps_base, poses, articulation, contacts,
                                    parts)
    except HoiError as exc:
        raise SceneError(f"object {obj.name!r}: {exc}") from None
    return animation, path


__all__ = ["find_pairing", "find_objects", "has_model", "model_path", "contact_empties",
           "read_object_animation", "check_model_fits", "PROP_MODEL", "PROP_OBJECT", "PROP_SEGMENT", "PROP_CONTACT",
           "ARTICULATION_PREFIX"]
