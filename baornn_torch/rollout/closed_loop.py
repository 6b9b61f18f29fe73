"""The loop closed around a physics plant: measure → controller → command → plant, per control period."""

from __future__ import annotations

import time
from collections.abc import Sequence

import torch

from ..objective import evaluate
from .records import Observer, Recorder
from .safety import INCISION


class ClosedLoop:
    """A physics plant in the loop of an :class:`~baornn_torch.rollout.UnrolledNetwork`.

    Args:
        plant: the :class:`~baornn_torch.plant.Plant` (not the exact kinematic one).
        rebase: re-base the controller's state on the measured joints each control step.
        compensation: the :class:`~baornn_torch.plant.ServoCompensation` the measured joints drive, added
            to each command, or None. Neither: the controller's own kinematic trajectory is replayed into
            the plant (open loop).
        hold_steps: with a compensation, control periods the arm holds its start pose before the run (its
            static error is measured and compensated meanwhile).
    """

    def __init__(self, plant, rebase: bool = False, compensation=None, hold_steps: int = 0) -> None:
        self.plant = plant
        self.rebase = bool(rebase)
        self.compensation = compensation
        self.hold_steps = int(hold_steps)
        self.wall_s = 0.0  # wall time of the recorded steps (for the real-time factor)

    def run_steps(self, network, state, recorder: Recorder, start: int, stop: int, observers: Sequence[Observer], record: bool):
        """The loop closed around a physics plant: measure → controller → command → plant, per control step.

        The controller aims ``plant.lookahead`` (the latency) steps along the path, since its command
        takes effect that much later; the recorded errors are the simulated arm's, against x_r(k) at the
        end of period k. The safety monitor judges the controller's solution before it is sent (under
        ``hold`` the last safe command is sent instead) and flags an incision violation of the measured
        arm too.
        """
        plant, cell, safety = self.plant, network.cell, network.safety
        kin = cell.kinematics
        for k in range(start, stop):
            started = time.perf_counter()
            x_ref, x_aim = self.references(recorder, k, record, plant.lookahead)
            measured = plant.measure()
            if self.rebase:
                state = cell.rebase(state, measured, x_aim)
            state, acceptance = network.step(state, x_aim)
            weight = cell.rcm_weight
            solution = evaluate(state.flange, state.tip, x_aim, cell.rcm_point, weight)
            network.schedule_rcm_weight(weight, solution)
            command = state.theta
            flags = None
            if record and safety is not None:
                (command, _, _), flags = network.judge(state, solution, x_aim, recorder, k)
                flange_m, tip_m = kin.tool_points(measured)
                measured_incision = evaluate(flange_m, tip_m, x_ref, cell.rcm_point, 0.0).d_perp_sq.sqrt() > safety.incision_radius
                flags = flags | measured_incision.int() * INCISION
            sent = command if self.compensation is None else self.compensation(command, measured)
            plant.command(sent)
            out = plant.advance()
            if not record:
                recorder.state = state
                continue
            self.wall_s += time.perf_counter() - started
            flange, tip = kin.tool_points(out["theta"])
            geom = evaluate(flange, tip, x_ref, cell.rcm_point, weight)
            for name, value in (("commanded", sent), ("measured", measured), ("torque", out["torque"]), ("servo_lag", out["servo_lag"])):
                recorder.buffers[name][k] = value
            readings = {
                "torque_fraction": out["torque_fraction"],
                "servo_lag_rad": out["servo_lag"].amax(-1),
                "command_gap_mm": torch.linalg.vector_norm(kin.tool_points(sent)[1] - tip, dim=-1) * 1e3,
            }
            network.record_step(k, (out["theta"], tip, flange), geom, weight, x_ref, acceptance, recorder, observers, state, flags, readings)
        return state

    def hold_at_start(self, theta: torch.Tensor) -> None:
        """Put the plant at rest at the start pose and hold it there for ``hold_steps`` control periods,
        as a real arm waits at its start pose: the servo's static error (an unknown payload's sag) is
        measured and compensated before the path begins."""
        self.plant.reset(theta)
        if self.compensation is None:
            return
        self.compensation.reset(theta)
        for _ in range(self.hold_steps):
            self.plant.command(self.compensation(theta, self.plant.measure()))
            self.plant.advance()

    def references(self, recorder: Recorder, k: int, record: bool, lookahead: int):
        """x_r(k) and the point ``lookahead`` steps further along (the lead-in runs into the path)."""
        path = recorder.buffers["reference"]
        if record:
            return path[k], path[min(k + lookahead, path.shape[0] - 1)]
        lead = recorder.lead_in
        ahead = k + lookahead
        return lead[k], lead[ahead] if ahead < lead.shape[0] else path[min(ahead - lead.shape[0], path.shape[0] - 1)]

