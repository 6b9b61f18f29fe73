"""The safety monitor: per-step flags, and what an incision violation does to the run."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError, require

#: Bits of the safety monitor's per-step flags.
INCISION, LIMIT_PROXIMITY, LOST_TRACKING, HELD = 1, 2, 4, 8


@dataclass
class SafetyMonitor:
    """Per-step safety flags, and what to do on an incision violation (``safety.on_violation``).

    * ``warn``: flag it and warn (once each time a trial enters violation).
    * ``hold``: the arm holds its last safe pose until the controller's solution meets the constraint
      again; the controller keeps computing, the executed (recorded) pose does not move meanwhile.
    * ``stop``: stop the run (:class:`~baornn_torch.errors.RunInterrupted`); partial results are kept.
    """

    incision_radius: float
    on_violation: str = "warn"
    limit_margin: float = 0.035  # rad (2°) from a joint limit counts as limit proximity
    lost_tracking: float = 0.005  # m: a tracking error above this counts as lost tracking

    def __post_init__(self) -> None:
        require(self.on_violation in ("hold", "warn", "stop"), ConfigError,
                f"safety.on_violation must be hold, warn or stop, got {self.on_violation!r}")
        require(self.incision_radius > 0 and self.limit_margin >= 0 and self.lost_tracking > 0, ConfigError,
                f"safety thresholds must be positive, got {self}")

