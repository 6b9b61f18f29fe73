"""The constrained peer: ``qp_vfi`` (the RCM task as a QP with vector-field inequalities) under each of its
three solvers, beside ``rcm_jacobian`` (its formulation without the inequalities) in the same run, on the
default circle and line, the kinematic plant.

Rows: accuracy rows (:mod:`~baornn_torch.bench.accuracy`) with ``solver``. Where no constraint binds the
QP's step is the extended-Jacobian step, so the two agree to the digits shown; us_per_step is the price
of the constraints.
"""

from __future__ import annotations

from ..errors import BAORNNError
from .accuracy import run_spec
from .common import mm, now

NAME = "qp"
HEADING = "## The constrained peer"
SOLVERS = ("daqp", "proxsuite", "osqp")
SIZES = {"full": dict(steps=1000, seeds=4), "quick": dict(steps=200, seeds=2), "tiny": dict(steps=8, seeds=1)}


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    sizes = SIZES[mode]
    solvers = SOLVERS[:1] if mode == "tiny" else SOLVERS
    specs = [dict(controller="rcm_jacobian", trajectory=path, iterations=1, solver="") for path in ("circle", "line")]
    specs += [dict(controller="qp_vfi", trajectory=path, iterations=1, solver=solver) for solver in solvers for path in ("circle", "line")]
    rows = []
    for spec in (spec for spec in specs if select.wants(spec["controller"])):
        try:
            row = {**run_spec(spec, sizes["steps"], sizes["seeds"]), "solver": spec["solver"], "time": now()}
        except (BAORNNError, ImportError) as exc:  # a solver not installed, or a run refused: the row says so
            row = {"controller": spec["controller"], "solver": spec["solver"], "trajectory": spec["trajectory"], "error": str(exc)}
        rows.append(row)
        print(
            f"qp    {row['controller']:12s} {row['solver']:9s} {row['trajectory']:6s}: "
            + (
                row["error"]
                if "error" in row
                else f"track max {row['tracking_max_mm']:.4f} | rcm max {row['rcm_max_mm']:.4f} mm | {row['us_per_step']:.0f} us/step"
            ),
            flush=True,
        )
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (kinematic plant; mm)",
        "",
        "| controller | solver | path | seeds | steps | tracking RMS | tracking max | RCM RMS | RCM max | incision viol. | µs/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['controller']} | {r['solver'] or '–'} | {r['trajectory']} | failed: {r['error']} |")
            continue
        out.append(
            f"| {r['controller']} | {r['solver'] or '–'} | {r['trajectory']} | {r['seeds']} | {r['steps']} | {mm(r['tracking_rms_mm'])} | "
            f"{mm(r['tracking_max_mm'])} | {mm(r['rcm_rms_mm'])} | {mm(r['rcm_max_mm'])} | {r['incision_violation_steps']} | {r['us_per_step']:.0f} |"
        )
    return out
