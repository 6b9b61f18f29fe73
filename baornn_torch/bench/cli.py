"""``baornn-bench``: run the benchmark's sections and write one JSON (and its Markdown copy), or merge the
JSONs of sections run as separate processes at one commit into one."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import time
from pathlib import Path

from ..io import write_json
from . import ALL_SECTIONS, ON_ITS_OWN, SECTIONS, markdown
from .common import ROOT, Selection, commit, machine


def merge(paths: list[Path]) -> dict:
    """The runs' sections in one result; refused (SystemExit 2, one line) where the runs' commits, modes or
    sections do not fit together."""
    runs = [(path, json.loads(path.read_text())) for path in paths]
    commits = {run.get("commit") for _, run in runs}
    if len(commits) != 1 or any(c in (None, "unknown") or c.endswith("+dirty") for c in commits):
        raise SystemExit(f"baornn-bench: error: --merge takes runs of one clean commit, got {sorted(map(str, commits))}")
    modes = {run.get("mode", "full") for _, run in runs}
    if len(modes) != 1:
        raise SystemExit(f"baornn-bench: error: --merge takes runs of one mode, got {sorted(modes)}")
    merged = {**runs[0][1], "sections": [], "merged_from": [], "wall_s": 0.0}
    for path, run in runs:
        for name in run.get("sections", []):
            if name in merged["sections"]:
                raise SystemExit(f"baornn-bench: error: section {name!r} is in more than one of the runs ({path})")
            merged["sections"].append(name)
            merged[name] = run[name]
        merged["merged_from"].append(
            {"file": path.name, "date": run.get("date"), "sections": run.get("sections", []), "wall_s": run.get("wall_s")}
        )
        merged["wall_s"] += run.get("wall_s", 0.0)
    merged["date"] = max(run.get("date", "") for _, run in runs)
    return merged


def main(argv=None) -> int:
    """``baornn-bench``'s entry point → the exit code."""
    parser = argparse.ArgumentParser(prog="baornn-bench", description="the baornn_torch benchmark: every figure the docs quote")
    size = parser.add_mutually_exclusive_group()
    size.add_argument(
        "--quick", action="store_true", help="smaller sizes of every section (under 5 minutes from a cold compile cache on 2 cores)"
    )
    size.add_argument("--tiny", action="store_true", help="minimal sizes, for the test suite")
    parser.add_argument(
        "--sections",
        nargs="+",
        default=None,
        choices=list(ALL_SECTIONS),
        metavar="NAME",
        help=f"only these ({', '.join(SECTIONS)}; and, on its own, {', '.join(ON_ITS_OWN)})",
    )
    parser.add_argument("--skip", nargs="+", default=[], choices=list(SECTIONS), metavar="NAME", help="every section but these")
    parser.add_argument("--out", type=Path, default=None, help="write the run (or the merged runs) as JSON here")
    parser.add_argument("--merge", nargs="+", type=Path, default=None, metavar="JSON", help="merge these runs' sections into --out")
    parser.add_argument("--device", default="cpu", help="where the plan section's batches run (cpu or cuda)")
    parser.add_argument("--controllers", nargs="+", default=None, help="only these controllers' rows (e.g. qp_vfi); default: all")
    parser.add_argument(
        "--cases",
        nargs="+",
        default=None,
        help="only the plant, scenario and fault rows whose case contains one of these words (a scenario row's case is its preset and plant)",
    )
    args = parser.parse_args(argv)
    if args.merge is not None:
        if args.out is None:
            parser.error("--merge needs --out")
        missing = [str(p) for p in args.merge if not p.is_file()]
        if missing:
            parser.error(f"--merge: no such file: {', '.join(missing)}")
        result = merge(args.merge)
        write_json(args.out, result)
        print(f"wrote {args.out}: {', '.join(result['sections'])} at commit {result['commit']}")
        return 0
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    names = [name for name in (args.sections or SECTIONS) if name not in args.skip]
    select = Selection(None if args.controllers is None else frozenset(args.controllers), None if args.cases is None else tuple(args.cases))
    os.chdir(ROOT)  # the URDFs and conf/ are read relative to the checkout
    started = time.perf_counter()
    result = {
        "date": dt.datetime.now().isoformat(timespec="seconds"),
        "quick": mode != "full",
        "mode": mode,
        "machine": machine(),
        "commit": commit(),
        "sections": names,
    }
    for name in names:
        section = ALL_SECTIONS[name]
        t = time.perf_counter()
        result[name] = section.run(mode, select, device=args.device) if name == "plan" else section.run(mode, select)
        print(f"bench {name}: {len(result[name])} rows in {time.perf_counter() - t:.0f} s", flush=True)
    result["wall_s"] = time.perf_counter() - started
    if args.out is not None:
        write_json(args.out, result)
    bench_dir = ROOT / "outputs" / "bench"
    bench_dir.mkdir(parents=True, exist_ok=True)
    (bench_dir / "latest.md").write_text(markdown(result))
    print(f"wrote {bench_dir / 'latest.md'}" + (f" and {args.out}" if args.out else "") + f" in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
