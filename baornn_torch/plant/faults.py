"""Faults as events in the physics plant: a bumped arm, a stale or jumping encoder, a lost command, a
locked joint, a torque limit that falls.

``plant.faults`` is a list; each entry has ``kind``, ``at`` [s] (from the start of the recorded path) and
``duration`` [s] (0: to the end of the run), and per kind:

* ``push``: ``force`` [N], three numbers in the base frame, on the named ``link`` (applied at its
  centre of mass), the way a person bumps the arm;
* ``encoder_stale``: every joint's measurement repeats its last value;
* ``encoder_spike``: ``joint``'s measurement jumps by ``value`` [rad] for one reading (the first at or
  after ``at``; its duration is that one reading);
* ``command_loss``: the servo receives no new command and keeps the last one it received;
* ``joint_lock``: ``joint`` stops where it is (its brake engages), the others move on;
* ``torque_drop``: ``joint``'s torque limit falls to ``fraction`` of its value, in (0, 1].

Joints are numbered from 1, as KUKA numbers the iiwa's axes A1..A7. A fault is a small class with the
hooks it needs; the plant loops over its list at each hook (measure, command, each physics step). Faults
are deterministic events: a run with faults is as reproducible as one without (the encoder noise is
the seeded stream it always was).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, require

FAULT_KINDS = ("push", "encoder_stale", "encoder_spike", "command_loss", "joint_lock", "torque_drop")
#: per kind, the keys it takes besides kind, at and duration
_KEYS = {
    "push": ("link", "force"),
    "encoder_stale": (),
    "encoder_spike": ("joint", "value"),
    "command_loss": (),
    "joint_lock": ("joint",),
    "torque_drop": ("joint", "fraction"),
}


@dataclass
class Fault:
    """One fault: what it is and when. Subclasses override the hooks their kind needs."""

    kind: str
    at: float  # [s] from the start of the recorded path
    duration: float  # [s]; 0: to the end of the run

    @property
    def end(self) -> float:
        """When the fault ends [s from the path's start]; a duration of 0 lasts to the end of the run."""
        return math.inf if self.duration == 0 else self.at + self.duration

    def active(self, t: float) -> bool:
        # times are sums of periods: a nanosecond's slack keeps 0.1 + 0.05 from counting one period more
        """Whether the fault acts at time ``t`` [s from the path's start]."""
        return self.at - 1e-9 <= t < self.end - 1e-9

    def record(self) -> dict:
        """Its spec for metrics.json (joints numbered from 1)."""
        return {"kind": self.kind, "at_s": self.at, "duration_s": self.duration}

    def describe(self) -> str:
        """One short line: 'push 30 N on iiwa_link_4 at 2 s for 0.2 s'."""
        span = "to the end" if self.duration == 0 else f"for {self.duration:g} s"
        return f"{self.kind} at {self.at:g} s {span}"

    # -- hooks (the plant calls these; the default does nothing) ---------------------------------
    def measure(self, t: float, reading: np.ndarray, last: np.ndarray | None) -> np.ndarray:
        """The encoders' reading (B, m) taken at time ``t``, given the last one delivered (None: none yet)."""
        return reading

    def loses(self, t: float) -> bool:
        """Whether the command sent at time ``t`` is lost."""
        return False

    def physics(self, t: float, plant, b: int, data) -> None:
        """Before each physics step at time ``t`` of trial ``b`` (``data`` its MjData, servo torque applied)."""

    def torque_limit(self, t: float, limit: np.ndarray) -> np.ndarray:
        """The per-joint torque limit (m,) in force at time ``t``."""
        return limit

    def state(self) -> dict:
        """What it must remember across a checkpoint (nothing for most)."""
        return {}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` saved (nothing, for a fault with no memory)."""
        pass


@dataclass
class Push(Fault):
    """A force [N] on a link's centre of mass, in the base frame, for ``duration`` s."""

    link: str = ""
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body: int = -1  # the link's body id in the plant model

    def record(self) -> dict:
        """The fault's record in metrics.json, with the link and the force."""
        return {**super().record(), "link": self.link, "force_n": list(self.force)}

    def describe(self) -> str:
        """The fault in words, for messages and TensorBoard."""
        return f"push {math.hypot(*self.force):g} N on {self.link} " + super().describe().split(" ", 1)[1]

    def physics(self, t, plant, b, data) -> None:
        # xfrc_applied acts at the body's centre of mass, in world (base) coordinates; the plant clears
        # it before each physics step, so pushes on one link add up
        """While active, add the force to the link's body before each physics step."""
        if self.active(t):
            data.xfrc_applied[self.body, :3] += self.force


@dataclass
class EncoderStale(Fault):
    """Every joint's reading repeats the last one while active."""

    def measure(self, t, reading, last):
        """The last reading while active, else the reading."""
        return last.copy() if self.active(t) and last is not None else reading


@dataclass
class _JointFault(Fault):
    joint: int = 1  # numbered from 1

    @property
    def index(self) -> int:
        return self.joint - 1

    def record(self) -> dict:
        return {**super().record(), "joint": self.joint}

    def describe(self) -> str:
        return f"{self.kind} on joint {self.joint} " + super().describe().split(" ", 1)[1]


@dataclass
class EncoderSpike(_JointFault):
    """One joint's reading jumps by ``value`` [rad], for one reading."""

    value: float = 0.0  # [rad]
    _spent: bool = False  # the one reading it corrupts was delivered

    def record(self) -> dict:
        """The fault's record in metrics.json, with the jump."""
        return {**super().record(), "value_rad": self.value}

    @property
    def end(self) -> float:
        """The spike's end: the one reading it corrupts."""
        return self.at  # one reading: over as soon as it is read

    def measure(self, t, reading, last):
        """The first reading at or after ``at`` with the jump added to its joint; every other reading unchanged."""
        if self._spent or t < self.at - 1e-9:
            return reading
        self._spent = True
        reading = reading.copy()
        reading[:, self.index] += self.value
        return reading

    def state(self) -> dict:
        """What a checkpoint keeps: whether the spike was delivered."""
        return {"spent": self._spent}

    def load_state(self, state) -> None:
        """Restore what :meth:`state` saved."""
        self._spent = bool(state["spent"])


@dataclass
class CommandLoss(Fault):
    """The servo receives no new command while active and keeps the last one."""

    def loses(self, t) -> bool:
        """Whether a command sent at ``t`` is lost."""
        return self.active(t)


@dataclass
class JointLock(_JointFault):
    """The joint's brake holds it where it was when the fault began. The brake is ideal (below its slip
    torque): each physics step it adds the torque that gives the joint the acceleration bringing it to
    rest at the locked angle within that step (semi-implicit Euler, as MuJoCo's default integrator)."""

    _angles: dict | None = None  # per trial, the angle the brake holds

    def physics(self, t, plant, b, data) -> None:
        """While active, apply the torque that brings the joint to rest at the angle it locked at (an ideal brake)."""
        if not self.active(t):
            return
        mj, model = plant._mj, plant.arm.model
        q_address, dof = plant.arm.qpos[self.index], plant.arm.dofs[self.index]
        if self._angles is None:
            self._angles = {}
        locked = self._angles.setdefault(b, float(data.qpos[q_address]))
        h = float(model.opt.timestep)
        mj.mj_forward(model, data)  # qacc under the applied torques, brake not yet engaged
        wanted = -float(data.qvel[dof]) / h - (float(data.qpos[q_address]) - locked) / h**2
        unit = np.zeros(model.nv)
        unit[dof] = 1.0
        response = np.zeros(model.nv)
        mj.mj_solveM(model, data, response.reshape(1, -1), unit.reshape(1, -1))  # M⁻¹ e_j
        data.qfrc_applied[dof] += (wanted - float(data.qacc[dof])) / response[dof]

    def state(self) -> dict:
        """What a checkpoint keeps: the angles the joint locked at, per trial."""
        return {"angles": None if self._angles is None else dict(self._angles)}

    def load_state(self, state) -> None:
        """Restore what :meth:`state` saved."""
        self._angles = None if state["angles"] is None else {int(k): float(v) for k, v in state["angles"].items()}


@dataclass
class TorqueDrop(_JointFault):
    """One joint's torque limit falls to ``fraction`` of its value while active."""

    fraction: float = 1.0

    def record(self) -> dict:
        """The fault's record in metrics.json, with the fraction."""
        return {**super().record(), "fraction": self.fraction}

    def torque_limit(self, t, limit):
        """The torque limits (m,) at ``t``: the joint's scaled by ``fraction`` while active."""
        if not self.active(t):
            return limit
        limit = limit.copy()
        limit[self.index] *= self.fraction
        return limit


_CLASSES = {
    "push": Push,
    "encoder_stale": EncoderStale,
    "encoder_spike": EncoderSpike,
    "command_loss": CommandLoss,
    "joint_lock": JointLock,
    "torque_drop": TorqueDrop,
}


def _number(where: str, key: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    require(math.isfinite(number) and not isinstance(value, bool), ConfigError, f"{where}.{key} must be a number, got {value!r}")
    return number


def parse_faults(entries, joint_count: int, links: list[str]) -> list[Fault]:
    """``plant.faults`` (a list of mappings) → faults, each checked: a one-line ConfigError for an unknown
    kind or key, a link or joint that does not exist, a negative time or duration, a force that is not
    three numbers, a fraction outside (0, 1]."""
    if entries is None:
        return []
    require(isinstance(entries, (list, tuple)), ConfigError, f"plant.faults must be a list of faults, got {entries!r}")
    faults = []
    for i, entry in enumerate(entries):
        where = f"plant.faults[{i}]"
        require(isinstance(entry, dict), ConfigError, f"{where} must be a mapping with kind, at and duration, got {entry!r}")
        kind = entry.get("kind")
        require(kind in FAULT_KINDS, ConfigError, f"{where}.kind must be one of {list(FAULT_KINDS)}, got {kind!r}")
        allowed = ("kind", "at", "duration") + _KEYS[kind]
        unknown = [key for key in entry if key not in allowed]
        require(not unknown, ConfigError, f"{where}: {kind} takes {', '.join(allowed)}; unknown key(s) {unknown}")
        missing = [key for key in ("at",) + _KEYS[kind] if entry.get(key) is None]
        require(not missing, ConfigError, f"{where}: {kind} needs {', '.join(missing)}")
        at = _number(where, "at", entry["at"])
        duration = _number(where, "duration", entry.get("duration", 0.0))
        require(at >= 0, ConfigError, f"{where}.at must be >= 0 s (from the start of the path), got {at!r}")
        require(duration >= 0, ConfigError, f"{where}.duration must be >= 0 s (0: to the end of the run), got {duration!r}")
        args = {"kind": kind, "at": at, "duration": duration}
        if "joint" in _KEYS[kind]:
            joint = entry["joint"]
            require(
                isinstance(joint, int) and not isinstance(joint, bool) and 1 <= joint <= joint_count,
                ConfigError,
                f"{where}.joint must be a joint number 1..{joint_count}, got {joint!r}",
            )
            args["joint"] = joint
        if kind == "push":
            link = entry["link"]
            require(link in links, ConfigError, f"{where}.link {link!r} is not a link of the plant model; it has: {', '.join(links)}")
            force = entry["force"]
            try:
                values = [float(v) for v in force] if not isinstance(force, (str, bytes)) else None
            except (TypeError, ValueError):
                values = None
            require(
                values is not None and len(values) == 3 and all(math.isfinite(v) for v in values),
                ConfigError,
                f"{where}.force must be three numbers [N] (x, y, z in the base frame), got {force!r}",
            )
            args.update(link=link, force=tuple(values))
        if kind == "encoder_spike":
            args["value"] = _number(where, "value", entry["value"])
            require(duration == 0, ConfigError, f"{where}: an encoder_spike lasts one reading; its duration must be 0, got {duration!r}")
        if kind == "torque_drop":
            fraction = _number(where, "fraction", entry["fraction"])
            require(0 < fraction <= 1, ConfigError, f"{where}.fraction must be in (0, 1], got {fraction!r}")
            args["fraction"] = fraction
        faults.append(_CLASSES[kind](**args))
    return faults


def fault_state(faults: list[Fault]) -> list[dict]:
    """Each fault's checkpoint state, in order."""
    return [fault.state() for fault in faults]


def load_fault_state(faults: list[Fault], states: list[dict]) -> None:
    """Restore each fault's checkpoint state, in order."""
    for fault, state in zip(faults, states, strict=True):
        fault.load_state(state)
