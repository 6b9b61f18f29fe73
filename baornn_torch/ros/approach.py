"""How the node brings the tool onto the path from wherever the arm is: through the port by a straight
tip path where the tool is in it, else in joint space to the settled pose; then the path's lead-in."""

from __future__ import annotations

import math
import time

import torch
from omegaconf import DictConfig

from ..layers import kappa_admissible
from ..objective import evaluate
from ..rollout import Recorder
from ..rollout.records import SettleReport
from ..rollout.settle import settle
from .link import RemoteArm


def _smoothstep(n: int, like: torch.Tensor) -> torch.Tensor:
    s = torch.arange(1, n + 1, dtype=like.dtype, device=like.device) / n
    return s * s * (3 - 2 * s)  # C¹ from rest to rest, peak speed 1.5 × the mean


def _quintic(n: int, like: torch.Tensor) -> torch.Tensor:
    s = torch.arange(1, n + 1, dtype=like.dtype, device=like.device) / n
    return s**3 * (10 - 15 * s + 6 * s * s)  # C² from rest to rest, peak speed 1.875 × the mean


def approach(network, recorder: Recorder, link: RemoteArm, target: torch.Tensor, port: torch.Tensor, cfg: DictConfig):
    """Bring the tool from where the arm is to ``target`` (1, 3) with ``port`` (1, 3), within the command
    limits → (the controller's state there, a record of the approach with its one-line ``line``, the tool's
    geometry there).

    The tool already through the port (d⊥ within the incision radius, the port between flange and tip):
    the controller follows a straight tip path at ``ros.approach_speed``, the RCM kept. Otherwise: the
    settled pose (the settle phase's, from the arm's pose) is reached in joint space on a quintic, the peak
    joint speed ``ros.approach_joint_fraction`` of θ̇_max."""
    loop, cell, dt = network.closed_loop, network.cell, network.dt
    kin = cell.kinematics
    started = time.monotonic()
    theta = link.measure()
    loop.restart(theta)
    flange, tip = kin.tool_points(theta)
    geom = evaluate(flange, tip, target, port, 0.0)
    d_perp = float(geom.d_perp_sq.sqrt()[0])
    through = d_perp <= cfg.scene.incision_radius and bool(kappa_admissible(geom.kappa)[0])
    if through:
        distance = float(torch.linalg.vector_norm(target - tip))
        ticks = max(1, math.ceil(1.5 * distance / (cfg.ros.approach_speed * dt)))
        points = tip + _smoothstep(ticks, tip)[:, None, None] * (target - tip)  # (n, 1, 3)
        recorder.lead_in = points
        recorder.lead_in_port = port.expand(ticks, 1, 3)
        state = cell.initial_state(theta, tip)
        state = network.run_steps(state, recorder, 0, ticks, record=False)
        how = f"the tip {distance * 1e3:.1f} mm along a straight path through the port"
    else:
        settled, _ = settle(network.settle_cell, theta, target, network.settle_options)
        goal = settled.theta
        theta = link.resync()  # settling took periods: the first command is due a period after a state from now
        delta = goal - theta
        speed = cfg.ros.approach_joint_fraction * kin.velocity_limit
        ticks = max(1, math.ceil(float((1.875 * delta.abs() / (speed * dt)).max())))
        for s in _quintic(ticks, theta):
            pose = theta + s * delta
            command = loop.commands(pose, link.measure(), None, count=False)
            loop.commands.commit(command.sent)
            link.command(command.sent)
            loop.advance(command.sent)
        state = cell.initial_state(link.measure(), target)
        how = f"in joint space (the tool was {d_perp * 1e3:.1f} mm off the port's line, or not through it), largest joint move {float(delta.abs().max()):.3f} rad"
    seconds = time.monotonic() - started
    flange, tip = kin.tool_points(link.measure())
    geom = evaluate(flange, tip, target, port, 0.0)
    record = {
        "mode": "through_port" if through else "joint_space",
        "ticks": ticks,
        "seconds": seconds,
        "tracking_error_mm": float(geom.tracking_sq.sqrt()[0]) * 1e3,
        "d_perp_mm": float(geom.d_perp_sq.sqrt()[0]) * 1e3,
    }
    record["line"] = (
        f"approach: {seconds:.2f} s ({ticks} ticks), {how}; at the start the tip is {record['tracking_error_mm']:.3f} mm "
        f"from it, d⊥ {record['d_perp_mm']:.3f} mm"
    )
    return state, record, geom


def start_path(network, recorder: Recorder, link: RemoteArm, experiment, cfg: DictConfig, approaches: list, say):
    """The approach to the path's start (its lead-in's first point), said in one line through ``say``, then
    the lead-in, unrecorded → the controller's state at x_r(0)."""
    buffers = recorder.buffers
    streaming = cfg.ros.reference == "topic"
    lead_in = None if streaming else experiment.lead_in
    start = buffers["reference"][0] if streaming else experiment.start.expand(1, 3)
    target = start if lead_in is None else lead_in[0]
    port = buffers["rcm_point"][0]
    if experiment.port is not None and experiment.port.lead_in is not None and lead_in is not None:
        port = experiment.port.lead_in[0]
    state, record, geom = approach(network, recorder, link, target, port, cfg)
    say(record["line"])
    approaches.append(record)
    recorder.settle = SettleReport(
        settled=torch.ones(1, dtype=torch.bool),
        iterations=torch.tensor([record["ticks"]]),
        restarts=torch.zeros(1, dtype=torch.long),
        tracking_error=geom.tracking_sq.sqrt(),
        d_perp=geom.d_perp_sq.sqrt(),
        kappa=geom.kappa,
    )
    state = network.cell.initial_state(state.theta, target)
    if lead_in is not None:
        recorder.lead_in = torch.cat([lead_in[1:], start.unsqueeze(0)])
        if experiment.port is not None:
            recorder.lead_in_port = torch.cat([experiment.port.lead_in[1:], experiment.rcm_point.expand(1, 1, 3)])
        state = network.run_steps(state, recorder, 0, recorder.lead_in.shape[0], record=False)
    recorder.theta_settled = state.theta.clone()
    recorder.state = state
    return state
