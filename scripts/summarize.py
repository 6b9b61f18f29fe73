#!/usr/bin/env python
"""Table a sweep: ``python scripts/summarize.py multirun/DATE/TIME [--out DIR]``.

Reads every job's metrics.json and .hydra/overrides.yaml under the sweep directory and writes
summary.md, summary.csv and summary.png (RCM and tracking error against Λ, one line per trajectory).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

COLUMNS = [
    "job",
    "controller",
    "trajectory",
    "rcm_weight",
    "iterations_per_step",
    "seed",
    "steps",
    "trials",
    "tracking_rms_mm",
    "tracking_max_mm",
    "rcm_rms_mm",
    "rcm_max_mm",
    "incision_violation_steps",
    "joint_limit_violations",
    "partial",
    "wall_s",
    "overrides",
]


def collect(sweep_dir: Path) -> list[dict]:
    rows = []
    for metrics_path in sorted(sweep_dir.rglob("metrics.json")):
        job_dir = metrics_path.parent
        metrics = json.loads(metrics_path.read_text())
        overrides_path = job_dir / ".hydra" / "overrides.yaml"
        overrides = []
        if overrides_path.exists():
            overrides = [line[2:].strip() for line in overrides_path.read_text().splitlines() if line.startswith("- ")]
        row = {c: metrics.get(c) for c in COLUMNS}
        row["job"] = str(job_dir.relative_to(sweep_dir))
        row["overrides"] = " ".join(overrides)
        rows.append(row)
    return rows


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def write_tables(rows: list[dict], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    md = out / "summary.md"
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    md.write_text("\n".join(lines) + "\n")
    path_csv = out / "summary.csv"
    with path_csv.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return md, path_csv


def plot(rows: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r["rcm_weight"] is not None and r["rcm_max_mm"] is not None:
            groups[(r["controller"], r["trajectory"])][r["rcm_weight"]].append(r)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for (controller, trajectory), by_weight in sorted(groups.items()):
        weights = sorted(by_weight)
        for ax, key in ((axes[0], "rcm_max_mm"), (axes[1], "tracking_rms_mm")):
            means = [sum(x[key] for x in by_weight[w]) / len(by_weight[w]) for w in weights]
            ax.plot(weights, means, "o-", label=f"{controller}/{trajectory}")
    axes[0].set_xlabel("Λ"), axes[0].set_ylabel("RCM error, max [mm]"), axes[0].set_yscale("log")
    axes[1].set_xlabel("Λ"), axes[1].set_ylabel("tracking error, RMS [mm]"), axes[1].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / "summary.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="where to write (default: the sweep directory)")
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"summarize: error: {args.sweep_dir} is not a directory", file=sys.stderr)
        return 2
    rows = collect(args.sweep_dir)
    if not rows:
        print(f"summarize: error: no metrics.json under {args.sweep_dir}", file=sys.stderr)
        return 2
    out = args.out or args.sweep_dir
    md, path_csv = write_tables(rows, out)
    png = plot(rows, out)
    print(f"{len(rows)} jobs -> {md}, {path_csv}, {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
