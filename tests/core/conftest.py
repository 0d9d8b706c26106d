"""Shared generators of test poses (plain numpy, seeded)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.handmodel import joint_limits_deg
from core.kinematics import HandPose
from core.transforms import make_transform


def random_pose(rng, frames, side="right", margin_deg=15.0, twist=True):
    """Random poses with every angle within its soft range widened by ``margin_deg``.

    Abduction of hinge joints gets the margin too, so poses leave the pure
    hinge model (as tracked poses do). Palm: random rotation, +-0.5 m.
    """
    limits = np.radians(joint_limits_deg(side))
    margin = np.radians(margin_deg)
    low, high = limits[..., 0] - margin, limits[..., 1] + margin
    angles = rng.uniform(low, high, size=(frames, 15, 3))
    if not twist:
        angles[..., 2] = 0.0
    rotation = Rotation.random(frames, random_state=int(rng.integers(1 << 30))).as_matrix()
    palm = make_transform(rotation, rng.uniform(-0.5, 0.5, size=(frames, 3)))
    return HandPose(palm, angles)


@pytest.fixture
def rng():
    return np.random.default_rng(20111213)


@pytest.fixture(name="random_pose")
def random_pose_fixture():
    """The generator above, for tests (conftest modules are not importable)."""
    return random_pose
