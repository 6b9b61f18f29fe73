"""The cell as a layer of a larger torch pipeline: commanded tip paths in, joint trajectories out."""

from __future__ import annotations

import torch
from torch import nn

from .cell import BAORNNCell
from .errors import ShapeError
from .state import CellState


class PathToJoints(nn.Module):
    """Turn a batch of commanded tip paths (B, T, 3) into joint trajectories (B, T, m) with BAORNN.

    The recurrent state goes in and out, so long paths can be fed in chunks (a streaming teleoperation
    front end, say) and the module composes with other ``nn.Module`` stages, ``.to()`` and
    ``torch.inference_mode()``. With BAORNN+'s switches on, each point runs the cell's per-step layer
    (:meth:`BAORNNCell.begin_control_step`); the motion the predictive robot extrapolates is part of the
    state (``last_theta``), so it carries on from one chunk into the next.

    Args:
        cell: a :class:`BAORNNCell` (its kinematics, RCM point and Λ define the task).
        iterations_per_step: K cell iterations per commanded point.
    """

    def __init__(self, cell: BAORNNCell, iterations_per_step: int = 10) -> None:
        super().__init__()
        self.cell = cell
        self.iterations_per_step = int(iterations_per_step)

    def forward(self, paths: torch.Tensor, state: CellState | torch.Tensor) -> tuple[torch.Tensor, CellState]:
        """paths (B, T, 3); state a :class:`CellState` or start joints (B, m) → joints (B, T, m), state."""
        if paths.dim() != 3 or paths.shape[-1] != 3:
            raise ShapeError(f"paths must have shape (B, T, 3), got {tuple(paths.shape)}")
        if isinstance(state, torch.Tensor):
            state = self.cell.initial_state(state, paths[:, 0])
        out = []
        for t in range(paths.shape[1]):
            # the cell's per-point layer (curvature probe, predictive robot) when it has one
            state, _ = self.cell.begin_control_step(state, paths[:, t])
            for _ in range(self.iterations_per_step):
                state, _ = self.cell(state, paths[:, t])
            out.append(state.theta)
        return torch.stack(out, dim=1), state
