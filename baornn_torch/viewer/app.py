"""``baornn-view RUN_DIR``: a run (or a multirun's jobs) in the browser.

baornn-view outputs/DATE/TIME                        # serve it live (viser), http://localhost:8080
baornn-view outputs/DATE/TIME --html replay.html     # one standalone page that plays offline
baornn-view multirun/DATE/TIME --job 3               # one job of a multirun
baornn-view multirun/DATE/TIME --jobs 0,1,2          # jobs side by side (each job's trials too)
baornn-view RUN --trials 0,2 --frames 200            # some trials, 200 frames spread over the run
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import BAORNNError, require
from .replay import ViewerError, build_replay, load_run, run_dirs

#: frames of a standalone page unless --frames says otherwise (every step of a 1000-step run is 6 MB)
HTML_FRAMES = 250


def _indices(text: str | None, name: str) -> list[int] | None:
    if text is None:
        return None
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    require(
        bool(values) and all(v >= 0 for v in values), ViewerError, f"{name} must be a comma-separated list of integers >= 0, got {text!r}"
    )
    return values


def select_arms(
    path: str | Path, frames: int | None, job: int | None = None, jobs: list[int] | None = None, trials: list[int] | None = None
):
    """The arms to show: the run's trials, or the chosen jobs of a multirun, laid side by side."""
    from .scene import arms_side_by_side

    dirs = run_dirs(path)
    if len(dirs) > 1 or job is not None or jobs is not None:
        names = {int(d.name): d for d in dirs if d.name.isdigit()}
        wanted = jobs if jobs is not None else [job if job is not None else min(names)]
        for j in wanted:
            require(j in names, ViewerError, f"job {j} is not in {str(path)!r}: it has jobs {sorted(names)}")
        dirs = [names[j] for j in wanted]
    replays = [(build_replay(load_run(d), frames, trials), d.name if len(dirs) > 1 else "run") for d in dirs]
    return arms_side_by_side(replays)


def main(argv: list[str] | None = None) -> int:
    """``baornn-view``'s command line → exit code."""
    parser = argparse.ArgumentParser(prog="baornn-view", description="Replay a baornn run in the browser (viser).")
    parser.add_argument("run_dir", help="a baornn run directory (or a multirun directory)")
    parser.add_argument("--html", type=Path, default=None, help="write one standalone HTML page here instead of serving")
    parser.add_argument(
        "--frames", type=int, default=None, help=f"subsample to this many frames (default: every step live, {HTML_FRAMES} in a page)"
    )
    parser.add_argument("--job", type=int, default=None, help="a multirun's job to show (default: its first)")
    parser.add_argument("--jobs", default=None, help="a multirun's jobs to show side by side, e.g. 0,1,2")
    parser.add_argument("--trials", default=None, help="the trials to show, e.g. 0,2 (default: all)")
    parser.add_argument("--port", type=int, default=8080)
    args = parser.parse_args(argv)
    try:
        frames = args.frames if args.frames is not None or args.html is None else HTML_FRAMES
        arms = select_arms(args.run_dir, frames, args.job, _indices(args.jobs, "--jobs"), _indices(args.trials, "--trials"))
        from .scene import serve, write_html

        if args.html is not None:
            out = write_html(arms, args.html)
            print(f"baornn-view: wrote {out} ({out.stat().st_size / 1e6:.1f} MB, {len(arms[0].replay.steps)} frames, {len(arms)} arm(s))")
            return 0
        serve(arms, args.port)
    except BAORNNError as exc:
        print(f"baornn-view: error: {exc}", file=sys.stderr)
        return 2
    return 0


def console() -> None:
    """The console script: ``main`` with its exit code."""
    sys.exit(main())


if __name__ == "__main__":
    console()
