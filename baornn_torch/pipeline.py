"""The cell as a layer of a larger torch pipeline: commanded tip paths in, joint trajectories out."""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from .controller import Controller
from .errors import ShapeError, require
from .grad import check_backward, detach_state, implicit_joints
from .state import CellState


class PathToJoints(nn.Module):
    """Turn a batch of commanded tip paths (B, T, 3) into joint trajectories (B, T, m) with a controller.

    The recurrent state goes in and out, so long paths can be fed in chunks (a streaming teleoperation
    front end, say) and the module composes with other ``nn.Module`` stages, ``.to()`` and
    ``torch.inference_mode()``. With BAORNN+'s switches on, each point runs the cell's per-step layer
    (:meth:`BAORNNCell.begin_control_step`); the motion the predictive robot extrapolates is part of the
    state (``last_theta``), so it carries on from one chunk into the next.

    Gradients (see :mod:`baornn_torch.grad`) reach the paths, the port and the tool length where they
    require grad:

    * ``"implicit"`` (the default): the iterations run without a graph; each step's joints get the
      least-norm implicit-function gradient of the solved task, with the arm's self-motion held. Memory
      does not grow with K, and the gradient is that of the solution, whatever controller found it. Steps
      not solved to ``tolerance`` are flagged (:attr:`converged`, a warning; ``on_unconverged``).
    * ``"unrolled"``: autograd through the iterations as they ran, the if-gate's choices and the antennae
      held fixed; ``truncate=N`` cuts the graph every N control steps. Memory grows with T·K.
    * ``"none"``: no graph at all, even where an input requires grad.

    Args:
        cell: a :class:`~baornn_torch.cell.BAORNNCell` or another
            :class:`~baornn_torch.controller.Controller` (its kinematics, RCM point and Λ define the task).
        iterations_per_step: K controller iterations per commanded point.
        backward: ``"implicit"``, ``"unrolled"`` or ``"none"``.
        truncate: with ``backward="unrolled"``, control steps per graph window (None: the whole path).
        tolerance: [m] the residual (tip error or d⊥) below which a step counts as solved (implicit).
        on_unconverged: ``"warn"``, ``"zero"`` or ``"raise"`` at unsolved steps (implicit).
    """

    def __init__(
        self,
        cell: Controller,
        iterations_per_step: int = 10,
        backward: str = "implicit",
        truncate: int | None = None,
        tolerance: float = 1e-6,
        on_unconverged: str = "warn",
    ) -> None:
        super().__init__()
        check_backward(backward, truncate)
        self.cell = cell
        self.iterations_per_step = int(iterations_per_step)
        self.backward, self.truncate = backward, truncate
        self.tolerance, self.on_unconverged = float(tolerance), on_unconverged
        self.converged: torch.Tensor | None = None  # (B, T) of the last call (implicit): the step was solved

    def forward(
        self,
        paths: torch.Tensor,
        state: CellState | torch.Tensor,
        rcm_point: torch.Tensor | None = None,
        tool_length: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, CellState]:
        """paths (B, T, 3); state a :class:`CellState` or start joints (B, m) → joints (B, T, m), state.

        ``rcm_point``: P_rcm (3,), per path (B, 3) or per point (B, T, 3); None: the cell's own. Given, it
        becomes the cell's port (each point's, for (B, T, 3)). ``tool_length``: a 0-d tensor equal to the
        tool's L, given only for its gradient."""
        if paths.dim() != 3 or paths.shape[-1] != 3:
            raise ShapeError(f"paths must have shape (B, T, 3), got {tuple(paths.shape)}")
        batch, steps = paths.shape[:2]
        ports = self._ports(rcm_point, batch, steps)
        unrolled = self.backward == "unrolled"
        with contextlib.nullcontext() if unrolled else torch.no_grad():
            if ports is not None:
                self.cell.set_rcm_point(ports[:, 0] if unrolled else ports[:, 0].detach(), in_place=not unrolled)
            if isinstance(state, torch.Tensor):
                state = self.cell.initial_state(state, paths[:, 0])
            out = []
            for t in range(steps):
                if unrolled and self.truncate is not None and t % self.truncate == 0:
                    state = detach_state(state)
                if ports is not None and ports.shape[1] > 1:
                    self.cell.set_rcm_point(ports[:, t] if unrolled else ports[:, t].detach(), in_place=not unrolled)
                # the cell's per-point layer (curvature probe, predictive robot) when it has one
                state, _ = self.cell.begin_control_step(state, paths[:, t])
                for _ in range(self.iterations_per_step):
                    state, _ = self.cell(state, paths[:, t])
                out.append(state.theta)
            joints = torch.stack(out, dim=1)
        if self.backward == "implicit":
            port = ports if ports is not None else self._ports(self.cell.rcm_point, batch, 1)
            solved = implicit_joints(
                self.cell.kinematics, joints, paths, port, tool_length, self.tolerance, self.on_unconverged, stacklevel=4
            )
            joints, self.converged = solved.theta, solved.converged
            state = detach_state(state)
        return joints, state

    @staticmethod
    def _ports(rcm_point, batch: int, steps: int):
        """P_rcm as (B, 1, 3) or (B, T, 3); None stays None."""
        if rcm_point is None:
            return None
        shape = tuple(rcm_point.shape)
        require(
            shape in ((3,), (batch, 3), (batch, steps, 3)),
            ShapeError,
            f"rcm_point must have shape (3,), ({batch}, 3) or ({batch}, {steps}, 3), got {shape}",
        )
        if rcm_point.dim() == 1:
            return rcm_point.expand(batch, 1, 3)
        return rcm_point.unsqueeze(1) if rcm_point.dim() == 2 else rcm_point
