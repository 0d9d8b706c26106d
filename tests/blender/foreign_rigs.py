"""Hand rigs that the project did not make, built with Blender's API alone (edit bones), for tests.

:func:`build_foreign_hand` makes an armature under a naming preset (Mixamo, Unreal, Rigify) that
differs from a HOI hand in every way an FBX from elsewhere does:

* its own rest pose: fingers a little curled and spread (:data:`REST_ANGLES_DEG`, in our joint
  convention, twist 0), the hand pointing along the character's arm (T-pose: -X for the right
  hand, +X for the left, palm down);
* bone rolls unlike ours: each bone's roll about its own axis is ``roll_deg`` times a factor that
  varies per bone (:func:`roll_factor`), and every finger bone's +Y leans off the line to the next
  joint by a few degrees, so neither its X nor its Y axis is one of ours;
* other proportions: per-finger length factors (:data:`PROPORTIONS`) on the default anatomy;
* an optional arm chain above the hand (upper arm -> forearm -> hand) and, for every finger, a tip
  bone (Mixamo's ``RightHandIndex4``) whose head is the fingertip;
* ``scale``: the armature object's scale; bones are built in units of 1 / scale so that the hand is
  adult-sized in the world (``scale=0.01``: a centimetre rig like Mixamo's).

The truth travels with the rig as custom properties (JSON): ``foreign_anatomy`` (the flat hand's
anatomy in world metres), ``foreign_rest_angles`` (15 x 3 radians), ``foreign_flex_axes`` (per
finger bone, our segment's flexion axis +X in that bone's own rest axes) and ``foreign_bones``.
:func:`key_finger_curl` keys a curl about those axes and returns the joint angles it means.
"""

from __future__ import annotations

import json

import bpy
import numpy as np
from mathutils import Matrix, Vector

from hoi_animator.core.anatomy import build_rest_keypoints, default_anatomy, rest_directions, Anatomy
from hoi_animator.core.handmodel import (
    ATTACHMENT_KEYPOINTS, FINGER_SEGMENTS, FINGERS, N_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_PARENT,
    side_sign,
)
from hoi_animator.core.kinematics import HandPose, forward_kinematics, keypoints_from_segments
from hoi_animator.core.naming import bone_names
from hoi_animator.core.transforms import decompose_joint_rotation, joint_rotation, make_transform, rot_x

#: rest pose of the foreign rig in our joint convention, degrees (flex, abd, twist) per joint
REST_ANGLES_DEG = np.array([
    (12.0, -18.0, 0.0), (8.0, 0.0, 0.0), (6.0, 0.0, 0.0),        # thumb TM, MCP, IP
    (10.0, -6.0, 0.0), (14.0, 0.0, 0.0), (7.0, 0.0, 0.0),        # index
    (8.0, 0.0, 0.0), (15.0, 0.0, 0.0), (8.0, 0.0, 0.0),          # middle
    (9.0, 5.0, 0.0), (16.0, 0.0, 0.0), (9.0, 0.0, 0.0),          # ring
    (11.0, 10.0, 0.0), (18.0, 0.0, 0.0), (10.0, 0.0, 0.0),       # little
])

#: per-finger length factors against the default anatomy (thumb, index, middle, ring, little)
PROPORTIONS = {"thumb": 1.08, "index": 0.93, "middle": 1.06, "ring": 0.96, "little": 1.12}

#: how far each finger bone's +Y leans off the line to the next joint (toward its +Z), radians
LEAN = np.radians(4.0)

_ARM = {
    "MIXAMO": ("mixamorig:{Side}Arm", "mixamorig:{Side}ForeArm"),
    "UNREAL": ("upperarm_{s}", "lowerarm_{s}"),
    "RIGIFY": ("upper_arm.{S}", "forearm.{S}"),
}


def roll_factor(s: int) -> float:
    """Per-bone factor on ``roll_deg`` (bone s of SEGMENT_NAMES): 0.6 .. 1.4, never the same twice in a row."""
    return 1.0 + 0.4 * np.sin(1.7 * s + 0.3)


def tip_bone_name(distal: str) -> str:
    """The tip bone's name beside a distal bone's: the last 3 of its number made a 4."""
    for old, new in (("03", "04"), ("3", "4")):
        i = distal.rfind(old)
        if i >= 0:
            return distal[:i] + new + distal[i + len(old):]
    return distal + "_tip"


def arm_names(preset: str, side: str) -> tuple[str, str]:
    right = side == "right"
    fill = {"Side": "Right" if right else "Left", "s": "r" if right else "l", "S": "R" if right else "L"}
    return tuple(name.format(**fill) for name in _ARM[preset])


def foreign_anatomy(side: str = "right", proportions=None) -> Anatomy:
    """The flat hand of the foreign rig (metres): the default anatomy with per-finger length factors."""
    base = default_anatomy(side)
    factors = dict(PROPORTIONS if proportions is None else proportions)
    kp = base.rest_keypoints
    lengths = np.array([[base.segment_lengths[s] for s in FINGER_SEGMENTS[f]] for f in range(5)])
    lengths *= np.array([factors[f] for f in FINGERS])[:, None]
    palm = kp[np.concatenate([[0], ATTACHMENT_KEYPOINTS])]
    rest = build_rest_keypoints(palm, lengths, rest_directions(side))
    return Anatomy(rest, base.thickness, side)


def _palm_placement(side: str) -> np.ndarray:
    """(4, 4) the palm frame in the world: fingers along the arm (T-pose), palm down, at shoulder height."""
    sign = side_sign(side)
    y = np.array([-sign, 0.0, 0.0])  # toward the fingers: the character's side
    z = np.array([0.0, 0.0, -1.0])  # palmar: down
    x = np.cross(y, z)
    return make_transform(np.column_stack([x, y, z]), np.array([-sign * 0.70, 0.02, 1.45]))


def build_foreign_hand(preset: str = "MIXAMO", side: str = "right", name: str = "Character",
                       roll_deg: float = 30.0, scale: float = 1.0, proportions=None, with_arm: bool = True,
                       armature=None):
    """Build (or add to ``armature``) a hand rig under ``preset``'s names; return the armature object.

    Rest pose, rolls, proportions and tip bones as in the module docstring. The object is linked to
    the scene collection, at the origin, unrotated, with scale ``scale``. With ``armature`` (an
    armature object made by this function) the hand is added to it (a two-handed character).
    """
    context = bpy.context
    anatomy = foreign_anatomy(side, proportions)
    rest = np.radians(REST_ANGLES_DEG)
    if side == "left":
        rest = rest * np.array([1.0, -1.0, -1.0])
    frames = forward_kinematics(anatomy, HandPose(_palm_placement(side), rest))  # (16, 4, 4) world metres
    kp = keypoints_from_segments(anatomy, frames)
    names = bone_names(preset, side)

    if armature is None:
        data = bpy.data.armatures.new(name)
        rig = bpy.data.objects.new(name, data)
        context.scene.collection.objects.link(rig)
        rig.scale = (scale, scale, scale)
    else:
        rig = armature
        scale = float(rig.scale[0])
    unit = 1.0 / scale

    flex_axes = {}
    context.view_layer.objects.active = rig
    with context.temp_override(active_object=rig, object=rig):
        bpy.ops.object.mode_set(mode="EDIT")
        try:
            edit = rig.data.edit_bones
            parent = None
            if with_arm:
                upper, fore = arm_names(preset, side)
                wrist = kp[0]
                along = frames[0, :3, 1]
                b_upper = edit.new(upper)
                b_upper.head = Vector((wrist - 0.55 * along) * unit)
                b_upper.tail = Vector((wrist - 0.28 * along) * unit)
                b_fore = edit.new(fore)
                b_fore.head = b_upper.tail
                b_fore.tail = Vector(wrist * unit)
                b_fore.parent = b_upper
                b_fore.use_connect = True
                parent = b_fore
            bones = []
            for s in range(N_SEGMENTS):
                bone = edit.new(names[s])
                head = kp[SEGMENT_KEYPOINTS[s, 0]]
                if s == 0:  # the hand bone points between index and middle MCP, not along our palm's +Y
                    tail = 0.5 * (kp[5] + kp[9])
                else:
                    length = np.linalg.norm(kp[SEGMENT_KEYPOINTS[s, 1]] - head)
                    direction = np.cos(LEAN) * frames[s, :3, 1] + np.sin(LEAN) * frames[s, :3, 2]
                    tail = head + length * direction
                bone.head = Vector(head * unit)
                bone.tail = Vector(tail * unit)
                bone.align_roll(Vector(frames[s, :3, 2]))
                bone.roll += np.radians(roll_deg * roll_factor(s))
                bones.append(bone)
            for s in range(N_SEGMENTS):
                bones[s].parent = bones[SEGMENT_PARENT[s]] if s else parent
            for f in range(5):  # tip bones, their heads at the fingertips
                s = FINGER_SEGMENTS[f, 2]
                tip = edit.new(tip_bone_name(names[s]))
                tip.head = Vector(kp[SEGMENT_KEYPOINTS[s, 1]] * unit)
                tip.tail = Vector((kp[SEGMENT_KEYPOINTS[s, 1]] + 0.008 * frames[s, :3, 1]) * unit)
                tip.align_roll(Vector(frames[s, :3, 2]))
                tip.parent = bones[s]
        finally:
            bpy.ops.object.mode_set(mode="OBJECT")

    for s in range(1, N_SEGMENTS):
        bone_rest = np.array(rig.data.bones[names[s]].matrix_local.to_3x3())
        # our segment's +X (flexion axis) in this bone's own rest axes; the world has no rotation
        flex_axes[names[s]] = (bone_rest.T @ frames[s, :3, 0]).tolist()
    for s in range(N_SEGMENTS):
        rig.pose.bones[names[s]].rotation_mode = "QUATERNION"

    truth = json.loads(rig.get("foreign_truth", "{}"))
    truth[side] = {
        "anatomy": anatomy.to_json(), "rest_angles": rest.tolist(), "flex_axes": flex_axes,
        "bones": list(names), "preset": preset,
    }
    rig["foreign_truth"] = json.dumps(truth)
    return rig


def truth_of(rig, side: str = "right") -> dict:
    """The construction's truth stored on ``rig`` for ``side`` (anatomy JSON, rest angles, flex axes, bones)."""
    return json.loads(rig["foreign_truth"])[side]


def key_finger_curl(rig, frames, curl_deg, side: str = "right", thumb: bool = True) -> np.ndarray:
    """Key a curl of every finger bone about its own flexion axis; return the joint angles it means.

    frames : sequence of F frame numbers; curl_deg : one angle or F angles (degrees), the rotation of
    every finger bone (the thumb's too unless ``thumb`` is False) about our segment's +X in that bone's
    own rest axes, keyed as the pose bone's quaternion. Returns (F, 15, 3) radians: each joint's rest
    rotation followed by the curl, in our convention R = Rx(flex) Rz(abd) Ry(twist).
    """
    truth = truth_of(rig, side)
    rest = np.array(truth["rest_angles"])
    frames = list(frames)
    curls = np.broadcast_to(np.asarray(curl_deg, dtype=float), (len(frames),))
    expected = np.empty((len(frames), 15, 3))
    for i, (frame, curl) in enumerate(zip(frames, curls)):
        angle = np.radians(curl)
        rotation = joint_rotation(rest)
        for s in range(1, N_SEGMENTS):
            bone = truth["bones"][s]
            moved = thumb or s not in FINGER_SEGMENTS[0]
            a = angle if moved else 0.0
            pbone = rig.pose.bones[bone]
            pbone.rotation_quaternion = Matrix.Rotation(a, 4, Vector(truth["flex_axes"][bone])).to_quaternion()
            pbone.keyframe_insert("rotation_quaternion", frame=frame)
            rotation[s - 1] = rotation[s - 1] @ rot_x(a)
        expected[i] = decompose_joint_rotation(rotation)
    return expected


__all__ = ["build_foreign_hand", "key_finger_curl", "truth_of", "foreign_anatomy", "tip_bone_name", "REST_ANGLES_DEG",
           "PROPORTIONS"]
