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
        # the fault monitor confirmed a fault (plant.monitor)
        "fault_flags": int((flags & 256 > 0).sum()),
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


def plant_metrics(
    rollout: Rollout, plant, kinematics, dt: float | None, feedback: str = "compensate", loop_wall_s: float = 0.0, closed_loop=None
) -> dict:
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
    zones = {
        name: {"min_clearance_mm": _finite(float(c.min()) * MM), "violation_steps": int((c < 0).sum())}
        for name, c in zip(keep_out.names, per_zone, strict=True)
    }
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


#: tracking back within this [mm] counts as recovered from a fault; d⊥ and recovery are judged over this [s] after it
FAULT_RECOVERY_MM, FAULT_AFTER_S = 0.03, 1.0


def fault_metrics(rollout: Rollout, closed_loop, dt: float | None) -> dict:
    """The faults of a physics plant's run: each injected fault and what came of it, and the monitor's detections.

    ``faults``: per injected fault (over its trials, the worst): its spec; ``observable``, whether it moved
    the arm or its reading beyond the monitor's threshold (from the simulator's truth, which detection
    never sees) and ``observable_at_s``, from when; ``detected``, whether a detection began between its start and one second after its end,
    ``detected_at_s``, ``latency_ms`` (from the fault's start; ``latency_from_observable_ms``, from when it showed) and ``classified_as`` (the monitor's kind: outlier, stale, deviation,
    locked_joint); ``d_perp_max_mm`` over the fault and the second after it; ``tracking_max_mm`` over the
    fault; ``recovery_s``, from the fault's end until the tracking error stays within 0.03 mm for the rest
    of that second (None where it does not), and ``recovered`` (within 1 s). A fault to the end of the
    run (duration 0) has no recovery: ``tracking_rms_before_mm`` (the second before it) and
    ``tracking_rms_during_mm`` say how tracking degrades. ``fault_detection_latency_ms_max`` over the
    detected faults; ``fault_false_alarms``, detections no injected fault explains; ``joints_locked``,
    the joints taken out of the controller."""
    if closed_loop is None or dt is None:
        return {}
    faults = getattr(closed_loop.plant, "faults", [])
    reaction = closed_loop.faults
    if not faults and reaction is None:
        return {}
    import numpy as np

    r = rollout.valid()
    steps = r.steps_done
    tracking, d_perp = r.tracking_error.cpu().numpy() * MM, r.d_perp.cpu().numpy() * MM
    episodes = [] if reaction is None else reaction.monitor.episodes
    effect = np.stack(reaction.monitor.effect) if reaction is not None and reaction.monitor.effect else None
    after = round(FAULT_AFTER_S / dt)
    explained = set()
    records = []
    for fault in faults:
        first = math.ceil(fault.at / dt - 1e-9)
        last = steps if math.isinf(fault.end) else max(first + 1, math.ceil(fault.end / dt - 1e-9))  # steps [first, last)
        if first >= steps:
            records.append({**fault.record(), "reached": False})
            continue
        record = {**fault.record(), "reached": True}
        beyond = None if effect is None else np.nonzero(effect[first : min(last + 2, steps)].max(-1) > 1.0)[0]
        match = [e for e in episodes if first <= e.start < min(last + after, steps)]
        record["observable"] = None if beyond is None else bool(beyond.size)
        if beyond is not None and beyond.size:  # a lock or a lost command shows only as the arm is meant to move
            record["observable_at_s"] = round((first + int(beyond[0])) * dt, 9)
        record["detected"] = bool(match)
        if match:
            first_detection = min(match, key=lambda e: e.start)
            explained.update(id(e) for e in match)
            record.update(
                detected_at_s=round(first_detection.start * dt, 9),
                latency_ms=round((first_detection.start * dt - fault.at) * 1e3, 6),
                classified_as=first_detection.kind,
            )
            if record.get("observable_at_s") is not None:  # a lock shows only once the joint was meant to move
                record["latency_from_observable_ms"] = round((record["detected_at_s"] - record["observable_at_s"]) * 1e3, 6)
        window = slice(first, min(last + after, steps))
        record["d_perp_max_mm"] = _finite(float(d_perp[window].max()))
        record["tracking_max_mm"] = _finite(float(tracking[first : min(last, steps)].max()))
        if math.isinf(fault.end):
            before = tracking[max(0, first - after) : first]
            record["tracking_rms_before_mm"] = _finite(float(np.sqrt((before**2).mean()))) if before.size else None
            record["tracking_rms_during_mm"] = _finite(float(np.sqrt((tracking[first:] ** 2).mean())))
        elif last + after <= steps:
            beyond = np.nonzero((tracking[last : last + after] > FAULT_RECOVERY_MM).any(-1))[0]
            recovery = 0.0 if beyond.size == 0 else (int(beyond[-1]) + 1) * dt
            record["recovery_s"] = recovery if recovery < FAULT_AFTER_S else None
            record["recovered"] = recovery < FAULT_AFTER_S
        records.append(record)
    detected = [rec["latency_ms"] for rec in records if rec.get("detected")]
    metrics = {
        "faults": records,
        "fault_detection_latency_ms_max": max(detected) if detected else None,
        "fault_detections": [e.record(dt) for e in episodes],
        "fault_false_alarms": sum(id(e) not in explained for e in episodes),
    }
    if reaction is not None:
        metrics["fault_threshold_rad"] = float(reaction.monitor.threshold)
        metrics["joints_locked"] = list(reaction.locks)
    return metrics
