"""The control tick: one arm, batch 1, one thread, as a real-time controller would run it.

Rows {cell, variant, backend, compiled, iterations, pairs, p50_us, p99_us, p99_median_us, rounds, ticks, rng,
time, warmup_s}. Compiled ticks draw inside their graph. ``warmup_s``: the first 5 ticks, which build a
compiled tick's graphs (a cold or a warm compile cache, as the run found it). The configurations run
interleaved in rounds (A, B, C, A, B, C, ...): p50_us is the median of the rounds' p50, p99_us the worst
round's p99, ``rounds`` each round's figures and time. ``cell`` "baornn": K iterations of the paper's
cell with P pairs; "baornn_plus": the whole BAORNN+ tick, its per-step layer (curvature probe, shaped
antennae, filtered prediction, the model robot) and K iterations; "pinocchio_rcm_jacobian": the speed
peer, ``rcm_jacobian``'s extended-Jacobian tick written on Pinocchio's FK and frame Jacobians (numpy, one
thread); "qp_vfi" and "pinocchio_qp_vfi": the constrained peer on torch and on Pinocchio.
"""

from __future__ import annotations

import statistics
import time

import torch

from ..compiled import TICK_INDUCTOR_OPTIONS
from ..kinematics import build_kinematics
from ..qp import QPVFIController
from .common import HOME, RCM, make_cell, now, ready_state
from .peers import PinocchioRCMJacobian

NAME = "tick"
HEADING = "## Control tick latency"
#: BAORNN+'s real-time budget (P, K): the default preset's tick at it is the 1 kHz target's row
TICK_BUDGET = (16, 5)
#: BAORNN+ at the tick budget beside the default: (variant, ablation keywords, Inductor options or None)
PLUS_VARIANTS = (
    ("model_robot off", {"model_robot": False}, None),
    ("C++ wrapper", {"model_robot": True}, {**TICK_INDUCTOR_OPTIONS, "cpp_wrapper": True}),
)
SIZES = {
    "full": dict(ticks=2000, pairs=(1, 8, 64), compiled=(False, True), extra=((64, 10), TICK_BUDGET, (8, 5)), variants=PLUS_VARIANTS),
    "quick": dict(ticks=300, pairs=(1,), compiled=(False, True), extra=(TICK_BUDGET,), variants=()),
    "tiny": dict(ticks=20, pairs=(1, 8), compiled=(False,), extra=(), variants=()),
}


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    sizes = SIZES[mode]
    return tick_table(
        ("pk", "fused"),
        sizes["pairs"],
        sizes["ticks"],
        compiled_options=sizes["compiled"],
        extra=sizes["extra"],
        variants=sizes["variants"],
    )


def tick_table(backends, pairs_list, ticks, iterations=5, compiled_options=(False, True), extra=(), rounds=3, variants=()) -> list[dict]:
    """Tick latency rows, interleaved: every configuration is built (and compiled) first, then each round
    runs ``ticks`` ticks of each in turn (A, B, C, A, B, C, ...), so the shared machine treats them alike.
    A row reports the median over rounds of each round's p50 and the *worst* round's p99, with every
    round's figures. ``extra`` adds (pairs, iterations) budgets of the whole BAORNN+ tick (its per-step
    layer included), compiled on the fused backend, and ``variants`` (:data:`PLUS_VARIANTS`) more of it at
    :data:`TICK_BUDGET`. The Pinocchio peer (an extended-Jacobian RCM tick on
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
        failed = []
        for label, switches, options in variants:  # BAORNN+ at its tick budget: what the model robot costs, Inductor's C++ wrapper
            try:
                configs.append(_tick_config(fused, "fused", *TICK_BUDGET, True, plus=True, switches=switches, options=options, label=label))
            except Exception as exc:  # a build that fails (a compiler Inductor cannot drive, say) is a row with its error
                failed.append(
                    {
                        "cell": "baornn_plus",
                        "variant": label,
                        "pairs": TICK_BUDGET[0],
                        "iterations": TICK_BUDGET[1],
                        "error": str(exc)[:300],
                    }
                )
                print(f"tick  baornn_plus [{label}]: FAILED: {str(exc)[:300]}", flush=True)
        configs.append(_qp_tick(fused))
        for peer in (_pinocchio_tick(), _pinocchio_qp_tick(fused)):
            if peer is not None:
                configs.append(peer)
        per_round = [[] for _ in configs]
        for _ in range(rounds):
            for config, out in zip(configs, per_round, strict=True):
                lat = config["run"](ticks)
                lat.sort()
                out.append((lat[len(lat) // 2], lat[min(len(lat) - 1, int(0.99 * len(lat)))], now()))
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
        return rows + failed
    finally:
        torch.set_num_threads(threads)


def latencies(step):
    """``run(n)`` → the latencies [µs] of ``n`` calls of ``step()``."""

    def run(n):
        lat = []
        for _ in range(n):
            t = time.perf_counter()
            step()
            lat.append((time.perf_counter() - t) * 1e6)
        return lat

    return run


def _tick_config(kin, backend, pairs, iterations, compiled, plus, switches=None, options=None, label=None) -> dict:
    """One tick configuration, warmed up: its row fields and a ``run(n)`` → n latencies [µs] (``switches``:
    BAORNN+'s ablation keywords; ``options``: Inductor's, instead of the tick's own; ``label``: the row's variant)."""
    rng = "counter" if compiled else "generator"  # compiled: the draws join the tick's graph
    cell = make_cell(kin, pairs=pairs, rng=rng, plus=plus, **(switches or {}))
    if compiled:
        # BAORNN+'s per-step layer and the K iterations as one compiled graph
        cell.compile_tick(iterations, **({} if options is None else {"options": options}))
    box = list(ready_state(cell, 1))
    start = time.perf_counter()
    for _ in range(5):  # warm-up: a compiled tick builds its graph at the first call (BAORNN+'s once more at the second)
        box[0], _ = cell.tick(box[0], box[1], iterations)
    warmup_s = time.perf_counter() - start

    def step():  # BAORNN+'s prediction reads the last tick's motion from the state
        box[0], _ = cell.tick(box[0], box[1], iterations)

    run = latencies(step)

    name = "baornn_plus" if plus else "baornn"
    return {
        "row": {
            "cell": name,
            "backend": backend,
            "compiled": compiled,
            "iterations": iterations,
            "pairs": pairs,
            "rng": rng,
            "variant": label or "",
            "warmup_s": round(warmup_s, 2),
        },
        "run": run,
    }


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

    def step():
        box[0], box[1] = peer.tick(box[0], box[1], x_ref)

    run = latencies(step)

    run(20)
    return {
        "row": {"cell": "pinocchio_rcm_jacobian", "backend": "pinocchio", "compiled": False, "iterations": 1, "pairs": 0, "rng": ""},
        "run": run,
    }


def _qp_tick(kin) -> dict:
    """The constrained peer's tick (``controller=qp_vfi`` at its defaults, the default scene): linearise on
    pytorch-kinematics, build the QP, solve it with DAQP, one arm."""
    cell = QPVFIController(kin, torch.tensor(RCM, dtype=kin.lower.dtype), damping=1e-6, incision_bound=0.001, incision_radius=0.005)
    box = list(ready_state(cell, 1))
    for _ in range(5):
        box[0], _ = cell(box[0], box[1])

    def step():
        box[0], _ = cell(box[0], box[1])

    run = latencies(step)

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

    run = latencies(tick)

    run(20)
    return {
        "row": {"cell": "pinocchio_qp_vfi", "backend": "pinocchio+daqp", "compiled": False, "iterations": 1, "pairs": 0, "rng": ""},
        "run": run,
    }


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (one arm, batch 1, one thread; rounds interleaved: median p50, worst round's p99)",
        "",
        "| cell | variant | backend | compiled | rng | K | pairs | p50 µs | p99 µs (worst round) | p99 µs (median round) | warm-up s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['cell']} | {r['variant']} | failed: {r['error']} |")
            continue
        warmup = "" if r.get("warmup_s") is None else f"{r['warmup_s']:.1f}"
        out.append(
            f"| {r.get('cell', 'baornn')} | {r.get('variant', '')} | {r['backend']} | {r['compiled']} | {r.get('rng', 'generator')} | "
            f"{r['iterations']} | {r['pairs']} | {r['p50_us']:.0f} | {r['p99_us']:.0f} | {r.get('p99_median_us', r['p99_us']):.0f} | {warmup} |"
        )
    return out
