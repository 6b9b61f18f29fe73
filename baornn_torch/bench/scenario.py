"""Clinical scenarios: each clinical preset, and the recorded path (``experiment=recorded_path``), a `baornn`
run through run(cfg) on the kinematic and the MuJoCo plant (dt = 0.01 s), every controller in the same run.

Rows {scenario, controller, plant, steps, overrides, time, tracking_rms_mm, tracking_max_mm, rcm_max_mm,
incision_violation_steps, clearance_violation_steps, min_clearance_mm, fixture_steps,
tracking_rms_outside_fixture_mm, tracking_max_outside_fixture_mm, peak_torque_fraction,
joint_second_difference_rms, command_limit_violations, qp_infeasible_steps, wall_s, zones}.
"""

from __future__ import annotations

from .common import QUIET, mm, now, number, run_app
from .plant import PLANT_CONTROLLERS

NAME = "scenario"
HEADING = "## Clinical scenarios"


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    return scenario_table(select, quick=mode == "quick", tiny=mode == "tiny")


#: scenario rows: every clinical preset, and the recorded needle-driving path, × these controllers × both plants
SCENARIOS = ("clinical_spiral", "clinical_breathing", "clinical_anatomy", "clinical_fixture", "clinical_all", "recorded_path")
SCENARIO_CONTROLLERS = (
    "baornn_plus",
    "baornn_plus P=16 K=5",
    "baornn (paper, Λ=2.5, K=30)",
    "rcm_jacobian",
    "qp_vfi",
)
#: scenario-only controllers: BAORNN+ with one part off
SCENARIO_VARIANTS = {
    "baornn_plus model_robot off": ["controller=baornn_plus", "controller.model_robot=false"],
    "baornn_plus zone_self_motion off": ["controller=baornn_plus", "controller.zone_self_motion=false"],
}
SCENARIO_KEYS = (
    "tracking_rms_mm",
    "tracking_max_mm",
    "rcm_max_mm",
    "incision_violation_steps",
    "clearance_violation_steps",
    "min_clearance_mm",
    "fixture_steps",
    "tracking_rms_outside_fixture_mm",
    "tracking_max_outside_fixture_mm",
    "peak_torque_fraction",
    "joint_second_difference_rms",
    "command_limit_violations",
    "qp_infeasible_steps",
    "wall_s",
)


def scenario_table(select, quick: bool = False, tiny: bool = False) -> list[dict]:
    """The clinical presets, each a `baornn` run through run(cfg) on the kinematic and the MuJoCo plant (dt = 0.01 s)."""
    if tiny:
        specs = [("clinical_fixture", "rcm_jacobian", "kinematic", ["steps=40"])]
    elif quick:
        specs = [
            (preset, name, "kinematic", [])
            for preset in ("clinical_breathing", "clinical_fixture")
            for name in ("baornn_plus P=16 K=5", "rcm_jacobian", "qp_vfi")
        ]
    else:
        specs = [(preset, name, plant, []) for preset in SCENARIOS for name in SCENARIO_CONTROLLERS for plant in ("kinematic", "mujoco")]
        # the plant's other feedback (the default is the servo law's inverse)
        specs += [(preset, "baornn_plus", "mujoco, feedback=compensate", []) for preset in SCENARIOS]
        # what the model robot buys, and the zone-aware self-motion where there are zones outside the body
        specs += [(preset, "baornn_plus model_robot off", plant, []) for preset in SCENARIOS for plant in ("kinematic", "mujoco")]
        specs += [(preset, "baornn_plus zone_self_motion off", "kinematic", []) for preset in ("clinical_anatomy", "clinical_all")]
    rows = []
    for preset, name, plant, extra in (spec for spec in specs if select.wants(spec[1], f"{spec[0]} {spec[2]}")):
        feedback = [f"plant.{plant.split(', ')[1]}"] if ", feedback=" in plant else []
        overrides = [
            f"experiment={preset}",
            *{**PLANT_CONTROLLERS, **SCENARIO_VARIANTS}[name],
            f"plant={plant.split(',')[0]}",
            "dt=0.01",
            *QUIET,
            *feedback,
            *extra,
        ]
        cfg, metrics = run_app(overrides)
        if isinstance(metrics, str):
            rows.append({"scenario": preset, "controller": name, "plant": plant, "error": metrics})
            print(f"scenario {preset} {name} {plant}: FAILED: {metrics}", flush=True)
            continue
        row = {
            "scenario": preset,
            "controller": name,
            "plant": plant,
            "steps": int(cfg.steps),
            "overrides": overrides,
            "time": now(),
            **{k: metrics.get(k) for k in SCENARIO_KEYS},
            "zones": metrics.get("zones"),
        }
        rows.append(row)
        print(
            f"scenario {preset:18s} {name:28s} {plant:9s}: track max {row['tracking_max_mm']:.4f} | rcm max {row['rcm_max_mm']:.4f} mm | "
            f"clearance violations {row['clearance_violation_steps']} | {row['wall_s']:.1f} s",
            flush=True,
        )
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (errors in mm; clearance of the executed arm, zones by name)",
        "",
        "| scenario | controller | plant | tracking RMS | tracking max | RCM max | incision viol. | clearance viol. | min clearance per zone | "
        "fixture steps | tracking max outside fixture | peak τ / limit | joint 2nd diff RMS |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['scenario']} | {r['controller']} | {r['plant']} | failed: {r['error']} |")
            continue
        zones = ", ".join(f"{k} {v['min_clearance_mm']:.1f}" for k, v in (r.get("zones") or {}).items()) or "–"
        out.append(
            f"| {r['scenario']} | {r['controller']} | {r['plant']} | {mm(r['tracking_rms_mm'])} | {mm(r['tracking_max_mm'])} | "
            f"{mm(r['rcm_max_mm'])} | {r['incision_violation_steps']} | {number(r['clearance_violation_steps'], 'd')} | {zones} | "
            f"{number(r['fixture_steps'], 'd')} | {mm(r['tracking_max_outside_fixture_mm'])} | "
            f"{number(r['peak_torque_fraction'], '.2f')} | {number(r['joint_second_difference_rms'], '.2e')} |"
        )
    return out
