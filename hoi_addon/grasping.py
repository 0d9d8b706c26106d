"""The scene side of the object-dependent hand pose prior and of grasp synthesis (``hoi.build_prior``,
``hoi.synthesize_grasp``; thesis 5.2-5.5, ``core.prior`` and ``core.grasp``).

Build Prior reads a demonstration from the scene: the HOI hand's active Action (a tracked or
imported hand) and the object's evaluated world pose on the same frames (a tracked or keyed
object), both in world space (the camera of an imported recording stands still, so the world
serves the velocity criterion of thesis figure 5.8 as the camera frame does). The segment poses
are ``rig.matrix_world @ forward_kinematics(anatomy_of(rig), pose)``; the object's mesh is its
mesh data times its scale (``object_tracking.object_mesh``) in the frame of its rigid world pose.

The prior's path is stored on the object as the custom property ``hoi_prior`` (absolute, or
``//``-relative when it lies beside the .blend), what Synthesize Grasp reads by default.

Synthesize Grasp works in the object's frame: the prior (retargeted to the hand, warped onto
the object when the object is not the prior's own mesh, by a correspondence file of
shared/spec/grasp.md) gives a grasp whose palm pose P is object -> hand; on the rig it is keyed
as ``inverse(rig.matrix_world) @ rigid(object.matrix_world) @ P`` on the current frame.
"""

from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ..core.errors import ExportError, InvalidInputError, SceneError
from ..core.jobs import nested
from .object_tracking import mesh_object_problem, object_mesh, rigid_part
from .rig import anatomy_of, find_hands, is_hoi_hand

PROP_PRIOR = "hoi_prior"
PROP_OBJECT = "hoi_object"
#: custom property of a grasp's Action: the grasp's metrics as JSON (shared/spec/grasp.md keys)
PROP_GRASP_METRICS = "hoi_grasp_metrics"
#: custom property of a correspondence Empty (shared/spec/grasp.md): the pair's label; a pair is two
#: Empties with the same label, one parented to the prior's object and one to the grasped object
PROP_PAIR = "hoi_pair"
PRIORS_FOLDER = "priors"
#: a target mesh within this of the prior's own vertices (metres) is the prior's object: no warp
SAME_MESH_TOLERANCE = 1e-5


# -- files --------------------------------------------------------------------------------------
def addon_folder() -> str:
    """The add-on's own folder (nothing learned is ever written there)."""
    from .preferences import ADDON_FOLDER

    return str(ADDON_FOLDER)


def stored_path(path: str) -> str:
    """``path`` as a custom property stores it: ``//``-relative when it lies in the .blend's folder."""
    if bpy.data.filepath:
        blend_dir = os.path.dirname(os.path.abspath(bpy.data.filepath))
        try:
            inside = os.path.commonpath([blend_dir, path]) == blend_dir
        except ValueError:  # another drive (Windows)
            inside = False
        if inside:
            return bpy.path.relpath(path)
    return path


def file_name(name: str) -> str:
    """An object's name as a file name (path separators replaced)."""
    cleaned = "".join("_" if c in '/\\:' else c for c in name).strip()
    return cleaned or "object"


def make_folder(folder) -> None:
    """Create ``folder`` and its parents (nothing when None or empty); ExportError naming it when that fails."""
    if not folder:
        return
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"{folder}: cannot create the folder ({exc.strerror or exc})") from None


def prior_output_path(obj, chosen: str = "") -> tuple:
    """(absolute .npz path, folder to create or None) for the prior of ``obj``.

    chosen : the user's path ("" -> ``//priors/<object>.npz`` beside the saved .blend, the first
    free of ``<object>.npz``, ``<object>_2.npz``, ... so no earlier prior is replaced).
    SceneError / ExportError when there is nowhere to write, or the path is in the add-on's folder.
    """
    if not chosen:
        if not bpy.data.filepath:
            raise SceneError("the .blend file is not saved: save it (the prior goes beside it, in "
                             f"//{PRIORS_FOLDER}/) or choose a prior file (filepath)")
        folder = os.path.abspath(bpy.path.abspath(f"//{PRIORS_FOLDER}"))
        base = file_name(obj.name)
        path, n = os.path.join(folder, f"{base}.npz"), 2
        while os.path.exists(path):
            path, n = os.path.join(folder, f"{base}_{n}.npz"), n + 1
        make = None if os.path.isdir(folder) else folder
    else:
        if chosen.startswith("//") and not bpy.data.filepath:
            raise SceneError(f"prior path {chosen!r} is relative to the .blend, which is not saved: save the "
                             ".blend or give an absolute path")
        path = os.path.abspath(bpy.path.abspath(chosen))
        if os.path.isdir(path):
            raise ExportError(f"{path}: is a folder; give a prior file (.npz)")
        if not path.lower().endswith(".npz"):
            raise ExportError(f"{path}: choose a .npz file name for the prior")
        if not os.path.isdir(os.path.dirname(path)):
            raise ExportError(f"{path}: the folder {os.path.dirname(path)} does not exist; create it or "
                              "choose another path")
        make = None
    from .preferences import refuse_addon_folder

    refuse_addon_folder(path, "the prior")
    return path, make


def prior_path_of(obj, chosen: str = "") -> str:
    """The absolute path of the prior to grasp ``obj`` with: ``chosen`` or the object's ``hoi_prior``."""
    value = chosen or obj.get(PROP_PRIOR)
    if not value:
        raise SceneError(f"object {obj.name!r} has no {PROP_PRIOR!r}: build its prior (Build Prior) or choose a "
                         "prior file (prior_path)")
    if not isinstance(value, str):
        raise SceneError(f"object {obj.name!r}: custom property {PROP_PRIOR!r} must be a file path, not {value!r}")
    if value.startswith("//") and not bpy.data.filepath:
        raise SceneError(f"prior {value!r} is relative to the .blend, which is not saved")
    path = os.path.abspath(bpy.path.abspath(value))
    if not os.path.isfile(path):
        source = "the chosen prior" if chosen else f"the prior in {PROP_PRIOR!r} of {obj.name!r}"
        raise SceneError(f"{path}: {source} does not exist; build it again (Build Prior) or choose another")
    return path


# -- Build Prior: the demonstration in the scene ------------------------------------------------------
def _animated(obj) -> bool:
    anim = obj.animation_data
    return anim is not None and anim.action is not None


def prior_hand(scene, obj, name: str = ""):
    """The HOI hand whose Action demonstrates the grasp of ``obj``.

    name : a hand's object name; "" -> the only animated hand of the scene, or the one whose
    ``hoi_object`` names ``obj``. SceneError otherwise.
    """
    if name:
        rig = bpy.data.objects.get(name)
        if rig is None or not is_hoi_hand(rig):
            raise SceneError(f"{name!r} is not a HOI hand of this file; give the name of the hand that held "
                             f"{obj.name!r}")
        if not _animated(rig):
            raise SceneError(f"hand {rig.name!r} has no Action: track it (Track Hand) or import a recording")
        return rig
    hands = [h for h in find_hands(scene) if _animated(h)]
    if not hands:
        raise SceneError("the scene has no animated HOI hand: import a recording with its hand and track it "
                         "(Track Hand)")
    if len(hands) == 1:
        return hands[0]
    paired = [h for h in hands if h.get(PROP_OBJECT) == obj.name]
    if len(paired) == 1:
        return paired[0]
    raise SceneError(f"the scene has {len(hands)} animated hands ({', '.join(h.name for h in hands)}): name the "
                     f"one that held {obj.name!r} (the operator's Hand, or the hand's {PROP_OBJECT!r})")


def build_prior_problem(context) -> str | None:
    """Why Build Prior cannot run (a poll message), or None."""
    obj = context.active_object
    problem = mesh_object_problem(obj, "build a prior for")
    if problem is not None:
        return problem
    if not _animated(obj):
        return f"object {obj.name!r} has no animation: track it first (Track Object)"
    if not any(_animated(h) for h in find_hands(context.scene)):
        return "the scene has no animated HOI hand: import a recording and track its hand (Track Hand)"
    return None


def read_demonstration(scene, rig, obj, frame_start: int = -1, frame_end: int = -1):
    """The hand's segments and the object's pose on the frames of the hand's Action.

    frame_start, frame_end : scene frames (both included); -1: the first / last keyed frame of
    the hand's Action. Returns (frames (F,) int, segments (F, 16, 4, 4) segment -> world,
    object poses (F, 4, 4) object -> world, rigid; metres). The scene's frame is restored.
    """
    from ..core.kinematics import forward_kinematics
    from .actions import action_frames, read_pose_action
    from .pointcloud import suspended

    keyed = action_frames(rig)
    first = int(np.ceil(keyed[0])) if frame_start < 0 else int(frame_start)
    last = int(np.floor(keyed[-1])) if frame_end < 0 else int(frame_end)
    if last < first:
        raise InvalidInputError(f"frames {first}-{last}: the end comes before the start (hand {rig.name!r} is "
                                f"keyed on frames {keyed[0]:g}-{keyed[-1]:g})")
    if first < keyed[0] or last > keyed[-1]:
        raise InvalidInputError(f"frames {first}-{last}: hand {rig.name!r} is keyed only on frames "
                                f"{keyed[0]:g}-{keyed[-1]:g}; choose frames inside them")
    frames = np.arange(first, last + 1)
    pose = read_pose_action(rig, frames=frames)
    segments = np.array(rig.matrix_world)[None, None] @ forward_kinematics(anatomy_of(rig), pose)
    poses = np.empty((len(frames), 4, 4))
    current, subframe = scene.frame_current, scene.frame_subframe
    try:
        with suspended():  # no point cloud refills while the object is read
            for i, frame in enumerate(frames):
                scene.frame_set(int(frame))
                poses[i] = rigid_part(obj.matrix_world)
    finally:
        with suspended():
            scene.frame_set(current, subframe=subframe)
    return frames, segments, poses


def build_prior_job(name, anatomy, segments, object_poses, fps, mesh, frames=None, sigma_factor=None,
                    contact_threshold=None):
    """A job (yielding (step, total, label)) building the prior of one demonstration; returns the HandPrior.

    segments (F, 16, 4, 4), object_poses (F, 4, 4): world, metres; fps : frames per second;
    mesh : (vertices, faces) object frame, metres; frames : None (the firmly held frames, thesis
    figure 5.8) or (start, stop) indices into the F frames; sigma_factor : factor on the maximum
    nearest-neighbour distance (default the thesis's 10); contact_threshold : metres (default 3 mm).
    """
    from ..core.prior import CONTACT_THRESHOLD, build_prior, sequence_from_poses

    yield 0, 2, f"selecting the held frames of {len(segments)} and their contacts"
    sequence = sequence_from_poses(name, anatomy, segments, object_poses, fps, mesh, frames=frames,
                                   contact_threshold=CONTACT_THRESHOLD if contact_threshold is None
                                   else contact_threshold)
    yield 1, 2, f"the prior of {len(sequence.frames)} held frames"
    prior = build_prior([sequence], **({} if sigma_factor is None else {"sigma_factor": sigma_factor}))
    yield 2, 2, f"prior: {len(prior.samples)} samples"
    return prior, sequence


# -- Synthesize Grasp -----------------------------------------------------------------------------------
def grasp_problem(context) -> str | None:
    """Why Synthesize Grasp cannot run (a poll message), or None."""
    return mesh_object_problem(context.active_object, "grasp")


def grasp_hand(context, obj):
    """The selected HOI hand to pose (None: a new one is to be added); SceneError for several."""
    hands = [o for o in context.selected_objects if is_hoi_hand(o)]
    if len(hands) > 1:
        raise SceneError(f"{len(hands)} HOI hands are selected ({', '.join(h.name for h in hands)}): select one "
                         "to pose, or none to add a new hand")
    if hands:
        scale = np.array(hands[0].matrix_world.to_scale())
        if np.any(np.abs(scale - 1.0) > 1e-4):
            raise SceneError(f"hand {hands[0].name!r} has the scale {tuple(np.round(scale, 4))}: a grasp is in "
                             "metres, so the hand needs scale 1 (apply the scale to its anatomy instead)")
    return hands[0] if hands else None


def same_mesh(prior, vertices) -> bool:
    """True when ``vertices`` (V, 3) are the prior's own mesh vertices (the prior's object)."""
    own = np.asarray(prior.mesh_vertices, float)
    return own.shape == np.shape(vertices) and bool(np.allclose(own, vertices, atol=SAME_MESH_TOLERANCE))


def pair_empties_of(obj) -> dict:
    """{label: [Empties]} of the Empties parented to ``obj`` that carry a ``hoi_pair`` label."""
    out = {}
    for child in obj.children:
        if child.type == 'EMPTY' and PROP_PAIR in child.keys():
            out.setdefault(str(child[PROP_PAIR]), []).append(child)
    return out


def _point_in(obj, empty) -> np.ndarray:
    """(3,) the Empty's world position in ``obj``'s mesh frame (``object_mesh``'s), metres."""
    world = np.append(np.array(empty.matrix_world)[:3, 3], 1.0)
    return (np.linalg.inv(rigid_part(obj.matrix_world)) @ world)[:3]


def empty_correspondences(scene, target):
    """The correspondences of pair Empties (shared/spec/grasp.md): each Empty parented to ``target``
    with a ``hoi_pair`` label, paired with the Empty of the same label on the other mesh (the
    prior's object). Returns (``core.warp.Correspondences``: source points in the other object's
    mesh frame, target points in ``target``'s; the other object) or None when no pair Empty is
    parented to ``target``. SceneError names the Empty or label when a pair is incomplete or
    ambiguous; too few or coplanar pairs are ``Correspondences.validate``'s errors."""
    from ..core.warp import Correspondences

    ours = pair_empties_of(target)
    if not ours:
        return None
    for label, empties in ours.items():
        if len(empties) > 1:
            raise SceneError(f"Empties {', '.join(repr(e.name) for e in empties)} on {target.name!r} share the "
                             f"{PROP_PAIR} {label!r}: give each pair its own label")
    theirs = {}             # label -> [(object, Empty)] on the other meshes
    for obj in scene.objects:
        if obj is not target and obj.type == 'MESH':
            for label, empties in pair_empties_of(obj).items():
                theirs.setdefault(label, []).extend((obj, e) for e in empties)
    for label, (empty,) in ours.items():
        if label not in theirs:
            raise SceneError(f"Empty {empty.name!r} on {target.name!r} ({PROP_PAIR} {label!r}) has no partner: add an "
                             f"Empty with the same {PROP_PAIR} parented to the prior's object, at the matching point")
        if len(theirs[label]) > 1:
            names = ", ".join(f"{e.name!r} on {o.name!r}" for o, e in theirs[label])
            raise SceneError(f"{PROP_PAIR} {label!r} of Empty {empty.name!r} is on several other Empties ({names}): "
                             "one partner per pair")
    sources = sorted({theirs[label][0][0].name for label in ours})
    if len(sources) > 1:
        raise SceneError(f"the pair Empties of {target.name!r} have their partners on {len(sources)} objects "
                         f"({', '.join(map(repr, sources))}): parent them all to the prior's object")
    source = bpy.data.objects[sources[0]]
    labels = sorted(ours)
    pairs = Correspondences(np.array([_point_in(source, theirs[label][0][1]) for label in labels]).reshape(-1, 3),
                            np.array([_point_in(target, ours[label][0]) for label in labels]).reshape(-1, 3),
                            labels, path=f"the pair Empties of {target.name!r} and {source.name!r}")
    pairs.validate()
    return pairs, source


def pair_problem(context) -> str | None:
    """Why Add Pair cannot run (a poll message), or None: it needs exactly two mesh objects selected."""
    meshes = [o for o in context.selected_objects if o.type == 'MESH']
    if len(meshes) != 2 or len(context.selected_objects) != 2:
        return (f"select two meshes (the prior's object and the one to grasp), not {len(context.selected_objects)} "
                f"object(s) with {len(meshes)} mesh(es)")
    return None


def add_pair_empties(context, label: str = "") -> tuple:
    """A correspondence pair (shared/spec/grasp.md) on the two selected meshes: an Empty parented to
    each, at its mesh's surface point nearest the 3D cursor, both with ``hoi_pair`` = ``label``
    (empty: the first "pair N" free on both). Returns (label, (Empty, Empty)); SceneError for a
    label either mesh already has. The artist then moves each Empty to the matching point."""
    from mathutils import Matrix

    problem = pair_problem(context)
    if problem is not None:
        raise SceneError(problem)
    meshes = sorted(context.selected_objects, key=lambda o: o.name)
    used = set(pair_empties_of(meshes[0])) | set(pair_empties_of(meshes[1]))
    if not label:
        label = next(f"pair {n}" for n in range(1, len(used) + 2) if f"pair {n}" not in used)
    elif label in used:
        raise SceneError(f"the label {label!r} is taken on {' or '.join(repr(m.name) for m in meshes)}: choose "
                         "another (each pair its own hoi_pair)")
    cursor = context.scene.cursor.location
    empties = []
    for obj in meshes:
        local = obj.matrix_world.inverted() @ cursor
        found, point, _, _ = obj.closest_point_on_mesh(local)
        empty = bpy.data.objects.new(f"{label} ({obj.name})", None)
        empty.empty_display_type = 'SPHERE'
        empty.empty_display_size = 0.004
        for collection in obj.users_collection:
            collection.objects.link(empty)
        empty.parent = obj
        empty.matrix_parent_inverse = Matrix.Identity(4)
        empty.location = point if found else local
        empty[PROP_PAIR] = label
        empties.append(empty)
    return label, tuple(empties)


def grasp_job(prior_path, mesh, what: str, pairs_path=None, anatomy=None, settings=None, pairs=None,
              pairs_source=None):
    """A job (yielding (step, total, label)) synthesizing one grasp of a mesh; returns
    (GraspResult, Anatomy of the hand, warp report or None).

    mesh : (vertices (V, 3), faces (T, 3)) the target object, object frame, metres, closed
    what : the target's name in messages; pairs_path : a correspondence file (grasp.md), None
    when the target is the prior's own mesh; anatomy : the hand (None: the prior's first hand).
    pairs, pairs_source : instead of the file, ``core.warp.Correspondences`` from pair Empties
    (``empty_correspondences``) and (name, vertices (V, 3)) of the object their source points are
    on, which must be the prior's own object (its mesh frame is the prior's).
    """
    from ..core.grasp import GraspSettings, iter_synthesize_grasp
    from ..core.graspmetrics import ObjectSurface
    from ..core.prior import HandPrior
    from ..core.warp import MeshWarp, check_object_mesh, read_correspondences

    settings = settings or GraspSettings()
    steps = 3 + settings.levels + settings.refine_rounds + 3
    yield 0, steps, f"loading the prior {os.path.basename(prior_path)}"
    prior = HandPrior.load(prior_path)
    vertices, faces = mesh
    check_object_mesh(vertices, faces, what)
    if anatomy is None:
        anatomy = prior.anatomy or (prior.anatomies[0] if prior.anatomies else None)
        if anatomy is None:
            raise InvalidInputError(f"{prior_path}: the prior names no hand; select a HOI hand to grasp with")
    report = None
    adapted = prior.retargeted(anatomy)
    if pairs is None and pairs_path:
        pairs = read_correspondences(pairs_path)
    elif pairs is not None and pairs_source is not None and not same_mesh(prior, pairs_source[1]):
        raise InvalidInputError(
            f"the pair Empties' other object {pairs_source[0]!r} is not the prior's own object "
            f"({len(pairs_source[1])} vertices, {len(prior.mesh_vertices)} in {os.path.basename(prior_path)}): "
            "parent the other Empty of each pair to the object the prior was built from")
    if pairs is not None:
        yield 1, steps, f"warping the prior onto {what}"
        warp = MeshWarp.fit(prior.mesh_vertices, prior.mesh_faces, vertices, faces, pairs,
                            source_name=f"{prior_path} (the prior's mesh)", target_name=what)
        adapted = adapted.warped(warp)
        report = warp.report
    elif not same_mesh(prior, vertices):
        raise InvalidInputError(
            f"{what} is not the prior's own object ({len(vertices)} vertices here, {len(prior.mesh_vertices)} in "
            f"{os.path.basename(prior_path)}): give a correspondence file (shared/spec/grasp.md), or pairs of "
            f"Empties with a {PROP_PAIR!r} label on it and on the prior's object (Add Pair, with both selected), to "
            "warp the prior onto it")
    surface = ObjectSurface(vertices, faces, what=what)
    yield 2, steps, "synthesizing"
    result = yield from nested(iter_synthesize_grasp(adapted, anatomy, surface, settings), 2, steps)
    yield steps, steps, "done"
    return result, anatomy, report


def place_grasp(context, obj, rig, anatomy, result, frame: int):
    """Key the grasp on ``rig`` (None: a new hand of ``anatomy`` is built) in a NEW Action with one key
    on ``frame``, the hand placed relative to ``obj``'s current world pose; return (rig, action, new)."""
    from ..core.kinematics import HandPose
    from .actions import ACTION_PREFIX, free_action_name, write_pose_action
    from .rig import build_hand

    world_obj = rigid_part(obj.matrix_world)
    new = rig is None
    created = []
    try:
        if new:
            name = "HOI Hand." + ("R" if anatomy.side == "right" else "L")
            rig, mesh = build_hand(context, anatomy, name=name)
            created = [rig, mesh]
            from mathutils import Matrix
            rig.matrix_world = Matrix(world_obj.tolist())
            rig[PROP_OBJECT] = obj.name  # scene.md: the hand that animates this object
            arm_from_obj = np.eye(4)
        else:
            arm_from_obj = np.linalg.inv(np.array(rig.matrix_world)) @ world_obj
        pose = HandPose(arm_from_obj @ result.pose.palm, result.pose.angles)
        action = write_pose_action(rig, pose, frame_start=frame,
                                   name=free_action_name(f"{ACTION_PREFIX}{obj.name}_grasp"))
        action[PROP_GRASP_METRICS] = json.dumps(result.metrics)
    except BaseException:
        _remove_built(created)
        raise
    return rig, action, new


def _remove_built(objects):
    for obj in objects:
        data = obj.data
        collections = list(obj.users_collection)
        bpy.data.objects.remove(obj)
        if data is not None and data.users == 0:
            (bpy.data.armatures if isinstance(data, bpy.types.Armature) else bpy.data.meshes).remove(data)
        for c in collections:
            if c.name in bpy.data.collections and len(c.all_objects) == 0 and c.users <= 1:
                bpy.data.collections.remove(c)


def metrics_text(metrics: dict) -> str:
    """One line of a grasp's metrics: penetration, contact distances, anatomical violation."""
    contacts = ", ".join(f"{name} {mm:.1f}" for name, mm in metrics.get("contact_mm", {}).items()) or "none"
    return (f"max penetration {metrics['max_penetration_mm']:.2f} mm, penetration volume "
            f"{metrics['penetration_volume_cm3']:.3f} cm^3, anatomical violation "
            f"{metrics['anatomical_violation_deg']:.1f} deg; contact distances (mm): {contacts}")


__all__ = ["PROP_PRIOR", "PROP_GRASP_METRICS", "prior_output_path", "prior_path_of", "stored_path", "prior_hand",
           "build_prior_problem", "read_demonstration", "build_prior_job", "grasp_problem", "grasp_hand",
           "same_mesh", "grasp_job", "place_grasp", "metrics_text"]
