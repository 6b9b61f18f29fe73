"""The neurons of the paper's Figure 3, one class per neuron type.

Figure 3 has 3m + 6 neurons: 3m projection neurons (m for each of the left antenna, the right antenna
and the step), 3 virtual-manipulator neurons (FK), 3 objective neurons (eq. 15) and an if-gate. A
neuron class here applies to a stack of N candidates at once, shaped (N, B, ...), so that several
neurons of one type run as one batched call (both antennae go through FK together).
"""

from __future__ import annotations

import torch
from torch import nn

from .kinematics import ArmPose, Kinematics
from .objective import Evaluation, evaluate


def kappa_admissible(kappa: torch.Tensor) -> torch.Tensor:
    """κ ∈ [0, 1] (eq. 10), the RCM part of the constraint set Ω."""
    return (kappa >= 0.0) & (kappa <= 1.0)


class RandomDirections(nn.Module):
    """The "random" block: normally distributed, normalised directions b (eq. 17), from a seeded generator.

    The generator lives on the device of the cell's buffers and is re-created there when the module
    moves, seeded with ``seed``. Use :meth:`get_state`/:meth:`set_state` to checkpoint it.
    """

    def __init__(self, n_joints: int, seed: int = 0) -> None:
        super().__init__()
        self.n_joints = n_joints
        self.seed = int(seed)
        self.register_buffer("_anchor", torch.zeros(()), persistent=False)  # follows .to(device)
        self._generator: torch.Generator | None = None

    @property
    def generator(self) -> torch.Generator:
        device = self._anchor.device
        if self._generator is None or self._generator.device != device:
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self.seed)
        return self._generator

    def reseed(self, seed: int) -> None:
        self.seed = int(seed)
        self._generator = None

    def get_state(self) -> torch.Tensor:
        return self.generator.get_state()

    def set_state(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)

    def forward(self, pairs: int, batch: int, dtype: torch.dtype) -> torch.Tensor:
        """(pairs, batch, m) unit vectors."""
        b = torch.randn(
            (pairs, batch, self.n_joints), generator=self.generator, dtype=dtype, device=self._anchor.device
        )
        return b / b.norm(dim=-1, keepdim=True)


class Projection(nn.Module):
    """Projection neurons P_Ω (eq. 18–19): clamp to the joint limits; where κ ∉ [0, 1], fall back to θ_k.

    ``clamp`` acts before FK; ``forward`` acts after it, using κ from the same FK pass that feeds the
    objective (eq. 19 tests κ at the clamped angles). Trials whose current state is not yet through
    the incision (``strict`` False) skip the κ fallback: their objective carries the insertion penalty
    instead, so a tool outside the incision can still be brought in.
    """

    def __init__(self, kinematics: Kinematics) -> None:
        super().__init__()
        self.kinematics = kinematics

    def clamp(self, candidates: torch.Tensor) -> torch.Tensor:
        """(N, B, m) → (N, B, m) within the joint limits."""
        return self.kinematics.clamp(candidates)

    def forward(
        self,
        candidates: torch.Tensor,
        pose: ArmPose,
        evaluation: Evaluation,
        theta_k: torch.Tensor,
        pose_k: ArmPose,
        g_k: torch.Tensor,
        strict: torch.Tensor,
    ) -> tuple[torch.Tensor, ArmPose, torch.Tensor]:
        """Replace inadmissible candidates (N, B, ...) by θ_k with its known pose and g_k.

        Returns the projected angles (N, B, m), their pose and their objective value (N, B).
        """
        keep = kappa_admissible(evaluation.kappa) | ~strict  # (N, B)
        theta = torch.where(keep.unsqueeze(-1), candidates, theta_k)
        tip = torch.where(keep.unsqueeze(-1), pose.tip, pose_k.tip)
        flange = torch.where(keep.unsqueeze(-1), pose.flange, pose_k.flange)
        g = torch.where(keep, evaluation.g, g_k)
        return theta, ArmPose(joints=pose.joints, flange=flange, tip=tip), g


class VirtualManipulator(nn.Module):
    """Virtual-manipulator neurons: FK f(θ) of N stacked candidates (N, B, m) in one batched pass."""

    def __init__(self, kinematics: Kinematics) -> None:
        super().__init__()
        self.kinematics = kinematics

    def forward(self, thetas: torch.Tensor) -> ArmPose:
        n, b, m = thetas.shape
        pose = self.kinematics(thetas.reshape(n * b, m))
        return ArmPose(
            joints=pose.joints.reshape(n, b, m, 3), flange=pose.flange.reshape(n, b, 3), tip=pose.tip.reshape(n, b, 3)
        )


class ObjectiveNeuron(nn.Module):
    """Objective neurons: g of eq. 15 (plus the insertion penalty) for poses shaped (..., 3).

    Λ (``rcm_weight``) and the RCM point are buffers: scalars/(3,) for all trials, or (B,)/(B, 3)
    per trial.
    """

    def __init__(
        self,
        rcm_point: torch.Tensor,
        rcm_weight: torch.Tensor,
        insertion_weight: float,
        tool_length: float,
    ) -> None:
        super().__init__()
        self.register_buffer("rcm_point", rcm_point)
        self.register_buffer("rcm_weight", rcm_weight)
        self.insertion_weight = float(insertion_weight)
        self.tool_length = float(tool_length)

    def forward(self, pose: ArmPose, x_ref: torch.Tensor) -> Evaluation:
        return evaluate(
            pose.flange,
            pose.tip,
            x_ref,
            self.rcm_point,
            self.rcm_weight,
            insertion_weight=self.insertion_weight,
            tool_length=self.tool_length,
        )


class IfGate(nn.Module):
    """The if-condition block (eq. 23–24): accept the step only if it strictly lowers g."""

    def forward(
        self,
        theta_new: torch.Tensor,
        pose_new: ArmPose,
        g_new: torch.Tensor,
        theta_k: torch.Tensor,
        pose_k: ArmPose,
        g_k: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns θ_{k+1} (B, m), g_{k+1} (B,), tip (B, 3), flange (B, 3), accepted (B,)."""
        accept = g_new < g_k
        a = accept.unsqueeze(-1)
        return (
            torch.where(a, theta_new, theta_k),
            torch.where(accept, g_new, g_k),
            torch.where(a, pose_new.tip, pose_k.tip),
            torch.where(a, pose_new.flange, pose_k.flange),
            accept,
        )
