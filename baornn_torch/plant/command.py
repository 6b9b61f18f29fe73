"""The one place where a command leaves for the servo: servo-error compensation, then the joint and
velocity clamp, with anti-windup between them.

A position command outside the joint limits must never leave the controller, whatever the feedback
mode and whatever the plant does. :class:`CommandPath` is what the closed loop calls each control
period: it adds the compensation's offset to the controller's pose, clamps the result to the joint
limits (less ``margin``) and to |u_k − u_{k−1}| ≤ θ̇_max·dt, and tells the compensation which joints
were clamped or saturated, so its level and drift stop growing there (conditional integration).
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple

import torch

from ..errors import ConfigError, require

#: the servo compensation's level gain per command at most, for a held command. The level learns the law's
#: error less its own offset's effect, which the arm shows by the hold's end in full or more (1.07 to 1.11 of
#: the offset at 100 ms commands on the project's servo), so the level runs 1 − γ(1 + E) on itself each
#: command: −0.05 at γ = 1/2. The drift lead is off: over a window of a few commands it feeds the same loop
#: (at 100 ms commands, the default τ and window, γ = 0.999, rang to the clamp within ten commands, d⊥ 154 mm;
#: γ = 1 − e⁻¹ with the lead rang to 3.7 mm after a command taken up a period late)
HELD_LEVEL_GAIN = 0.5


class ServoCompensation:
    """What the closed loop adds to the controller's pose: the servo's own error, measured and led.

    A position servo misses its command by an error e that drifts slowly along the path: its lag behind
    an accelerating command (it is given the command's velocity, not its acceleration) and, under a
    payload its gravity model does not know, a static sag. Each control step the loop measures the
    error of the command that should have been reached by now, e_k = u_{k−1−n} − q_k (n the latency),
    keeps a level L_k = γ e_k + (1 − γ) L_{k−1} of it (γ = ``gain``; 0: off), measures the level's drift
    S_k = (L_k − L_{k−W}) / W over ``window`` = W steps, and commands

        u_k = p_k + L_k + (1/γ + n) S_k,

    the controller's pose p_k led by the error the servo is making, the level's own lag (1/γ steps for
    a drifting error) and the latency. Measured while building it (one-off runs, default circle,
    dt = 0.01 s, BAORNN+ preset, 0.3 kg payload): the level alone at γ = 0.5 gave 0.054 mm RMS, with the
    drift over 20 steps 0.021 mm, and with the 1 s hold and lead-in (see the rollout) 0.0039 mm, the
    benchmark's row. A trend from consecutive errors instead of a window (Holt's filter) feeds the
    servo's fast response back on itself and diverged at trend gains 0.3 and 1.

    Anti-windup: where a joint's last command was clamped or its servo saturated (``frozen``), the arm
    could not follow, so its error says nothing about the servo's lag: that joint's level keeps its
    value and its drift lead is dropped. Level and whole offset are bounded by ``max_offset`` [rad]
    per joint. Without these, a joint held back by something the controller cannot see (a contact, a
    hard stop, a torque limit) winds the offset up until the command leaves the joint limits (issue 20:
    joint 6 commanded at 5.15 rad against a ±2.09 rad limit).
    """

    def __init__(
        self, gain: float = 1.0, latency_cycles: int = 0, window: int = 0, max_offset: float = 0.1, anti_windup: bool = True
    ) -> None:
        require(0.0 <= gain <= 1.0, ConfigError, f"the servo compensation's gain γ must be in [0, 1], got {gain!r}")
        require(
            math.isfinite(max_offset) and max_offset > 0, ConfigError, f"plant.compensation_max_offset must be > 0 rad, got {max_offset!r}"
        )
        self.gain, self.latency, self.window = float(gain), int(latency_cycles), int(window)
        # anti_windup=False: neither frozen nor bounded, as before issue 20 (an ablation, for tests and studies)
        self.anti_windup = bool(anti_windup)
        self.max_offset = float(max_offset) if anti_windup else math.inf
        self._level: torch.Tensor | None = None
        self._levels: list[torch.Tensor] = []
        self.largest_offset = 0.0  # [rad] the largest |offset| it has commanded (metrics.json)

    @classmethod
    def for_period(
        cls, dt: float, tau: float, window_s: float, latency_cycles: int = 0, max_offset: float = 0.1, anti_windup: bool = True
    ) -> ServoCompensation:
        """The compensation for control period ``dt`` with its level's time constant ``tau`` [s] (0: off;
        γ = 1 − exp(−dt/τ)) and its drift measured over ``window_s`` [s] (0: none)."""
        require(
            math.isfinite(tau) and tau >= 0 and math.isfinite(window_s) and window_s >= 0,
            ConfigError,
            f"plant.compensation_tau and plant.compensation_window_s must be >= 0 s, got {tau!r}, {window_s!r}",
        )
        gain = 1 - math.exp(-dt / tau) if tau > 0 else 0.0
        return cls(gain, latency_cycles, round(window_s / dt) if gain > 0 else 0, max_offset, anti_windup)

    def held(self) -> ServoCompensation:
        """This compensation for commands each held over several of the arm's periods (``ros.command_every``):
        its level learns no faster than :data:`HELD_LEVEL_GAIN`, and without the drift lead."""
        held = copy.copy(self)  # its bounds as they are (unbounded without anti-windup)
        held.gain, held.window = min(self.gain, HELD_LEVEL_GAIN), 0
        held._level, held._levels, held.largest_offset = None, [], 0.0  # nothing learnt yet
        return held

    def reset(self, theta: torch.Tensor) -> None:
        """Forget what was learnt and start at ``theta``."""
        self._level = torch.zeros_like(theta)
        self._levels = []
        self.largest_offset = 0.0

    def restart(self, rows: torch.Tensor) -> None:
        """Level and drift back to zero for the trials ``rows`` (B,)."""
        if self._level is not None:
            keep = ~rows.unsqueeze(-1)
            self._level = self._level * keep
            self._levels = [level * keep for level in self._levels]

    def offset(self, servo_error: torch.Tensor, frozen: torch.Tensor | None = None) -> torch.Tensor:
        """The offset (B, m) to add to the controller's pose, from this step's servo error e_k (B, m);
        ``frozen`` (B, m) bool marks the joints whose level and drift must not grow."""
        if self.gain == 0:
            return torch.zeros_like(servo_error)
        level = self.gain * servo_error + (1 - self.gain) * self._level
        frozen = frozen if self.anti_windup else None
        if frozen is not None:
            level = torch.where(frozen, self._level, level)
        self._level = level.clamp(-self.max_offset, self.max_offset)
        offset = self._level
        if self.window:
            self._levels = (self._levels + [self._level])[-(self.window + 1) :]
            if len(self._levels) > self.window:
                lead = (self._levels[-1] - self._levels[0]) / self.window * (1 / self.gain + self.latency)
                offset = offset + (lead if frozen is None else torch.where(frozen, 0.0, lead))
        offset = offset.clamp(-self.max_offset, self.max_offset)
        self.largest_offset = max(self.largest_offset, float(offset.abs().max()))
        return offset

    def state(self) -> dict:
        """What a checkpoint keeps: the level, its history and the largest offset sent."""
        return {"level": self._level, "levels": list(self._levels), "largest_offset": self.largest_offset}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        self._level, self._levels, self.largest_offset = state["level"], list(state["levels"]), float(state["largest_offset"])


class CommandLimits(NamedTuple):
    """The box every command sent to the servo stays in: the joint limits less ``margin`` [rad], and at
    most θ̇_max·dt from the last command per control period (``reach`` None: no velocity clamp)."""

    lower: torch.Tensor  # (m,)
    upper: torch.Tensor  # (m,)
    reach: torch.Tensor | None  # (m,) θ̇_max·dt

    @classmethod
    def of(cls, kinematics, dt: float | None, margin: float = 0.01) -> CommandLimits:
        """The limits of ``kinematics`` less ``margin`` [rad], and θ̇_max·dt per command where ``dt`` is given; a margin of half a range or more is one line."""
        half_range = float((kinematics.upper - kinematics.lower).min()) / 2
        require(
            math.isfinite(margin) and 0 <= margin < half_range,
            ConfigError,
            f"plant.command_margin must be >= 0 rad and below half the narrowest joint range ({half_range:.4g} rad), got {margin!r}",
        )
        reach = None if dt is None else kinematics.velocity_limit.to(kinematics.lower) * dt
        return cls(kinematics.lower + margin, kinematics.upper - margin, reach)

    def clamp(self, command: torch.Tensor, previous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``command`` (B, m) inside the box → (the command sent, (B, m) bool: which joints were clamped)."""
        lower, upper = self.lower, self.upper
        if self.reach is not None:
            # the velocity box, inside the joint box: the joint limits win where a previous command lay
            # outside them (a start pose within the margin)
            lower, upper = (previous - self.reach).clamp(lower, upper), (previous + self.reach).clamp(lower, upper)
        sent = torch.minimum(torch.maximum(command, lower), upper)
        return sent, sent != command


class Command(NamedTuple):
    """One control period's command, each (B, m): what was sent, which joints were clamped, the servo
    error it was computed from (e_k = u_{k−1−n} − q_k, or with the servo law the pose wanted then less
    q_k) and the compensation's offset; ``aim``, the pose the command brings the arm to less the offset
    (None: ``sent − offset``)."""

    sent: torch.Tensor
    clamped: torch.Tensor
    servo_error: torch.Tensor
    offset: torch.Tensor
    aim: torch.Tensor | None = None

    @property
    def pose(self) -> torch.Tensor:
        """The pose the command brings the arm to, less the compensation's offset (what the servo error it counters leaves)."""
        return self.sent - self.offset if self.aim is None else self.aim


class CommandPath:
    """Controller pose → command sent: compensation (optional), then :class:`CommandLimits`, with anti-windup.

    Args:
        limits: the box the command stays in.
        compensation: a :class:`ServoCompensation`, or None (open loop and ``rebase``: the pose is sent,
            clamped).
        latency_cycles: control periods between a command and the measurement that shows it (n).
        law: a :class:`~baornn_torch.plant.servo_law.ServoLaw` (``plant.feedback=invert``): the command is
            the law's inverse of the pose wanted (the controller's, plus the compensation's offset), so it
            leads the servo's lag; the compensation then learns only what the law leaves out
            (e_k = the pose wanted n + 1 periods ago less q_k). None: the pose wanted is sent.
    """

    def __init__(self, limits: CommandLimits, compensation: ServoCompensation | None = None, latency_cycles: int = 0, law=None) -> None:
        self.limits, self.compensation, self.latency, self.law = limits, compensation, int(latency_cycles), law
        self._wanted: list[torch.Tensor] = []  # with the law: the poses wanted, the last n + 1
        self._sent: list[torch.Tensor] = []
        self._previous: torch.Tensor | None = None
        self._frozen: torch.Tensor | None = None
        self._offset: torch.Tensor | None = None  # the offset of the command being sent (set before each commit)
        self.clamped_steps = 0  # control periods × trials with a clamped joint (metrics.json: command_clamped_steps)
        self._before_commit: dict | None = None  # with the law: its state before the last commit (reconcile() runs from it)
        self._recent: list[tuple[torch.Tensor, torch.Tensor]] = []  # with the law: the last commands sent and their offsets
        self.reconciled_periods = 0  # periods the law ran again on the command the arm actually had
        self._reached_next: torch.Tensor | None = None  # the law's pose at a state that came in during the last command
        self.ahead_ticks = 0  # commands inverted behind a late one still on its way (metrics.json: commands_behind_late)

    def reset(self, theta: torch.Tensor) -> None:
        """At rest at ``theta`` (B, m): the commands so far are all ``theta``."""
        self._sent = [theta] * (self.latency + 1)
        self._wanted = [theta] * (self.latency + 1)
        self._frozen = torch.zeros_like(theta, dtype=torch.bool)
        self._offset = torch.zeros_like(theta)
        if self.compensation is not None:
            self.compensation.reset(theta)
        if self.law is not None:
            self.law.reset(theta.detach().cpu().numpy())
        self._before_commit, self._recent = None, []

    def _command(self, pose: torch.Tensor, offset: torch.Tensor, free) -> torch.Tensor:
        """What to send for the controller's ``pose`` and the compensation's ``offset``: their sum, or the
        servo law's inverse of the pose plus the offset (``free``: the law's free response this period).

        The offset stays outside the inverse: it counters a slow error the law does not model (a payload's
        sag), so it must reach the servo as the slow signal it is. Inverted, each change of it would be led
        dead-beat, and the compensation's own drift lead on top overshot: 0.055 mm on the default circle
        with 0.3 kg of unknown tool and 830 clamped commands (``benchmarks/2026-12-17-invert-before.json``),
        against 0.011 mm and none with the offset outside, 0.013 mm with ``compensate``."""
        if self.law is None:
            return pose + offset
        return torch.as_tensor(self.law.invert(pose.detach().cpu().numpy(), free)).to(pose) + offset

    def _aim(self, sent: torch.Tensor, offset: torch.Tensor, free) -> torch.Tensor | None:
        if self.law is None:
            return None
        return torch.as_tensor(self.law.reach((sent - offset).detach().cpu().numpy(), free)).to(sent)

    def _free(self):
        """The servo law's free response this period (None without a law): one pass for the inverse and its forward."""
        return None if self.law is None else self.law.free_response()

    def commit(self, sent: torch.Tensor) -> None:
        """The command that left this period (after any reaction): the servo law runs the period with it,
        less the compensation's offset (the law models the commands it inverts)."""
        if self.law is not None:
            self._before_commit = self.law.state()
            self._recent = (self._recent + [(sent, self._offset)])[-8:]
            self.law.send((sent - self._offset).detach().cpu().numpy())

    def _bare(self, command: torch.Tensor) -> torch.Tensor:
        """A command sent lately, less the compensation's offset it was sent with (what the law models)."""
        offset = next((o for c, o in reversed(self._recent) if torch.equal(c, command)), torch.zeros_like(command))
        return command - offset

    def reconcile(self, periods: list[torch.Tensor | None], in_flight: torch.Tensor | None = None, since_measured: bool = False) -> bool:
        """The arm's periods that closed since the last commit (or, ``since_measured``, since the last call:
        while this period's command was computed), each with the command it ran on (oldest first; None: its
        own start pose, unknown), and the command ``in_flight``: sent after the newest of those periods
        closed, so the one the arm takes up in the open period → whether the model of the arm had to change.

        The law ran one period with the last command sent; where the arm ran on others (a late command: the
        previous one held; a stall: several periods held), the law runs those periods again as they were, so
        the next inverse starts from where the arm is, never from where a late command would have put it.
        A command in flight then runs the open period in the law (:attr:`ServoLaw.ahead`), and the next
        command is inverted for the period after it: a node one period behind the arm leads the servo from
        where its late command will have put it, not from where the arm was. The compensation's next servo
        error is taken against where the arm should be when it was measured (the law's pose then, or the
        command it held), so a hold is not learnt as the servo's lag."""
        law = self.law
        if not self._sent:
            return False
        last = self._sent[-1]
        # one period, on the last command, as the law ran it (a command held for several is always run again)
        as_sent = len(periods) == 1 and (periods[0] is None or torch.equal(periods[0], last)) and getattr(law, "hold", 1) == 1
        replay = law is not None and self._before_commit is not None  # else the law stands where the last call left it
        if not periods:  # none closed (the newest state was taken while the last command was computed)
            return False  # the snapshot stays: the next periods placed run from it
        if as_sent and (law is None or (replay and self._before_commit.get("ahead") is None)):
            self._before_commit = None  # the law ran the period as it was: it stands at its end
            return False
        if law is not None:
            if replay:
                law.load_state(self._before_commit)
                self._before_commit = None  # the periods are placed: the next commit's snapshot comes next
            law.ahead = None  # the periods as they ran
            for command in periods:
                law.send(self._bare(last if command is None else command).detach().cpu().numpy())
            if not since_measured:
                self._wanted[0] = torch.as_tensor(law.q).to(last)
            else:  # where the arm should be at the newest state: the next period's measurement, if no newer one comes
                self._reached_next = torch.as_tensor(law.q).to(last)
            if in_flight is not None:
                law.ahead = self._bare(in_flight).detach().cpu().numpy()
                self.ahead_ticks += 1
        elif not since_measured:
            self._sent[0] = last if periods[-1] is None else periods[-1]
        self.reconciled_periods += len(periods)
        return True

    def __call__(self, pose: torch.Tensor, measured: torch.Tensor, saturated: torch.Tensor | None = None, count: bool = True) -> Command:
        """The command for the controller's ``pose`` given this period's ``measured`` joints; ``saturated``
        (B, m) bool marks the joints whose torque saturated over the last period."""
        reached = self._sent[0] if self.law is None else self._wanted[0]  # what the arm should have reached by now
        error = reached - measured
        frozen = self._frozen if saturated is None else self._frozen | saturated
        offset = torch.zeros_like(pose) if self.compensation is None else self.compensation.offset(error, frozen)
        self._previous = self._sent[-1]
        wanted = pose + offset
        free = self._free()
        sent, clamped = self.limits.clamp(self._command(pose, offset, free), self._previous)
        self._offset = offset
        self._frozen = clamped
        if count:
            self.clamped_steps += int(clamped.any(-1).sum())
        self._sent = (self._sent + [sent])[-(self.latency + 1) :]
        self._wanted = (self._wanted + [wanted])[-(self.latency + 1) :]
        if self._reached_next is not None and self.latency == 0:  # placed while this command was computed
            self._wanted[-1], self._reached_next = self._reached_next, None
        return Command(sent, clamped, error, offset, self._aim(sent, offset, free))

    def withdraw(self, command: Command, pose: torch.Tensor, rows: torch.Tensor) -> Command:
        """``command`` with the trials ``rows`` (B,) sent the controller's ``pose`` without the compensation's
        offset (clamped all the same); their compensation starts again from nothing, so an offset that led
        the command astray is not resumed."""
        free = self._free()
        bare, clamped = self.limits.clamp(self._command(pose, torch.zeros_like(pose), free), self._previous)
        rows2 = rows.unsqueeze(-1)
        sent, clamped = torch.where(rows2, bare, command.sent), torch.where(rows2, clamped, command.clamped)
        self._sent[-1], self._frozen = sent, clamped
        self._wanted[-1] = torch.where(rows2, pose, self._wanted[-1])
        if self.compensation is not None:
            self.compensation.restart(rows)
        offset = torch.where(rows2, 0.0, command.offset)
        self._offset = offset
        return command._replace(sent=sent, clamped=clamped, offset=offset, aim=self._aim(sent, offset, free))

    def replace(self, command: Command, sent: torch.Tensor) -> Command:
        """``command`` sent as ``sent`` instead (the fault reaction's hold or locked joints), kept inside the
        joint limits less the margin (a locked joint's measured angle carries the encoder's noise): the next
        servo error and velocity clamp start from what actually left."""
        sent = torch.minimum(torch.maximum(sent, self.limits.lower), self.limits.upper)
        self._sent[-1] = sent
        return command._replace(sent=sent)

    def received(self, rows: torch.Tensor, kept: torch.Tensor) -> None:
        """The trials ``rows`` (B,): their servo never got the command now taking effect and kept ``kept``
        (B, m) (a lost command, as the fault monitor found): the servo error and the velocity clamp are
        taken against what it has."""
        rows2 = rows.unsqueeze(-1)
        self._sent = [torch.where(rows2, kept, sent) if i == 0 else sent for i, sent in enumerate(self._sent)]

    def state(self) -> dict:
        """What a checkpoint keeps: the commands in flight, the last one sent, the held flags and the counters."""
        return {
            "sent": list(self._sent),
            "wanted": list(self._wanted),
            "previous": self._previous,
            "frozen": self._frozen,
            "clamped_steps": self.clamped_steps,
            "compensation": None if self.compensation is None else self.compensation.state(),
            "law": None if self.law is None else self.law.state(),
        }

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved."""
        self._sent, self._previous, self._frozen = list(state["sent"]), state["previous"], state["frozen"]
        self._wanted = list(state.get("wanted", self._sent))
        self.clamped_steps = int(state["clamped_steps"])
        if self.compensation is not None:
            self.compensation.load_state(state["compensation"])
        if self.law is not None:
            self.law.load_state(state["law"])

    @property
    def largest_offset(self) -> float:
        """The largest compensation offset sent so far [rad] (0 without compensation)."""
        return 0.0 if self.compensation is None else self.compensation.largest_offset
