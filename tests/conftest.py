import pytest
import torch

from baornn_torch.kinematics import build_kinematics

#: The project's default scene (issue: all results are comparable on it).
RCM_POINT = (0.55, 0.0, 0.35)
#: A ready pose with the tool already through the default incision (κ ≈ 0.65).
READY = (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0)


@pytest.fixture(scope="session")
def iiwa():
    return build_kinematics("urdf/iiwa14.urdf", tool_length=0.30)


@pytest.fixture(scope="session")
def iiwa_fused():
    return build_kinematics("urdf/iiwa14.urdf", tool_length=0.30, backend="fused")


@pytest.fixture(scope="session")
def ur5e():
    return build_kinematics("urdf/ur5e.urdf", tool_length=0.20)


def f64(*values):
    return torch.tensor(values, dtype=torch.float64)
