"""A HOI hand's Action retargeted onto a character's hand bones (thesis 5.4.1), scene side.

The math is ``core.rig_retarget``; this module reads the two armatures and writes the new
Action. In short: the character's hand is found by the naming presets or a user mapping
(``hoi_addon.foreign_rig``), its anatomy is fitted from its rest pose (21 keypoints from the
bone heads and fingertips), the HOI hand's pose on every frame is retargeted onto that anatomy
keeping the fingertips where they are, and every hand bone is keyed so that it moves rigidly with
its segment, whatever its rest pose, roll and axes.

What is keyed (see ``docs/retarget.md``):

* the hand bone: its rotation, so that the palm has the HOI palm's orientation in the world;
  its location only with ``hand_location=True`` (the palm then goes where the retargeted HOI
  palm is; the character's arm does not follow). Without it the character's arm keeps the
  wrist where it is, and the retargeted hand is carried there rigidly;
* the finger roots (thumb and finger first bones): rotation, and their location (the gaps that
  retargeting leaves between the fingers and the palm) unless the bone is connected to its
  parent, where Blender ignores a location;
* the other finger bones: rotation only.

Rotations are keyed in each pose bone's own rotation mode (quaternion, any Euler order or axis
angle), so the character's settings stay as they were. Only the 16 hand bones get curves, in a
NEW Action with a free name; the previous Action keeps a fake user.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix, Quaternion

from ..core.errors import HandNotFoundError, InvalidInputError, SceneError
from ..core.handmodel import N_SEGMENTS, ROOT_SEGMENTS, SEGMENT_NAMES, SIDES, TIP_KEYPOINTS
from ..core.rig_retarget import (
    fingertips_of, fit_rig_hand, pose_in_world, retarget_segments, similarity_parts, solve_bases, wished_bone_poses,
)
from ..core.transforms import invert_transform
from .actions import (
    _CurveWriter, action_frames, continuous_quaternions, free_action_name, matrix_to_quaternion,
    read_pose_action,
)
from .foreign_rig import find_hand_bones, hand_keypoints, load_mapping, preset_hands
from .rig import anatomy_of, is_hoi_hand, side_of

ACTION_PREFIX = "HOI_"

#: how a user of the operator gives a mapping (the FBX import's wording names its CLI option)
HOW_TO_MAP = ("give a bone mapping: a JSON file {\"palm\": \"<their hand bone>\", \"thumb_mc\": ..., "
              "\"little_dp\": ...} naming their bone for each of our 16 segments (" + ", ".join(SEGMENT_NAMES)
              + ") as Retarget to Rig's Bone Mapping file")

#: fingertip miss (metres) above which the operator warns
TIP_WARNING = 1e-3


@dataclass
class RetargetResult:
    """What :func:`retarget_to_rig` did.

    action : the new Action on the target
    frames : (F,) the keyed frames
    bones : {segment: bone name} of the target
    preset : how the bones were found (RIGIFY, MIXAMO, UNREAL or MAPPING)
    tip_miss : (F, 5) metres, each keyed fingertip's distance from the retargeted HOI fingertip
        (carried to the character's wrist when the hand bone's location is not keyed)
    warnings : messages for the user (e.g. connected finger roots)
    """

    action: object
    frames: np.ndarray
    bones: dict
    preset: str
    side: str
    tip_miss: np.ndarray
    warnings: list = field(default_factory=list)


# -- finding what to retarget ---------------------------------------------------------------------------------------
def source_hand(context):
    """The HOI hand to retarget from: the active object if it is one, else the one selected HOI hand."""
    active = context.view_layer.objects.active
    if is_hoi_hand(active):
        return active
    selected = sorted((o for o in context.selected_objects if is_hoi_hand(o)), key=lambda o: o.name)
    if len(selected) == 1:
        return selected[0]
    if len(selected) > 1:
        raise SceneError(f"several HOI hands are selected ({', '.join(repr(o.name) for o in selected)}): "
                         "make the one to retarget from the active object")
    raise SceneError("no HOI hand selected: select the HOI hand whose Action to retarget (made with "
                     "Add > HOI Hand) and the character's armature")


def target_armature(context, hand, name: str = ""):
    """The character's armature: the object named ``name``, else the one selected armature besides ``hand``."""
    if name:
        obj = context.scene.objects.get(name)
        if obj is None:
            raise SceneError(f"no object {name!r} in scene {context.scene.name!r} to retarget onto: give the "
                             "name of the character's armature")
        if obj.type != 'ARMATURE':
            raise SceneError(f"object {name!r} is a {obj.type.lower()}, not an armature: give the character's "
                             "armature (the object holding its bones)")
        if obj == hand:
            raise SceneError(f"{name!r} is the HOI hand itself: choose the character's armature as the target")
        return obj
    armatures = sorted((o for o in context.selected_objects if o.type == 'ARMATURE' and o != hand),
                       key=lambda o: o.name)
    if len(armatures) == 1:
        return armatures[0]
    if len(armatures) > 1:
        raise SceneError(f"several armatures are selected besides {hand.name!r} "
                         f"({', '.join(repr(o.name) for o in armatures)}): select only the character's, or "
                         "give its name as the Target")
    raise SceneError(f"no target armature: select the character's armature together with the HOI hand "
                     f"{hand.name!r}, or give its name as the Target")


def target_hand_bones(target, side: str, hand_name: str, mapping=None):
    """The target's hand bones for ``side``; a clear message when it only has the other hand."""
    try:
        return find_hand_bones(target, side, mapping, how_to_map=HOW_TO_MAP)
    except HandNotFoundError:
        if not mapping:
            other = preset_hands([b.name for b in target.data.bones], "left" if side == "right" else "right")
            if other:
                raise SceneError(
                    f"the sides differ: HOI hand {hand_name!r} is a {side} hand but armature {target.name!r} "
                    f"has a {other[0].side} hand ({other[0].preset} names, {other[0].bones['palm']!r}): "
                    f"retarget a {other[0].side} HOI hand onto it, or give a bone mapping for its {side} "
                    "hand") from None
        raise


def _check_inheritance(target, names) -> None:
    for name in names:
        bone = target.data.bones[name]
        if not bone.use_inherit_rotation or bone.inherit_scale != 'FULL':
            raise SceneError(
                f"armature {target.name!r}: bone {name!r} does not inherit its parent's rotation and scale "
                "fully: turn on Inherit Rotation and set Inherit Scale to Full (Bone Properties > Relations) "
                "before retargeting")


def _anchors(context, target, names, keep_location):
    """For each mapped bone: its nearest mapped ancestor (-1: none) and the link or fixed anchor.

    Blender's pose matrix of a bone is ``P = P_parent (B_parent^-1 B) basis``. Between a mapped
    bone and its nearest mapped ancestor ``m`` (a metacarpal bone, say), unmapped bones keep their
    current basis, the new Action not animating them: ``anchor = P_m C`` with
    ``C = B_m^-1 (B_i basis_i B_i^-1) ... B``. A bone without a mapped ancestor (the hand bone)
    hangs on its parent's current, evaluated pose (the character's arm, constraints included);
    the caller has updated the view layer.
    """
    index = {name: s for s, name in enumerate(names)}
    parents = np.full(N_SEGMENTS, -1)
    links = np.empty((N_SEGMENTS, 4, 4))
    evaluated = None
    for s, name in enumerate(names):
        bone = target.data.bones[name]
        if keep_location[s]:
            _check_local_location(target, name)
        chain, ancestor = [], bone.parent
        while ancestor is not None and ancestor.name not in index:
            chain.append(ancestor)
            ancestor = ancestor.parent
        rest = np.array(bone.matrix_local)
        if ancestor is None:
            if bone.parent is None:
                links[s] = rest
                continue
            if evaluated is None:
                evaluated = target.evaluated_get(context.evaluated_depsgraph_get())
            parent = bone.parent
            links[s] = (np.array(evaluated.pose.bones[parent.name].matrix)
                        @ np.linalg.inv(np.array(parent.matrix_local)) @ rest)
            continue
        link = rest
        for inter in chain:  # from the bone's parent upwards, each prepended
            basis = np.array(target.pose.bones[inter.name].matrix_basis)
            if inter.use_connect:
                basis[:3, 3] = 0.0  # Blender ignores a connected bone's location
            inter_rest = np.array(inter.matrix_local)
            link = inter_rest @ basis @ np.linalg.inv(inter_rest) @ link
        parents[s] = index[ancestor.name]
        links[s] = np.linalg.inv(np.array(ancestor.matrix_local)) @ link
    return parents, links


def _check_local_location(target, name) -> None:
    if not target.data.bones[name].use_local_location:
        raise SceneError(f"armature {target.name!r}: bone {name!r} has Local Location off; its location keys "
                         "would move it in its parent's axes: turn on Local Location (Bone Properties > "
                         "Relations) before retargeting")


def _frames(hand, frame_range) -> np.ndarray:
    if frame_range is None:
        keyed = action_frames(hand)
        return np.arange(int(np.floor(keyed[0] + 1e-6)), int(np.ceil(keyed[-1] - 1e-6)) + 1, dtype=float)
    start, end = (int(v) for v in frame_range)
    if end < start:
        raise InvalidInputError(f"the frame range {start}-{end} ends before it starts: give an end frame "
                                f"of at least {start}")
    return np.arange(start, end + 1, dtype=float)


# -- the retargeting --------------------------------------------------------------------------------------------------
def retarget_to_rig(context, hand, target, side: str | None = None, mapping_path: str = "",
                    frame_range=None, hand_location: bool = False) -> RetargetResult:
    """Key ``hand``'s Action (a HOI hand) onto ``target``'s hand bones in a new Action.

    side : the target hand's side ("right"/"left"); None: the HOI hand's. They must agree.
    mapping_path : a bone mapping JSON file (``foreign_rig.load_mapping``), "" for the presets
    frame_range : (start, end) frames, inclusive; None: the HOI Action's first to last key.
        Every whole frame in it is keyed.
    hand_location : also key the hand bone's location (see the module docstring)

    Raises a HoiError with the user's message and leaves the scene as it was.
    """
    if not is_hoi_hand(hand):
        raise SceneError(f"object {getattr(hand, 'name', None)!r} is not a HOI hand: select one made with "
                         "Add > HOI Hand")
    if target is None or target.type != 'ARMATURE':
        raise SceneError(f"no target armature: {getattr(target, 'name', None)!r} is not an armature")
    if target == hand:
        raise SceneError(f"{hand.name!r} is the HOI hand itself: choose the character's armature as the target")
    hand_side = side_of(hand)
    anatomy = anatomy_of(hand)
    if side is not None and side not in SIDES:
        raise InvalidInputError(f"hand side must be 'right' or 'left', not {side!r}")
    if side is not None and side != hand_side:
        raise SceneError(f"the sides differ: HOI hand {hand.name!r} is a {hand_side} hand but the target side "
                         f"is {side}: retarget a {side} HOI hand, or choose the {hand_side} side of "
                         f"{target.name!r}")
    action = hand.animation_data.action if hand.animation_data is not None else None
    if action is None:
        raise SceneError(f"HOI hand {hand.name!r} has no Action to retarget: give it motion first (Synthesize "
                         "Hand, Track Hand, or keys of your own)")
    mapping = load_mapping(bpy.path.abspath(mapping_path)) if mapping_path else None
    bones = target_hand_bones(target, hand_side, hand.name, mapping)
    names = bones.names()
    _check_inheritance(target, names)

    context.view_layer.update()  # world and pose matrices set by a script are stale until the depsgraph ran
    world = np.array(target.matrix_world)
    _, target_scale, _ = similarity_parts(world, f"armature {target.name!r}")
    hand_world = np.array(hand.matrix_world)
    bone_rest = np.array([np.array(target.data.bones[n].matrix_local) for n in names])  # (16, 4, 4)

    # the character's anatomy from its rest pose, in world metres
    rest_kp_arm = hand_keypoints(target, bones, posed=False)
    rest_kp = rest_kp_arm @ world[:3, :3].T + world[:3, 3]
    rig_hand = fit_rig_hand(rest_kp, hand_side, source=f"the rest pose of {target.name!r}'s hand bones (in world metres)")

    frames = _frames(hand, frame_range)
    pose = read_pose_action(hand, frames=frames)
    source_world, pose_world = pose_in_world(hand_world, anatomy, pose, f"HOI hand {hand.name!r}")
    segments, tips = retarget_segments(source_world, pose_world, rig_hand)
    wished = wished_bone_poses(segments, rig_hand.rest_segments, world, bone_rest)

    connected = np.array([target.data.bones[n].use_connect for n in names])
    keep = np.zeros(N_SEGMENTS, dtype=bool)
    keep[ROOT_SEGMENTS] = ~connected[ROOT_SEGMENTS]
    if hand_location:
        if connected[0]:
            raise SceneError(f"armature {target.name!r}: the hand bone {names[0]!r} is connected to its parent "
                             f"{target.data.bones[names[0]].parent.name!r}, so its location cannot be keyed: "
                             "turn off Hand Location, or disconnect the bone (Bone Properties > Relations)")
        keep[0] = True
    parents, links = _anchors(context, target, names, keep)
    solution = solve_bases(wished, parents, links, keep)

    # where the fingertips land, against the retargeted HOI fingertips (carried with the palm)
    carry = solution.poses[:, 0] @ invert_transform(wished[:, 0])  # armature space
    carry_world = world @ carry @ np.linalg.inv(world)
    expected = np.einsum("fij,fkj->fki", carry_world[:, :3, :3], tips) + carry_world[:, None, :3, 3]
    achieved = fingertips_of(solution.poses, world, bone_rest, rest_kp_arm[TIP_KEYPOINTS])
    miss = np.linalg.norm(achieved - expected, axis=-1)

    warnings = []
    gaps = solution.dropped[:, ROOT_SEGMENTS] * target_scale
    if connected[ROOT_SEGMENTS].any() and gaps.max() > 1e-6:
        which = [names[s] for s in ROOT_SEGMENTS[connected[ROOT_SEGMENTS]]]
        warnings.append(f"finger roots {', '.join(map(repr, which))} are connected to the hand bone, so the gap "
                        f"retargeting leaves there (up to {gaps.max() * 1000:.1f} mm) could not be keyed and the "
                        f"fingertips miss by up to {miss.max() * 1000:.1f} mm; disconnect them (Bone Properties > "
                        "Relations) for exact fingertips")
    elif miss.max() > TIP_WARNING:
        warnings.append(f"the fingertips miss the retargeted hand's by up to {miss.max() * 1000:.1f} mm: the bones "
                        f"of {target.name!r} do not form the chains of the mapping")

    new_action = _write_action(target, names, frames, solution.basis, keep)
    return RetargetResult(new_action, frames, dict(bones.bones), bones.preset, hand_side, miss, warnings)


def _rotation_channels(pbone, rotations: np.ndarray):
    """(channel, (F, k) values) keying ``rotations`` (F, 3, 3) in the pose bone's own rotation mode."""
    mode = pbone.rotation_mode
    if mode == 'QUATERNION':
        return "rotation_quaternion", continuous_quaternions(matrix_to_quaternion(rotations))
    if mode == 'AXIS_ANGLE':
        quats = continuous_quaternions(matrix_to_quaternion(rotations))
        values = []
        for q in quats:
            axis, angle = Quaternion(q).to_axis_angle()
            values.append((angle, *axis))
        return "rotation_axis_angle", np.array(values)
    values, previous = [], None
    for r in rotations:
        euler = Matrix(r.tolist()).to_euler(mode, previous) if previous is not None else Matrix(r.tolist()).to_euler(mode)
        values.append(tuple(euler))
        previous = euler
    return "rotation_euler", np.array(values)


def _write_action(target, names, frames, basis, keep):
    """A new Action on ``target`` keying ``basis`` (F, 16, 4, 4) of the 16 bones ``names``."""
    anim = target.animation_data
    previous = anim.action if anim is not None else None
    action = bpy.data.actions.new(free_action_name(f"{ACTION_PREFIX}{target.name}"))
    created_anim = anim is None
    try:
        writer = _CurveWriter(action, target)
        for s, name in enumerate(names):
            pbone = target.pose.bones[name]
            if keep[s]:
                location = basis[:, s, :3, 3]
                if s == 0 or np.abs(location).max() > 1e-9:
                    writer.add(name, "location", frames, location)
            channel, values = _rotation_channels(pbone, basis[:, s, :3, :3])
            writer.add(name, channel, frames, values)
        if created_anim:
            anim = target.animation_data_create()
        if previous is not None:
            previous.use_fake_user = True
        anim.action = action
        if writer.slot is not None:
            anim.action_slot = writer.slot
    except BaseException:
        if created_anim and target.animation_data is not None:
            target.animation_data_clear()
        bpy.data.actions.remove(action)
        raise
    return action


__all__ = ["retarget_to_rig", "RetargetResult", "source_hand", "target_armature", "target_hand_bones",
           "HOW_TO_MAP"]
