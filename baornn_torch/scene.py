"""What the world does over time: the port's motion P_rcm(t) and the frame the path is given in.

A patient breathes: the abdominal wall, and the trocar in it, rise and fall by millimetres at about 15
breaths a minute. :class:`PortMotion` gives P_rcm(t) = P_rcm(0) + A sin(2π f t) n̂, with n̂ the body
surface's normal (vertical where the scene has none). The tissue under the port moves with it, so by
default the path does too (``path_frame="body"``): x_r(t) = path(t) + P_rcm(t) − P_rcm(0); ``"base"``
keeps the path fixed in the base frame while the port moves.

Times are the run's clock: the recorded step k (0-based) ends at t = (k + 1)·dt, the start x_r(0) is
t = 0, and the i-th of L lead-in points (the first is where settling brings the tip) is t = (i − L)·dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from .errors import ConfigError, finite_vector, require

PORT_MOTIONS = ("none", "breathing")
PATH_FRAMES = ("body", "base")


@dataclass
class PortMotion:
    """``scene.port_motion``: ``none`` (a port fixed in space) or ``breathing``."""

    kind: str = "none"
    amplitude: float = 0.005  # [m] of the port's excursion each side of its rest point
    frequency: float = 0.25  # [Hz] (15 breaths per minute)
    direction: tuple | None = None  # the motion's direction (normalised); None: vertical (+z)

    def __post_init__(self) -> None:
        require(self.kind in PORT_MOTIONS, ConfigError, f"scene.port_motion.kind must be one of {list(PORT_MOTIONS)}, got {self.kind!r}")
        require(
            math.isfinite(self.amplitude) and self.amplitude >= 0,
            ConfigError,
            f"scene.port_motion.amplitude must be >= 0 m, got {self.amplitude!r}",
        )
        require(
            math.isfinite(self.frequency) and self.frequency > 0,
            ConfigError,
            f"scene.port_motion.frequency must be > 0 Hz, got {self.frequency!r}",
        )
        direction = torch.tensor(
            finite_vector("scene.port_motion.direction", self.direction if self.direction is not None else (0, 0, 1)), dtype=torch.float64
        )
        require(float(direction.norm()) > 0, ConfigError, f"scene.port_motion.direction must have a length > 0, got {direction.tolist()}")
        self._direction = direction / direction.norm()

    @property
    def moves(self) -> bool:
        """Whether the port moves at all."""
        return self.kind != "none" and self.amplitude > 0

    def offsets(self, times: torch.Tensor) -> torch.Tensor:
        """P_rcm(t) − P_rcm(0) for times (N,) [s] → (N, 3)."""
        times = times.to(torch.float64)
        if not self.moves:
            return torch.zeros(times.shape[0], 3, dtype=torch.float64)
        return self.amplitude * torch.sin(2 * math.pi * self.frequency * times)[:, None] * self._direction


class PortPath(NamedTuple):
    """P_rcm(t) along a run, each (N, B, 3): at the recorded steps and at the lead-in's points."""

    steps: torch.Tensor  # (T, B, 3)
    lead_in: torch.Tensor | None  # (L, B, 3)


def run_times(steps: int, dt: float, lead_steps: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """The clock of a run (see the module docstring) → (times of the T recorded steps, of the L lead-in points) [s]."""
    recorded = torch.arange(1, steps + 1, dtype=torch.float64) * dt
    lead = torch.arange(-lead_steps, 0, dtype=torch.float64) * dt
    return recorded, lead


def port_path(rcm_point: torch.Tensor, motion: PortMotion, steps: int, dt: float, trials: int, lead_steps: int = 0) -> PortPath:
    """P_rcm(t) at the run's recorded steps and lead-in points, for ``trials`` trials alike."""
    recorded, lead = run_times(steps, dt, lead_steps)
    at = lambda times: (rcm_point + motion.offsets(times).to(rcm_point)).unsqueeze(1).expand(-1, trials, 3).contiguous()  # noqa: E731
    return PortPath(at(recorded), at(lead) if lead_steps else None)
