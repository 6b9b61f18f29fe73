"""Accuracy: every controller on the default circle and line (and BAORNN+ on two more scenes, with each of
its parts turned off in turn), the kinematic plant, 1000 control steps.

Rows {controller, variant, scene, trajectory, rcm_weight, iterations_per_step, pairs, seeds, steps,
tracking_rms_mm, tracking_max_mm, rcm_rms_mm, rcm_max_mm, incision_violation_steps, us_per_step}.
"seeds" are independent trials of one batched run, each with its own random stream; us_per_step is the
wall time of one control step for the whole batch.
"""

from __future__ import annotations

import functools
import tempfile
import time
import warnings

import torch

from .. import presets
from ..baselines import ExtendedJacobianRCM, JacobianPseudoInverse
from ..errors import BAORNNError
from ..kinematics import build_kinematics
from ..qp import QPVFIController
from ..rollout import SettleOptions, UnrolledNetwork
from ..trajectories import Circle, Line
from .common import HOME, PAPER_WEIGHT, RCM, mm, now
from .peers import PinocchioRCMJacobian

NAME = "accuracy"
HEADING = "## Accuracy"
SIZES = {
    "full": dict(steps=1000, seeds=4, ks=(5, 20, 30), plus_seeds=8),
    "quick": dict(steps=200, seeds=2, ks=(5,), plus_seeds=None),
    "tiny": dict(steps=8, seeds=2, ks=(2,), plus_seeds=None),
}


@functools.cache
def _settle_options() -> SettleOptions:
    """The rows' settling, stored for the process (rows that settle alike, most of them, settle once; the same
    bits): settling is outside every figure of this section."""
    folder = tempfile.TemporaryDirectory(prefix="baornn-bench-settle-")
    _settle_options.folder = folder  # removed when the process ends
    return SettleOptions(cache=folder.name)


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    sizes = SIZES[mode]
    return accuracy_table(
        sizes["steps"], sizes["seeds"], sizes["ks"], select, quick=mode == "quick", tiny=mode == "tiny", plus_seeds=sizes["plus_seeds"]
    )


def pinocchio_accuracy(steps: int, trajectory: str = "circle") -> dict:
    """The Pinocchio peer on the default path, one tick per control step, from the pose the project's
    settling finds (as every accuracy row starts), errors by the project's own objective functions."""
    import numpy as np

    from baornn_torch.objective import evaluate
    from baornn_torch.presets import settling
    from baornn_torch.rollout import settle

    peer = PinocchioRCMJacobian()
    rcm = torch.tensor(RCM, dtype=torch.float64)
    path = Circle() if trajectory == "circle" else Line()
    kin = build_kinematics("urdf/iiwa14.urdf", backend="fused")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        state, _ = settle(settling(kin, rcm), torch.tensor(HOME, dtype=torch.float64)[None], path.start(rcm), _settle_options())
    reference = path.reference(rcm, steps).numpy()
    q = state.theta[0].numpy().copy()
    flange, tip = peer.points(q)
    lam = float(np.clip((peer.rcm - flange) @ (tip - flange) / ((tip - flange) @ (tip - flange)), 0, 1))
    track, dperp = [], []
    t = time.perf_counter()
    for x_ref in reference:
        q, lam = peer.tick(q, lam, x_ref)
        flange, tip = peer.points(q)
        ev = evaluate(torch.as_tensor(flange), torch.as_tensor(tip), torch.as_tensor(x_ref), rcm, 0.0)
        track.append(float(ev.tracking_sq.sqrt()))
        dperp.append(float(ev.d_perp_sq.sqrt()))
    wall = time.perf_counter() - t
    track, dperp = np.array(track), np.array(dperp)
    return {
        "controller": "pinocchio_rcm_jacobian",
        "variant": "",
        "scene": "default",
        "trajectory": trajectory,
        "rcm_weight": 0.0,
        "iterations_per_step": 1,
        "pairs": 0,
        "seeds": 1,
        "steps": steps,
        "cell_seed": 0,
        "limit_avoidance": 0.0,
        "tracking_rms_mm": float(np.sqrt((track**2).mean())) * 1e3,
        "tracking_max_mm": float(track.max()) * 1e3,
        "rcm_rms_mm": float(np.sqrt((dperp**2).mean())) * 1e3,
        "rcm_max_mm": float(dperp.max()) * 1e3,
        "incision_violation_steps": int((dperp > 0.005).sum()),
        "us_per_step": wall / steps * 1e6,
        "settled_trials": 1,
        "time": now(),
    }


#: Scenes besides the default: (name, P_rcm, tool length, circle radius, line half-extent scale).
OTHER_SCENES = [
    ("rcm(0.50,0.10,0.30) tool 0.25 r 0.02", (0.50, 0.10, 0.30), 0.25, 0.02, 0.5),
    # (P_rcm (0.60, -0.10, 0.40) with a 4 cm circle was tried and dropped: the path needs joint 6 beyond
    # its 120° limit, and the extended-Jacobian controller diverges there too; it is not a feasible task)
    ("rcm(0.50,-0.10,0.30) tool 0.35 r 0.04", (0.50, -0.10, 0.30), 0.35, 0.04, 1.25),
]
#: BAORNN+ as a spec: the preset's switches (keywords of presets.compose) and its budget
PLUS = dict(
    **presets.PLUS_SWITCHES,
    iterations=presets.PLUS_BUDGET["iterations_per_step"],
    lead_in=presets.PLUS_BUDGET["lead_in_steps"],
    lead_in_profile=presets.PLUS_BUDGET["lead_in_profile"],
)
#: the switches turned off one at a time on the default and on the hard scene
PER_STEP_VARIANTS = (
    {"self_motion_filter": False, "variant": "self_motion_filter off"},
    {"shaped_antennae": False, "variant": "shaped_antennae off"},
    {"lead_in_profile": "constant", "lead_in": 25, "variant": "constant-speed lead-in (25)"},
)


def scene_spec(name, rcm, tool, radius, scale) -> dict:
    """The spec entries of one of OTHER_SCENES."""
    return {"scene": name, "rcm": rcm, "tool": tool, "radius": radius, "line_scale": scale}


def _specs(quick: bool, tiny: bool, baornn_iterations) -> list[dict]:
    specs = []
    for trajectory in ("circle", "line"):
        for weight in (0.0, PAPER_WEIGHT[trajectory]):
            for k in baornn_iterations:
                specs.append(dict(controller="baornn", trajectory=trajectory, rcm_weight=weight, iterations=k))
        specs.append(dict(controller="jmpi", trajectory=trajectory, iterations=1))
        specs.append(dict(controller="rcm_jacobian", trajectory=trajectory, iterations=1))
        specs.append(dict(controller="qp_vfi", trajectory=trajectory, iterations=1))
        plus = dict(controller="baornn_plus", trajectory=trajectory, rcm_weight=2.5, **PLUS)
        if tiny:
            specs.append({**plus, "pairs": 4, "iterations": 2, "lead_in": 2})
            continue
        specs.append(plus)
        if not quick:
            specs += [  # what each switch buys: turn one off at a time
                {**plus, "model_robot": False, "variant": "model_robot off"},
                {**plus, "pairs": 1, "variant": "pairs=1"},
                {**plus, "adaptive_step": False, "variant": "adaptive_step off"},
                {
                    **plus,
                    "predictive": False,
                    "self_motion_filter": False,
                    "zone_self_motion": False,
                    "lead_in": 0,
                    "variant": "predictive off",
                },
                *({**plus, **variant} for variant in PER_STEP_VARIANTS),
                {**plus, "limit_avoidance": 0.0, "variant": "limit_avoidance off"},
                # smaller budgets that fit the real-time tick
                {**plus, "pairs": 8, "iterations": 5, "variant": "P=8 K=5"},
                {**plus, "pairs": 16, "iterations": 5, "variant": "P=16 K=5"},
            ]
            specs += [{**plus, **scene_spec(*scene)} for scene in OTHER_SCENES]
            if trajectory == "circle":  # the hard scene (its path near joint 6's limit) shows what the new switches buy
                specs += [{**plus, **scene_spec(*OTHER_SCENES[-1]), **variant} for variant in PER_STEP_VARIANTS]
    return specs


def run_spec(spec: dict, steps: int, seeds: int) -> dict:
    """One accuracy row: the spec's controller on its scene and path, ``seeds`` trials of ``steps`` control
    steps after settling and the lead-in, timed over the recorded steps alone (the seed and QP sections'
    rows too)."""
    from ..rollout import Recorder

    rcm = torch.tensor(spec.get("rcm", RCM), dtype=torch.float64)
    kin = build_kinematics("urdf/iiwa14.urdf", backend="fused", tool_length=spec.get("tool", 0.30))
    home = torch.tensor(HOME, dtype=torch.float64).repeat(seeds, 1)
    if spec["trajectory"] == "circle":
        path = Circle(radius=spec.get("radius", 0.03))
    else:
        c = spec.get("line_scale", 1.0)
        path = Line(start_offset=(-0.04 * c, -0.03 * c, -0.10), end_offset=(0.04 * c, 0.03 * c, -0.10))
    name = spec["controller"]
    if name in ("baornn", "baornn_plus"):  # a spec's switches are presets.compose's keywords
        switches = {key: spec[key] for key in presets.PAPER_SWITCHES if key in spec}
        cell = presets.compose(kin, rcm, spec.get("rcm_weight", 0.0), **switches, seed=spec.get("seed", 0))
    elif name == "jmpi":
        cell = JacobianPseudoInverse(kin, rcm, damping=1e-6)
    elif name == "qp_vfi":  # the constrained peer at its defaults (conf/controller/qp_vfi.yaml)
        cell = QPVFIController(kin, rcm, damping=1e-6, incision_bound=0.001, incision_radius=0.005, solver=spec.get("solver", "daqp"))
    else:
        cell = ExtendedJacobianRCM(kin, rcm, damping=1e-6)
    # a spec with a seed seeds the settling cell alike (else the settling cell keeps its own default seed)
    settle_cell = presets.settling(kin, rcm, seed=spec["seed"]) if "seed" in spec else None
    net = UnrolledNetwork(cell, iterations_per_step=spec["iterations"], settle_cell=settle_cell, settle_options=_settle_options())
    lead = spec.get("lead_in", 0)
    lead_in = path.lead_in(rcm, steps, lead, spec.get("lead_in_profile", "ramp")) if lead else None
    reference = path.reference(rcm, steps).unsqueeze(1).expand(-1, seeds, 3)
    # settle and lead in outside the timing, then time the recorded tracking loop alone
    recorder = Recorder()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        state, reference = net.prepare(home, reference, path.start(rcm), recorder=recorder, lead_in=lead_in)
    t = time.perf_counter()
    with torch.inference_mode():
        net.run_steps(state, recorder, 0, steps)
    wall = time.perf_counter() - t
    track, dperp = recorder.buffers["tracking_error"], recorder.buffers["d_perp"]
    return {
        "controller": name,
        "variant": spec.get("variant", ""),
        "scene": spec.get("scene", "default"),
        "trajectory": spec["trajectory"],
        "rcm_weight": spec.get("rcm_weight", 0.0),
        "iterations_per_step": spec["iterations"],
        "pairs": spec.get("pairs", 1),
        "seeds": seeds,
        "steps": steps,
        "cell_seed": spec.get("seed", 0),
        "limit_avoidance": spec.get("limit_avoidance", 0.0),
        "tracking_rms_mm": float(track.square().mean().sqrt()) * 1e3,
        "tracking_max_mm": float(track.max()) * 1e3,
        "rcm_rms_mm": float(dperp.square().mean().sqrt()) * 1e3,
        "rcm_max_mm": float(dperp.max()) * 1e3,
        "incision_violation_steps": int((dperp > 0.005).sum()),
        "us_per_step": wall / steps * 1e6,
        "settled_trials": int(recorder.settle.settled.sum()),
    }


def accuracy_table(steps, seeds, baornn_iterations, select, quick=False, tiny=False, plus_seeds=None) -> list[dict]:
    """Every accuracy spec the selection wants, run at ``steps`` control steps (BAORNN+ at 1000 but in tiny runs)."""
    rows = []
    try:
        for trajectory in ("circle", "line") if select.wants("pinocchio_rcm_jacobian") else ():
            rows.append(pinocchio_accuracy(steps if tiny else 1000, trajectory))
            r = rows[-1]
            print(
                f"acc   pinocchio_rcm_jacobian {trajectory:6s}: track rms {r['tracking_rms_mm']:.4f} max {r['tracking_max_mm']:.4f} | "
                f"rcm max {r['rcm_max_mm']:.4f} mm | {r['us_per_step']:.0f} us/step",
                flush=True,
            )
    except ImportError:
        print("acc   pinocchio_rcm_jacobian: skipped (pip install pin)", flush=True)
    for spec in (spec for spec in _specs(quick, tiny, baornn_iterations) if select.wants(spec["controller"])):
        n = plus_seeds if (plus_seeds and spec["controller"] == "baornn_plus") else seeds
        plus_steps = steps if tiny else 1000  # BAORNN+'s targets are stated at 1000 steps per path
        try:
            row = run_spec(spec, plus_steps if spec["controller"] == "baornn_plus" else steps, n)
        except BAORNNError as exc:  # record the failure and go on: a benchmark keeps its other rows
            print(f"acc   {spec['controller']} {spec.get('scene', 'default')} {spec['trajectory']}: FAILED: {exc}", flush=True)
            rows.append(
                {
                    "controller": spec["controller"],
                    "variant": spec.get("variant", ""),
                    "scene": spec.get("scene", "default"),
                    "trajectory": spec["trajectory"],
                    "error": str(exc),
                }
            )
            continue
        row["time"] = now()
        rows.append(row)
        label = f"{row['controller']}{'[' + row['variant'] + ']' if row['variant'] else ''}"
        print(
            f"acc   {label:32s} {row['scene'][:14]:14s} {row['trajectory']:6s} L={row['rcm_weight']:3.1f} K={row['iterations_per_step']:2d}: "
            f"track rms {row['tracking_rms_mm']:.4f} max {row['tracking_max_mm']:.4f} | rcm rms {row['rcm_rms_mm']:.4f} max {row['rcm_max_mm']:.4f} mm | "
            f"{row['us_per_step']:.0f} us/step",
            flush=True,
        )
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (mm)",
        "",
        "| controller | variant | scene | path | Λ | K | P | seeds | steps | tracking RMS | tracking max | RCM RMS | RCM max | incision viol. | µs/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['controller']} | {r['variant']} | {r['scene']} | {r['trajectory']} | failed: {r['error']} |")
            continue
        out.append(
            f"| {r['controller']} | {r['variant']} | {r['scene']} | {r['trajectory']} | {r['rcm_weight']:g} | {r['iterations_per_step']} | "
            f"{r['pairs']} | {r['seeds']} | {r['steps']} | {mm(r['tracking_rms_mm'])} | {mm(r['tracking_max_mm'])} | {mm(r['rcm_rms_mm'])} | "
            f"{mm(r['rcm_max_mm'])} | {r['incision_violation_steps']} | {r['us_per_step']:.0f} |"
        )
    return out
