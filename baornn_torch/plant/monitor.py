"""The fault monitor: each measurement against what the servo model predicts from the commands sent.

The servo (:mod:`.mujoco_plant`) cancels the arm's dynamics with its own model and closes PID around it,
so, where that model is right, each joint obeys the linear law q̈ = kp (q_d − q) + kd (v_d − q̇) + ki ∫(q_d − q)
whatever the arm's pose (:mod:`.servo_law`). The monitor runs that law, substep by substep as the physics does, from the
commands the loop sent (through the same latency queue and interpolation), open loop: its q̂ is where a
fault-free arm would be. Each reading's residual per joint is

    r = y − q̂ − b,

b a slow level of the residual (time constant T_b = ``bias_tau``; it does not adapt on the readings held
out nor through an episode's first second) that absorbs what the law leaves out slowly. Without a fault r is the encoder noise, N(0, σ²) per joint,
plus the law's mismatch. A joint's reading is flagged where

    |r| > τ = ``sigmas`` · σ + ``floor`` + μ + 2 |ḃ| T_b

with σ = ``plant.sensor_noise``: six standard deviations, a per-reading, per-joint false-alarm chance of
2·10⁻⁹, above a floor for rounding. Where the servo's model matches the arm the law is exact (the
residual of a fault-free run is 0 to 1e-16 rad) and μ = ḃ = 0. Where it does not (``plant.payload_error``:
the sag changes along the path, by 0.026 rad on joint 6 over the default circle with 0.3 kg, and the
arm answers an acceleration more slowly than the law), two terms widen τ so that the monitor is as
sensitive as the model is right: the level lags its drift by ḃ T_b (ḃ its rate over the last T_b), taken
twice; and μ, per joint twice the largest residual beyond that of the fault-free lead-in, where the arm
accelerates into the path (faults count from the path's start, never in the lead-in).

What a flagged reading is, and what the loop is given instead:

* a reading that repeats the last one exactly while the law moved a joint by more than τ (or while the
  encoders are noisy, when no two readings are alike) is **stale**: the controller gets q̂ + b;
* the first flagged reading of an episode is held out as a possible **outlier** (the controller gets
  q̂ + b for its flagged joints); if the next reading is clean it was one (an encoder spike);
* a reading off the law but on the law of a servo that kept its last command (beside the law, the monitor
  runs that one each period) shows a **command_loss**: the monitor takes that branch, the reading is
  real, and the loop learns which command the servo has;
* a deviation that persists is real (**deviation**: a push, a torque that saturates): its readings are
  given to the controller, which must act on where the arm is;
* a flagged joint whose readings stand still (|Δy| within two readings' noise, √2 · ``sigmas`` · σ +
  ``floor``) while the law moves it by more than τ, for ``lock_periods`` readings in a row, the other joints
  moving, is a **locked joint**, reported once so the loop can take it out.

An episode ends after ``clear_periods`` clean readings. The truth (the arm's real joints, a fault's
disturbance of the reading) goes to the report's ``observable`` column only, never to detection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, require

CLASSES = ("outlier", "stale", "command_loss", "deviation", "locked_joint")


@dataclass
class Episode:
    """One detection: from the first flagged reading to ``clear_periods`` clean ones."""

    trial: int
    start: int  # the recorded step of its first flagged reading
    end: int | None = None  # the recorded step of its last flagged reading, once over
    kind: str = "outlier"
    joints: set = field(default_factory=set)  # numbered from 1
    flagged: int = 0  # readings flagged
    peak_rad: float = 0.0  # the largest |r|

    def record(self, dt: float) -> dict:
        """The episode as metrics.json's ``fault_detections`` stores it (times in s)."""
        return {
            "trial": self.trial,
            "at_s": round(self.start * dt, 9),
            "end_s": None if self.end is None else round(self.end * dt, 9),
            "kind": self.kind,
            "joints": sorted(self.joints),
            "readings_flagged": self.flagged,
            "peak_residual_rad": self.peak_rad,
        }


class Observation:
    """What the monitor made of one reading, each (B, m) unless said: ``accepted``, the joints to give the
    controller; ``residual`` r; ``flagged`` (B,) bool, the reading is off the prediction; ``confirmed`` (B,)
    bool, flagged and not merely held out as a possible outlier (stale, or a deviation or lock that
    persists: the FAULT bit, what ``hold`` holds against and ``stop`` stops on); ``started`` (B,) bool, an
    episode begins with this reading; ``held`` (B,) bool, the reading was held out (stale, or a possible
    outlier: the controller got the prediction); ``locked``, (trial, joint from 0, angle) newly found;
    ``lost`` (B,) bool, the reading shows a lost command, and ``kept`` (B, m), the command the servo kept;
    ``catching_up`` (B,) bool, within an episode of lost commands, to its ``clear_periods`` clean readings
    (the servo catching up after)."""

    __slots__ = ("accepted", "residual", "flagged", "confirmed", "started", "held", "locked", "lost", "kept", "catching_up")

    def __init__(self, accepted, residual, flagged, confirmed, started, held, locked, lost=None, kept=None, catching_up=None) -> None:
        self.accepted, self.residual, self.flagged, self.confirmed, self.started, self.held, self.locked = (
            accepted,
            residual,
            flagged,
            confirmed,
            started,
            held,
            locked,
        )
        self.lost, self.kept, self.catching_up = lost, kept, catching_up


class FaultMonitor:
    """The residual monitor of the module docstring, for a :class:`~baornn_torch.plant.mujoco_plant.MuJoCoPlant`."""

    def __init__(
        self, plant, sigmas: float = 6.0, floor: float = 1e-6, bias_tau: float = 0.1, clear_periods: int = 10, lock_periods: int = 3
    ) -> None:
        require(math.isfinite(sigmas) and sigmas > 0, ConfigError, f"plant.monitor.sigmas must be > 0, got {sigmas!r}")
        require(math.isfinite(floor) and floor > 0, ConfigError, f"plant.monitor.floor must be > 0 rad, got {floor!r}")
        require(math.isfinite(bias_tau) and bias_tau > 0, ConfigError, f"plant.monitor.bias_tau must be > 0 s, got {bias_tau!r}")
        for name, value in (("clear_periods", clear_periods), ("lock_periods", lock_periods)):
            require(int(value) == value and value >= 1, ConfigError, f"plant.monitor.{name} must be a whole number >= 1, got {value!r}")
        self.law = plant.servo_law()  # where a fault-free arm is
        self.dt = plant.dt
        self.noise = plant.sensor_noise
        self.threshold = sigmas * self.noise + floor  # τ [rad] less the drift term
        self.still_band = sigmas * math.sqrt(2) * self.noise + floor  # |Δy| of a joint standing still: two readings' noise
        self.sigmas, self.floor = float(sigmas), float(floor)
        self.bias_rate = 1 - math.exp(-self.dt / bias_tau)
        self.bias_tau, self.window = float(bias_tau), max(1, round(bias_tau / self.dt))
        self.calibration_rate = 1 - math.exp(-10 * self.dt / bias_tau)
        self.clear_periods, self.lock_periods = int(clear_periods), int(lock_periods)
        self.absorb_periods = round(1.0 / self.dt)  # an episode's first second: b does not absorb it
        self.episodes: list[Episode] = []

    # -- the servo law -----------------------------------------------------------------------------
    def reset(self, theta: np.ndarray) -> None:
        """The arm at rest at ``theta`` (B, m), as the plant starts."""
        theta = np.asarray(theta, dtype=float)
        self.law.reset(theta)
        self.kept = (theta.copy(), np.zeros_like(theta), np.zeros_like(theta))  # the law's state had the last command been lost
        self.kept_target = theta.copy()  # the command that servo would have kept
        self.bias = np.zeros_like(theta)
        self.levels = [self.bias.copy()]  # b over the last T_b, for its drift ḃ
        self.mismatch = np.zeros(theta.shape[1])  # (m,) twice the lead-in's largest |r| beyond the drift term [rad]
        self.last = None  # the last reading
        self.last_q = theta.copy()  # q̂ at the last reading
        self.clean = np.zeros(theta.shape[0], dtype=int)  # clean readings in a row, per trial
        self.open: list[Episode | None] = [None] * theta.shape[0]
        self.still = np.zeros(theta.shape, dtype=int)  # readings in a row a joint has not moved while flagged
        self.locked = np.zeros(theta.shape, dtype=bool)
        self.episodes = []
        self.effect: list[np.ndarray] = []  # per recorded step (B,): the truth's largest deviation, in units of τ

    def command(self, sent: np.ndarray) -> None:
        """The command sent this period (it reaches the servo ``latency`` periods later), and the period run:
        the law advances, and beside it the law of a servo that kept its last command (for a lost one)."""
        law = self.law
        start = law.previous  # beside the law, the law of a servo that kept its last command
        self.kept, self.kept_target = law.advance_from(start, start), start
        law.send(sent)

    # -- each reading ------------------------------------------------------------------------------
    def observe(self, reading: np.ndarray, step: int | None = None, truth: tuple | None = None, holding: bool = False) -> Observation:
        """Judge ``reading`` (B, m) at recorded step ``step`` (None: before the path, where the monitor
        only calibrates its level b). ``truth``: (the arm's true joints, the faults' disturbance of the
        reading), both (B, m), for the report's ``observable`` column."""
        y = np.asarray(reading, dtype=float)
        drift = (self.levels[-1] - self.levels[0]) / (max(1, len(self.levels) - 1) * self.dt)  # ḃ (B, m)
        tau = self.threshold + self.mismatch + 2 * np.abs(drift) * self.bias_tau  # (B, m)
        expected = self.law.q + self.bias
        residual = y - expected
        if step is None:  # before the path, flag nothing: b settles while the arm holds (ten times faster),
            if holding:  # and the lead-in measures what the law leaves out as the arm moves
                self.bias = self.bias + self.calibration_rate * residual
            else:
                self.mismatch = np.maximum(self.mismatch, 2 * (np.abs(residual) - 2 * np.abs(drift) * self.bias_tau).max(0))
                self.bias = self.bias + self.bias_rate * residual
            self._level()
            self._remember(y)
            none = np.zeros(y.shape[0], bool)
            return Observation(y, residual, none, none, none, none, [], none, None, none)
        if truth is not None:  # the fault's own size against τ (>1: it moved the arm or its reading beyond τ)
            true_q, disturbance = truth
            self.effect.append((np.maximum(np.abs(true_q - expected), np.abs(disturbance)) / tau).max(-1))
        over = np.abs(residual) > tau
        moved = (np.abs(self.law.q - self.last_q) > tau).any(-1)
        repeated = np.all(y == self.last, axis=-1) if self.last is not None else np.zeros(y.shape[0], bool)
        stale = repeated & (moved | (self.noise > 0))
        # off the law, on the law of a servo that kept its last command (and the two differ): a lost command.
        # The monitor takes that branch (it now knows what the servo has); the reading is real
        kept = self.kept[0] + self.bias
        lost = over.any(-1) & ~stale & (np.abs(y - kept) <= tau).all(-1) & (np.abs(kept - expected) > tau).any(-1)
        if lost.any():
            rows = lost[:, None]
            law = self.law
            law.q, law.v, law.integral = (np.where(rows, k, m) for k, m in zip(self.kept, (law.q, law.v, law.integral), strict=True))
            law.previous = np.where(rows, self.kept_target, law.previous)
            expected = np.where(rows, kept, expected)
            residual = y - expected
            over = over & ~rows
        flagged = over.any(-1) | stale | lost
        accepted = y.copy()
        confirmed = np.zeros(y.shape[0], bool)
        held = np.zeros(y.shape[0], bool)
        lost_episode = np.zeros(y.shape[0], bool)  # in an episode of lost commands (the servo catching up after)
        started = np.zeros(y.shape[0], bool)
        locked = []
        for b in range(y.shape[0]):
            episode = self.open[b]
            if not flagged[b]:
                if episode is not None:
                    lost_episode[b] = episode.kind == "command_loss"
                    self.clean[b] += 1
                    if self.clean[b] >= self.clear_periods:
                        self.open[b] = None
                self.still[b] = 0
                continue
            if episode is None:
                episode = self.open[b] = Episode(trial=b, start=step)
                self.episodes.append(episode)
                started[b] = True
            self.clean[b] = 0
            episode.end = step
            episode.flagged += 1
            episode.joints |= {int(j) + 1 for j in np.flatnonzero(over[b])}
            episode.peak_rad = max(episode.peak_rad, float(np.abs(residual[b]).max()))
            if lost[b] or episode.kind == "command_loss":
                episode.kind, lost_episode[b] = "command_loss", True
            elif stale[b]:
                episode.kind = "stale" if episode.kind in ("outlier", "stale") else episode.kind
                accepted[b], held[b] = expected[b], True
            elif episode.flagged == 1 and episode.kind == "outlier":
                accepted[b] = np.where(over[b], expected[b], y[b])  # held out until the next reading says
                held[b] = True
            elif episode.kind == "outlier":
                episode.kind = "deviation"
            confirmed[b] = bool(stale[b]) or episode.kind in ("deviation", "locked_joint", "command_loss")
            if self.last is not None and not stale[b]:
                # locked: the encoder says the joint stands still (within the noise alone), the law says it moves
                step_y, step_q = np.abs(y[b] - self.last[b]), np.abs(self.law.q[b] - self.last_q[b])
                still = (step_y <= self.still_band) & (step_q > tau[b]) & over[b]
                self.still[b] = np.where(still, self.still[b] + 1, 0)
                others_move = (step_y > self.still_band) & ~still
                for j in np.flatnonzero((self.still[b] >= self.lock_periods) & ~self.locked[b]):
                    if others_move.any():
                        self.locked[b, j] = True
                        episode.kind = "locked_joint"
                        confirmed[b] = True
                        locked.append((b, int(j), float(y[b, j])))
        # b follows the residual except through an episode's first second (a fault is seen whole, not
        # absorbed), so that a deviation that lasts longer is taken for the model's own error: a wrong
        # model cannot flag a run for good
        young = np.array([e is not None and step - e.start < self.absorb_periods for e in self.open])
        self.bias = np.where((held | young)[:, None], self.bias, self.bias + self.bias_rate * residual)
        self._level()
        self._remember(y)
        return Observation(accepted, residual, flagged, confirmed, started, held, locked, lost, self.law.previous.copy(), lost_episode)

    def _level(self) -> None:
        self.levels = (self.levels + [self.bias.copy()])[-(self.window + 1) :]

    def _remember(self, y: np.ndarray) -> None:
        self.last, self.last_q = y.copy(), self.law.q.copy()

    # -- checkpoints -------------------------------------------------------------------------------
    def state(self) -> dict:
        """What a checkpoint keeps: the servo law's state, the residual's statistics, the episodes and the locks."""
        return (
            {"law": self.law.state()}
            | {
                name: getattr(self, name)
                for name in (
                    "kept",
                    "kept_target",
                    "bias",
                    "levels",
                    "mismatch",
                    "last",
                    "last_q",
                    "clean",
                    "still",
                    "locked",
                    "episodes",
                    "effect",
                )
            }
            | {"open": [None if e is None else self.episodes.index(e) for e in self.open]}
        )

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        import copy

        state = copy.deepcopy(state)
        self.law.load_state(state["law"])
        for name, value in state.items():
            if name not in ("open", "law"):
                setattr(self, name, value)
        self.open = [None if i is None else self.episodes[i] for i in state["open"]]
