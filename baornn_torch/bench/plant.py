"""Physics in the loop: each row a `baornn` run through the app's run(cfg), on the MuJoCo plant (errors
are the simulated arm's) or, for comparison, the kinematic one.

Rows {plant, controller, case, trajectory, dt, steps, feedback, payload_error, sensor_noise, latency_cycles,
pairs, iterations_per_step, overrides, time, servo, steps_done, stopped, tracking_rms_mm, tracking_max_mm, rcm_rms_mm, rcm_max_mm,
incision_violation_steps, peak_torque_fraction, torque_saturated_physics_steps, servo_lag_max_rad,
command_gap_max_mm, real_time_factor, command_clamped_steps, compensation_max_offset_rad,
command_limit_violations, wall_s}.
"""

from __future__ import annotations

from .common import QUIET, mm, now, number, run_app

NAME = "plant"
HEADING = "## Physics in the loop"


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    return plant_table(select, quick=mode == "quick", tiny=mode == "tiny")


#: plant rows: (label, overrides). Every row runs `baornn` itself (the Hydra app's run(cfg), fused backend,
#: one trial, seed 0, 1000 control steps unless the overrides say otherwise), errors measured on the
#: simulated arm. "plant=kinematic" rows are the same controller on the ideal plant, for comparison.
PLANT_CONTROLLERS = {
    "baornn_plus": ["controller=baornn_plus"],
    "baornn_plus P=16 K=5": ["controller=baornn_plus", "controller.pairs=16", "controller.iterations_per_step=5"],
    "baornn_plus model_robot off": ["controller=baornn_plus", "controller.model_robot=false"],
    "rcm_jacobian": ["controller=rcm_jacobian"],
    "qp_vfi": ["controller=qp_vfi"],
    "jmpi": ["controller=jmpi"],
    "baornn (paper, Λ=2.5, K=30)": ["controller=baornn", "controller.rcm_weight=2.5", "controller.iterations_per_step=30"],
}


def plant_specs(quick: bool, tiny: bool) -> list[tuple[str, str, list[str]]]:
    """(controller label, case, overrides) of the plant rows."""
    if tiny:
        return [
            (
                "rcm_jacobian",
                "closed loop",
                ["controller=rcm_jacobian", "plant=mujoco", "steps=20", "plant.hold_s=0.05", "plant.lead_in_s=0.05"],
            )
        ]
    if quick:
        tick = PLANT_CONTROLLERS["baornn_plus P=16 K=5"] + ["plant=mujoco"]
        return [
            ("baornn_plus P=16 K=5", "closed loop", tick),
            ("baornn_plus P=16 K=5", "open-loop replay", tick + ["plant.feedback=none"]),
            ("rcm_jacobian", "closed loop", PLANT_CONTROLLERS["rcm_jacobian"] + ["plant=mujoco"]),
            ("qp_vfi", "closed loop", PLANT_CONTROLLERS["qp_vfi"] + ["plant=mujoco"]),
        ]
    specs = []
    paths = ("circle", "line")
    names = tuple(PLANT_CONTROLLERS)
    for path in paths:
        for name in names:
            base = PLANT_CONTROLLERS[name] + [f"trajectory={path}"]
            specs.append((name, "kinematic", base + ["plant=kinematic", "dt=0.01"]))
            specs.append((name, "closed loop", base + ["plant=mujoco"]))
            if name in ("baornn_plus", "rcm_jacobian"):
                specs.append((name, "closed loop, feedback=compensate", base + ["plant=mujoco", "plant.feedback=compensate"]))
                specs.append((name, "open-loop replay", base + ["plant=mujoco", "plant.feedback=none"]))
                specs.append((name, "payload error 0.3 kg", base + ["plant=mujoco", "plant.payload_error=0.3"]))
                specs.append(
                    (name, "payload error 0.3 kg, open loop", base + ["plant=mujoco", "plant.payload_error=0.3", "plant.feedback=none"])
                )
                specs.append(
                    (
                        name,
                        "payload error 0.3 kg, feedback=compensate",
                        base + ["plant=mujoco", "plant.payload_error=0.3", "plant.feedback=compensate"],
                    )
                )
    for name in ("baornn_plus", "rcm_jacobian"):
        base = PLANT_CONTROLLERS[name] + ["plant=mujoco"]
        specs += [
            (name, "dt=0.002 (94 mm/s)", base + ["dt=0.002"]),
            (name, "dt=0.002 (94 mm/s), open loop", base + ["dt=0.002", "plant.feedback=none"]),
            (name, "noise 1e-5 rad, latency 2", base + ["plant.sensor_noise=1e-5", "plant.latency_cycles=2"]),
            (
                name,
                "noise 1e-5 rad, latency 2, feedback=compensate",
                base + ["plant.sensor_noise=1e-5", "plant.latency_cycles=2", "plant.feedback=compensate"],
            ),
            (name, "dt=0.002 (94 mm/s), feedback=compensate", base + ["dt=0.002", "plant.feedback=compensate"]),
            (name, "feedback=rebase", base + ["plant.feedback=rebase"]),
        ]
    specs += _third_party_specs()
    specs += _mjcf_specs()
    tick = PLANT_CONTROLLERS["baornn_plus P=16 K=5"] + ["plant=mujoco"]
    specs += [
        ("baornn_plus P=16 K=5", "feedback=rebase", tick + ["plant.feedback=rebase"]),
        ("baornn_plus P=16 K=5", "1 kHz loop (dt=0.001, 10000 steps, 19 mm/s)", tick + ["dt=0.001", "steps=10000"]),
        (
            "rcm_jacobian",
            "1 kHz loop (dt=0.001, 10000 steps, 19 mm/s)",
            PLANT_CONTROLLERS["rcm_jacobian"] + ["plant=mujoco", "dt=0.001", "steps=10000"],
        ),
    ]
    return specs


def _third_party_specs() -> list[tuple[str, str, list[str]]]:
    """Issue 20's run on an iiwa model nobody here wrote (pybullet_data's, from the dev dependency pybullet): the
    line, two trials, seed 6, closed loop with contacts off (the default) and on, and the open-loop replay."""
    try:
        import pybullet_data
    except ImportError:
        print("plant: pybullet_data is not installed (pip install pybullet): the third-party arm rows are left out", flush=True)
        return []
    arm = [
        f"robot.urdf={pybullet_data.getDataPath()}/kuka_iiwa/model.urdf",
        "robot.end_link=lbr_iiwa_link_7",
        "scene.tip_length=0.345",
        "trajectory=line",
        "steps=500",
        "trials=2",
        "seed=6",
        "plant=mujoco",
    ]
    specs = []
    for name in ("rcm_jacobian", "baornn_plus"):
        base = PLANT_CONTROLLERS[name] + arm
        specs += [
            (name, "pybullet_data iiwa, 2 trials, seed 6", base),
            (name, "pybullet_data iiwa, 2 trials, seed 6, contacts on", base + ["plant.contacts=true"]),
            (
                name,
                "pybullet_data iiwa, 2 trials, seed 6, contacts on, feedback=compensate",
                base + ["plant.contacts=true", "plant.feedback=compensate"],
            ),
            (name, "pybullet_data iiwa, 2 trials, seed 6, open loop", base + ["plant.feedback=none"]),
        ]
    return specs


MENAGERIE_JOINTS = "plant.joint_map=[joint1,joint2,joint3,joint4,joint5,joint6,joint7]"


def _mjcf_specs() -> list[tuple[str, str, list[str]]]:
    """MJCF models with their own actuators (urdf/mjcf/, the Menagerie's layout) on the default circle: the
    position-actuated iiwa as robot and plant under its own servo with every controller; for BAORNN+ and
    rcm_jacobian the same model under the project's servo, with compensate and open loop, as the plant of
    the URDF robot paired by plant.joint_map, and the motor-actuated iiwa; and a plant that does not follow
    (joint 2 left 5 % of its torque from t = 1 s) stopped by safety.on_divergence=stop, beside warn."""
    own = ["robot=iiwa14_mjcf", "plant=mujoco"]
    specs = [(name, "iiwa14_position.xml, its own servo", PLANT_CONTROLLERS[name] + own) for name in PLANT_CONTROLLERS]
    for name in ("baornn_plus", "rcm_jacobian"):
        base = PLANT_CONTROLLERS[name]
        specs += [
            (name, "iiwa14_position.xml, the project's servo", base + own + ["plant.servo=project"]),
            (name, "iiwa14_position.xml, its own servo, feedback=compensate", base + own + ["plant.feedback=compensate"]),
            (name, "iiwa14_position.xml, its own servo, open loop", base + own + ["plant.feedback=none"]),
            (
                name,
                "URDF robot, iiwa14_position.xml plant by joint_map",
                base + ["plant=mujoco", "plant.model=urdf/mjcf/iiwa14_position.xml", "plant.end_frame=attachment_site", MENAGERIE_JOINTS],
            ),
            (
                name,
                "URDF robot, iiwa14_motor.xml plant (its motors)",
                base + ["plant=mujoco", "plant.model=urdf/mjcf/iiwa14_motor.xml", "plant.end_frame=attachment_site"],
            ),
        ]
    drop = ["plant=mujoco", "steps=500", "plant.faults=[{kind:torque_drop,joint:2,fraction:0.05,at:1.0,duration:100}]"]
    for reaction in ("stop", "warn"):
        specs.append(
            (
                "rcm_jacobian",
                f"joint 2 at 5 % torque from 1 s, 500 steps, on_divergence={reaction}",
                PLANT_CONTROLLERS["rcm_jacobian"] + drop + [f"safety.on_divergence={reaction}"],
            )
        )
    return specs


PLANT_KEYS = (
    "tracking_rms_mm",
    "tracking_max_mm",
    "rcm_rms_mm",
    "rcm_max_mm",
    "incision_violation_steps",
    "peak_torque_fraction",
    "torque_saturated_physics_steps",
    "servo_lag_max_rad",
    "command_gap_max_mm",
    "real_time_factor",
    "command_clamped_steps",
    "compensation_max_offset_rad",
    "command_limit_violations",
    "wall_s",
)


def plant_table(select, quick: bool = False, tiny: bool = False) -> list[dict]:
    """The plant rows: each a `baornn` run through the app's run(cfg), on the plant its overrides name."""
    rows = []
    for name, case, overrides in (spec for spec in plant_specs(quick, tiny) if select.wants(spec[0], spec[1])):
        overrides = [*QUIET, *overrides]
        cfg, metrics = run_app(overrides)
        if isinstance(metrics, str):
            rows.append({"plant": cfg.plant.name, "controller": name, "case": case, "error": metrics})
            print(f"plant {name} {case}: FAILED: {metrics}", flush=True)
            continue
        row = {
            "plant": metrics["plant"],
            "controller": name,
            "case": case,
            "trajectory": cfg.trajectory.kind,
            "dt": cfg.dt,
            "steps": int(cfg.steps),
            "trials": int(cfg.trials),
            "feedback": metrics.get("feedback", ""),
            "payload_error": cfg.plant.payload_error,
            "sensor_noise": cfg.plant.sensor_noise,
            "latency_cycles": cfg.plant.latency_cycles,
            "pairs": int(cfg.controller.pairs),
            "iterations_per_step": int(cfg.controller.iterations_per_step),
            "overrides": overrides,
            "time": now(),
            "servo": metrics.get("servo"),
            "steps_done": metrics.get("steps_done"),
            "stopped": metrics.get("stopped"),
            **{k: metrics.get(k) for k in PLANT_KEYS},
        }
        rows.append(row)
        rtf = row["real_time_factor"]
        print(
            f"plant {name:28s} {case:44s} {row['trajectory']:6s}: track rms {row['tracking_rms_mm']:.4f} max {row['tracking_max_mm']:.4f} | "
            f"rcm max {row['rcm_max_mm']:.4f} mm | torque {row['peak_torque_fraction'] or 0:.2f} | rtf {rtf if rtf is None else round(rtf, 2)}",
            flush=True,
        )
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (MuJoCo plant; errors of the simulated arm, mm)",
        "",
        "| controller | case | path | feedback | dt | tracking RMS | tracking max | RCM RMS | RCM max | peak torque / limit | saturated steps | "
        "servo lag max rad | clamped commands | largest offset rad | commands past the limits | real-time factor |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['controller']} | {r['case']} | failed: {r['error']} |")
            continue
        case = r["case"] if not r.get("stopped") else f"{r['case']}: stopped after {r.get('steps_done')} steps"
        out.append(
            f"| {r['controller']} | {case} | {r['trajectory']} | {r.get('feedback') or '–'} | {r['dt']} | {mm(r['tracking_rms_mm'])} | "
            f"{mm(r['tracking_max_mm'])} | {mm(r['rcm_rms_mm'])} | {mm(r['rcm_max_mm'])} | {number(r['peak_torque_fraction'], '.3f')} | "
            f"{number(r['torque_saturated_physics_steps'], 'd')} | {number(r['servo_lag_max_rad'], '.2e')} | "
            f"{number(r.get('command_clamped_steps'), 'd')} | {number(r.get('compensation_max_offset_rad'), '.2e')} | "
            f"{number(r.get('command_limit_violations'), 'd')} | {number(r['real_time_factor'], '.2f')} |"
        )
    return out
