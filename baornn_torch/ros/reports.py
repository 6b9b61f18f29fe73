"""What the node says on the bus, after each command is out: the measured tip and the foot of the
perpendicular from P_rcm to the tool, and the status on /diagnostics (:class:`BusReport`); the
node's observers as one, run once the next command is out (:class:`Reports`); and, at the end, the tool at every
state the arm sent (:func:`every_state_figures`)."""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from omegaconf import DictConfig

from ..objective import evaluate
from ..rollout import Observer, Recorder
from .link import RemoteArm
from .messages import DiagnosticArray, DiagnosticStatus, Header, KeyValue, Point, PointStamped, Time


def point_stamped(point: torch.Tensor, frame_id: str) -> PointStamped:
    """``point`` (3,) as a PointStamped in ``frame_id``, stamped now."""
    x, y, z = (float(v) for v in point.reshape(3))
    return PointStamped(header=Header(stamp=Time.of_seconds(time.time()), frame_id=frame_id), point=Point(x=x, y=y, z=z))


class BusReport(Observer):
    """Each recorded step on the bus: the measured tip and the foot of the perpendicular from P_rcm to the
    tool (PointStamped, sensor data), and every ``every`` steps a DiagnosticArray with d⊥, the tracking
    error, the safety flags and the cycle time."""

    def __init__(self, bus, cfg: DictConfig, recorder: Recorder, link: RemoteArm, safety) -> None:
        ros = cfg.ros
        self.tip = bus.writer(ros.tip_topic, PointStamped, "sensor_data")
        self.foot = bus.writer(ros.foot_topic, PointStamped, "sensor_data")
        self.status = bus.writer(ros.status_topic, DiagnosticArray, "default")
        self.frame_id, self.every = ros.frame_id, int(ros.status_every)
        self.recorder, self.link, self.safety = recorder, link, safety

    def on_step(self, record) -> None:
        """Publish the step's tip and foot, and every ``every`` steps the status."""
        k = record.step
        flange = self.recorder.buffers["flange"][k, 0]
        tip = record.tip[0]
        kappa = float(record.kappa[0])
        self.tip.write(point_stamped(tip, self.frame_id))
        self.foot.write(point_stamped(flange + kappa * (tip - flange), self.frame_id))
        if k % self.every:
            return
        flags = 0 if record.flags is None else int(record.flags[0])
        level = DiagnosticStatus.OK if flags == 0 else DiagnosticStatus.WARN
        message = "tracking" if flags == 0 else self.safety.describe(record.flags[:1], flags)
        ticks = self.link.ticks
        cycle_ms = (ticks[-1][3] - ticks[-1][0]) * 1e3 if ticks else math.nan
        values = {
            "step": str(k),
            "d_perp_mm": f"{float(record.d_perp[0]) * 1e3:.6f}",
            "tracking_error_mm": f"{float(record.tracking_error[0]) * 1e3:.6f}",
            "safety_flags": str(flags),
            "cycle_ms": f"{cycle_ms:.4f}",
            "missed_deadlines": str(self.link.missed),
        }
        status = DiagnosticStatus(
            level=level,
            name="baornn_ros: controller",
            message=message,
            hardware_id="baornn",
            values=[KeyValue(key=key, value=value) for key, value in values.items()],
        )
        self.status.write(DiagnosticArray(header=Header(stamp=Time.of_seconds(time.time()), frame_id=self.frame_id), status=[status]))


class Reports(Observer):
    """The node's observers (TensorBoard, the bus reports) as one: the closed loop records each step once
    the next command is out (``ClosedLoop.defer_records``), so their work never stands between a joint
    state and its command."""

    def __init__(self, observers: list[Observer]) -> None:
        self.observers = observers

    def on_step(self, record) -> None:
        """A step's record to each observer."""
        for observer in self.observers:
            observer.on_step(record)

    def on_settled(self, report) -> None:
        """The start's report to each observer."""
        for observer in self.observers:
            observer.on_settled(report)

    def on_end(self, rollout) -> None:
        """The run's end to each observer."""
        for observer in self.observers:
            observer.on_end(rollout)


def every_state_figures(link: RemoteArm, rollout, kinematics, incision_radius: float) -> dict:
    """d⊥ at every joint state the arm sent while the path ran, not only at those a tick used: between its
    ticks a node that commands every n-th period (``ros.command_every``) sees the arm mid-hold, its joints'
    servos partway and unequally to the command, where the tool is off the port's line (metrics.json's
    ``rcm_max_mm`` is at the ticks' states). Each state against the port of the path step it fell in."""
    steps = rollout.steps_done
    path_ticks = link.ticks[len(link.ticks) - steps :] if steps else []
    if not path_ticks:
        return {}
    arrivals = np.array([tick[1] for tick in path_ticks])  # each path step's state, taken at its tick
    last = max(arrivals[-1], link.used_arrival)  # the last step's own measurement: the state its wait took
    received = [r for r in link.received if arrivals[0] <= r[0] <= last]
    theta = torch.as_tensor(np.array([r[3] for r in received]), dtype=rollout.theta.dtype)
    step = np.searchsorted(arrivals, [r[0] for r in received], side="right") - 1
    port = rollout.rcm_point[torch.as_tensor(step), 0].to(theta)
    flange, tip = kinematics.tool_points(theta)
    d_perp = evaluate(flange, tip, tip, port, 0.0).d_perp_sq.sqrt()
    return {
        "states_on_path": len(received),
        "rcm_max_every_state_mm": float(d_perp.max()) * 1e3,
        "incision_violation_states": int((d_perp > incision_radius).sum()),
    }
