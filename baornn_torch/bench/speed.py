"""FK speed: one iteration of the paper's cell against the FK pass it needs, per backend, dtype and batch.

Rows {backend, compiled, dtype, batch, us_per_iteration, trial_iterations_per_s, fk_us, overhead_ratio,
fk_compiled, rng}. fk_us is the FK pass one iteration needs (2B poses), timed in the same process,
interleaved with the cell; for a compiled cell (whose random draws, rng "counter", are inside its graph)
that FK pass is compiled too (fk_compiled), so the ratio compares like with like.
"""

from __future__ import annotations

import statistics
import time

import torch

from ..kinematics import build_kinematics
from .common import DTYPES, make_cell, ready_state

NAME = "speed"
HEADING = "## Speed of one BAORNN iteration (paper mode)"
SIZES = {
    "full": dict(batches=(1, 64, 1024, 4096), repeats=5, dtypes=("float32", "float64"), compiled_batches=(1, 1024, 4096), work=2000),
    "quick": dict(batches=(1, 1024), repeats=3, dtypes=("float64",), compiled_batches=(), work=2000),
    # the test suite's: every row and field, from a few iterations each
    "tiny": dict(batches=(1, 4), repeats=2, dtypes=("float64",), compiled_batches=(), work=100),
}


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    sizes = SIZES[mode]
    return speed_table(("pk", "fused"), sizes["dtypes"], sizes["batches"], sizes["repeats"], sizes["compiled_batches"], sizes["work"])


def speed_table(backends, dtypes, batches, repeats, compiled_batches, work: int = 2000) -> list[dict]:
    """One BAORNN iteration (the paper's cell) and the FK pass it needs, interleaved, per backend, dtype and
    batch; each repeat times about ``work`` iterations at batch 1, fewer at larger batches."""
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
                    cell = make_cell(kin, compiled=compiled, rng=rng)
                    fk_call = torch.compile(kin.tool_points, fullgraph=True) if compiled else kin.tool_points
                    state, x_ref = ready_state(cell, batch)
                    poses = state.theta.repeat(2, 1)
                    n = max(3, int(work / (1 + batch / 64)))  # ~constant work per repeat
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


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING,
        "",
        "| backend | compiled | rng | dtype | batch | µs/iteration | trial-iterations/s | FK µs | FK compiled | overhead |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['backend']} | {r['compiled']} | {r.get('rng', 'generator')} | {r['dtype']} | {r['batch']} | {r['us_per_iteration']:.1f} | "
            f"{r['trial_iterations_per_s']:.3g} | {r['fk_us']:.1f} | {r.get('fk_compiled', False)} | {r['overhead_ratio']:.2f} |"
        )
    return out
