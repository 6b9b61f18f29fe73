"""The contract every controller implements: what the rollout, the checkpoint and the app ask of one.

BAORNN (:class:`~baornn_torch.cell.BAORNNCell`) and the Jacobian baselines
(:mod:`~baornn_torch.baselines`) derive from :class:`Controller`, so no caller has to probe a controller
for what it can do. A hook that a controller does not need defaults to nothing, as theseus's optimisers
leave the base class's step hooks empty.
"""

from __future__ import annotations

import torch
from torch import nn

from .errors import ConfigError


class Controller(nn.Module):
    """One controller of the RCM tracking task, batched over B trials.

    A subclass sets ``kinematics``, provides ``rcm_point`` (3,) or (B, 3) and ``rcm_weight`` (Λ of eq. 14,
    a scalar or (B,)) as buffers or properties, and implements :meth:`initial_state` and
    :meth:`forward`. Every other method has a default.

    Attributes:
        adapts_rcm_weight: True when Λ enters the controller's own step (BAORNN's objective), so an
            adaptive-Λ schedule means something; the Jacobian baselines solve their task with Λ only
            in the reported g.
        keep_out: the keep-out zones the controller honours, or None.
    """

    adapts_rcm_weight: bool = False
    keep_out: nn.Module | None = None
    kinematics: nn.Module

    def initial_state(self, theta: torch.Tensor, x_ref: torch.Tensor):
        """The state at θ_0 (B, m) against the reference ``x_ref`` (B, 3) or (3,)."""
        raise NotImplementedError

    def forward(self, state, x_ref: torch.Tensor, bounds: tuple[torch.Tensor, torch.Tensor] | None = None):
        """One iteration toward ``x_ref``, within the per-trial joint box ``bounds`` (lower, upper), each
        (B, m), when given (joint velocity limits over one control step) → (state, info). ``info.accepted``
        (B,) says which trials moved."""
        raise NotImplementedError

    def begin_control_step(self, state, x_ref: torch.Tensor, velocity: torch.Tensor | None = None, bounds=None):
        """What runs once per control step, before its iterations → (state, accepted or None).

        Nothing by default: the state is returned as it is. BAORNN+'s per-step layer (curvature probe,
        shaped antennae, the predictive robot) overrides it.
        """
        return state, None

    def rebase(self, state, theta: torch.Tensor, x_ref: torch.Tensor):
        """``state`` moved to the joints ``theta`` (B, m), e.g. as measured on a physical plant, keeping
        what the controller remembers besides the pose. By default: a fresh state at ``theta``."""
        return self.initial_state(theta, x_ref)

    def set_rcm_weight(self, weight: torch.Tensor) -> None:
        """Set Λ (a scalar or (B,)): what an adaptive-Λ schedule calls after each control step."""
        self.rcm_weight = weight

    def set_rcm_point(self, point: torch.Tensor, in_place: bool = True) -> None:
        """Move the port P_rcm to ``point``, (3,) or (B, 3): what the loop calls each control step when the
        port moves (``scene.port_motion``). The first call gives the controller its own copy (the point it
        was built with may be shared); later ones write into it in place, so a compiled step keeps its
        graph. ``in_place`` False stores a new tensor instead (autograd through the iterations: the last
        step's port stays as its graph saw it)."""
        current = self.rcm_point
        # one stored by a run in inference mode cannot be written in place outside it: it is stored anew
        writable = torch.is_inference_mode_enabled() or not current.is_inference()
        if in_place and writable and getattr(self, "_owns_rcm_point", False) and current.shape == point.shape:
            current.copy_(point)
        else:
            self._store_rcm_point(point.to(current).clone())
            self._owns_rcm_point = True

    def _store_rcm_point(self, point: torch.Tensor) -> None:
        """Where the controller keeps P_rcm: its ``rcm_point`` buffer unless a subclass says otherwise."""
        self.rcm_point = point

    def unsolved(self, info) -> torch.Tensor | None:
        """(B,) where this iteration found no step that meets the controller's hard constraints and held the
        pose (the QP peer's infeasible QP), or None for a controller that always has a step (the default)."""
        return None

    def summary(self, rollout) -> dict:
        """metrics.json's figures of the controller itself, from its ``rollout``; none by default."""
        return {}

    def checkpoint_state(self) -> dict:
        """What a checkpoint must hold to resume this controller bit-identically (beyond the state)."""
        return {"rcm_weight": self.rcm_weight}

    def load_checkpoint_state(self, saved: dict) -> None:
        """Restore :meth:`checkpoint_state`'s dict."""
        self.set_rcm_weight(saved["rcm_weight"])

    def compile(self, **options) -> Controller:
        """Run the iteration through ``torch.compile`` from now on (``kinematics.compile=true``)."""
        raise ConfigError(f"{type(self).__name__} has no compiled step; kinematics.compile=true needs a BAORNN-family controller")
