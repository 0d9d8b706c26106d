"""Hand poses to and from Blender Actions on a HOI rig.

The pose-bone channels ARE the core's decomposition (``core.kinematics``):

* palm bone: ``matrix_basis`` = inverse(palm rest) @ ``pose.palm`` (the palm's
  rest frame is the armature space, so this is the palm pose itself), keyed
  as ``location`` and ``rotation_quaternion`` with sign continuity between
  frames;
* every finger bone: ``rotation_euler = (flex, twist, abd)`` in mode 'YZX',
  i.e. ``Rx(flex) Rz(abd) Ry(twist)``;
* finger roots (thumb.01, f_*.01): ``location`` = the root offset (palm
  frame) expressed in the bone's rest frame, keyed only when some offset is
  non-zero (a closed chain has none).

Blender 4.4+ (and 5.0, which removed ``Action.fcurves``) get a layered,
slotted Action: one slot for the rig, one layer, one keyframe strip and its
channelbag. Blender 4.2/4.3 get a legacy Action with ``Action.fcurves``. The
path is chosen by feature detection.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.errors import InvalidInputError, SceneError
from ..core.handmodel import N_JOINTS, N_SEGMENTS, ROOT_SEGMENTS
from ..core.kinematics import HandPose
from ..core.transforms import invert_transform, make_transform
from .rig import anatomy_of, rig_bone_names

ACTION_PREFIX = "HOI_"
_LAYER_NAME = "HOI"
_EPS_OFFSET = 1e-12  # metres: root offsets below this are "zero"


# -- quaternions (w, x, y, z), numpy ---------------------------------------------------
def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation -> (..., 4) unit quaternion (w, x, y, z), w >= 0 where possible."""
    r = np.asarray(rotation, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # squared magnitudes of the four components, then the largest one decides
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    best = np.argmax(cand, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(np.take_along_axis(cand, best[..., None], -1)[..., 0], 1e-300)) * 2.0
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    a21, a02, a10 = r[..., 2, 1] + r[..., 1, 2], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 0] + r[..., 0, 1]
    options = [
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, a10 / s, a02 / s], -1),
        np.stack([d02 / s, a10 / s, s / 4, a21 / s], -1),
        np.stack([d10 / s, a02 / s, a21 / s, s / 4], -1),
    ]
    for k in range(4):
        q = np.where((best == k)[..., None], options[k], q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion (w, x, y, z), any norm > 0 -> (..., 3, 3) rotation."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(q.shape[:-1] + (3, 3))


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """(F, 4) -> the same rotations with q[f] . q[f-1] >= 0 (no flips between keys)."""
    q = np.array(q, dtype=float)
    for f in range(1, len(q)):
        if np.dot(q[f], q[f - 1]) < 0:
            q[f] = -q[f]
    return q


# -- the layered (4.4+) and legacy (4.2/4.3) Action APIs ---------------------------------
def uses_layered_actions() -> bool:
    """True when Actions have slots and layers (Blender 4.4+; the only kind in 5.0)."""
    rna = bpy.types.Action.bl_rna.properties
    if "fcurves" not in rna:
        return True
    return "slots" in rna and "layers" in rna and bpy.app.version >= (4, 4, 0)


def _data_path(bone: str, channel: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{channel}'


class _CurveWriter:
    """Creates F-Curves on a new Action for one rig, through whichever API exists."""

    def __init__(self, action, rig):
        self.action = action
        self.slot = None
        if uses_layered_actions():
            self.slot = action.slots.new(id_type='OBJECT', name=rig.name)
            layer = action.layers.new(_LAYER_NAME)
            strip = layer.strips.new(type='KEYFRAME')
            self.curves = strip.channelbag(self.slot, ensure=True).fcurves
            self._new = lambda path, index, group: self.curves.new(path, index=index, group_name=group)
        else:
            self._new = lambda path, index, group: action.fcurves.new(path, index=index, action_group=group)

    def add(self, bone: str, channel: str, frames: np.ndarray, values: np.ndarray) -> None:
        """Key ``values`` (F, k) on ``pose.bones[bone].<channel>[0..k-1]`` at ``frames`` (F,)."""
        linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
        for index in range(values.shape[1]):
            fcurve = self._new(_data_path(bone, channel), index, bone)
            points = fcurve.keyframe_points
            points.add(len(frames))
            co = np.empty((len(frames), 2), dtype=np.float32)
            co[:, 0] = frames
            co[:, 1] = values[:, index]
            points.foreach_set("co", co.ravel())
            points.foreach_set("interpolation", np.full(len(frames), linear, dtype=np.int32))
            fcurve.update()


def _fcurves_of(rig, action) -> dict:
    """{(data_path, index): FCurve} of ``action`` as it animates ``rig``."""
    curves = {}
    if uses_layered_actions():
        slot = None
        anim = rig.animation_data
        if anim is not None and anim.action == action and anim.action_slot is not None:
            slot = anim.action_slot
        if slot is None:
            candidates = [s for s in action.slots
                          if getattr(s, "target_id_type", 'OBJECT') in {'OBJECT', 'UNSPECIFIED'}]
            slot = next((s for s in candidates if s.name_display == rig.name),
                        candidates[0] if candidates else None)
        if slot is None:
            return curves
        for layer in action.layers:
            for strip in layer.strips:
                if strip.type != 'KEYFRAME':
                    continue
                bag = strip.channelbag(slot)
                if bag is not None:
                    for fc in bag.fcurves:
                        curves.setdefault((fc.data_path, fc.array_index), fc)
    else:
        for fc in action.fcurves:
            curves.setdefault((fc.data_path, fc.array_index), fc)
    return curves


def free_action_name(base: str) -> str:
    """``<base>_<n>`` with the first n >= 1 not used by an Action (scene.md: ``HOI_<object>_<n>``)."""
    n = 1
    while f"{base}_{n}" in bpy.data.actions:
        n += 1
    return f"{base}_{n}"


# -- writing ------------------------------------------------------------------------------
def _as_frames(pose: HandPose) -> HandPose:
    if not isinstance(pose, HandPose):
        raise InvalidInputError(f"expected a HandPose, not {type(pose).__name__}")
    if pose.angles.ndim == 2:
        pose = HandPose(pose.palm[None], pose.angles[None], pose.root_offsets[None])
    if pose.angles.ndim != 3:
        raise InvalidInputError(f"a pose for an Action must have one frame axis, not shape {pose.angles.shape}")
    if len(pose) == 0:
        raise InvalidInputError("the hand pose has no frames to key")
    for what, array in (("palm poses", pose.palm), ("joint angles", pose.angles),
                        ("root offsets", pose.root_offsets)):
        bad = np.flatnonzero(~np.all(np.isfinite(array.reshape(len(pose), -1)), axis=1))
        if len(bad):
            raise InvalidInputError(f"the hand pose's {what} hold NaN or infinite values "
                                    f"(first at pose index {int(bad[0])})")
    return pose


def write_pose_action(rig, pose: HandPose, frame_start=1, name: str | None = None):
    """Key ``pose`` (F frames) on ``rig`` in a NEW Action; return the Action.

    rig : a HOI hand (armature object made by :func:`hoi_addon.rig.build_hand`)
    pose : HandPose with leading axis F (a single pose is one frame); palm in
        the rig's armature space, metres; angles radians; root offsets metres
        in the palm frame
    frame_start : frame of pose 0; pose f is keyed on frame_start + f
    name : the Action's name (Blender makes it unique), default ``HOI_<rig>``

    The rig's previous Action, if any, gets a fake user and is kept. Keys are
    LINEAR. Raises SceneError for a rig that is not a HOI hand and
    InvalidInputError for a malformed pose.
    """
    names = rig_bone_names(rig)
    anatomy = anatomy_of(rig)
    pose = _as_frames(pose)
    n_frames = len(pose)
    frames = float(frame_start) + np.arange(n_frames, dtype=float)

    # palm: matrix_basis = inverse(rest) @ pose.palm, as location + quaternion
    basis = invert_transform(anatomy.rest_frames[0]) @ pose.palm
    if not np.allclose(np.linalg.det(basis[:, :3, :3]), 1.0, atol=1e-4):
        raise InvalidInputError("the palm poses must be rigid transforms (rotation and translation)")
    quats = continuous_quaternions(matrix_to_quaternion(basis[:, :3, :3]))
    # fingers: rotation_euler = (flex, twist, abd) in mode 'YZX'
    euler = pose.angles[..., [0, 2, 1]]  # (F, 15, 3)
    # root offsets (palm frame = the roots' parent frame) -> the root bones' rest frames
    rest_rot = anatomy.rest_local[ROOT_SEGMENTS, :3, :3]  # (5, 3, 3)
    root_loc = np.einsum("rji,frj->fri", rest_rot, pose.root_offsets)
    key_roots = bool(np.any(np.abs(pose.root_offsets) > _EPS_OFFSET))

    anim = rig.animation_data or rig.animation_data_create()
    previous = anim.action
    action = bpy.data.actions.new(name or f"{ACTION_PREFIX}{rig.name}")
    try:
        writer = _CurveWriter(action, rig)
        writer.add(names[0], "location", frames, basis[:, :3, 3])
        writer.add(names[0], "rotation_quaternion", frames, quats)
        for s in range(1, N_SEGMENTS):
            if key_roots and s in ROOT_SEGMENTS:
                writer.add(names[s], "location", frames, root_loc[:, list(ROOT_SEGMENTS).index(s)])
            writer.add(names[s], "rotation_euler", frames, euler[:, s - 1])
    except BaseException:
        bpy.data.actions.remove(action)
        raise
    if previous is not None:
        previous.use_fake_user = True
    anim.action = action
    if writer.slot is not None:
        anim.action_slot = writer.slot
    # the bones must be in the modes the channels assume
    rig.pose.bones[names[0]].rotation_mode = 'QUATERNION'
    for bone_name in names[1:]:
        rig.pose.bones[bone_name].rotation_mode = 'YZX'
    return action


# -- reading ------------------------------------------------------------------------------
def action_frames(rig, action=None) -> np.ndarray:
    """(F,) the frames keyed on the palm bone of ``action`` (default: the rig's)."""
    action = _action_of(rig, action)
    names = rig_bone_names(rig)
    curves = _fcurves_of(rig, action)
    keyed = set()
    for (path, _), fc in curves.items():
        if path.startswith(_data_path(names[0], "")[:-1]):
            co = np.empty(2 * len(fc.keyframe_points))
            fc.keyframe_points.foreach_get("co", co)
            keyed.update(np.round(co[0::2], 6).tolist())
    if not keyed:
        raise SceneError(f"action {action.name!r} has no keys on the palm bone {names[0]!r} of {rig.name!r}")
    return np.array(sorted(keyed))


def _action_of(rig, action):
    if action is None:
        action = rig.animation_data.action if rig.animation_data is not None else None
        if action is None:
            raise SceneError(f"hand {rig.name!r} has no Action to read")
    return action


def read_pose_action(rig, action=None, frames=None) -> HandPose:
    """The HandPose that ``action`` (default: the rig's Action) gives on ``frames``.

    Evaluates the F-Curves directly (the scene's frame is not changed).
    frames : iterable of frame numbers; default the palm bone's keyed frames.
    Returns a HandPose with leading axis F (palm in armature space, metres).
    Channels without an F-Curve read as the rest value.
    """
    names = rig_bone_names(rig)
    anatomy = anatomy_of(rig)
    action = _action_of(rig, action)
    frames = action_frames(rig, action) if frames is None else np.asarray(list(frames), dtype=float)
    curves = _fcurves_of(rig, action)

    def channel(bone, name, size, default):
        out = np.tile(np.asarray(default, dtype=float), (len(frames), 1))
        path = _data_path(bone, name)
        for index in range(size):
            fc = curves.get((path, index))
            if fc is not None:
                out[:, index] = [fc.evaluate(f) for f in frames]
        return out

    location = channel(names[0], "location", 3, (0.0, 0.0, 0.0))
    quats = channel(names[0], "rotation_quaternion", 4, (1.0, 0.0, 0.0, 0.0))
    basis = make_transform(quaternion_to_matrix(quats), location)
    palm = anatomy.rest_frames[0] @ basis

    angles = np.zeros((len(frames), N_JOINTS, 3))
    offsets = np.zeros((len(frames), 5, 3))
    for s in range(1, N_SEGMENTS):
        euler = channel(names[s], "rotation_euler", 3, (0.0, 0.0, 0.0))
        angles[:, s - 1] = euler[:, [0, 2, 1]]
    rest_rot = anatomy.rest_local[ROOT_SEGMENTS, :3, :3]
    for r, s in enumerate(ROOT_SEGMENTS):
        loc = channel(names[s], "location", 3, (0.0, 0.0, 0.0))
        offsets[:, r] = loc @ rest_rot[r].T
    return HandPose(palm, angles, offsets)


__all__ = ["write_pose_action", "read_pose_action", "action_frames", "free_action_name",
           "uses_layered_actions",
           "matrix_to_quaternion", "quaternion_to_matrix", "continuous_quaternions"]
