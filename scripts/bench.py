#!/usr/bin/env python
"""Benchmark: accuracy of every controller, speed of the BAORNN cell, real-time tick latency.

    python scripts/bench.py [--quick] [--out FILE.json] [--tiny] [--skip SECTION ...] [--controllers NAME ...]

``--quick`` took 3 min 50 s from a cold compile cache and 138 s warm, the interpreter's start included,
on this project's 2-core machine (2026-12-16: two compiled ticks, the Pinocchio peers and the QP peer's
tick, four plant rows, six scenario rows, the plan rows at small sizes); ``--tiny`` shrinks every size further (for
the test suite). The JSON's parts, a stable format read by people's own tooling:

* ``accuracy``: rows {controller, trajectory, rcm_weight, iterations_per_step, seeds, steps,
  tracking_rms_mm, tracking_max_mm, rcm_rms_mm, rcm_max_mm, incision_violation_steps, us_per_step}.
  "seeds" are independent trials of one batched run, each with its own random stream; us_per_step is
  the wall time of one control step for the whole batch.
* ``speed``: rows {backend, compiled, dtype, batch, us_per_iteration, trial_iterations_per_s, fk_us,
  overhead_ratio, fk_compiled, rng}. fk_us is the FK pass one iteration needs (2B poses), timed in
  the same process, interleaved with the cell; for a compiled cell (whose random draws, rng
  "counter", are inside its graph) that FK pass is compiled too (fk_compiled), so the ratio compares
  like with like.
* ``tick``: rows {cell, backend, compiled, iterations, pairs, p50_us, p99_us, p99_median_us, rounds, ticks,
  rng, time, warmup_s}: one control tick (one arm, batch 1) on one thread; compiled ticks draw inside their
  graph. ``warmup_s``: the first 5 ticks, which build a compiled tick's graphs (a cold or a warm compile
  cache, as the run found it).
  The configurations run interleaved in rounds (A, B, C, A, B, C, ...): p50_us is the median of the
  rounds' p50, p99_us the worst round's p99, ``rounds`` each round's figures and time. ``cell``
  "baornn": K iterations of the paper's cell with P pairs; "baornn_plus": the whole BAORNN+ tick, its
  per-step layer (curvature probe, shaped antennae, filtered prediction) and K iterations;
  "pinocchio_rcm_jacobian": the speed peer, ``rcm_jacobian``'s extended-Jacobian tick written on
  Pinocchio's FK and frame Jacobians (numpy, one thread), also an ``accuracy`` row per path.
* ``plant``: rows {plant, controller, case, trajectory, dt, steps, feedback, payload_error, sensor_noise,
  latency_cycles, pairs, iterations_per_step, overrides, time, tracking_rms_mm, tracking_max_mm, rcm_rms_mm,
  rcm_max_mm, incision_violation_steps, peak_torque_fraction, torque_saturated_physics_steps,
  servo_lag_max_rad, command_gap_max_mm, real_time_factor, wall_s}: each a run of the Hydra app itself
  (``run(cfg)``) with the row's overrides, one trial, on the MuJoCo plant (``plant=mujoco``: errors are
  the simulated arm's) or, for comparison, the kinematic one.
* ``fault``: rows {controller, fault, spec, steps, overrides, time, observable, observable_at_s, detected,
  latency_ms, classified_as, d_perp_max_mm, tracking_max_mm, recovery_s, recovered,
  tracking_rms_before_mm, tracking_rms_during_mm, incision_violation_steps, false_alarms, tracking_rms_mm,
  rest_feasible, wall_s}: each a run of the app on the MuJoCo plant, default circle, with one fault of
  ``plant.faults`` at t = 3 s (the figures are that fault's entry in metrics.json's ``faults``).
* ``plan``: rows by ``kind``: ``reach_map`` and ``port_map`` {variant (the model robot without and with
  the S-R-S proofs, in the same run), device, ports, targets, starts, iterations, reachable, proven,
  wall_s, target_s, best_fraction, worst_fraction; with the proofs and pydrake installed, Drake's IK
  on the same targets (the port map: a fixed random sample of 512 pairs, scaled) drake_solver,
  drake_starts, drake_wall_s | drake_sample_pairs, drake_sample_wall_s, drake_sample_reachable,
  ours_sample_reachable, drake_scaled_wall_s, drake_agreement, speedup, target_speedup}; ``agreement`` {peer, peer_starts, starts, pairs,
  agree, agreement, disagreements (each pair with both methods' best tip error and d⊥)}; ``no_check``
  (full runs) {pairs, no, larger_starts, larger_iterations, overturned, overturned_pairs};
  ``feasibility`` {scene, trajectory, feasible, checked, points, wall_s, reason}: the pre-flight check
  of each bench scene and of an infeasible one; ``refusal_cli`` (full runs) {exit_code, line, wall_s}.
  Sizes: 1024 ports × 64 targets and 8 ports × 75 targets for the agreement in a full run; 16 ports
  and 1 port with ``--quick``. ``--device cuda`` runs their batches on a GPU.
* ``seed_study`` (full runs only; ``--skip seeds`` leaves it out): accuracy rows of BAORNN+ for cell
  seeds 0–7 (``cell_seed``; the settling cell seeded alike) of 8 trials each, on every scene and
  path, at P=64 K=10 and at the tick-sized P=16 K=5, since the accuracy table's maxima are tail
  figures of one seed. The Markdown copy adds the worst seed's figures against the targets.
* ``machine`` {cpu, cores, torch, threads}, ``date`` and ``commit`` (the short hash, ``+dirty`` where the tree differs from it).

Timings are medians of repeats after warm-up. The sides that are compared run interleaved, so the
noisy machine treats them alike. A Markdown copy goes to outputs/bench/.
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from baornn_torch import Circle, Line, UnrolledNetwork, build_kinematics, presets  # noqa: E402
from baornn_torch.baselines import ExtendedJacobianRCM, JacobianPseudoInverse  # noqa: E402
from baornn_torch.errors import BAORNNError  # noqa: E402
from baornn_torch.io import write_json  # noqa: E402
from baornn_torch.qp import QPVFIController  # noqa: E402
from baornn_torch.qp.pinocchio import tool_jacobians  # noqa: E402

RCM = (0.55, 0.0, 0.35)
HOME = (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0)
PAPER_WEIGHT = {"circle": 2.5, "line": 3.0}
DTYPES = {"float32": torch.float32, "float64": torch.float64}


def commit() -> str:
    """The code's commit, with ``+dirty`` where the working tree's code differs from it (the docs show it beside each table)."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT, check=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=ROOT
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "python": platform.python_version(),
    }


def _cell(kin, pairs=1, seed=0, compiled=False, rng="generator", plus=False):
    """The paper's cell with P pairs or (``plus``) BAORNN+ (the preset with P pairs)."""
    preset = presets.baornn_plus if plus else presets.paper
    cell = preset(kin, torch.tensor(RCM, dtype=kin.lower.dtype), 2.5, pairs=pairs, seed=seed, rng=rng)
    if compiled:
        # every cell compiles the same `_iteration` code: without a reset, Dynamo's per-code cache fills up
        # (recompile limit) across configurations and quietly runs the later ones eager
        torch._dynamo.reset()
        cell.compile()
    return cell


def _ready_state(cell, batch):
    dtype = cell.kinematics.lower.dtype
    home = torch.tensor(HOME, dtype=dtype).repeat(batch, 1)
    x_ref = torch.tensor((0.58, 0.01, 0.25), dtype=dtype)
    return cell.initial_state(home, x_ref), x_ref


def speed_table(backends, dtypes, batches, repeats, compiled_batches) -> list[dict]:
    rows = []
    for backend in backends:
        for dname in dtypes:
            kin = build_kinematics("urdf/iiwa14.urdf", backend=backend, dtype=DTYPES[dname])
            for batch in batches:
                for compiled in (False, True):
                    if compiled and (backend != "fused" or batch not in compiled_batches):
                        continue
                    # compiled: the counter stream draws inside the step's graph, and the FK it is measured
                    # against is compiled too (like for like)
                    rng = "counter" if compiled else "generator"
                    cell = _cell(kin, compiled=compiled, rng=rng)
                    fk_call = torch.compile(kin.tool_points, fullgraph=True) if compiled else kin.tool_points
                    state, x_ref = _ready_state(cell, batch)
                    poses = state.theta.repeat(2, 1)
                    n = max(3, int(2000 / (1 + batch / 64)))  # ~constant work per repeat
                    for _ in range(3):  # warm-up (and compile)
                        state, _ = cell(state, x_ref)
                        fk_call(poses)
                    cell_t, fk_t = [], []
                    for _ in range(repeats):  # interleaved: cell, then its FK, in every repeat
                        t = time.perf_counter()
                        for _ in range(n):
                            state, _ = cell(state, x_ref)
                        cell_t.append((time.perf_counter() - t) / n)
                        t = time.perf_counter()
                        for _ in range(n):
                            fk_call(poses)
                        fk_t.append((time.perf_counter() - t) / n)
                    us, fk = statistics.median(cell_t) * 1e6, statistics.median(fk_t) * 1e6
                    rows.append(
                        {
                            "backend": backend,
                            "compiled": compiled,
                            "dtype": dname,
                            "batch": batch,
                            "us_per_iteration": us,
                            "trial_iterations_per_s": batch / us * 1e6,
                            "fk_us": fk,
                            "overhead_ratio": us / fk,
                            "fk_compiled": compiled,
                            "rng": rng,
                        }
                    )
                    print(
                        f"speed {backend:5s} compiled={compiled!s:5s} {dname} B={batch:5d}: {us:9.1f} us/it, fk {fk:9.1f} us, x{us / fk:.2f}",
                        flush=True,
                    )
    return rows


def tick_table(backends, pairs_list, ticks, iterations=5, compiled_options=(False, True), extra=(), rounds=3) -> list[dict]:
    """Tick latency rows, interleaved: every configuration is built (and compiled) first, then each round
    runs ``ticks`` ticks of each in turn (A, B, C, A, B, C, ...), so the shared machine treats them alike.
    A row reports the median over rounds of each round's p50 and the *worst* round's p99, with every
    round's figures. ``extra`` adds (pairs, iterations) budgets of the whole BAORNN+ tick (its per-step
    layer included), compiled on the fused backend. The Pinocchio peer (an extended-Jacobian RCM tick on
    Pinocchio's FK and frame Jacobians) is one more configuration of the same rounds."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one CPU core, as a real-time controller would get
    # every cell shares the tick's code: let Dynamo keep each configuration's graph instead of resetting
    torch._dynamo.config.recompile_limit = max(64, torch._dynamo.config.recompile_limit)
    try:
        configs = []
        for backend in backends:
            kin = build_kinematics("urdf/iiwa14.urdf", backend=backend)
            for pairs in pairs_list:
                for compiled in compiled_options:
                    if not compiled or backend == "fused":
                        configs.append(_tick_config(kin, backend, pairs, iterations, compiled, plus=False))
        fused = build_kinematics("urdf/iiwa14.urdf", backend="fused")
        configs += [_tick_config(fused, "fused", pairs, k, True, plus=True) for pairs, k in extra]
        configs.append(_qp_tick(fused))
        for peer in (_pinocchio_tick(), _pinocchio_qp_tick(fused)):
            if peer is not None:
                configs.append(peer)
        per_round = [[] for _ in configs]
        for _ in range(rounds):
            for config, out in zip(configs, per_round, strict=True):
                lat = config["run"](ticks)
                lat.sort()
                out.append(
                    (lat[len(lat) // 2], lat[min(len(lat) - 1, int(0.99 * len(lat)))], dt.datetime.now().isoformat(timespec="seconds"))
                )
        rows = []
        for config, out in zip(configs, per_round, strict=True):
            p50s, p99s = [r[0] for r in out], [r[1] for r in out]
            row = {
                **config["row"],
                "p50_us": statistics.median(p50s),
                "p99_us": max(p99s),
                "p99_median_us": statistics.median(p99s),
                "rounds": [{"p50_us": a, "p99_us": b, "time": t} for a, b, t in out],
                "ticks": ticks,
                "time": out[-1][2],
            }
            rows.append(row)
            print(
                f"tick  {row['cell']:22s} {row['backend']:9s} compiled={row['compiled']!s:5s} P={row['pairs']:3d} K={row['iterations']}: "
                f"p50 {row['p50_us']:8.1f} us, p99 worst {row['p99_us']:8.1f} (median {row['p99_median_us']:.1f}) us",
                flush=True,
            )
        return rows
    finally:
        torch.set_num_threads(threads)


def _tick_config(kin, backend, pairs, iterations, compiled, plus) -> dict:
    """One tick configuration, warmed up: its row fields and a ``run(n)`` → n latencies [µs]."""
    rng = "counter" if compiled else "generator"  # compiled: the draws join the tick's graph
    cell = _cell(kin, pairs=pairs, rng=rng, plus=plus)
    if compiled:
        cell.compile_tick(iterations)  # BAORNN+'s per-step layer and the K iterations as one compiled graph
    box = list(_ready_state(cell, 1))
    start = time.perf_counter()
    for _ in range(5):  # warm-up: a compiled tick builds its graph at the first call (BAORNN+'s once more at the second)
        box[0], _ = cell.tick(box[0], box[1], iterations)
    warmup_s = time.perf_counter() - start

    def run(n):
        lat = []
        for _ in range(n):  # BAORNN+'s prediction reads the last tick's motion from the state
            t = time.perf_counter()
            box[0], _ = cell.tick(box[0], box[1], iterations)
            lat.append((time.perf_counter() - t) * 1e6)
        return lat

    name = "baornn_plus" if plus else "baornn"
    return {
        "row": {
            "cell": name,
            "backend": backend,
            "compiled": compiled,
            "iterations": iterations,
            "pairs": pairs,
            "rng": rng,
            "warmup_s": round(warmup_s, 2),
        },
        "run": run,
    }


class PinocchioRCMJacobian:
    """The speed peer: ``rcm_jacobian``'s formulation (unknowns θ and the RCM parameter λ, the 6-row task of
    tip and RCM errors, damped least squares, joints clamped) written on Pinocchio's FK and frame Jacobians,
    one arm, numpy."""

    def __init__(self, urdf="urdf/iiwa14.urdf", flange="iiwa_link_ee", tool_length=0.30, rcm=RCM, gain=1.0, damping=1e-6):
        import numpy as np
        import pinocchio as pin

        self.np, self.pin = np, pin
        self.model = pin.buildModelFromUrdf(str(ROOT / urdf))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(flange)
        self.tool = np.array([0.0, 0.0, tool_length])
        self.rcm, self.gain, self.damping = np.asarray(rcm, dtype=float), gain, damping
        self.lower, self.upper = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()

    def points(self, q):
        """Flange and tip of θ (FK only)."""
        self.pin.framesForwardKinematics(self.model, self.data, q)
        placement = self.data.oMf[self.frame]
        return placement.translation.copy(), placement.translation + placement.rotation @ self.tool

    def tick(self, q, lam, x_ref):
        np = self.np
        flange, tip, j_flange, j_tip = tool_jacobians(self.model, self.data, self.frame, self.tool, q)
        tool = tip - flange
        extended = np.zeros((6, q.shape[0] + 1))
        extended[:3, :-1] = j_tip
        extended[3:, :-1] = j_flange + lam * (j_tip - j_flange)
        extended[3:, -1] = tool
        error = self.gain * np.concatenate([x_ref - tip, self.rcm - (flange + lam * tool)])
        step = extended.T @ np.linalg.solve(extended @ extended.T + self.damping * np.eye(6), error)
        return np.clip(q + step[:-1], self.lower, self.upper), float(np.clip(lam + step[-1], 0.0, 1.0))


def _pinocchio_tick() -> dict | None:
    """The Pinocchio peer as a tick configuration (None, with a line, where ``pin`` is not installed)."""
    try:
        peer = PinocchioRCMJacobian()
    except ImportError:
        print("tick  pinocchio_rcm_jacobian: skipped (pip install pin)", flush=True)
        return None
    np = peer.np
    q = np.array(HOME)
    x_ref = np.array((0.58, 0.01, 0.25))
    box = [q, 0.5]

    def run(n):
        lat = []
        for _ in range(n):
            t = time.perf_counter()
            box[0], box[1] = peer.tick(box[0], box[1], x_ref)
            lat.append((time.perf_counter() - t) * 1e6)
        return lat

    run(20)
    return {
        "row": {"cell": "pinocchio_rcm_jacobian", "backend": "pinocchio", "compiled": False, "iterations": 1, "pairs": 0, "rng": ""},
        "run": run,
    }


def _qp_tick(kin) -> dict:
    """The constrained peer's tick (``controller=qp_vfi`` at its defaults, the default scene): linearise on
    pytorch-kinematics, build the QP, solve it with DAQP, one arm."""
    cell = QPVFIController(kin, torch.tensor(RCM, dtype=kin.lower.dtype), damping=1e-6, incision_bound=0.001, incision_radius=0.005)
    box = list(_ready_state(cell, 1))
    for _ in range(5):
        box[0], _ = cell(box[0], box[1])

    def run(n):
        lat = []
        for _ in range(n):
            t = time.perf_counter()
            box[0], _ = cell(box[0], box[1])
            lat.append((time.perf_counter() - t) * 1e6)
        return lat

    return {"row": {"cell": "qp_vfi", "backend": "torch+daqp", "compiled": False, "iterations": 1, "pairs": 0, "rng": ""}, "run": run}


def _pinocchio_qp_tick(kin) -> dict | None:
    """The same QP on Pinocchio's kinematics (``baornn_torch.qp.pinocchio``; the same step as the torch
    controller's to 1e-9 rad, tests/test_qp_vfi.py): None, with a line, where ``pin`` is not installed."""
    try:
        from baornn_torch.qp.pinocchio import PinocchioQPVFI

        peer = PinocchioQPVFI("urdf/iiwa14.urdf", kin.end_link, kin.tool_length, RCM, incision_bound=0.001).match_geometry(kin)
    except ImportError:
        print("tick  pinocchio_qp_vfi: skipped (pip install pin)", flush=True)
        return None
    np = __import__("numpy")
    q = np.array(HOME)
    x_ref = np.array((0.58, 0.01, 0.25))
    reach = kin.velocity_limit.numpy() * 0.01  # the 10 ms step's velocity box, as the harness gives it
    box = [q]

    def tick():
        step, _ = peer.step(box[0], x_ref, (box[0] - reach, box[0] + reach))
        box[0] = np.clip(box[0] + step, peer.lower, peer.upper)

    def run(n):
        lat = []
        for _ in range(n):
            t = time.perf_counter()
            tick()
            lat.append((time.perf_counter() - t) * 1e6)
        return lat

    run(20)
    return {
        "row": {"cell": "pinocchio_qp_vfi", "backend": "pinocchio+daqp", "compiled": False, "iterations": 1, "pairs": 0, "rng": ""},
        "run": run,
    }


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
        state, _ = settle(settling(kin, rcm), torch.tensor(HOME, dtype=torch.float64)[None], path.start(rcm))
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
        "time": dt.datetime.now().isoformat(timespec="seconds"),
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


def _scene(name, rcm, tool, radius, scale) -> dict:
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
                {**plus, "pairs": 1, "variant": "pairs=1"},
                {**plus, "adaptive_step": False, "variant": "adaptive_step off"},
                {**plus, "predictive": False, "self_motion_filter": False, "lead_in": 0, "variant": "predictive off"},
                *({**plus, **variant} for variant in PER_STEP_VARIANTS),
                {**plus, "limit_avoidance": 0.0, "variant": "limit_avoidance off"},
                # smaller budgets that fit the real-time tick
                {**plus, "pairs": 8, "iterations": 5, "variant": "P=8 K=5"},
                {**plus, "pairs": 16, "iterations": 5, "variant": "P=16 K=5"},
            ]
            specs += [{**plus, **_scene(*scene)} for scene in OTHER_SCENES]
            if trajectory == "circle":  # the hard scene (its path near joint 6's limit) shows what the new switches buy
                specs += [{**plus, **_scene(*OTHER_SCENES[-1]), **variant} for variant in PER_STEP_VARIANTS]
    return specs


def _run_spec(spec: dict, steps: int, seeds: int) -> dict:
    from baornn_torch.rollout import Recorder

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
        cell = QPVFIController(kin, rcm, damping=1e-6, incision_bound=0.001, incision_radius=0.005)
    else:
        cell = ExtendedJacobianRCM(kin, rcm, damping=1e-6)
    # a spec with a seed seeds the settling cell alike (else the settling cell keeps its own default seed)
    settle_cell = presets.settling(kin, rcm, seed=spec["seed"]) if "seed" in spec else None
    net = UnrolledNetwork(cell, iterations_per_step=spec["iterations"], settle_cell=settle_cell)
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


#: BAORNN+'s accuracy targets (issue 5): tracking RMS, tracking max, RCM max [mm]
TARGETS_MM = {"tracking_rms_mm": 0.005, "tracking_max_mm": 0.02, "rcm_max_mm": 0.01}
#: the seed study's budgets (P, K): the preset's, and one that fits the 1 ms tick
SEED_STUDY_BUDGETS = ((64, 10), (16, 5))


def seed_study(cell_seeds=range(8), trials: int = 8, budgets=SEED_STUDY_BUDGETS) -> list[dict]:
    """BAORNN+ over cell seeds on every scene and path, at the preset's budget and a tick-sized one.

    The accuracy table's maxima are tail figures of one seed's trials; this gives each (scene, path,
    budget) 8 cell seeds of 8 trials (the settling cell seeded alike), 64 runs of the path in all.
    """
    scenes = [dict(scene="default")] + [_scene(*scene) for scene in OTHER_SCENES]
    rows = []
    for pairs, k in budgets:
        for scene in scenes:
            for trajectory in ("circle", "line"):
                for seed in cell_seeds:
                    spec = dict(
                        controller="baornn_plus",
                        trajectory=trajectory,
                        rcm_weight=2.5,
                        **{**PLUS, "pairs": pairs, "iterations": k},
                        **scene,
                        seed=seed,
                    )
                    row = _run_spec(spec, 1000, trials)
                    rows.append(row)
                    print(
                        f"seed  P={pairs} K={k} {scene['scene'][:14]:14s} {trajectory:6s} seed={seed}: track rms {row['tracking_rms_mm']:.4f}"
                        f" max {row['tracking_max_mm']:.4f} | rcm max {row['rcm_max_mm']:.4f} mm",
                        flush=True,
                    )
    return rows


def seed_summary(rows: list[dict]) -> list[dict]:
    """Per (scene, path, P, K): the worst over the cell seeds of each target figure, and whether it is met."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["trajectory"], r["pairs"], r["iterations_per_step"]), []).append(r)
    out = []
    for (scene, trajectory, pairs, k), group in groups.items():
        worst = {key: max(r[key] for r in group) for key in TARGETS_MM}
        out.append(
            {
                "scene": scene,
                "trajectory": trajectory,
                "pairs": pairs,
                "iterations_per_step": k,
                "cell_seeds": len(group),
                "trials": sum(r["seeds"] for r in group),
                **worst,
                "meets_targets": all(worst[key] <= TARGETS_MM[key] for key in TARGETS_MM),
            }
        )
    return out


#: ``--controllers``: the controller names whose accuracy, plant and scenario rows run (None: all)
CONTROLLERS: set[str] | None = None
CASES: list[str] | None = None  # --cases: only the rows whose case contains one of these words


def _wanted(label: str, case: str = "") -> bool:
    """Whether a row's controller (its label's first word: ``baornn_plus P=16 K=5`` is ``baornn_plus``) is asked
    for, and its case (``--cases``: a row whose case contains one of the words)."""
    return (CONTROLLERS is None or label.split()[0] in CONTROLLERS) and (CASES is None or any(word in case for word in CASES))


def accuracy_table(steps, seeds, baornn_iterations, quick=False, tiny=False, plus_seeds=None) -> list[dict]:
    rows = []
    try:
        for trajectory in ("circle", "line") if _wanted("pinocchio_rcm_jacobian") else ():
            rows.append(pinocchio_accuracy(steps if tiny else 1000, trajectory))
            r = rows[-1]
            print(
                f"acc   pinocchio_rcm_jacobian {trajectory:6s}: track rms {r['tracking_rms_mm']:.4f} max {r['tracking_max_mm']:.4f} | "
                f"rcm max {r['rcm_max_mm']:.4f} mm | {r['us_per_step']:.0f} us/step",
                flush=True,
            )
    except ImportError:
        print("acc   pinocchio_rcm_jacobian: skipped (pip install pin)", flush=True)
    for spec in (spec for spec in _specs(quick, tiny, baornn_iterations) if _wanted(spec["controller"])):
        n = plus_seeds if (plus_seeds and spec["controller"] == "baornn_plus") else seeds
        plus_steps = steps if tiny else 1000  # BAORNN+'s targets are stated at 1000 steps per path
        try:
            row = _run_spec(spec, plus_steps if spec["controller"] == "baornn_plus" else steps, n)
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
        row["time"] = dt.datetime.now().isoformat(timespec="seconds")
        rows.append(row)
        label = f"{row['controller']}{'[' + row['variant'] + ']' if row['variant'] else ''}"
        print(
            f"acc   {label:32s} {row['scene'][:14]:14s} {row['trajectory']:6s} L={row['rcm_weight']:3.1f} K={row['iterations_per_step']:2d}: "
            f"track rms {row['tracking_rms_mm']:.4f} max {row['tracking_max_mm']:.4f} | rcm rms {row['rcm_rms_mm']:.4f} max {row['rcm_max_mm']:.4f} mm | "
            f"{row['us_per_step']:.0f} us/step",
            flush=True,
        )
    return rows


#: plant rows: (label, overrides). Every row runs `baornn` itself (the Hydra app's run(cfg), fused backend,
#: one trial, seed 0, 1000 control steps unless the overrides say otherwise), errors measured on the
#: simulated arm. "plant=kinematic" rows are the same controller on the ideal plant, for comparison.
PLANT_CONTROLLERS = {
    "baornn_plus": ["controller=baornn_plus"],
    "baornn_plus P=16 K=5": ["controller=baornn_plus", "controller.pairs=16", "controller.iterations_per_step=5"],
    "rcm_jacobian": ["controller=rcm_jacobian"],
    "qp_vfi": ["controller=qp_vfi"],
    "jmpi": ["controller=jmpi"],
    "baornn (paper, Λ=2.5, K=30)": ["controller=baornn", "controller.rcm_weight=2.5", "controller.iterations_per_step=30"],
}


def _plant_specs(quick: bool, tiny: bool) -> list[tuple[str, str, list[str]]]:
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
                specs.append((name, "closed loop, feedback=invert", base + ["plant=mujoco", "plant.feedback=invert"]))
                specs.append((name, "open-loop replay", base + ["plant=mujoco", "plant.feedback=none"]))
                specs.append((name, "payload error 0.3 kg", base + ["plant=mujoco", "plant.payload_error=0.3"]))
                specs.append(
                    (name, "payload error 0.3 kg, open loop", base + ["plant=mujoco", "plant.payload_error=0.3", "plant.feedback=none"])
                )
                specs.append(
                    (
                        name,
                        "payload error 0.3 kg, feedback=invert",
                        base + ["plant=mujoco", "plant.payload_error=0.3", "plant.feedback=invert"],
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
                "noise 1e-5 rad, latency 2, feedback=invert",
                base + ["plant.sensor_noise=1e-5", "plant.latency_cycles=2", "plant.feedback=invert"],
            ),
            (name, "dt=0.002 (94 mm/s), feedback=invert", base + ["dt=0.002", "plant.feedback=invert"]),
            (name, "feedback=rebase", base + ["plant.feedback=rebase"]),
        ]
    specs += _third_party_specs()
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
            (name, "pybullet_data iiwa, 2 trials, seed 6, open loop", base + ["plant.feedback=none"]),
        ]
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


def _run_app(overrides: list[str]):
    """One `baornn` run through the app's run(cfg) in a temporary directory → (cfg, its metrics), or (cfg, the
    one-line error of a run the app refused or stopped)."""
    import tempfile

    from hydra import compose, initialize_config_dir

    from baornn_torch.app import run
    from baornn_torch.config import register_configs

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
        cfg = compose(config_name="config", overrides=overrides)
    with tempfile.TemporaryDirectory() as out, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return cfg, run(cfg, output_dir=out)
        except BAORNNError as exc:
            return cfg, str(exc)


def plant_table(quick: bool = False, tiny: bool = False) -> list[dict]:
    """The plant rows: each a `baornn` run through the app's run(cfg), on the plant its overrides name."""
    rows = []
    for name, case, overrides in (spec for spec in _plant_specs(quick, tiny) if _wanted(spec[0], spec[1])):
        overrides = ["kinematics.backend=fused", "logging.tensorboard=false", "logging.figures=false", "logging.progress=false", *overrides]
        cfg, metrics = _run_app(overrides)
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
            "time": dt.datetime.now().isoformat(timespec="seconds"),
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


#: scenario rows (issue 21): every clinical preset × these controllers × both plants
SCENARIOS = ("clinical_spiral", "clinical_breathing", "clinical_anatomy", "clinical_fixture", "clinical_all")
SCENARIO_CONTROLLERS = (
    "baornn_plus + model robot",
    "baornn_plus + model robot P=16 K=5",
    "baornn (paper, Λ=2.5, K=30)",
    "rcm_jacobian",
    "qp_vfi",
)
#: scenario-only controllers: BAORNN+ as the clinical presets run it (with its model robot), and with one part off
SCENARIO_VARIANTS = {
    "baornn_plus + model robot": ["controller=baornn_plus_model_robot"],
    "baornn_plus + model robot P=16 K=5": ["controller=baornn_plus_model_robot", "controller.pairs=16", "controller.iterations_per_step=5"],
    "baornn_plus zone_self_motion off": ["controller=baornn_plus_model_robot", "controller.zone_self_motion=false"],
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


def scenario_table(quick: bool = False, tiny: bool = False) -> list[dict]:
    """The clinical presets, each a `baornn` run through run(cfg) on the kinematic and the MuJoCo plant (dt = 0.01 s)."""
    if tiny:
        specs = [("clinical_fixture", "rcm_jacobian", "kinematic", ["steps=40"])]
    elif quick:
        specs = [
            (preset, name, "kinematic", [])
            for preset in ("clinical_breathing", "clinical_fixture")
            for name in ("baornn_plus + model robot P=16 K=5", "rcm_jacobian", "qp_vfi")
        ]
    else:
        specs = [(preset, name, plant, []) for preset in SCENARIOS for name in SCENARIO_CONTROLLERS for plant in ("kinematic", "mujoco")]
        specs += [
            (preset, name, "mujoco, feedback=compensate", [])  # the plant's default; the presets' own is invert
            for preset in SCENARIOS
            for name in ("baornn_plus + model robot", "rcm_jacobian")
        ]
        # what the model robot buys (BAORNN+'s own preset, without it), and the zone-aware self-motion where
        # there are zones outside the body
        specs += [(preset, "baornn_plus", plant, []) for preset in SCENARIOS for plant in ("kinematic", "mujoco")]
        specs += [
            (preset, "baornn_plus zone_self_motion off", plant, [])
            for preset in ("clinical_anatomy", "clinical_all")
            for plant in ("kinematic", "mujoco")
        ]
    rows = []
    for preset, name, plant, extra in (spec for spec in specs if _wanted(spec[1], f"{spec[0]} {spec[2]}")):
        feedback = [f"plant.{plant.split(', ')[1]}"] if ", feedback=" in plant else []
        overrides = [
            f"experiment={preset}",
            *{**PLANT_CONTROLLERS, **SCENARIO_VARIANTS}[name],
            f"plant={plant.split(',')[0]}",
            "dt=0.01",
            "kinematics.backend=fused",
            "logging.tensorboard=false",
            "logging.figures=false",
            "logging.progress=false",
            *feedback,
            *extra,
        ]
        cfg, metrics = _run_app(overrides)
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
            "time": dt.datetime.now().isoformat(timespec="seconds"),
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


#: fault rows (issue 23): each fault mid-path (t = 3 s) on the default circle, closed loop, dt = 0.01 s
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


def fault_table(quick: bool = False, tiny: bool = False) -> list[dict]:
    """Each fault × controller: a `baornn` run through run(cfg) on the MuJoCo plant with that one fault."""
    if tiny:
        specs = [("rcm_jacobian", "encoder spike", "{kind:encoder_spike,at:0.1,joint:2,value:0.01}", ["steps=20"])]
    elif quick:
        specs = [("rcm_jacobian", case, FAULT_CASES[case], []) for case in ("push 30 N on link 4 for 0.2 s, +y", "five lost commands")]
    else:
        specs = [(name, case, fault, []) for name in FAULT_CONTROLLERS for case, fault in FAULT_CASES.items()]
    rows = []
    for name, case, fault, extra in (spec for spec in specs if _wanted(spec[0], spec[1])):
        overrides = [
            *PLANT_CONTROLLERS[name],
            "plant=mujoco",
            f"plant.faults=[{fault}]",
            "kinematics.backend=fused",
            "logging.tensorboard=false",
            "logging.figures=false",
            "logging.progress=false",
            *extra,
        ]
        cfg, metrics = _run_app(overrides)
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
            "time": dt.datetime.now().isoformat(timespec="seconds"),
            **{k: record.get(k) for k in FAULT_KEYS},
            "incision_violation_steps": metrics["incision_violation_steps"],
            "false_alarms": metrics["fault_false_alarms"],
            "tracking_rms_mm": metrics["tracking_rms_mm"],
            "rest_feasible": [lock.get("rest_feasible") for lock in locks],
            "wall_s": metrics["wall_s"],
        }
        rows.append(row)
        print(
            f"fault {name:14s} {case:42s}: detected {row['detected']} ({_number(row['latency_ms'], '.0f')} ms, {row['classified_as']}) | "
            f"d_perp max {row['d_perp_max_mm']:.3f} mm | recovered {row['recovered']} ({row['recovery_s']}) | {row['wall_s']:.1f} s",
            flush=True,
        )
    return rows


#: plan rows: the reach map's targets (75 around the default port) and the port map's (64)
REACH_GRID = dict(center=(0.55, 0.0, 0.25), size=(0.12, 0.12, 0.08), n=(5, 5, 3))
PORT_TARGETS = dict(center=(0.55, 0.0, 0.25), size=(0.09, 0.09, 0.06), n=(4, 4, 4))
#: the issue's infeasible scene: joint 6 would need more than its 120° on part of the circle
INFEASIBLE = ["scene.rcm_point=[0.60,-0.10,0.40]", "scene.tip_length=0.35", "trajectory.radius=0.04"]


def _scene_overrides(rcm, tool, radius, line_scale) -> dict:
    line = [
        f"trajectory.start_offset=[{-0.04 * line_scale},{-0.03 * line_scale},-0.10]",
        f"trajectory.end_offset=[{0.04 * line_scale},{0.03 * line_scale},-0.10]",
    ]
    base = [f"scene.rcm_point=[{rcm[0]},{rcm[1]},{rcm[2]}]", f"scene.tip_length={tool}"]
    return {"circle": base + [f"trajectory.radius={radius}"], "line": base + ["trajectory=line", *line]}


def _drake_peer(kin):
    """Drake's IK on the planner's arm, or None (with a line saying so) where pydrake is not installed."""
    try:
        from baornn_torch.planning.drake_peer import DrakeReach

        return DrakeReach("urdf/iiwa14.urdf", copy.deepcopy(kin).cpu())
    except BAORNNError as error:
        print(f"plan: {error}: the Drake peer's columns are left out", flush=True)
        return None


def plan_table(quick: bool = False, tiny: bool = False, device: str = "cpu") -> list[dict]:
    """The plan rows (issue 14): reach map and port map wall times, agreement with the extended-Jacobian
    peer, how often a default "no" is overturned by a 4× larger search, and the pre-flight check of every
    bench scene and of the infeasible one."""
    import subprocess

    from baornn_torch.planning import ReachOptions, search_reach
    from baornn_torch.planning.peer import jacobian_reach
    from baornn_torch.planning.sets import port_disc, target_grid

    dtype = torch.float64
    kin = build_kinematics("urdf/iiwa14.urdf", backend="fused", tool_length=0.30, dtype=dtype, device=device)
    home = torch.tensor(HOME, dtype=dtype, device=device)
    rcm = torch.tensor(RCM, dtype=dtype, device=device)
    options = ReachOptions()
    drake = _drake_peer(kin)
    rows = []
    grid = dict(REACH_GRID, n=(2, 2, 2)) if tiny else REACH_GRID
    targets = target_grid(**grid).to(device)
    search_reach(kin, rcm, targets[:2], home, options)  # the first call's one-off costs (allocator, thread pool) out of the timing
    n_ports = 4 if tiny else 16 if quick else 1024
    port_targets = target_grid(**(dict(PORT_TARGETS, n=(2, 2, 2)) if tiny else PORT_TARGETS)).to(device)
    ports, _ = port_disc(RCM, (0.0, 0.0, 1.0), 0.05, n_ports, dtype=dtype, device=device)
    # Drake's IK on the reach map's targets and on a fixed random sample of the port map's pairs, scaled
    n_pairs = n_ports * len(port_targets)
    sample = torch.randperm(n_pairs, generator=torch.Generator().manual_seed(0))[: min(n_pairs, 8 if tiny else 64 if quick else 512)]
    sample_pairs = [(int(k) // len(port_targets), int(k) % len(port_targets)) for k in sample]
    if drake is not None:
        drake_reach = drake.solve(rcm, targets, home, starts=options.starts)
        drake_ports = drake.solve(ports, port_targets, home, starts=options.starts, pairs=sample_pairs)
        print(
            f"plan Drake ({drake.solver_name}): reach map {drake_reach.wall_s:.3f} s, {len(sample_pairs)} port-map pairs "
            f"{drake_ports.wall_s:.2f} s",
            flush=True,
        )
    # each change measured in the same run: the model robot without the S-R-S proofs, then with them
    for variant, variant_options in (("model robot, no proofs", ReachOptions(proofs=False)), ("model robot + S-R-S proofs", options)):
        t = time.perf_counter()
        reach = search_reach(kin, rcm, targets, home, variant_options)
        wall = time.perf_counter() - t
        row = {
            "kind": "reach_map",
            "variant": variant,
            "device": device,
            "ports": 1,
            "targets": len(targets),
            "starts": variant_options.starts,
            "iterations": variant_options.iterations,
            "reachable": int(reach.reachable.sum()),
            "proven": int(reach.proven.sum()),
            "wall_s": wall,
            "target_s": 0.2,
        }
        if drake is not None:
            row.update(
                drake_solver=drake_reach.solver,
                drake_starts=options.starts,
                drake_wall_s=drake_reach.wall_s,
                drake_reachable=int(drake_reach.reachable.sum()),
                drake_agreement=float((drake_reach.reachable == reach.reachable.cpu()).double().mean()),
                speedup=drake_reach.wall_s / wall,
                target_speedup=5,
            )
        rows.append(row)
        print(
            f"plan reach map ({variant}): {row['reachable']}/{len(targets)} reachable ({row['proven']} proven no) in {wall:.3f} s"
            + (f"; Drake {row['drake_wall_s']:.3f} s, agreement {row['drake_agreement']:.3f}" if "drake_wall_s" in row else ""),
            flush=True,
        )
        t = time.perf_counter()
        port_map = search_reach(kin, ports, port_targets, home, variant_options)
        wall = time.perf_counter() - t
        fraction = port_map.reachable.to(dtype).mean(1)
        row = {
            "kind": "port_map",
            "variant": variant,
            "device": device,
            "ports": n_ports,
            "targets": len(port_targets),
            "starts": variant_options.starts,
            "iterations": variant_options.iterations,
            "reachable": int(port_map.reachable.sum()),
            "proven": int(port_map.proven.sum()),
            "best_fraction": float(fraction.max()),
            "worst_fraction": float(fraction.min()),
            "wall_s": wall,
            "target_s": 30 if n_ports == 1024 else None,
        }
        if drake is not None:
            agree = sum(bool(drake_ports.reachable[i, j]) == bool(port_map.reachable[i, j]) for i, j in sample_pairs)
            scaled = drake_ports.wall_s * n_pairs / len(sample_pairs)
            row.update(
                drake_solver=drake_ports.solver,
                drake_starts=options.starts,
                drake_sample_pairs=len(sample_pairs),
                drake_sample_wall_s=drake_ports.wall_s,
                drake_sample_reachable=int(sum(bool(drake_ports.reachable[i, j]) for i, j in sample_pairs)),
                ours_sample_reachable=int(sum(bool(port_map.reachable[i, j]) for i, j in sample_pairs)),
                drake_scaled_wall_s=scaled,
                drake_agreement=agree / len(sample_pairs),
                speedup=scaled / wall,
                target_speedup=10,
            )
        rows.append(row)
        print(
            f"plan port map ({variant}): {n_ports} ports × {len(port_targets)} targets in {wall:.2f} s"
            + (
                f"; Drake {row['drake_sample_wall_s']:.2f} s on {row['drake_sample_pairs']} pairs (scaled {row['drake_scaled_wall_s']:.1f} s), "
                f"agreement {row['drake_agreement']:.3f}"
                if "drake_scaled_wall_s" in row
                else ""
            ),
            flush=True,
        )

    # the same pairs decided by the peer and by a 4× larger search of our own
    n_check = 1 if tiny or quick else 8
    check_ports, _ = port_disc(RCM, (0.0, 0.0, 1.0), 0.05, n_check, dtype=dtype, device=device)
    check_ports = torch.cat([rcm[None], check_ports[: n_check - 1]])
    ours = search_reach(kin, check_ports, targets, home, options)
    # --quick leaves the larger search out (it alone would take a fifth of --quick's budget)
    larger_options = ReachOptions(starts=4 * options.starts, iterations=4 * options.iterations, seed=1, proofs=False)
    larger = None if quick else search_reach(kin, check_ports, targets, home, larger_options)
    peer_starts = 8 if tiny else 32 if quick else 64
    pk_kin = build_kinematics("urdf/iiwa14.urdf", backend="pk", tool_length=0.30, dtype=dtype, device=device)
    disagreements, agree, overturned = [], 0, []
    t = time.perf_counter()
    for i, port in enumerate(check_ports):
        peer = jacobian_reach(pk_kin, port, targets, starts=peer_starts, iterations=200, home=home)
        for j in range(len(targets)):
            a, b = bool(ours.reachable[i, j]), bool(peer.reachable[j])
            agree += a == b
            if a != b:
                disagreements.append(
                    {
                        "port": port.tolist(),
                        "target": targets[j].tolist(),
                        "baornn": a,
                        "jacobian": b,
                        "baornn_tip_mm": float(ours.tip_error[i, j]) * 1e3,
                        "baornn_d_perp_mm": float(ours.d_perp[i, j]) * 1e3,
                        "jacobian_tip_mm": float(peer.tip_error[j]) * 1e3,
                        "jacobian_d_perp_mm": float(peer.d_perp[j]) * 1e3,
                    }
                )
            if larger is not None and not a and bool(larger.reachable[i, j]):
                overturned.append({"port": port.tolist(), "target": targets[j].tolist(), "tip_mm": float(ours.tip_error[i, j]) * 1e3})
    pairs = len(check_ports) * len(targets)
    rows.append(
        {
            "kind": "agreement",
            "peer": "rcm_jacobian (extended Jacobian, DLS, gain 0.5, 200 iterations)",
            "peer_starts": peer_starts,
            "starts": options.starts,
            "pairs": pairs,
            "agree": agree,
            "agreement": agree / pairs,
            "disagreements": disagreements,
            "peer_wall_s": time.perf_counter() - t,
        }
    )
    no = int((~ours.reachable).sum())
    if larger is not None:
        rows.append(
            {
                "kind": "no_check",
                "pairs": pairs,
                "no": no,
                "proven": int(ours.proven.sum()),
                "larger_starts": larger_options.starts,
                "larger_iterations": larger_options.iterations,
                "larger_proofs": False,
                "overturned": len(overturned),
                "overturned_pairs": overturned,
            }
        )
    print(
        f"plan agreement with the Jacobian peer: {agree}/{pairs}; 'no's overturned by a 4x search: "
        f"{'not run' if larger is None else f'{len(overturned)}/{no}'}",
        flush=True,
    )

    # the pre-flight check of each bench scene, as a run does it, and the CLI's refusal of the infeasible scene
    from hydra import compose, initialize_config_dir

    from baornn_torch.app import build_experiment, preflight
    from baornn_torch.config import register_configs

    register_configs()
    scenes = {"default": _scene_overrides(RCM, 0.30, 0.03, 1.0)}
    scenes.update({name: _scene_overrides(rcm_, tool, radius, scale) for name, rcm_, tool, radius, scale in OTHER_SCENES})
    cases = [(name, path, overrides) for name, paths in scenes.items() for path, overrides in paths.items()]
    cases.append(("rcm(0.60,-0.10,0.40) tool 0.35 r 0.04 (infeasible)", "circle", INFEASIBLE))
    if tiny or quick:
        cases = cases[:1] + ([] if tiny else cases[-1:])
    for name, path, overrides in cases:
        with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
            cfg = compose(config_name="config", overrides=[*overrides, "steps=100" if tiny else "steps=1000"])
        t = time.perf_counter()
        record = preflight(cfg, build_experiment(cfg))
        rows.append(
            {
                "kind": "feasibility",
                "scene": name,
                "trajectory": path,
                "feasible": record["feasible"],
                "checked": record["checked"],
                "points": record["points"],
                "wall_s": time.perf_counter() - t,
                "reason": record.get("reason", ""),
            }
        )
        print(
            f"plan feasibility {name} {path}: {'feasible' if record['feasible'] else 'refused'} in {rows[-1]['wall_s']:.3f} s", flush=True
        )
    if not (tiny or quick):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        t = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "run.py"), *INFEASIBLE, "hydra.run.dir=outputs/bench/refused"],
            capture_output=True,
            text=True,
            env=env,
            cwd=ROOT,
        )
        line = next((x for x in proc.stderr.splitlines() if x.startswith("baornn: error:")), proc.stderr.strip()[-300:])
        rows.append(
            {
                "kind": "refusal_cli",
                "scene": cases[-1][0],
                "exit_code": proc.returncode,
                "line": line,
                "wall_s": time.perf_counter() - t,
                "target_s": 10,
            }
        )
        print(f"plan refusal through the CLI: exit {proc.returncode} in {rows[-1]['wall_s']:.1f} s", flush=True)
    return rows


def _number(value, spec: str) -> str:
    """A table cell: ``value`` formatted, or – where there is none."""
    return "–" if value is None else format(value, spec)


def _mm(value) -> str:
    """An error in mm: four decimals, or two significant figures where those would show 0.0000."""
    if value is None:
        return "–"
    return format(value, ".4f") if value == 0 or abs(value) >= 5e-5 else format(value, ".1e")


def markdown(result: dict) -> str:
    m = result["machine"]
    out = [
        f"# baornn_torch benchmark, {result['date']}",
        "",
        f"{m['cpu']}, {m['cores']} cores, torch {m['torch']}, quick={result['quick']}, commit {result.get('commit', 'not recorded')}",
        "",
    ]
    out += [
        "## Accuracy (mm)",
        "",
        "| controller | variant | scene | path | Λ | K | P | seeds | steps | tracking RMS | tracking max | RCM RMS | RCM max | incision viol. | µs/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["accuracy"]:
        if "error" in r:
            out.append(f"| {r['controller']} | {r['variant']} | {r['scene']} | {r['trajectory']} | failed: {r['error']} |")
            continue
        out.append(
            f"| {r['controller']} | {r['variant']} | {r['scene']} | {r['trajectory']} | {r['rcm_weight']:g} | {r['iterations_per_step']} | {r['pairs']} | {r['seeds']} | {r['steps']} | {r['tracking_rms_mm']:.4f} | {r['tracking_max_mm']:.4f} | {r['rcm_rms_mm']:.4f} | {r['rcm_max_mm']:.4f} | {r['incision_violation_steps']} | {r['us_per_step']:.0f} |"
        )
    if result.get("seed_study"):
        out += [
            "",
            "## BAORNN+ over cell seeds (8 trials each; the worst seed's figures, mm)",
            "",
            "| scene | path | P | K | cell seeds | trials | tracking RMS | tracking max | RCM max | targets met |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in seed_summary(result["seed_study"]):
            out.append(
                f"| {r['scene']} | {r['trajectory']} | {r['pairs']} | {r['iterations_per_step']} | {r['cell_seeds']} | {r['trials']} | "
                f"{r['tracking_rms_mm']:.4f} | {r['tracking_max_mm']:.4f} | {r['rcm_max_mm']:.4f} | {'yes' if r['meets_targets'] else 'no'} |"
            )
        out += [
            "",
            "Per seed:",
            "",
            "| scene | path | P | K | cell seed | tracking RMS | tracking max | RCM max |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in result["seed_study"]:
            out.append(
                f"| {r['scene']} | {r['trajectory']} | {r['pairs']} | {r['iterations_per_step']} | {r['cell_seed']} | "
                f"{r['tracking_rms_mm']:.4f} | {r['tracking_max_mm']:.4f} | {r['rcm_max_mm']:.4f} |"
            )
    if result.get("plant"):
        out += [
            "",
            "## Physics in the loop (MuJoCo plant; errors of the simulated arm, mm)",
            "",
            "| controller | case | path | dt | tracking RMS | tracking max | RCM RMS | RCM max | peak torque / limit | saturated steps | servo lag max rad | "
            "clamped commands | largest offset rad | commands past the limits | real-time factor |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in result["plant"]:
            if "error" in r:
                out.append(f"| {r['controller']} | {r['case']} | failed: {r['error']} |")
                continue
            out.append(
                f"| {r['controller']} | {r['case']} | {r['trajectory']} | {r['dt']} | {r['tracking_rms_mm']:.4f} | {r['tracking_max_mm']:.4f} | "
                f"{r['rcm_rms_mm']:.4f} | {r['rcm_max_mm']:.4f} | {_number(r['peak_torque_fraction'], '.3f')} | "
                f"{_number(r['torque_saturated_physics_steps'], 'd')} | {_number(r['servo_lag_max_rad'], '.2e')} | "
                f"{_number(r.get('command_clamped_steps'), 'd')} | {_number(r.get('compensation_max_offset_rad'), '.2e')} | "
                f"{_number(r.get('command_limit_violations'), 'd')} | {_number(r['real_time_factor'], '.2f')} |"
            )
    if result.get("scenario"):
        out += [
            "",
            "## Clinical scenarios (issue 21; errors in mm; clearance of the executed arm, zones by name)",
            "",
            "| scenario | controller | plant | tracking RMS | tracking max | RCM max | incision viol. | clearance viol. | min clearance per zone | "
            "fixture steps | tracking max outside fixture | peak τ / limit | joint 2nd diff RMS |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in result["scenario"]:
            if "error" in r:
                out.append(f"| {r['scenario']} | {r['controller']} | {r['plant']} | failed: {r['error']} |")
                continue
            zones = ", ".join(f"{k} {v['min_clearance_mm']:.1f}" for k, v in (r.get("zones") or {}).items()) or "–"
            out.append(
                f"| {r['scenario']} | {r['controller']} | {r['plant']} | {_mm(r['tracking_rms_mm'])} | {_mm(r['tracking_max_mm'])} | "
                f"{_mm(r['rcm_max_mm'])} | {r['incision_violation_steps']} | {_number(r['clearance_violation_steps'], 'd')} | {zones} | "
                f"{_number(r['fixture_steps'], 'd')} | {_mm(r['tracking_max_outside_fixture_mm'])} | "
                f"{_number(r['peak_torque_fraction'], '.2f')} | {_number(r['joint_second_difference_rms'], '.2e')} |"
            )
    if result.get("fault"):
        out += [
            "",
            "## Faults in the loop (issue 23; default circle, MuJoCo plant, closed loop, dt = 0.01 s, the fault at t = 3 s; mm)",
            "",
            "| controller | fault | observable | detected | latency ms | classified as | d⊥ max (fault + 1 s) | tracking max (fault) | "
            "recovered ≤ 0.03 mm after | tracking RMS before / during | incision viol. | false alarms |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in result["fault"]:
            if "error" in r:
                out.append(f"| {r['controller']} | {r['fault']} | failed: {r['error']} |")
                continue
            recovered = "to the end" if r["recovered"] is None else f"{r['recovery_s']:.2f} s" if r["recovered"] else "no (> 1 s)"
            degrade = (
                "–" if r["tracking_rms_during_mm"] is None else f"{r['tracking_rms_before_mm']:.4f} / {r['tracking_rms_during_mm']:.4f}"
            )
            observable, latency = "yes" if r["observable"] else "no", _number(r["latency_ms"], ".0f")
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
    if result.get("plan"):
        out += ["", "## Planning (reachability through the incision; 16 starts per pair unless stated)", ""]
        for r in result["plan"]:
            kind = r["kind"]
            if kind in ("reach_map", "port_map"):
                extra = (
                    f"{r['reachable']} reachable"
                    if kind == "reach_map"
                    else f"best port {r['best_fraction'] * 100:.1f}%, worst {r['worst_fraction'] * 100:.1f}%"
                )
                extra += f", {r.get('proven', 0)} pairs proven unreachable before any search"
                target = f" (target ≤ {r['target_s']} s)" if r.get("target_s") else ""
                variant = f" [{r['variant']}]" if r.get("variant") else ""
                out.append(
                    f"- {kind.replace('_', ' ')}{variant}: {r['ports']} port(s) × {r['targets']} targets on {r['device']}: "
                    f"{r['wall_s']:.3f} s{target}; {extra}"
                )
                if "drake_wall_s" in r:
                    out.append(
                        f"  - Drake's IK ({r['drake_solver']}, {r['drake_starts']} starts) on the same targets: {r['drake_wall_s']:.3f} s, "
                        f"{r['drake_reachable']} reachable; agreement {r['drake_agreement'] * 100:.1f}%; "
                        f"baornn {r['speedup']:.1f}× faster (target ≥ {r['target_speedup']}×)"
                    )
                if "drake_scaled_wall_s" in r:
                    out.append(
                        f"  - Drake's IK ({r['drake_solver']}, {r['drake_starts']} starts) on a fixed random sample of {r['drake_sample_pairs']} "
                        f"pairs: {r['drake_sample_wall_s']:.2f} s ({r['drake_sample_reachable']} reachable; baornn says "
                        f"{r['ours_sample_reachable']}), scaled to all pairs {r['drake_scaled_wall_s']:.0f} s; agreement "
                        f"{r['drake_agreement'] * 100:.1f}%; baornn {r['speedup']:.0f}× faster (target ≥ {r['target_speedup']}×)"
                    )
            elif kind == "agreement":
                out.append(
                    f"- agreement with {r['peer']} from {r['peer_starts']} starts: {r['agree']} of {r['pairs']} pairs "
                    f"({r['agreement'] * 100:.1f}%)"
                )
                for d in r["disagreements"]:
                    out.append(
                        f"  - port {d['port']}, target {d['target']}: baornn {d['baornn']} (tip {d['baornn_tip_mm']:.4f} mm, "
                        f"d⊥ {d['baornn_d_perp_mm']:.4f} mm), jacobian {d['jacobian']} (tip {d['jacobian_tip_mm']:.4f} mm, "
                        f"d⊥ {d['jacobian_d_perp_mm']:.4f} mm)"
                    )
            elif kind == "no_check":
                out.append(
                    f"- 'no' verdicts overturned by a search with {r['larger_starts']} starts × {r['larger_iterations']} iterations"
                    f"{' and no proofs' if r.get('larger_proofs') is False else ''}: {r['overturned']} of {r['no']}"
                    + (f" ({r['proven']} of them proven)" if "proven" in r else "")
                )
            elif kind == "feasibility":
                verdict = "feasible" if r["feasible"] else f"refused: {r['reason']}"
                out.append(
                    f"- pre-flight check, {r['scene']} {r['trajectory']}: {verdict} ({r['checked']} of {r['points']} points checked, {r['wall_s']:.3f} s)"
                )
            elif kind == "refusal_cli":
                out.append(
                    f"- the CLI on the infeasible scene: exit {r['exit_code']} in {r['wall_s']:.1f} s (target ≤ {r['target_s']} s, "
                    f"process start included)"
                )
    out += [
        "",
        "## Speed of one BAORNN iteration (paper mode)",
        "",
        "| backend | compiled | rng | dtype | batch | µs/iteration | trial-iterations/s | FK µs | FK compiled | overhead |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["speed"]:
        out.append(
            f"| {r['backend']} | {r['compiled']} | {r.get('rng', 'generator')} | {r['dtype']} | {r['batch']} | {r['us_per_iteration']:.1f} | {r['trial_iterations_per_s']:.3g} | {r['fk_us']:.1f} | {r.get('fk_compiled', False)} | {r['overhead_ratio']:.2f} |"
        )
    out += [
        "",
        "## Control tick latency (one arm, batch 1, one thread; rounds interleaved: median p50, worst round's p99)",
        "",
        "| cell | backend | compiled | rng | K | pairs | p50 µs | p99 µs (worst round) | p99 µs (median round) | warm-up s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["tick"]:
        warmup = "" if r.get("warmup_s") is None else f"{r['warmup_s']:.1f}"
        out.append(
            f"| {r.get('cell', 'baornn')} | {r['backend']} | {r['compiled']} | {r.get('rng', 'generator')} | {r['iterations']} | {r['pairs']} | "
            f"{r['p50_us']:.0f} | {r['p99_us']:.0f} | {r.get('p99_median_us', r['p99_us']):.0f} | {warmup} |"
        )
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="baornn_torch benchmark")
    parser.add_argument("--quick", action="store_true", help="smaller sizes (4 minutes from a cold compile cache on 2 cores, 2.5 warm)")
    parser.add_argument("--tiny", action="store_true", help="minimal sizes, for the test suite")
    parser.add_argument("--out", type=Path, default=None, help="write every figure as JSON here")
    parser.add_argument("--device", default="cpu", help="where the plan rows' batches run (cpu or cuda)")
    parser.add_argument(
        "--skip", nargs="*", default=[], choices=["accuracy", "speed", "tick", "seeds", "plant", "plan", "scenario", "fault"]
    )
    parser.add_argument(
        "--controllers",
        nargs="*",
        default=None,
        help="only these controllers' accuracy, plant and scenario rows (e.g. qp_vfi); default: all",
    )
    parser.add_argument(
        "--cases",
        nargs="*",
        default=None,
        help="only the plant, scenario and fault rows whose case contains one of these words (a scenario row's case is its preset and plant: invert, clinical_anatomy)",
    )
    args = parser.parse_args(argv)
    global CONTROLLERS, CASES
    CONTROLLERS = None if args.controllers is None else set(args.controllers)
    CASES = None if args.cases is None else list(args.cases)
    os.chdir(ROOT)
    if args.tiny:
        sizes = dict(
            batches=(1, 4),
            repeats=2,
            dtypes=("float64",),
            compiled_batches=(),
            ticks=20,
            pairs=(1, 8),
            tick_compiled=(False,),
            steps=8,
            seeds=2,
            ks=(2,),
        )
    elif args.quick:
        # two compiled ticks (paper P=1 K=5, BAORNN+ P=16 K=5) beside the peer, fewer speed batches, three plant rows
        sizes = dict(
            batches=(1, 1024),
            repeats=3,
            dtypes=("float64",),
            compiled_batches=(),
            ticks=300,
            pairs=(1,),
            tick_compiled=(False, True),
            steps=200,
            seeds=2,
            ks=(5,),
            tick_extra=((16, 5),),
        )
    else:
        sizes = dict(
            batches=(1, 64, 1024, 4096),
            repeats=5,
            dtypes=("float32", "float64"),
            compiled_batches=(1, 1024, 4096),
            ticks=2000,
            pairs=(1, 8, 64),
            tick_compiled=(False, True),
            steps=1000,
            seeds=4,
            ks=(5, 20, 30),
            plus_seeds=8,
            tick_extra=((64, 10), (16, 5), (8, 5)),
        )
    started = time.perf_counter()
    result = {
        "date": dt.datetime.now().isoformat(timespec="seconds"),
        "quick": bool(args.quick or args.tiny),
        "machine": machine(),
        "commit": commit(),
        "accuracy": [],
        "speed": [],
        "tick": [],
    }
    if "speed" not in args.skip:
        result["speed"] = speed_table(("pk", "fused"), sizes["dtypes"], sizes["batches"], sizes["repeats"], sizes["compiled_batches"])
    if "tick" not in args.skip:
        result["tick"] = tick_table(
            ("pk", "fused"), sizes["pairs"], sizes["ticks"], compiled_options=sizes["tick_compiled"], extra=sizes.get("tick_extra", ())
        )
    if "accuracy" not in args.skip:
        result["accuracy"] = accuracy_table(
            sizes["steps"], sizes["seeds"], sizes["ks"], quick=args.quick, tiny=args.tiny, plus_seeds=sizes.get("plus_seeds")
        )
    if "plant" not in args.skip:
        result["plant"] = plant_table(quick=args.quick, tiny=args.tiny)
    if "scenario" not in args.skip:
        result["scenario"] = scenario_table(quick=args.quick, tiny=args.tiny)
    if "fault" not in args.skip:
        result["fault"] = fault_table(quick=args.quick, tiny=args.tiny)
    if "plan" not in args.skip:
        result["plan"] = plan_table(quick=args.quick, tiny=args.tiny, device=args.device)
    if not (args.quick or args.tiny) and "seeds" not in args.skip:
        result["seed_study"] = seed_study()
    result["wall_s"] = time.perf_counter() - started
    if args.out is not None:
        write_json(args.out, result)
    bench_dir = ROOT / "outputs" / "bench"
    bench_dir.mkdir(parents=True, exist_ok=True)
    text = markdown(result)
    (bench_dir / "latest.md").write_text(text)
    print(f"wrote {bench_dir / 'latest.md'}" + (f" and {args.out}" if args.out else "") + f" in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
