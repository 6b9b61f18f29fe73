"""Faults in the loop: each fault × controller a `baornn` run on the MuJoCo plant, default circle, with one
fault of ``plant.faults`` at t = 3 s (the figures are that fault's entry in metrics.json's ``faults``).

Rows {controller, fault, spec, steps, overrides, time, observable, observable_at_s, detected, latency_ms,
classified_as, d_perp_max_mm, tracking_max_mm, recovery_s, recovered, tracking_rms_before_mm,
tracking_rms_during_mm, incision_violation_steps, false_alarms, tracking_rms_mm, rest_feasible, wall_s}.
"""

from __future__ import annotations

from .common import QUIET, now, number, run_app
from .plant import PLANT_CONTROLLERS

NAME = "fault"
HEADING = "## Faults in the loop"


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    return fault_table(select, quick=mode == "quick", tiny=mode == "tiny")


#: fault rows: each fault mid-path (t = 3 s) on the default circle, closed loop, dt = 0.01 s
FAULT_CASES = {
    "push 30 N on link 4 for 0.2 s, +y": "{kind:push,at:3.0,duration:0.2,link:iiwa_link_4,force:[0,30,0]}",
    "push 30 N on link 4 for 0.2 s, +x": "{kind:push,at:3.0,duration:0.2,link:iiwa_link_4,force:[30,0,0]}",
    "encoder stale for 50 ms": "{kind:encoder_stale,at:3.0,duration:0.05}",
    "encoder spike 0.01 rad on joint 2": "{kind:encoder_spike,at:3.0,joint:2,value:0.01}",
    "five lost commands": "{kind:command_loss,at:3.0,duration:0.05}",
    "torque drop to 50 % on joint 2 for 1 s": "{kind:torque_drop,at:3.0,duration:1.0,joint:2,fraction:0.5}",
    "torque drop to 10 % on joint 4 for 0.1 s": "{kind:torque_drop,at:3.0,duration:0.1,joint:4,fraction:0.1}",
    "joint 3 locked": "{kind:joint_lock,at:3.0,joint:3}",
    "joint 7 locked": "{kind:joint_lock,at:3.0,joint:7}",
}
FAULT_CONTROLLERS = ("baornn_plus", "rcm_jacobian", "qp_vfi")
FAULT_KEYS = (
    "observable",
    "observable_at_s",
    "detected",
    "latency_ms",
    "classified_as",
    "d_perp_max_mm",
    "tracking_max_mm",
    "recovery_s",
    "recovered",
    "tracking_rms_before_mm",
    "tracking_rms_during_mm",
)


def fault_table(select, quick: bool = False, tiny: bool = False) -> list[dict]:
    """Each fault × controller: a `baornn` run through run(cfg) on the MuJoCo plant with that one fault."""
    if tiny:
        specs = [("rcm_jacobian", "encoder spike", "{kind:encoder_spike,at:0.1,joint:2,value:0.01}", ["steps=20"])]
    elif quick:
        specs = [("rcm_jacobian", case, FAULT_CASES[case], []) for case in ("push 30 N on link 4 for 0.2 s, +y", "five lost commands")]
    else:
        specs = [(name, case, fault, []) for name in FAULT_CONTROLLERS for case, fault in FAULT_CASES.items()]
    rows = []
    for name, case, fault, extra in (spec for spec in specs if select.wants(spec[0], spec[1])):
        overrides = [
            *PLANT_CONTROLLERS[name],
            "plant=mujoco",
            f"plant.faults=[{fault}]",
            *QUIET,
            *extra,
        ]
        cfg, metrics = run_app(overrides)
        if isinstance(metrics, str):
            rows.append({"controller": name, "fault": case, "error": metrics})
            print(f"fault {name} {case}: FAILED: {metrics}", flush=True)
            continue
        (record,) = metrics["faults"]
        locks = metrics.get("joints_locked") or []
        row = {
            "controller": name,
            "fault": case,
            "spec": fault,
            "steps": int(cfg.steps),
            "overrides": overrides,
            "time": now(),
            **{k: record.get(k) for k in FAULT_KEYS},
            "incision_violation_steps": metrics["incision_violation_steps"],
            "false_alarms": metrics["fault_false_alarms"],
            "tracking_rms_mm": metrics["tracking_rms_mm"],
            "rest_feasible": [lock.get("rest_feasible") for lock in locks],
            "wall_s": metrics["wall_s"],
        }
        rows.append(row)
        print(
            f"fault {name:14s} {case:42s}: detected {row['detected']} ({number(row['latency_ms'], '.0f')} ms, {row['classified_as']}) | "
            f"d_perp max {row['d_perp_max_mm']:.3f} mm | recovered {row['recovered']} ({row['recovery_s']}) | {row['wall_s']:.1f} s",
            flush=True,
        )
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (default circle, MuJoCo plant, closed loop, dt = 0.01 s, the fault at t = 3 s; mm)",
        "",
        "| controller | fault | observable | detected | latency ms | classified as | d⊥ max (fault + 1 s) | tracking max (fault) | "
        "recovered ≤ 0.03 mm after | tracking RMS before / during | incision viol. | false alarms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['controller']} | {r['fault']} | failed: {r['error']} |")
            continue
        recovered = "to the end" if r["recovered"] is None else f"{r['recovery_s']:.2f} s" if r["recovered"] else "no (> 1 s)"
        degrade = "–" if r["tracking_rms_during_mm"] is None else f"{r['tracking_rms_before_mm']:.4f} / {r['tracking_rms_during_mm']:.4f}"
        observable, latency = "yes" if r["observable"] else "no", number(r["latency_ms"], ".0f")
        shown = r.get("observable_at_s")
        if r["observable"] and shown is not None and shown > 3.01 + 1e-9:  # it showed later than the next reading
            observable += f" (from {shown:.2f} s)"
            if r["latency_ms"] is not None:
                latency += f" ({int(round(r['latency_ms'] - (shown - 3.0) * 1e3))} after it showed)"
        out.append(
            f"| {r['controller']} | {r['fault']} | {observable} | {'yes' if r['detected'] else 'no'} | {latency} | "
            f"{r['classified_as'] or '–'} | {r['d_perp_max_mm']:.3f} | {r['tracking_max_mm']:.4f} | {recovered} | {degrade} | "
            f"{r['incision_violation_steps']} | {r['false_alarms']} |"
        )
    return out
