"""The QP's objective terms: each task is a residual e it wants J Δθ to meet, weighted.

All are first-order in the joint step Δθ of one control step, from :func:`linearize` (the polyline's
points and their Jacobians, :meth:`~baornn_torch.kinematics.Kinematics.point_jacobians`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ..errors import ConfigError, require
from ..objective import rcm_geometry


class ArmLinearization(NamedTuple):
    """The arm at θ to first order: its polyline P_1..P_m, flange, tip (B, n, 3) and each point's
    Jacobian (B, n, 3, m)."""

    theta: torch.Tensor
    points: torch.Tensor
    jacobians: torch.Tensor

    @property
    def flange(self) -> torch.Tensor:
        """The flange (B, 3)."""
        return self.points[:, -2]

    @property
    def tip(self) -> torch.Tensor:
        """The tool tip (B, 3)."""
        return self.points[:, -1]

    @property
    def tool_direction(self) -> torch.Tensor:
        """u (B, 3): the unit vector from the flange to the tip."""
        tool = self.tip - self.flange
        return tool / torch.linalg.vector_norm(tool, dim=-1, keepdim=True)

    def rcm_foot(self, port: torch.Tensor):
        """The foot c of the perpendicular from ``port`` to the tool's line (κ of eq. 11, corrected), the
        vector d = P_rcm − c (B, 3) and c's Jacobian at fixed κ (B, 3, m). Moving κ slides c along the
        tool, which changes neither d⊥ nor d to first order, so c's rate at fixed κ is what the incision
        sees."""
        kappa = rcm_geometry(self.flange, self.tip, port).kappa
        tool = self.tip - self.flange
        foot = self.flange + kappa.unsqueeze(-1) * tool
        j_flange, j_tip = self.jacobians[:, -2], self.jacobians[:, -1]
        return kappa, port - foot, j_flange + kappa[:, None, None] * (j_tip - j_flange)


def linearize(kinematics, theta: torch.Tensor) -> ArmLinearization:
    """FK and the point Jacobians of ``theta`` (B, m)."""
    points, jacobians = kinematics.point_jacobians(theta)
    return ArmLinearization(theta, points, jacobians)


def _positive(name: str, value: float) -> float:
    require(math.isfinite(value) and value > 0, ConfigError, f"{name} must be > 0, got {value!r}")
    return float(value)


class TipTask:
    """The tip onto the reference: J_tip Δθ = gain · (x_r − f(θ)). With gain 1 the reference's own motion
    since the last step is in the error, the feed-forward of a path that moves."""

    def __init__(self, gain: float = 1.0, weight: float = 1.0) -> None:
        self.gain, self.weight = _positive("controller.gain", gain), _positive("tip task weight", weight)

    def residual(self, lin: ArmLinearization, x_ref: torch.Tensor, port: torch.Tensor):
        """→ (J (B, 3, m), e (B, 3))."""
        return lin.jacobians[:, -1], self.gain * (x_ref - lin.tip)


class RCMTask:
    """The shaft onto the port, as the extended-Jacobian rows of rcm_jacobian do: the perpendicular
    d = P_rcm − c driven to zero, (I − u uᵀ) J_c Δθ = gain · d, u the tool's direction. With gain 1 the
    port's own motion since the last step (``scene.port_motion``) is in d: its feed-forward."""

    def __init__(self, gain: float = 1.0, weight: float = 1.0) -> None:
        self.gain, self.weight = _positive("controller.gain", gain), _positive("controller.rcm_task_weight", weight)

    def residual(self, lin: ArmLinearization, x_ref: torch.Tensor, port: torch.Tensor):
        """The shaft-on-port task: the foot of the perpendicular's miss across the tool and its Jacobian."""
        _, gap, j_foot = lin.rcm_foot(port)
        u = lin.tool_direction
        across = torch.eye(3, dtype=u.dtype, device=u.device) - u.unsqueeze(-1) * u.unsqueeze(-2)
        return across @ j_foot, self.gain * gap
