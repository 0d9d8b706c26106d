"""Names, topology and soft joint ranges of the hand model.

The contract is ``shared/spec/hand-model.md``: 21 keypoints, 16 segments in a
tree rooted at the palm, segment frames in Blender's bone convention, joint
angles R = Rx(flexion) Rz(abduction) Ry(twist). The segment graph is the one
of thesis section 4.2 (figure 4.3b); the soft ranges are the spec's defaults,
standing in for the joint-limit table of section 4.2 that the seed text lost.

Everything here is plain data, shared by every other module; nothing imports
numpy-heavy code at import time.
"""

from __future__ import annotations

import numpy as np

SIDES = ("right", "left")

KEYPOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
)
N_KEYPOINTS = len(KEYPOINT_NAMES)  # 21

FINGERS = ("thumb", "index", "middle", "ring", "little")

SEGMENT_NAMES = (
    "palm",
    "thumb_mc", "thumb_pp", "thumb_dp",
    "index_pp", "index_ip", "index_dp",
    "middle_pp", "middle_ip", "middle_dp",
    "ring_pp", "ring_ip", "ring_dp",
    "little_pp", "little_ip", "little_dp",
)
N_SEGMENTS = len(SEGMENT_NAMES)  # 16
N_JOINTS = N_SEGMENTS - 1  # one joint per non-palm segment, joining it to its parent

#: parent segment index of every segment (-1 for the palm)
SEGMENT_PARENT = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14])

#: proximal and distal keypoint index of every segment (the palm's runs wrist -> middle_mcp)
SEGMENT_KEYPOINTS = np.array([
    (0, 9),
    (1, 2), (2, 3), (3, 4),
    (5, 6), (6, 7), (7, 8),
    (9, 10), (10, 11), (11, 12),
    (13, 14), (14, 15), (15, 16),
    (17, 18), (18, 19), (19, 20),
])

#: the finger chains: segment indices from the palm outwards, per finger of FINGERS
FINGER_SEGMENTS = np.array([(1, 2, 3), (4, 5, 6), (7, 8, 9), (10, 11, 12), (13, 14, 15)])
#: segments attached directly to the palm (thumb_mc and the four *_pp), in FINGERS order
ROOT_SEGMENTS = FINGER_SEGMENTS[:, 0]
#: keypoints on the palm where the fingers attach (thumb_cmc and the four MCPs)
ATTACHMENT_KEYPOINTS = np.array([1, 5, 9, 13, 17])
#: keypoint index of each fingertip, in FINGERS order
TIP_KEYPOINTS = np.array([4, 8, 12, 16, 20])

#: name of the joint that joins segment s (s >= 1) to its parent, indexed by s - 1
JOINT_NAMES = (
    "thumb_tm", "thumb_mcp", "thumb_ip",
    "index_mcp", "index_pip", "index_dip",
    "middle_mcp", "middle_pip", "middle_dip",
    "ring_mcp", "ring_pip", "ring_dip",
    "little_mcp", "little_pip", "little_dip",
)

#: the three angles of every joint, in this order along the last axis of a (..., 15, 3) array
DOF_NAMES = ("flex", "abd", "twist")
FLEX, ABD, TWIST = 0, 1, 2

# Soft ranges (degrees) for a right hand, from shared/spec/hand-model.md.
# Hinge joints (PIP, DIP, thumb MCP and IP) have no abduction DoF: their range
# is 0..0, so the soft-limit penalty pulls any abduction back to zero.
_MCP = ((-20.0, 90.0), (-20.0, 20.0), (-5.0, 5.0))
_PIP = ((0.0, 110.0), (0.0, 0.0), (-5.0, 5.0))
_DIP = ((-10.0, 90.0), (0.0, 0.0), (-5.0, 5.0))
_THUMB_TM = ((-20.0, 50.0), (-60.0, 10.0), (-10.0, 10.0))
_THUMB_MCP = ((-10.0, 60.0), (0.0, 0.0), (-5.0, 5.0))
_THUMB_IP = ((-15.0, 80.0), (0.0, 0.0), (-5.0, 5.0))

#: (15, 3, 2) float: lower and upper soft limit in degrees per joint and DoF, right hand
JOINT_LIMITS_DEG_RIGHT = np.array([_THUMB_TM, _THUMB_MCP, _THUMB_IP] + [_MCP, _PIP, _DIP] * 4)

#: (15, 3) bool: which DoFs each joint really has (hinges lack abduction)
JOINT_HAS_DOF = np.array([[True, True, True]] + [[True, False, True]] * 2
                         + [[True, True, True], [True, False, True], [True, False, True]] * 4)

#: default sigma of the Gaussian fall-off outside the soft ranges (thesis 4.3.3, figure 4.8)
SOFT_LIMIT_SIGMA_DEG = 10.0


def check_side(side: str) -> str:
    """Return ``side`` if it is ``"right"`` or ``"left"``; raise otherwise."""
    from .errors import InvalidInputError

    if side not in SIDES:
        raise InvalidInputError(f"hand side must be 'right' or 'left', not {side!r}")
    return side


def side_sign(side: str) -> float:
    """+1.0 for a right hand, -1.0 for a left hand (the mirror is x -> -x)."""
    return 1.0 if check_side(side) == "right" else -1.0


def joint_limits_deg(side: str = "right") -> np.ndarray:
    """(15, 3, 2) soft limits in degrees for ``side``.

    A left hand is the mirror image of a right one (x -> -x in the palm
    frame), which keeps flexion and negates abduction and twist; its ranges
    are the right hand's, negated and swapped.
    """
    limits = JOINT_LIMITS_DEG_RIGHT.copy()
    if check_side(side) == "left":
        limits[:, 1:, :] = -JOINT_LIMITS_DEG_RIGHT[:, 1:, ::-1]
    return limits


def dof_names() -> list[str]:
    """Names "<joint>_<dof>" of the real DoFs (35), in array order."""
    return [f"{joint}_{dof}" for j, joint in enumerate(JOINT_NAMES)
            for d, dof in enumerate(DOF_NAMES) if JOINT_HAS_DOF[j, d]]


def angles_to_dict(angles: np.ndarray) -> dict[str, float]:
    """(15, 3) radians -> {"index_mcp_flex": ..., ...} for the real DoFs only."""
    angles = np.asarray(angles, dtype=float)
    return {f"{joint}_{dof}": float(angles[j, d]) for j, joint in enumerate(JOINT_NAMES)
            for d, dof in enumerate(DOF_NAMES) if JOINT_HAS_DOF[j, d]}


def angles_from_dict(named: dict[str, float]) -> np.ndarray:
    """{"index_mcp_flex": ..., ...} -> (15, 3) radians; missing DoFs are 0.

    Raises InvalidInputError for a name that is not "<joint>_<dof>".
    """
    from .errors import InvalidInputError

    angles = np.zeros((N_JOINTS, 3))
    for name, value in named.items():
        joint, _, dof = name.rpartition("_")
        if joint not in JOINT_NAMES or dof not in DOF_NAMES:
            raise InvalidInputError(
                f"unknown joint angle {name!r}: expected '<joint>_<dof>' with joint one of "
                f"{', '.join(JOINT_NAMES)} and dof one of {', '.join(DOF_NAMES)}")
        angles[JOINT_NAMES.index(joint), DOF_NAMES.index(dof)] = float(value)
    return angles
