"""Import a hand animation from FBX: Blender's importer, the hand's bones, our hand model (issue #8).

:func:`iter_read_fbx` brings an FBX into the scene through Blender's own importer
(``bpy.ops.import_scene.fbx``), finds the hand's bones on its armatures (``hoi_addon.foreign_rig``:
Rigify, Mixamo or Unreal names, or a user's mapping), samples every frame of the animation and
converts it with ``core.fbxmotion`` (anatomy fitted to the rest pose, segments carried by their
bones, joint angles by inverse kinematics; see there). It also samples the animated objects that
are not part of the character (meshes without an Armature modifier whose world matrix changes), so
that the object the hand holds travels with it. The imported datablocks are listed in the result
so that :func:`remove_imported` can take them out again.

:func:`iter_import_fbx_animation` is the Blender path of File > Import > HOI Hand Animation: a new
HOI hand (``rig.build_hand``) per imported hand with a new Action (``actions.write_pose_action``),
the FBX's objects removed unless asked to keep them. ``hoi fbx-import`` (``core/cli_fbx.py``) uses
:func:`iter_read_fbx` in a child process and writes recordings instead.

Both are jobs (generators yielding ``(step, total, label)``); whatever fails, what the importer
brought in is removed again and the scene's current frame is restored.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from ..core.errors import (
    AmbiguousHandError, FileFormatError, HandNotFoundError, InvalidInputError, SceneError,
)
from ..core.fbxmotion import check_fbx_file, hand_motion, has_bind_pose, rigid_part
from ..core.handmodel import SEGMENT_NAMES
from .foreign_rig import HOW_TO_MAP, find_all_hands, find_hand_bones, hand_keypoints

#: Blender's FBX importer options (``bpy.ops.import_scene.fbx``): its defaults, written out so that
#: the reading does not depend on them; bones keep the file's axes (no automatic orientation), the
#: leaf bones of an exporter (``_end``) are imported: they mark the fingertips
FBX_IMPORT_OPTIONS = {
    "use_anim": True,
    "anim_offset": 1.0,
    "global_scale": 1.0,
    "bake_space_transform": False,
    "use_custom_props": False,
    "ignore_leaf_bones": False,
    "automatic_bone_orientation": False,
    "primary_bone_axis": "Y",
    "secondary_bone_axis": "X",
    "force_connect_children": False,
    "use_prepost_rot": True,
}

HOW_TO_MAP_CLI = HOW_TO_MAP
#: side choices of the import
SIDE_CHOICES = ("auto", "right", "left", "both")
#: datablock collections whose new members an import may leave behind
_DATA_KINDS = ("objects", "meshes", "armatures", "actions", "materials", "images", "textures", "cameras",
               "lights", "curves", "collections", "node_groups")
#: world-matrix change (metres, or radians times metres) below which an object counts as still
_STILL = 1e-6


# -- the importer -------------------------------------------------------------------------------------------------
def _snapshot() -> dict:
    return {kind: set(getattr(bpy.data, kind)[:]) for kind in _DATA_KINDS}


def _new_blocks(before: dict) -> dict:
    return {kind: [b for b in getattr(bpy.data, kind) if b not in before[kind]] for kind in _DATA_KINDS}


def run_importer(context, path: str) -> dict:
    """Run Blender's FBX importer on ``path``; return the new datablocks {kind: [block, ...]}.

    Raises FileFormatError naming the file when the importer fails or brings nothing in.
    """
    before = _snapshot()
    try:
        result = bpy.ops.import_scene.fbx(filepath=path, **FBX_IMPORT_OPTIONS)
    except RuntimeError as exc:
        created = _new_blocks(before)
        remove_imported(created)
        message = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unknown error"
        raise FileFormatError(f"{path}: Blender's FBX importer cannot read it ({message})") from None
    created = _new_blocks(before)
    if "FINISHED" not in result:
        remove_imported(created)
        raise FileFormatError(f"{path}: Blender's FBX importer did not finish ({', '.join(result)}); is it an "
                              "FBX 7.x binary file?")
    if not created["objects"]:
        remove_imported(created)
        raise HandNotFoundError(f"{path}: the FBX holds no objects (no armature, no mesh)")
    return created


def remove_imported(created: dict, keep=()) -> None:
    """Remove the datablocks of an import except the objects in ``keep`` and what they use."""
    keep = set(keep)
    for obj in created.get("objects", []):
        try:
            if obj not in keep:
                bpy.data.objects.remove(obj, do_unlink=True)
        except ReferenceError:
            pass
    # what only the removed objects used has no user now; blocks that use others go first
    for _ in range(3):
        for kind in ("meshes", "armatures", "curves", "cameras", "lights", "actions", "materials",
                     "node_groups", "textures", "images", "collections"):
            store = getattr(bpy.data, kind)
            for block in created.get(kind, []):
                try:
                    # the importer gives its Actions a fake user: one user left means nobody else uses it
                    unused = block.users == 0 or (block.use_fake_user and block.users == 1)
                    if unused or (kind == "collections" and not block.objects and not block.children):
                        store.remove(block)
                except ReferenceError:
                    pass


# -- what the FBX holds -------------------------------------------------------------------------------------------
def _action_range(obj):
    anim = obj.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        return None
    start, end = action.frame_range
    return float(start), float(end)


def _armature_hands(path, armatures, side, mapping, armature_name, how_to_map):
    """[(armature object, HandBones)] to import, by the side choice (see iter_read_fbx)."""
    if armature_name:
        chosen = [a for a in armatures if a.name == armature_name or a.name.split(".")[0] == armature_name]
        if not chosen:
            raise SceneError(f"{path}: no armature named {armature_name!r}; its armatures are "
                             f"{', '.join(repr(a.name) for a in armatures)}")
        armatures = chosen[:1]
    wanted = None if side in (None, "auto", "both") else side
    found, problems = [], []
    for armature in armatures:
        try:
            if side == "both":
                found += [(armature, h) for h in find_all_hands(armature, mapping)]
            else:
                found += [(armature, find_hand_bones(armature, wanted, mapping, how_to_map))]
        except AmbiguousHandError:
            if len(armatures) == 1:
                raise
            found += [(armature, h) for h in find_all_hands(armature, mapping, wanted)]
        except HandNotFoundError as exc:
            problems.append(exc)
    if not found:
        if len(problems) == 1:
            raise HandNotFoundError(f"{path}: {problems[0]}") from None
        if not problems:
            raise HandNotFoundError(f"{path}: the FBX holds no armature (only "
                                    f"{', '.join(repr(o.name) for o in armatures) or 'other objects'}); it "
                                    "carries no hand animation")
        raise HandNotFoundError(f"{path}: none of its armatures has a recognisable hand: "
                                + "; ".join(str(p) for p in problems)) from None
    if side not in ("both",):
        sides = sorted({h.side for _, h in found})
        if len(sides) > 1:
            listed = " and ".join(f"a {h.side} hand on {a.name!r} ({h.preset} names)" for a, h in found)
            raise AmbiguousHandError(f"{path} holds {listed}: choose one with --side right|left (the "
                                     "operator's Hand Side), or --side both to import both")
        if len(found) > 1:
            listed = ", ".join(repr(a.name) for a, _ in found)
            raise AmbiguousHandError(f"{path}: several armatures have a {sides[0]} hand ({listed}): choose one "
                                     "with --armature NAME (the operator's Armature)")
    return found


def _sample_frames(path, hand_armatures, objects):
    """The whole frames the animation covers, from the Actions of the hands' armatures and objects."""
    ranges = [r for r in (_action_range(o) for o in list(hand_armatures) + list(objects)) if r is not None]
    if not ranges:
        names = ", ".join(repr(a.name) for a in hand_armatures)
        raise InvalidInputError(f"{path}: has no animation: the armature {names} carries no keyed motion (only "
                                "its rest pose); export the FBX with animation (Blender: Bake Animation; other "
                                "programs: include the take / animation stack)")
    start = int(np.ceil(min(r[0] for r in ranges) - 1e-6))
    end = int(np.floor(max(r[1] for r in ranges) + 1e-6))
    return np.arange(start, max(end, start) + 1)


def _candidate_objects(created):
    """Meshes of the import that are not a character's skin (no Armature modifier)."""
    out = []
    for obj in created["objects"]:
        if obj.type != "MESH":
            continue
        if any(m.type == "ARMATURE" for m in obj.modifiers):
            continue
        out.append(obj)
    return out


def _mesh_of(obj, depsgraph):
    """(vertices (V, 3), faces (T, 3)) of ``obj`` in its own frame with its scale applied, metres."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        vertices = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", vertices)
        faces = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", faces)
    finally:
        evaluated.to_mesh_clear()
    world = np.array(obj.matrix_world)
    linear = world[:3, :3]
    rotation = rigid_part(world)[:3, :3]
    vertices = vertices.reshape(-1, 3) @ (rotation.T @ linear).T  # the scale (and shear) part
    return vertices, faces.reshape(-1, 3)


class ImportedObject:
    """An animated object of the FBX: name, poses (F, 4, 4) object -> world (rigid), mesh (V, T)."""

    def __init__(self, name, poses, mesh):
        self.name, self.poses, self.mesh = name, poses, mesh


class FbxMotion:
    """What :func:`iter_read_fbx` read.

    path : the FBX; hands : [HandMotion]; objects : [ImportedObject] (animated, not the character);
    frames : (F,) scene frames; fps : frames per second; created : the import's datablocks.
    """

    def __init__(self, path, hands, objects, frames, fps, created):
        self.path, self.hands, self.objects, self.frames, self.fps = path, hands, objects, frames, fps
        self.created = created

    def takes(self) -> list[str]:
        """The FBX's takes (animation stacks), from the importer's Action names ``<object>|<take>``."""
        names = {o.name for o in self.created["objects"]}
        found = set()
        for action in self.created["actions"]:
            try:
                owner, _, take = action.name.partition("|")
            except ReferenceError:
                continue
            if owner in names and take:
                found.add(take)
        return sorted(found)

    def warnings(self) -> list[str]:
        """What the user should know about the reading (no bind pose, several takes)."""
        name = os.path.basename(self.path)
        out = []
        if not has_bind_pose(self.path):
            out.append(f"{name} has no bind pose (no skinned mesh): Blender's importer takes the pose the rig was "
                       "saved in as its rest, and the joint angles are measured from it (with its twist taken as "
                       "0); export the character with its mesh, or in its rest pose")
        takes = self.takes()
        if len(takes) > 1:
            listed = ", ".join(repr(t) for t in takes[:8]) + (" ..." if len(takes) > 8 else "")
            out.append(f"{name} holds {len(takes)} takes ({listed}); each object was read in the take Blender's "
                       "importer gives it (its first); export one take (Blender's exporter: Bake Animation with "
                       "All Actions and NLA Strips off) to choose")
        return out


def iter_read_fbx(context, filepath, mapping: dict | None = None, side: str | None = None,
                  armature: str | None = None, rectify: bool = False, how_to_map: str = HOW_TO_MAP):
    """Import ``filepath`` with Blender's importer and read its hand motion; a job returning FbxMotion.

    mapping : {segment name: bone name} (``foreign_rig.load_mapping``) or None for the presets
    side : None/"auto" (the one hand there is; both: AmbiguousHandError asking for one), "right",
        "left" or "both"
    armature : the armature's name when several carry a hand of that side
    rectify : fit the anatomy with Hamilton & Dunsmuir's proportions (moves joints off the rig's)

    The imported datablocks stay in the file (``FbxMotion.created``) for the caller to keep or
    remove (:func:`remove_imported`); on any error they are removed here. The scene's frame is
    restored. Raises FileFormatError (missing file, not an FBX), HandNotFoundError /
    MissingBonesError / AmbiguousHandError (the bones), InvalidInputError (no animation, a hand
    that is not hand-sized).
    """
    if side not in (None,) + SIDE_CHOICES:
        raise InvalidInputError(f"hand side must be one of {', '.join(SIDE_CHOICES)}, not {side!r}")
    path = str(check_fbx_file(bpy.path.abspath(str(filepath))).absolute())
    scene = context.scene
    frame_before = (scene.frame_current, scene.frame_subframe)
    fps_before = (scene.render.fps, scene.render.fps_base)
    yield 0, None, f"importing {os.path.basename(path)}"
    created = run_importer(context, path)
    ok = False
    try:
        armatures = [o for o in created["objects"] if o.type == "ARMATURE"]
        if not armatures:
            others = ", ".join(repr(o.name) for o in created["objects"][:20])
            raise HandNotFoundError(f"{path}: the FBX holds no armature (its objects are {others}); a hand "
                                    "animation needs the hand's skeleton")
        hands = _armature_hands(path, armatures, side, mapping, armature, how_to_map)
        candidates = _candidate_objects(created)
        frames = _sample_frames(path, {a for a, _ in hands}, candidates)
        fps = scene.render.fps / scene.render.fps_base
        depsgraph = context.evaluated_depsgraph_get()

        # rest: the armature's world matrix at the first frame on the bones' rest matrices
        scene.frame_set(int(frames[0]))
        rests = []
        for arm, bones in hands:
            world = np.array(arm.evaluated_get(depsgraph).matrix_world)
            rest_bones = np.array([world @ np.array(arm.data.bones[n].matrix_local) for n in bones.names()])
            kp = hand_keypoints(arm, bones, posed=False, leaf_tips="proportions")
            rests.append((rest_bones, kp @ world[:3, :3].T + world[:3, 3]))
        posed = [np.empty((len(frames), 16, 4, 4)) for _ in hands]
        object_poses = {o.name: np.empty((len(frames), 4, 4)) for o in candidates}
        for i, frame in enumerate(frames):
            scene.frame_set(int(frame))
            for k, (arm, bones) in enumerate(hands):
                evaluated = arm.evaluated_get(depsgraph)
                world = np.array(evaluated.matrix_world)
                posed[k][i] = [world @ np.array(evaluated.pose.bones[n].matrix) for n in bones.names()]
            for obj in candidates:
                object_poses[obj.name][i] = rigid_part(np.array(obj.evaluated_get(depsgraph).matrix_world))
            yield i + 1, len(frames), f"frame {frame}"

        motions = []
        for (arm, bones), (rest_bones, rest_kp), matrices in zip(hands, rests, posed):
            source = f"{path}: the {bones.side} hand of armature {arm.name!r} in its rest pose"
            try:
                motion = hand_motion(rest_kp, rest_bones, matrices, frames, bones.side, rectify=rectify,
                                     source=source, info={"armature": arm.name, "preset": bones.preset,
                                                          "bones": dict(bones.bones)})
            except InvalidInputError as exc:
                raise InvalidInputError(f"{exc}; check the bones found ({_bone_list(bones)}) or give a mapping "
                                        "(--mapping)") from None
            motions.append(motion)
        objects = []
        scene.frame_set(int(frames[0]))
        for obj in candidates:
            poses = object_poses[obj.name]
            moved = np.abs(poses - poses[:1]).max() > _STILL
            if moved and len(obj.data.polygons):
                objects.append(ImportedObject(obj.name, poses, _mesh_of(obj, depsgraph)))
        ok = True
        return FbxMotion(path, motions, objects, frames, fps, created)
    finally:
        # the importer sets the scene's frame rate to the file's: the user's is kept (the summary says both)
        scene.render.fps, scene.render.fps_base = fps_before
        scene.frame_set(frame_before[0], subframe=frame_before[1])
        if not ok:
            remove_imported(created)


def _bone_list(bones) -> str:
    return ", ".join(f"{s}={bones.bones[s]!r}" for s in SEGMENT_NAMES[:4]) + ", ..."


# -- into the scene -----------------------------------------------------------------------------------------------
def iter_import_fbx_animation(context, filepath, mapping: dict | None = None, side: str | None = None,
                              armature: str | None = None, keep_character: bool = False,
                              keep_objects: bool = False, rectify: bool = False, how_to_map: str = HOW_TO_MAP):
    """File > Import > HOI Hand Animation: a job returning a summary dict.

    Reads the FBX (:func:`iter_read_fbx`), then builds one HOI hand per imported hand (anatomy
    fitted to the rig's rest pose, at the world origin; its palm follows the character's hand in
    the world) with a new Action ``HOI_<file>_<side>_<n>`` on the FBX's frames. keep_character keeps the
    FBX's armatures and meshes they skin; keep_objects keeps its other objects (e.g. the animated
    object the hand holds); everything else the importer brought in is removed. The scene's frame
    range is widened to the animation if it was shorter.

    The scene's frame rate stays as it was (Blender's importer sets the file's; the keys are on the
    file's frames either way): ``warnings`` says so when the two differ.

    Returns {"hands": [{"rig", "mesh", "action", "side", "preset", "armature"}], "frames": (start, end),
    "fps" (the file's), "kept": [object names], "objects": [animated object names], "path",
    "warnings": [text]}.
    """
    from ..core.kinematics import HandPose
    from .actions import write_pose_action
    from .rig import build_hand

    reading = iter_read_fbx(context, filepath, mapping, side, armature, rectify, how_to_map)
    motion = yield from reading
    warnings = motion.warnings()  # before the importer's Actions go
    built = []
    try:
        keep = set()
        if keep_character:
            keep |= {o for o in motion.created["objects"] if o.type == "ARMATURE"
                     or (o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers))}
        if keep_objects:
            keep |= {o for o in motion.created["objects"] if not (o.type == "ARMATURE" or (
                o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)))}
        start = int(motion.frames[0])
        hands = []
        for hand in motion.hands:
            base = os.path.splitext(os.path.basename(motion.path))[0]
            name = f"HOI {base} {hand.side}"
            rig, mesh = build_hand(context, hand.anatomy, name=name)
            built.append(rig)
            action = write_pose_action(rig, HandPose(hand.pose.palm, hand.pose.angles, hand.pose.root_offsets),
                                       frame_start=start, name=_free_name(f"HOI_{base}_{hand.side}"))
            hands.append({"rig": rig.name, "mesh": mesh.name, "action": action.name, "side": hand.side,
                          "preset": hand.info.get("preset"), "armature": hand.info.get("armature")})
        kept = sorted(o.name for o in keep)
        objects = [o.name for o in motion.objects]
        remove_imported(motion.created, keep)
    except BaseException:
        for rig in built:
            _remove_hand(rig)
        remove_imported(motion.created)
        raise
    scene = context.scene
    end = int(motion.frames[-1])
    if scene.frame_start > start:
        scene.frame_start = start
    if scene.frame_end < end:
        scene.frame_end = end
    scene_fps = scene.render.fps / scene.render.fps_base
    if abs(scene_fps - motion.fps) > 1e-3:
        warnings.append(f"{os.path.basename(motion.path)} runs at {motion.fps:g} fps and the scene at {scene_fps:g} "
                        f"fps; the hand is keyed on the file's frames: set the scene's frame rate to "
                        f"{motion.fps:g} fps to play it at its own speed")
    return {"hands": hands, "frames": (start, end), "fps": motion.fps, "kept": kept, "objects": objects,
            "path": motion.path, "warnings": warnings}


def _free_name(base: str) -> str:
    from .actions import free_action_name

    return free_action_name(base)


def _remove_hand(rig) -> None:
    try:
        collections = list(rig.users_collection)
        children = [c for c in bpy.data.objects if c.parent is rig]
        for child in children:
            data = child.data
            bpy.data.objects.remove(child, do_unlink=True)
            if data is not None and data.users == 0:
                bpy.data.meshes.remove(data)
        arm = rig.data
        bpy.data.objects.remove(rig, do_unlink=True)
        if arm.users == 0:
            bpy.data.armatures.remove(arm)
        for collection in collections:
            if not collection.objects and collection.users <= 1 and collection.name in bpy.data.collections:
                bpy.data.collections.remove(collection)
    except ReferenceError:
        pass


__all__ = ["iter_read_fbx", "iter_import_fbx_animation", "run_importer", "remove_imported", "FbxMotion",
           "ImportedObject", "FBX_IMPORT_OPTIONS", "SIDE_CHOICES"]
