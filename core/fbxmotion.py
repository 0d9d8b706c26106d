"""Another rig's hand motion in the project's hand model, and its recording (issue #8, FBX import).

The Blender side (``hoi_addon.fbx_import``) reads an FBX through Blender's importer and hands this
module plain arrays: the 21 keypoints of the rig's rest pose (bone heads, see
``hoi_addon.foreign_rig.hand_keypoints``), the 16 bones' rest matrices and their posed matrices per
frame. The conversion is independent of the other rig's rest pose, bone rolls and bone axes:

1. the anatomy is fitted to the rest pose's keypoints (``core.fitting.fit_anatomy``, thesis 4.2.2:
   the palm frame from wrist, middle MCP and the MCP line; phalanx lengths as measured; flexion and
   abduction that point every segment at its measured direction, twist 0 -- a rest pose does not
   show twist, and another rig's bone roll is arbitrary, so it cannot either). This gives our
   segment frames S_rest in the rig's rest pose, which need not be flat (the rig's rest angles);
2. every segment is carried rigidly by its bone: S(t) = B(t) inverse(B_rest) S_rest, with B the
   bone's rigid world matrix. Whatever axes and roll the bone has cancel out, because only its
   motion relative to its own rest enters;
3. joint angles, palm pose and root offsets from the segment poses by the project's inverse
   kinematics (``core.kinematics.inverse_kinematics``); keypoints from the segments.

The recording (:func:`write_motion_recording`) follows ``shared/spec/recording.md`` as a tracked
sequence: /hand/segments, /hand/keypoints, /hand/joints, the anatomy as "hand_anatomy.json",
optionally /object/pose with the object's mesh as "object.ply". The FBX scene's world (Blender's
axes: Z up, metres) is the recording's "camera" frame. An FBX has no depth images, but
/camera/depth is a required channel, so every frame carries an empty placeholder image
(:data:`PLACEHOLDER_SIZE` pixels, all "no data") with a nominal calibration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .anatomy import Anatomy
from .errors import FileFormatError, InvalidInputError, MappingFileError
from .fitting import fit_anatomy
from .handmodel import N_SEGMENTS, SEGMENT_NAMES, angles_to_dict, check_side
from .kinematics import HandPose, forward_kinematics, inverse_kinematics, keypoints_from_segments
from .transforms import invert_transform, make_transform

#: the first bytes of every binary FBX file (Blender's importer reads binary FBX 7.x only)
FBX_MAGIC = b"Kaydara FBX Binary  \x00"
#: width and height (pixels) of the empty depth image every frame of an imported motion carries
PLACEHOLDER_SIZE = 4
#: root offsets below this (metres) are rounding noise of the file (float32 positions), set to zero
OFFSET_NOISE = 1e-6


def check_fbx_file(path) -> Path:
    """``path`` as a Path if it is an existing binary FBX file; FileFormatError naming it otherwise."""
    path = Path(path)
    if not path.exists():
        raise FileFormatError(f"{path}: no such FBX file")
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder, not an FBX file")
    try:
        with open(path, "rb") as handle:
            head = handle.read(64)
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if head.startswith(FBX_MAGIC):
        return path
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if text.startswith(b";") and b"FBX" in text:
        raise FileFormatError(f"{path}: is an ASCII FBX file; Blender's importer reads binary FBX (7.x) only: "
                              "save it as binary FBX in the program that wrote it (or with Autodesk's FBX Converter)")
    if not head:
        raise FileFormatError(f"{path}: is empty, not an FBX file")
    raise FileFormatError(f"{path}: is not an FBX file (it does not start with the binary FBX header "
                          "'Kaydara FBX Binary'); give the .fbx exported from your animation program")


def has_bind_pose(path) -> bool:
    """True when the binary FBX holds a bind pose (a ``Pose`` of type "BindPose", written with skinned meshes).

    Without one, Blender's importer takes the bones' transforms saved in the file -- the pose the rig
    was in when it was exported -- as their rest. The word is searched in the file's bytes (FBX keeps
    strings uncompressed), through a memory map, so a large file is not read into memory.
    """
    import mmap

    with open(path, "rb") as handle:
        try:
            with mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
                return data.find(b"BindPose") >= 0
        except ValueError:  # an empty file cannot be mapped
            return False


def load_mapping(path) -> dict:
    """{segment name: bone name} from a bone mapping JSON file (``hoi_addon.foreign_rig`` uses it).

    The file holds one JSON object whose keys are our segment names (``palm``, ``thumb_mc``, ...,
    ``little_dp``) and whose values are the other rig's bone names (strings); segments it leaves out
    are looked up under the naming presets. Raises MappingFileError naming the file for a missing or
    unreadable file, invalid JSON, unknown segment names, non-string or empty bone names, or an empty
    mapping.
    """
    import json

    path = Path(path)
    if not path.exists():
        raise MappingFileError(f"{path}: no such bone mapping file")
    if path.is_dir():
        raise MappingFileError(f"{path}: is a folder, not a bone mapping JSON file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MappingFileError(f"{path}: cannot read the bone mapping ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MappingFileError(f"{path}: the bone mapping is not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not data:
        raise MappingFileError(f"{path}: the bone mapping must be a JSON object {{\"palm\": \"<bone>\", ...}} "
                               "naming at least one segment")
    unknown = sorted(k for k in data if k not in SEGMENT_NAMES)
    if unknown:
        raise MappingFileError(f"{path}: unknown segment names {', '.join(map(repr, unknown))}; our segments are "
                               f"{', '.join(SEGMENT_NAMES)}")
    bad = sorted(k for k, v in data.items() if not isinstance(v, str) or not v.strip())
    if bad:
        raise MappingFileError(f"{path}: the bone names of {', '.join(bad)} must be non-empty strings")
    return {k: data[k] for k in SEGMENT_NAMES if k in data}


def rigid_part(matrices: np.ndarray) -> np.ndarray:
    """(..., 4, 4) affine (rotation, uniform or mild scale, translation) -> the nearest rigid transforms.

    The rotation is the orthonormal polar factor (SVD); the translation is kept as it is (world metres).
    """
    m = np.asarray(matrices, dtype=float)
    u, _, vt = np.linalg.svd(m[..., :3, :3])
    rotation = u @ vt
    flip = np.linalg.det(rotation) < 0
    if np.any(flip):
        raise InvalidInputError("a bone or object matrix is mirrored (negative scale); mirrored rigs cannot be "
                                "read: apply the scale in the program that wrote the FBX")
    return make_transform(rotation, m[..., :3, 3])


@dataclass
class HandMotion:
    """One hand's motion read from another rig.

    side : "right" or "left"
    anatomy : the hand fitted to the rig's rest pose (metres)
    frames : (F,) int, the scene frames
    segments : (F, 16, 4, 4) segment -> world, metres
    pose : HandPose with leading axis F (palm in the world; root offsets, metres, in the palm frame)
    keypoints : (F, 21, 3) world, metres
    rest_angles : (15, 3) radians, the rig's rest pose in our joint angles
    fit_residual : (21,) metres, how far the fitted anatomy's rest keypoints lie from the rig's
    info : free-form facts for reports (armature, preset, bone names)
    """

    side: str
    anatomy: Anatomy
    frames: np.ndarray
    segments: np.ndarray
    pose: HandPose
    keypoints: np.ndarray
    rest_angles: np.ndarray
    fit_residual: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def angles(self) -> np.ndarray:
        """(F, 15, 3) radians."""
        return self.pose.angles


def fit_rest(rest_keypoints: np.ndarray, side: str, rectify: bool = False, source: str = "the rig's rest pose"):
    """The anatomy and our segment frames in a rig's rest pose.

    rest_keypoints : (21, 3) metres, in the space the rest bone matrices are given in
    rectify : apply Hamilton & Dunsmuir's phalanx proportions (moves the joints; default off, so that
        the keypoints stay on the rig's joints)
    Returns (fit (core.fitting.AnatomyFit), rest segments (16, 4, 4)).
    """
    check_side(side)
    fit = fit_anatomy(rest_keypoints, side, rectify=rectify, source=source)
    return fit, forward_kinematics(fit.anatomy, fit.pose)


def segments_from_bones(rest_segments: np.ndarray, rest_bones: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """S(t) = B(t) inverse(B_rest) S_rest for every segment and frame.

    rest_segments : (16, 4, 4) our segment frames in the rest pose (rest space, metres)
    rest_bones : (16, 4, 4) rigid rest matrices of the bones (the same rest space)
    bones : (F, 16, 4, 4) rigid posed matrices of the bones (world, metres)
    Returns (F, 16, 4, 4) segment -> world.
    """
    carry = invert_transform(np.asarray(rest_bones, dtype=float)) @ np.asarray(rest_segments, dtype=float)
    return np.asarray(bones, dtype=float) @ carry


def hand_motion(rest_keypoints, rest_bones, bones, frames, side: str, rectify: bool = False,
                source: str = "the rig's rest pose", info: dict | None = None) -> HandMotion:
    """A rig's hand motion in our model (see the module docstring).

    rest_keypoints : (21, 3) metres; rest_bones : (16, 4, 4); bones : (F, 16, 4, 4) (any affine, made
    rigid here); frames : (F,) scene frame numbers.
    """
    bones = rigid_part(bones)
    rest_bones = rigid_part(rest_bones)
    if bones.ndim != 4 or bones.shape[1:] != (N_SEGMENTS, 4, 4) or len(bones) == 0:
        raise InvalidInputError(f"bone matrices must be (F, 16, 4, 4) with F >= 1, not {bones.shape}")
    fit, rest_segments = fit_rest(rest_keypoints, side, rectify, source)
    segments = segments_from_bones(rest_segments, rest_bones, bones)
    pose = inverse_kinematics(fit.anatomy, segments)
    if np.all(np.abs(pose.root_offsets) < OFFSET_NOISE):
        pose = HandPose(pose.palm, pose.angles)
    keypoints = keypoints_from_segments(fit.anatomy, segments)
    return HandMotion(side, fit.anatomy, np.asarray(frames, dtype=int), segments, pose, keypoints,
                      fit.pose.angles.copy(), fit.residual, dict(info or {}))


# -- the recording ------------------------------------------------------------------------------------------------
def timestamps_ns(frames, fps: float) -> np.ndarray:
    """(F,) int64 nanoseconds of scene frames at ``fps``, the first frame at 0."""
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidInputError(f"frame rate must be a positive number of frames per second, not {fps!r}")
    frames = np.asarray(frames, dtype=float)
    return np.round((frames - frames[0]) * (1e9 / fps)).astype(np.int64)


def write_motion_recording(path, motion: HandMotion, fps: float, object_poses=None, mesh=None,
                           source: str = "hoi fbx-import") -> Path:
    """Write ``motion`` as a recording of shared/spec/recording.md (see the module docstring).

    object_poses : (F, 4, 4) object -> world, rigid, or None; mesh : (vertices (V, 3), faces (T, 3)) in
    the object frame, metres, or None. The file appears only when complete (RecordingWriter).
    Returns the path.
    """
    from .recording import ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE, CameraCalibration, RecordingWriter

    n = PLACEHOLDER_SIZE
    calibration = CameraCalibration.from_intrinsics(n, n, n / 2.0, n / 2.0, n, n)
    depth = np.zeros((n, n))
    stamps = timestamps_ns(motion.frames, fps)
    if object_poses is not None:
        object_poses = np.asarray(object_poses, dtype=float)
        if object_poses.shape != (len(stamps), 4, 4):
            raise InvalidInputError(f"object poses must be ({len(stamps)}, 4, 4), one per frame, not "
                                    f"{object_poses.shape}")
    with RecordingWriter(path, calibration, hand_side=motion.side, source=source) as writer:
        writer.attach(ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE, motion.anatomy.to_json().encode())
        if mesh is not None:
            writer.attach_object_mesh(np.asarray(mesh[0], float), np.asarray(mesh[1], np.int64))
        for i, t in enumerate(stamps):
            writer.write_frame(int(t), depth, hand_segments=motion.segments[i], hand_keypoints=motion.keypoints[i],
                               hand_joints=angles_to_dict(motion.angles[i]),
                               object_pose=None if object_poses is None else object_poses[i])
    return Path(path)


__all__ = ["check_fbx_file", "has_bind_pose", "load_mapping", "rigid_part", "fit_rest", "segments_from_bones", "hand_motion", "HandMotion",
           "timestamps_ns", "write_motion_recording", "FBX_MAGIC", "PLACEHOLDER_SIZE"]
