"""Bone names of the hand's 16 segments under the naming presets of common rigs.

* ``RIGIFY`` (the rig's own names): ``hand.R``, ``thumb.01.R``..``thumb.03.R``,
  ``f_index.01.R``..``f_pinky.03.R`` as in Rigify's human metarig.
* ``MIXAMO``: ``mixamorig:RightHand``, ``mixamorig:RightHandThumb1``..``3``,
  ``mixamorig:RightHandIndex1``..``mixamorig:RightHandPinky3``.
* ``UNREAL``: the UE mannequin's ``hand_r``, ``thumb_01_r``..``thumb_03_r``,
  ``index_01_r``..``pinky_03_r``.

Left hands take the matching suffix or prefix (``.L``, ``Left``, ``_l``).
"""

from __future__ import annotations

from .errors import InvalidInputError
from .handmodel import SEGMENT_NAMES, check_side

PRESETS = ("RIGIFY", "MIXAMO", "UNREAL")

_FINGER_WORDS = {
    "thumb": ("thumb", "Thumb", "thumb"),
    "index": ("f_index", "Index", "index"),
    "middle": ("f_middle", "Middle", "middle"),
    "ring": ("f_ring", "Ring", "ring"),
    "little": ("f_pinky", "Pinky", "pinky"),
}


def bone_names(preset: str = "RIGIFY", side: str = "right") -> tuple[str, ...]:
    """The 16 bone names, in SEGMENT_NAMES order, of ``preset`` for ``side``."""
    check_side(side)
    if preset not in PRESETS:
        raise InvalidInputError(f"unknown bone naming preset {preset!r}; choose one of {', '.join(PRESETS)}")
    column = PRESETS.index(preset)
    right = side == "right"
    names = []
    for segment in SEGMENT_NAMES:
        finger, _, _ = segment.partition("_")
        number = 0 if segment == "palm" else (SEGMENT_NAMES.index(segment) - 1) % 3 + 1
        if preset == "RIGIFY":
            names.append("hand." + ("R" if right else "L") if segment == "palm"
                         else f"{_FINGER_WORDS[finger][0]}.{number:02d}.{'R' if right else 'L'}")
        elif preset == "MIXAMO":
            hand = "RightHand" if right else "LeftHand"
            names.append(f"mixamorig:{hand}" if segment == "palm"
                         else f"mixamorig:{hand}{_FINGER_WORDS[finger][column]}{number}")
        else:
            suffix = "r" if right else "l"
            names.append(f"hand_{suffix}" if segment == "palm"
                         else f"{_FINGER_WORDS[finger][column]}_{number:02d}_{suffix}")
    return tuple(names)


def rename_map(source: str, target: str, side: str = "right") -> dict[str, str]:
    """{source bone name: target bone name} between two presets."""
    return dict(zip(bone_names(source, side), bone_names(target, side)))


def segment_of_bone(name: str) -> tuple[str, str, str] | None:
    """(segment, preset, side) of a bone name under any preset, or None."""
    for preset in PRESETS:
        for side in ("right", "left"):
            names = bone_names(preset, side)
            if name in names:
                return SEGMENT_NAMES[names.index(name)], preset, side
    return None
