"""The scene side of object tracking (``hoi.track_object``; thesis 3.3, 5.3: the object's 6D pose
per frame by ICP, ``core.objecttracking``) and what the other object operators share: which
objects are tracked meshes, the imported recordings of a scene, an object's mesh and pose in a
recording camera's frame, and keying object poses as a new Action.

Frames. An imported recording (``hoi_addon.recording_import``) puts its camera at the world
origin with a fixed rotation; the point cloud and the hand rig carry the camera's OpenCV frame
as their world transform (``world_from_opencv(camera)``). A pose P (object -> OpenCV camera)
of the tracker is keyed as the object's world matrix ``world_from_opencv(camera) @ P``, so the
keyed mesh lies on the depth points. Recording frame i shows on scene frame
``hoi_recording_frame_start + i`` (of the point cloud or rig carrying the recording's path;
1 when none says otherwise).

The object's mesh is its mesh data (no modifiers) in its local frame times its scale
(``Object.scale``, positive): the object frame in which the tracked pose is rigid. Its
location and rotation are keyed; its scale is left as it is.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from ..core.errors import InvalidInputError, SceneError
from .actions import ACTION_PREFIX, continuous_quaternions, free_action_name, matrix_to_quaternion
from .pointcloud import PROP_FRAME_START, PROP_POINT_STRIDE, PROP_RECORDING, resolve_path
from .rig import is_hoi_hand

#: the camera object's property naming its recording (set by the recording import)
PROP_RECORDING_CAMERA = "hoi_recording_camera"
DEFAULT_FRAME_START = 1
SCALE_TOLERANCE = 1e-6


@dataclass
class SceneRecording:
    """An imported recording of the scene: path (absolute), camera object, scene frame of frame 0."""

    path: str
    camera: object
    frame_start: int

    def world_from_opencv(self) -> np.ndarray:
        """(4, 4) the recording camera's OpenCV frame in world space, metres."""
        from .recording_import import world_from_opencv

        return world_from_opencv(self.camera)


# -- which objects ----------------------------------------------------------------------------
def is_point_cloud(obj) -> bool:
    """True for the depth point cloud of a recording import."""
    return obj is not None and obj.get(PROP_POINT_STRIDE) is not None and obj.get(PROP_RECORDING) is not None


def mesh_object_problem(obj, what: str) -> str | None:
    """Why ``obj`` is not an object mesh to ``what`` (a poll message), or None when it is."""
    if obj is None:
        return f"select the object's mesh to {what} (an imported scan or recording object)"
    if is_hoi_hand(obj) or (obj.parent is not None and is_hoi_hand(obj.parent)):
        return f"{obj.name!r} is a HOI hand: select the object's mesh to {what}"
    if obj.type != 'MESH':
        return f"the active object {obj.name!r} is a {obj.type.lower()}, not a mesh: select the object's mesh"
    if is_point_cloud(obj):
        return f"{obj.name!r} is a recording's depth point cloud: select the object's mesh to {what}"
    if len(obj.data.polygons) == 0:
        return f"mesh {obj.name!r} has no faces: an object to {what} needs a surface (import a scanned mesh)"
    return None


# -- recordings in the scene ------------------------------------------------------------------
def _frame_start_of(scene, path: str) -> int:
    for obj in scene.objects:
        stored = obj.get(PROP_RECORDING)
        if isinstance(stored, str) and stored and resolve_path(stored) == path:
            value = obj.get(PROP_FRAME_START, DEFAULT_FRAME_START)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
                raise SceneError(f"object {obj.name!r}: custom property {PROP_FRAME_START!r} must be a whole "
                                 f"frame number, not {value!r}")
            return int(value)
    return DEFAULT_FRAME_START


def scene_recordings(scene) -> list:
    """The imported recordings of ``scene`` (one per recording camera), by camera name."""
    out = []
    for obj in sorted(scene.objects, key=lambda o: o.name):
        stored = obj.get(PROP_RECORDING_CAMERA)
        if obj.type == 'CAMERA' and isinstance(stored, str) and stored:
            path = resolve_path(stored)
            out.append(SceneRecording(path, obj, _frame_start_of(scene, path)))
    return out


def recordings_problem(scene) -> str | None:
    """Why ``scene`` has no recording to track in (a poll message), or None."""
    recordings = scene_recordings(scene)
    if not recordings:
        return "the scene has no imported recording: import one (File > Import > HOI Recording)"
    if not any(os.path.isfile(r.path) for r in recordings):
        return f"the scene's recording {recordings[0].path} does not exist"
    return None


def choose_recording(scene, path: str = "") -> SceneRecording:
    """The scene's recording at ``path`` (any when empty and only one is imported); SceneError otherwise."""
    recordings = scene_recordings(scene)
    if not recordings:
        raise SceneError("the scene has no imported recording (a camera with 'hoi_recording_camera'): "
                         "import one with File > Import > HOI Recording")
    if path:
        wanted = resolve_path(path)
        found = [r for r in recordings if r.path == wanted]
        if not found:
            raise SceneError(f"{wanted}: this recording is not imported into the scene (imported: "
                             f"{', '.join(r.path for r in recordings)}); import it first, its camera places "
                             "the object")
        recording = found[0]
    elif len({r.path for r in recordings}) > 1:
        raise SceneError(f"the scene holds {len(recordings)} recordings ({', '.join(r.path for r in recordings)}): "
                         "choose one (the operator's Recording)")
    else:
        recording = recordings[0]
    if not os.path.isfile(recording.path):
        raise SceneError(f"{recording.path}: the recording of camera {recording.camera.name!r} does not exist")
    return recording


# -- meshes and poses -------------------------------------------------------------------------
def object_scale(obj) -> np.ndarray:
    """(3,) the object's own scale; SceneError for a zero or negative one."""
    scale = np.array(obj.scale, dtype=float)
    if np.any(scale <= SCALE_TOLERANCE):
        raise SceneError(f"object {obj.name!r} has the scale {tuple(np.round(scale, 4))}: a tracked or grasped "
                         "object needs a positive scale (apply a mirroring first)")
    return scale


def object_mesh(obj) -> tuple:
    """(vertices (V, 3) float metres, faces (T, 3) int) of ``obj``'s mesh data in the object frame.

    The mesh's local coordinates times the object's scale, its faces triangulated; the mesh's
    modifiers are not applied. SceneError for a mesh without faces.
    """
    mesh = obj.data
    if mesh is None or len(mesh.polygons) == 0:
        raise SceneError(f"mesh {obj.name!r} has no faces; the object needs a surface (import a scanned mesh)")
    vertices = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", vertices)
    mesh.calc_loop_triangles()
    faces = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", faces)
    return vertices.reshape(-1, 3) * object_scale(obj), faces.reshape(-1, 3)


def rigid_part(matrix) -> np.ndarray:
    """(4, 4) the rotation and translation of a world matrix (its scale divided out), metres."""
    m = np.array(matrix, dtype=float)
    out = np.eye(4)
    columns = np.linalg.norm(m[:3, :3], axis=0)
    if np.any(columns <= SCALE_TOLERANCE):
        raise SceneError("a world matrix with a zero scale has no rigid part")
    out[:3, :3] = m[:3, :3] / columns
    u, _, vt = np.linalg.svd(out[:3, :3])  # the nearest rotation (a shear would not survive keying)
    out[:3, :3] = u @ vt
    out[:3, 3] = m[:3, 3]
    return out


def pose_in_camera(obj, recording: SceneRecording) -> np.ndarray:
    """(4, 4) object -> OpenCV camera frame of ``recording`` at the current frame (rigid)."""
    return np.linalg.inv(recording.world_from_opencv()) @ rigid_part(obj.matrix_world)


def check_unparented(obj, what: str) -> None:
    if obj.parent is not None:
        raise SceneError(f"object {obj.name!r} is parented to {obj.parent.name!r}: {what} keys its world "
                         "pose, so clear its parent first (Object > Parent > Clear and Keep Transformation)")


def key_object_poses(obj, frames, world_poses, name: str):
    """Key rigid world poses on ``obj`` (unparented) in a NEW Action; return the Action.

    frames : (F,) scene frames; world_poses : (F, 4, 4) object -> world, metres, rigid.
    Keys ``location`` and ``rotation_quaternion`` (LINEAR, sign-continuous) and sets the
    rotation mode to 'QUATERNION'; the previous Action keeps a fake user.
    """
    from .recording_import import ObjectKeys

    frames = np.asarray(frames, dtype=float)
    world = np.asarray(world_poses, dtype=float).reshape(-1, 4, 4)
    if len(frames) == 0 or len(frames) != len(world) or not np.all(np.isfinite(world)):
        raise InvalidInputError(f"object {obj.name!r}: {len(frames)} frames for {len(world)} finite poses to key")
    anim = obj.animation_data
    previous = anim.action if anim is not None else None
    quats = continuous_quaternions(matrix_to_quaternion(world[:, :3, :3]))
    keys = ObjectKeys(obj, name or free_action_name(f"{ACTION_PREFIX}{obj.name}_tracked"))
    try:
        keys.add("location", frames, world[:, :3, 3])
        keys.add("rotation_quaternion", frames, quats)
    except BaseException:
        obj.animation_data.action = previous
        bpy.data.actions.remove(keys.action)
        raise
    if previous is not None:
        previous.use_fake_user = True
    obj.rotation_mode = 'QUATERNION'
    return keys.action


def set_world_pose(obj, world_pose) -> None:
    """Place an unparented object at a rigid world pose (its scale kept)."""
    scale = np.array(obj.scale, dtype=float)
    m = np.asarray(world_pose, dtype=float).copy()
    m[:3, :3] = m[:3, :3] * scale
    obj.matrix_world = Matrix(m.tolist())


__all__ = ["SceneRecording", "scene_recordings", "choose_recording", "recordings_problem",
           "mesh_object_problem", "is_point_cloud", "object_mesh", "object_scale", "rigid_part",
           "pose_in_camera", "check_unparented", "key_object_poses", "set_world_pose",
           "PROP_RECORDING_CAMERA"]
