"""The hand's bones on another rig's armature: a Mixamo, Unreal or Rigify character, or any rig by a mapping.

Used by the FBX import (``hoi_addon.fbx_import``) and by retargeting onto a character
(``hoi.retarget_to_rig``). A hand is found

* by a user's mapping, our segment name -> their bone name (:func:`load_mapping` reads it from
  a small JSON file: ``{"palm": "Hand_R", "thumb_mc": "Thumb_01_R", ...}``, the 16 segment names
  of ``shared/spec/hand-model.md``; segments it leaves out are looked up under the presets), or
* by the naming presets of ``core.naming`` (RIGIFY, MIXAMO, UNREAL) for either side.

Names are compared the way they survive Blender's FBX importer and common exporters: a
namespace prefix (``mixamorig:``, ``mixamorig5:``, ``Character1:``, or none at all) is ignored,
as are a ``.001``-style duplicate suffix, letter case and Rigify's ``DEF-`` deform prefix. Where
several bones fit one name, the exact name wins, then a ``DEF-`` bone, then the one without a
suffix, then the first by name.

Bone positions (:func:`hand_keypoints`): the 21 keypoints of hand-model.md from the bones'
heads (wrist = the hand bone's head, middle_mcp = the middle finger's first bone's head) and,
for the fingertips, the head of the distal bone's child (a tip bone such as Mixamo's
``RightHandIndex4``, or an exporter's ``_end`` leaf) or else the distal bone's tail (a rig made
in Blender) or, for an FBX import, a length estimated from the default hand's proportions.

This module reads names and matrices only; it never changes the scene.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import AmbiguousHandError, HandNotFoundError, MissingBonesError
from ..core.fbxmotion import load_mapping  # the JSON file is read without Blender (hoi fbx-import checks it first)
from ..core.handmodel import FINGER_SEGMENTS, SEGMENT_KEYPOINTS, SEGMENT_NAMES, SIDES, TIP_KEYPOINTS
from ..core.naming import PRESETS, bone_names

#: how a user gives a mapping; callers (CLI, operators) may pass their own wording
HOW_TO_MAP = ("give a bone mapping: a JSON file {\"palm\": \"<their hand bone>\", \"thumb_mc\": ..., "
              "\"little_dp\": ...} naming their bone for each of our 16 segments (" + ", ".join(SEGMENT_NAMES)
              + "), with --mapping MAP.json (hoi fbx-import) or the operator's Bone Mapping file")

#: how many bone names an error message lists
LISTED_BONES = 20

_DUPLICATE = re.compile(r"\.\d{3}$")
_NAMESPACE = re.compile(r"^.*[:|]")


@dataclass
class HandBones:
    """One hand's bones on an armature.

    side : "right" or "left"
    preset : "RIGIFY", "MIXAMO", "UNREAL" (found by that preset's names) or "MAPPING"
    bones : {segment name: bone name} for all 16 SEGMENT_NAMES
    """

    side: str
    preset: str
    bones: dict = field(default_factory=dict)

    def names(self) -> tuple[str, ...]:
        """The 16 bone names in SEGMENT_NAMES order."""
        return tuple(self.bones[s] for s in SEGMENT_NAMES)


# -- names ----------------------------------------------------------------------------------------------------------
def normalize_name(name: str) -> str:
    """A bone name as compared: no namespace, no ``.001`` suffix, no ``DEF-`` prefix, lower case."""
    text = _DUPLICATE.sub("", str(name).strip())
    text = _NAMESPACE.sub("", text)
    if text.lower().startswith("def-"):
        text = text[4:]
    return text.lower()


def _rank(bone: str, wanted: str) -> tuple:
    """Sort key among bones of one normalized name (see the module docstring)."""
    plain = _NAMESPACE.sub("", bone)
    return (bone != wanted, not plain.upper().startswith("DEF-"), bool(_DUPLICATE.search(bone)), bone)


class _Index:
    """The armature's bone names by normalized name."""

    def __init__(self, names):
        self.names = list(names)
        self.exact = set(self.names)
        self.by_normal: dict[str, list[str]] = {}
        for name in self.names:
            self.by_normal.setdefault(normalize_name(name), []).append(name)

    def resolve(self, wanted: str) -> str | None:
        if wanted in self.exact:
            return wanted
        candidates = self.by_normal.get(normalize_name(wanted))
        if not candidates:
            return None
        return min(candidates, key=lambda bone: _rank(bone, wanted))


def _listing(names) -> str:
    names = list(names)
    shown = ", ".join(repr(n) for n in names[:LISTED_BONES])
    more = f" and {len(names) - LISTED_BONES} more" if len(names) > LISTED_BONES else ""
    return f"{shown}{more}" if names else "(none)"


def _side_from_names(names) -> str | None:
    """"right"/"left" if the bone names say so (Right/Left, .R/.L, _r/_l), else None."""
    votes = {"right": 0, "left": 0}
    for name in names:
        text = normalize_name(name)
        for side, word, letter in (("right", "right", "r"), ("left", "left", "l")):
            if word in text or re.search(rf"(^|[._ \-]){letter}($|[._ \-])", text):
                votes[side] += 1
    if votes["right"] != votes["left"]:
        return max(votes, key=votes.get)
    return None


# -- finding the hand ---------------------------------------------------------------------------------------------
def preset_hands(names, side: str | None = None) -> list[HandBones]:
    """Every complete hand that a preset finds among ``names`` (bone names), one per side at most.

    Presets are tried in core.naming.PRESETS order; the first complete one wins for a side.
    """
    index = _Index(names)
    found = []
    for hand_side in SIDES if side is None else (side,):
        for preset in PRESETS:
            bones = {seg: index.resolve(target) for seg, target in zip(SEGMENT_NAMES, bone_names(preset, hand_side))}
            if all(bones.values()):
                found.append(HandBones(hand_side, preset, bones))
                break
    return found


def _best_partial(index: _Index, side: str | None):
    """(found count, preset, side, missing target names) of the most complete preset match."""
    best = (0, None, None, [])
    for hand_side in SIDES if side is None else (side,):
        for preset in PRESETS:
            targets = bone_names(preset, hand_side)
            resolved = [index.resolve(t) for t in targets]
            count = sum(r is not None for r in resolved)
            if count > best[0]:
                best = (count, preset, hand_side, [t for t, r in zip(targets, resolved) if r is None])
    return best


def match_hand_bones(names, side: str | None = None, mapping: dict | None = None,
                     source: str = "the armature", how_to_map: str = HOW_TO_MAP) -> HandBones:
    """The hand among the bone ``names`` of one armature (see :func:`find_hand_bones`)."""
    if side is not None and side not in SIDES:
        raise MissingBonesError(f"hand side must be 'right' or 'left', not {side!r}")
    names = list(names)
    index = _Index(names)
    if mapping:
        return _from_mapping(index, side, mapping, source)
    hands = preset_hands(names, side)
    if len(hands) == 1:
        return hands[0]
    if len(hands) > 1:
        listed = " and ".join(f"a {h.side} hand ({h.preset} names, {h.bones['palm']!r})" for h in hands)
        raise AmbiguousHandError(f"{source} holds {listed}: choose one with --side right|left (the operator's "
                                 "Hand Side), or --side both to import both")
    if side is not None:
        other = preset_hands(names, "left" if side == "right" else "right")
        if other:
            raise HandNotFoundError(f"{source} has no {side} hand but a {other[0].side} hand "
                                    f"({other[0].preset} names, {other[0].bones['palm']!r}): choose "
                                    f"--side {other[0].side}")
    count, preset, hand_side, missing = _best_partial(index, side)
    what = f"a {side} hand" if side else "a hand"
    if count >= 4:
        raise HandNotFoundError(
            f"{source} has only part of {what} under the {preset} names ({count} of 16 bones, for the "
            f"{hand_side} side): missing {_listing(missing)}; {how_to_map}")
    raise HandNotFoundError(
        f"{source} has no recognisable {what.split(' ', 1)[1]} (no Rigify, Mixamo or Unreal hand bone names); "
        f"its {len(names)} bones are {_listing(names)}; {how_to_map}")


def _from_mapping(index: _Index, side, mapping: dict, source: str) -> HandBones:
    unknown = sorted(set(mapping) - set(SEGMENT_NAMES))
    if unknown:
        raise MissingBonesError(f"the bone mapping names unknown segments {', '.join(map(repr, unknown))}; "
                                f"our segments are {', '.join(SEGMENT_NAMES)}")
    bones, missing = {}, []
    for seg, bone in mapping.items():
        resolved = index.resolve(bone)
        if resolved is None:
            missing.append(f"{bone!r} (for {seg})")
        bones[seg] = resolved
    if missing:
        raise MissingBonesError(
            f"the bone mapping names bones that {source} does not have: {', '.join(missing)}; its bones are "
            f"{_listing(index.names)}")
    if side is None:
        side = _side_from_names(bones.values())
    unmapped = [s for s in SEGMENT_NAMES if s not in bones]
    if unmapped and side is None:
        side = _side_from_names(index.names)
    if side is None:
        raise AmbiguousHandError(f"cannot tell from the bone names of {source} whether the mapped hand is a "
                                 "right or a left hand: give --side right|left (the operator's Hand Side)")
    still = []
    for seg in unmapped:  # segments the mapping leaves out: the presets' names for that side
        for preset in PRESETS:
            resolved = index.resolve(bone_names(preset, side)[SEGMENT_NAMES.index(seg)])
            if resolved is not None:
                bones[seg] = resolved
                break
        else:
            still.append(seg)
    if still:
        raise MissingBonesError(
            f"the bone mapping does not name segments {', '.join(still)} and {source} has no preset bone for "
            f"them: add them to the mapping; its bones are {_listing(index.names)}")
    used = {}
    for seg in SEGMENT_NAMES:
        if bones[seg] in used:
            raise MissingBonesError(f"the bone mapping gives bone {bones[seg]!r} to both {used[bones[seg]]} and "
                                    f"{seg}: every segment needs its own bone")
        used[bones[seg]] = seg
    return HandBones(side, "MAPPING", {s: bones[s] for s in SEGMENT_NAMES})


def find_hand_bones(armature_obj, side: str | None = None, mapping: dict | None = None,
                    how_to_map: str = HOW_TO_MAP) -> HandBones:
    """The hand's 16 bones on ``armature_obj`` (a Blender armature object).

    side : "right", "left" or None (whichever hand the armature has)
    mapping : {segment name: bone name}, from :func:`load_mapping`; segments it leaves out are
        looked up under the presets
    Raises HandNotFoundError (no recognisable hand: lists the bones found and how to map them),
    MissingBonesError (the mapping names bones the armature lacks), AmbiguousHandError (both hands
    and no side, or a mapping whose side cannot be told).
    """
    if armature_obj is None or getattr(armature_obj, "type", None) != "ARMATURE":
        name = getattr(armature_obj, "name", None)
        raise HandNotFoundError(f"object {name!r} is not an armature: select the character's armature")
    names = [bone.name for bone in armature_obj.data.bones]
    return match_hand_bones(names, side, mapping, f"armature {armature_obj.name!r}", how_to_map)


def find_all_hands(armature_obj, mapping: dict | None = None, side: str | None = None) -> list[HandBones]:
    """Both hands (or the one there is) of an armature, by the presets; by ``mapping`` one hand only."""
    if mapping:
        return [find_hand_bones(armature_obj, side, mapping)]
    names = [bone.name for bone in armature_obj.data.bones]
    hands = preset_hands(names, side)
    if not hands:
        match_hand_bones(names, side, None, f"armature {armature_obj.name!r}")  # raises with the full message
    return hands


# -- positions ----------------------------------------------------------------------------------------------------
def tip_position(bone, pose_bone=None) -> np.ndarray:
    """(3,) the fingertip beyond a distal bone (armature space): its child's head, else its tail.

    With ``pose_bone`` the posed position (pose space), else the rest position.
    """
    if pose_bone is not None:
        children = sorted(pose_bone.children, key=lambda b: b.name)
        return np.array(children[0].head if children else pose_bone.tail, dtype=float)
    children = sorted(bone.children, key=lambda b: b.name)
    return np.array(children[0].head_local if children else bone.tail_local, dtype=float)


def _proportional_tip(kp: np.ndarray, s: int, direction: np.ndarray) -> np.ndarray:
    """A fingertip estimated from the finger's middle phalanx by the default hand's proportions.

    s : the distal segment; direction : (3,) the distal bone's axis. The default anatomy's fingers
    follow Hamilton & Dunsmuir (PIP->DIP : DIP->tip = 1.3, little finger 1.0), its thumb Buchholz et al.
    """
    from ..core.anatomy import default_anatomy

    lengths = default_anatomy().segment_lengths
    middle = s - 1
    ratio = lengths[s] / lengths[middle]
    start, end = SEGMENT_KEYPOINTS[middle]
    length = ratio * np.linalg.norm(kp[end] - kp[start])
    return kp[SEGMENT_KEYPOINTS[s, 0]] + length * direction / max(np.linalg.norm(direction), 1e-12)


def hand_keypoints(armature_obj, hand: HandBones, posed: bool = False, leaf_tips: str = "tail") -> np.ndarray:
    """(21, 3) the hand's keypoints of hand-model.md in armature space (the armature's units).

    posed False: the rest pose (``Bone.head_local``); True: the current pose (``PoseBone.head``).
    leaf_tips : where the fingertip of a distal bone without a child lies: "tail" (the bone's tail,
    right for a rig made in Blender) or "proportions" (along the bone, as long as the default hand's
    proportions make it from the middle phalanx: an FBX does not store bone lengths, and Blender's
    importer gives a leaf bone its parent's length, so its tail says nothing about the fingertip).
    """
    if leaf_tips not in ("tail", "proportions"):
        raise ValueError(f"leaf_tips must be 'tail' or 'proportions', not {leaf_tips!r}")
    kp = np.zeros((21, 3))
    for s, seg in enumerate(SEGMENT_NAMES):
        name = hand.bones[seg]
        if posed:
            kp[SEGMENT_KEYPOINTS[s, 0]] = armature_obj.pose.bones[name].head
        else:
            kp[SEGMENT_KEYPOINTS[s, 0]] = armature_obj.data.bones[name].head_local
    for f, s in enumerate(FINGER_SEGMENTS[:, 2]):
        name = hand.bones[SEGMENT_NAMES[s]]
        bone = armature_obj.data.bones[name]
        pose_bone = armature_obj.pose.bones[name] if posed else None
        if leaf_tips == "proportions" and not bone.children:
            tail = np.array(pose_bone.tail if posed else bone.tail_local, dtype=float)
            kp[TIP_KEYPOINTS[f]] = _proportional_tip(kp, s, tail - kp[SEGMENT_KEYPOINTS[s, 0]])
        else:
            kp[TIP_KEYPOINTS[f]] = tip_position(bone, pose_bone)
    return kp


__all__ = ["HandBones", "find_hand_bones", "find_all_hands", "load_mapping", "match_hand_bones",
           "preset_hands", "normalize_name", "hand_keypoints", "tip_position", "HOW_TO_MAP"]
