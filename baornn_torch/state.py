"""The recurrent state and the per-iteration info record of the BAORNN cell (NamedTuples of tensors)."""

from __future__ import annotations

from typing import NamedTuple

import torch


class CellState(NamedTuple):
    """What the recurrent connection of Figure 3 carries from one iteration to the next.

    ``tip`` and ``flange`` are the virtual robot's reading of ``theta``. The cell keeps them so it can
    re-evaluate g_k against a new reference without another FK pass.
    """

    theta: torch.Tensor  # (B, m) joint angles θ_k [rad]
    g: torch.Tensor  # (B,) g_k at the reference of the last iteration (eq. 24)
    tip: torch.Tensor  # (B, 3) f(θ_k), the tool tip [m]
    flange: torch.Tensor  # (B, 3) the flange, where the tool starts [m]
    scale: torch.Tensor  # (B,) step scale s_k in λ_k = c_λ s_k sqrt(g_k); stays 1 in the paper's mode
    penalty: torch.Tensor  # (B,) keep-out penalty of θ_k (part of g_k; independent of the reference); 0 without zones
    # (B, m, m) shape A of the antennae, b = A z / |A z| with z ~ N(0, I) (BAORNN+'s shaped antennae);
    # None: isotropic directions, the paper's
    antennae: torch.Tensor | None = None
    # (B, m) θ at the start of the last control step, kept by BAORNN+'s predictive robot (θ_k − last θ is
    # the motion it extrapolates); None: no motion remembered (the paper's cell, or before the first step)
    last_theta: torch.Tensor | None = None

    def detach(self) -> CellState:
        """The state with every tensor detached from the autograd graph."""
        return CellState(*(None if t is None else t.detach() for t in self))

    def index(self, rows: torch.Tensor) -> CellState:
        """Select trials (rows of the batch) by index or mask."""
        return CellState(*(None if t is None else t[rows] for t in self))


class StepInfo(NamedTuple):
    """Readings of one cell iteration, each (B,). Geometry describes the state after the if-gate."""

    g_left: torch.Tensor  # ᵛg_kL at the projected left antenna (eq. 20)
    g_right: torch.Tensor  # ᵛg_kR at the projected right antenna (eq. 20)
    g_candidate: torch.Tensor  # ᵛg'_{k+1} at the projected step (eq. 22)
    accepted: torch.Tensor  # bool: the if-gate took the step (eq. 23)
    kappa: torch.Tensor  # κ of θ_{k+1}
    d_perp: torch.Tensor  # d⊥ of θ_{k+1} [m]
    tracking_error: torch.Tensor  # ||x_r − f(θ_{k+1})|| [m]


class ControlStep(NamedTuple):
    """What flows through BAORNN+'s per-step layer (:mod:`baornn_torch.plus.per_step`), part by part."""

    state: CellState
    x_ref: torch.Tensor  # (B, 3) or (3,): this control step's reference
    bounds: tuple[torch.Tensor, torch.Tensor] | None  # the step's joint box (velocity limits), or None
    velocity: torch.Tensor | None  # (B, m) the joint motion to extrapolate; None at the first step
    accepted: torch.Tensor | None = None  # (B,) which trials took the prediction; None if none was offered
