"""Rollout → the metrics dict written to metrics.json (millimetre figures, counts)."""

from __future__ import annotations

import math

import torch

from .rollout import Rollout

MM = 1e3


def _rms(x: torch.Tensor, dim=None) -> torch.Tensor:
    return x.square().mean(dim=dim).sqrt() if dim is not None else x.square().mean().sqrt()


def _finite(value: float) -> float | None:
    """JSON has no NaN/inf: report those as null."""
    return value if math.isfinite(value) else None


def compute_metrics(
    rollout: Rollout,
    incision_radius: float,
    lower: torch.Tensor,
    upper: torch.Tensor,
    velocity_limit: torch.Tensor | None = None,
    dt: float | None = None,
) -> dict:
    """Accuracy, constraint and smoothness figures of a rollout, over the steps after settling.

    Trials that did not settle are left out of the pooled figures (their count is reported) but keep
    their per-trial entries. ``dt`` (s per control step) with ``velocity_limit`` gives the peak joint
    speed as a fraction of its limit.
    """
    r = rollout.valid()
    steps, trials = r.tracking_error.shape
    settled = r.settle.settled
    pooled = settled if bool(settled.any()) else torch.ones_like(settled)
    track, dperp, kappa = r.tracking_error[:, pooled], r.d_perp[:, pooled], r.kappa[:, pooled]
    metrics: dict = {"steps": rollout.theta.shape[0], "steps_done": r.steps_done, "trials": trials}
    if steps == 0:
        metrics.update(tracking_rms_mm=None, tracking_max_mm=None, rcm_rms_mm=None, rcm_max_mm=None)
    else:
        metrics.update(
            tracking_rms_mm=_finite(float(_rms(track)) * MM),
            tracking_max_mm=_finite(float(track.max()) * MM),
            rcm_rms_mm=_finite(float(_rms(dperp)) * MM),
            rcm_max_mm=_finite(float(dperp.max()) * MM),
            kappa_min=_finite(float(kappa.min())),
            kappa_max=_finite(float(kappa.max())),
        )
    theta = r.theta
    outside = (theta < lower) | (theta > upper)
    metrics["joint_limit_violations"] = int(outside.any(dim=-1).sum())
    metrics["incision_violation_steps"] = int((r.d_perp > incision_radius).sum())
    metrics["acceptance_rate"] = _finite(float(r.acceptance.mean())) if steps else None
    # Smoothness (the paper admits an unsmooth response): RMS of the second difference of θ per step.
    full = torch.cat([rollout.theta_settled.unsqueeze(0), theta], dim=0)
    metrics["joint_second_difference_rms"] = _finite(float(_rms(full.diff(n=2, dim=0)))) if full.shape[0] > 2 else None
    if velocity_limit is not None and dt is not None and full.shape[0] > 1:
        speed = full.diff(dim=0).abs() / dt
        metrics["peak_joint_speed_fraction"] = _finite(float((speed / velocity_limit).max()))
    flags = r.safety_flags
    metrics["safety"] = {
        "incision_flags": int((flags & 1 > 0).sum()),
        "limit_proximity_flags": int((flags & 2 > 0).sum()),
        "lost_tracking_flags": int((flags & 4 > 0).sum()),
        "held_steps": int((flags & 8 > 0).sum()),
        # with a plant, the command actually sent: it would leave the incision; it was clamped; the arm did not follow it
        "command_incision_flags": int((flags & 16 > 0).sum()),
        "command_clamped_flags": int((flags & 32 > 0).sum()),
        "divergence_flags": int((flags & 64 > 0).sum()),
        # the controller found no step meeting its hard constraints and held (the QP peer)
        "unsolved_flags": int((flags & 128 > 0).sum()),
    }
    if steps and bool(torch.isfinite(r.clearance).any()):
        metrics["min_clearance_mm"] = _finite(float(r.clearance.min()) * MM)
        metrics["clearance_violation_steps"] = int((r.clearance < 0).sum())
    metrics["rcm_weight_final"] = [_finite(v) for v in r.rcm_weight[-1].tolist()] if steps else None
    metrics["settle"] = {
        "settled_trials": int(settled.sum()),
        "iterations": [int(v) for v in r.settle.iterations.tolist()],
        "iterations_max": int(r.settle.iterations.max()),
        "restarts": [int(v) for v in r.settle.restarts.tolist()],
        "tracking_mm": _finite(float(r.settle.tracking_error.max()) * MM),
        "rcm_mm": _finite(float(r.settle.d_perp.max()) * MM),
    }
    if steps:
        metrics["per_trial"] = {
            "tracking_rms_mm": [_finite(v * MM) for v in _rms(r.tracking_error, dim=0).tolist()],
            "tracking_max_mm": [_finite(v * MM) for v in r.tracking_error.max(dim=0).values.tolist()],
            "rcm_rms_mm": [_finite(v * MM) for v in _rms(r.d_perp, dim=0).tolist()],
            "rcm_max_mm": [_finite(v * MM) for v in r.d_perp.max(dim=0).values.tolist()],
        }
    return metrics


def plant_metrics(rollout: Rollout, plant, kinematics, dt: float | None, feedback: str = "compensate", loop_wall_s: float = 0.0,
                  closed_loop=None) -> dict:
    """What the plant did: ``plant`` ("kinematic" | "mujoco") and, with a physics plant, the peak torque
    as a fraction of its limit, physics steps with a saturated joint, the servo's peak lag |q_d − q|,
    the gap between the command and the simulated arm's tip, the loop's real-time factor, and the
    command path's figures (``closed_loop``): steps × trials with a clamped command, the compensation's
    largest offset, and the commands sent outside the joint limits (counted from the records: 0)."""
    if plant is None or rollout.plant is None:
        return {"plant": "kinematic"}
    r = rollout.valid()
    records = r.plant
    metrics = {"plant": plant.name, "feedback": feedback, **plant.summary(), **({} if closed_loop is None else closed_loop.summary())}
    sent = records["commanded"]
    metrics["command_limit_violations"] = int(((sent < kinematics.lower) | (sent > kinematics.upper)).any(-1).sum())
    if r.steps_done == 0:
        return metrics
    limit = torch.as_tensor(plant.torque_limit, dtype=records["torque"].dtype, device=records["torque"].device)
    metrics["peak_torque_fraction"] = _finite(float((records["torque"] / limit).max()))
    metrics["peak_torque_fraction_per_joint"] = [_finite(v) for v in (records["torque"] / limit).amax(dim=(0, 1)).tolist()]
    metrics["servo_lag_max_rad"] = _finite(float(records["servo_lag"].max()))
    steps, trials, m = records["commanded"].shape
    commanded_tip = kinematics.tool_points(records["commanded"].reshape(-1, m))[1].reshape(steps, trials, 3)
    gap = torch.linalg.vector_norm(commanded_tip - r.tip, dim=-1)
    metrics["command_gap_rms_mm"] = _finite(float(_rms(gap)) * MM)
    metrics["command_gap_max_mm"] = _finite(float(gap.max()) * MM)
    # simulated seconds per wall second of the recorded loop (controller, compensation and physics)
    metrics["real_time_factor"] = _finite(r.steps_done * dt / loop_wall_s) if loop_wall_s > 0 and dt else None
    return metrics


def zone_metrics(rollout: Rollout, keep_out, kinematics) -> dict:
    """Each keep-out zone's figures, and the virtual fixture's: with no zones, nothing.

    ``zones``: per zone (by name) the executed arm's least clearance [mm] and its steps × trials inside.
    ``fixture_steps``: steps × trials where following the path exactly (the tool's line from x_r(k) through
    P_rcm(k)) would put the tool within a zone's margin (what a controller keeps the tool out of, the zone
    itself and the margin around it); ``tracking_*_outside_fixture_mm``: the tracking error over the other
    steps (what a virtual fixture should leave as it was).
    """
    r = rollout.valid()
    steps, trials = r.tracking_error.shape
    if keep_out is None or steps == 0:
        return {}
    points = kinematics.link_points(r.theta.reshape(steps * trials, -1)).reshape(steps, trials, -1, 3)
    per_zone = keep_out.clearances(points).amin(dim=-1)  # (Z, T, B)
    zones = {name: {"min_clearance_mm": _finite(float(c.min()) * MM), "violation_steps": int((c < 0).sum())}
             for name, c in zip(keep_out.names, per_zone, strict=True)}
    margins = torch.tensor([z.margin for z in keep_out.zones], dtype=r.reference.dtype, device=r.reference.device)
    following = keep_out.following_clearances(r.reference, r.rcm_point, kinematics.tool_length)  # (Z, T, B)
    fixture = (following < margins[:, None, None]).any(0)  # (T, B)
    free = r.tracking_error[~fixture]
    return {
        "zones": zones,
        "fixture_steps": int(fixture.sum()),
        "tracking_rms_outside_fixture_mm": _finite(float(_rms(free)) * MM) if free.numel() else None,
        "tracking_max_outside_fixture_mm": _finite(float(free.max()) * MM) if free.numel() else None,
    }
