"""What every section shares: the default scene, the run's commit and machine, the row filter, one app run,
and the table cells' formats."""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from .. import presets
from ..errors import BAORNNError, RunInterrupted

#: the project's checkout: the URDFs and conf/ the sections read, relative to it
ROOT = Path(__file__).resolve().parents[2]
RCM = (0.55, 0.0, 0.35)
HOME = (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0)
PAPER_WEIGHT = {"circle": 2.5, "line": 3.0}
DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class Selection:
    """Which rows run: ``controllers`` (a row's controller label's first word: ``baornn_plus P=16 K=5`` is
    ``baornn_plus``) and ``cases`` (a row whose case contains one of the words); None is every one."""

    controllers: frozenset[str] | None = None
    cases: tuple[str, ...] | None = None

    def wants(self, label: str, case: str = "") -> bool:
        """Whether the row of ``label`` and ``case`` runs."""
        return (self.controllers is None or label.split()[0] in self.controllers) and (
            self.cases is None or any(word in case for word in self.cases)
        )


def now() -> str:
    """The time of day, to the second (each row records when it ran)."""
    return dt.datetime.now().isoformat(timespec="seconds")


def commit(root: Path = ROOT) -> str:
    """The code's commit, with ``+dirty`` where the working tree's code differs from it (the docs show it
    beside each table); the benchmark's own outputs (``benchmarks/``) and the docs (``docs/``, Markdown
    files) do not count, so pages can be written while a run is under way."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root, check=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)benchmarks", ":(exclude)docs", ":(exclude)*.md"],
            capture_output=True,
            text=True,
            cwd=root,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict:
    """The machine a run ran on: CPU, cores, the ATen kernels' instruction set, torch, threads, Python."""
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
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "python": platform.python_version(),
    }


def make_cell(kin, pairs=1, seed=0, compiled=False, rng="generator", plus=False, **ablations):
    """The paper's cell with P pairs or (``plus``) BAORNN+ (the preset with P pairs, and ``ablations``: its
    switches' keywords, ``model_robot=False`` say)."""
    preset = presets.baornn_plus if plus else presets.paper
    cell = preset(kin, torch.tensor(RCM, dtype=kin.lower.dtype), 2.5, pairs=pairs, seed=seed, rng=rng, **ablations)
    if compiled:
        # every cell compiles the same `_iteration` code: without a reset, Dynamo's per-code cache fills up
        # (recompile limit) across configurations and quietly runs the later ones eager
        torch._dynamo.reset()
        cell.compile()
    return cell


def ready_state(cell, batch):
    """``batch`` trials at the home pose, and the static target the speed and tick rows step towards."""
    dtype = cell.kinematics.lower.dtype
    home = torch.tensor(HOME, dtype=dtype).repeat(batch, 1)
    x_ref = torch.tensor((0.58, 0.01, 0.25), dtype=dtype)
    return cell.initial_state(home, x_ref), x_ref


#: the app's switches every benchmark run sets: the fused kinematics, and no logging it does not read
#: every row's logging, and whole runs: the rows measure a run to its end, so a plant that diverges is flagged and
#: run on (safety.on_divergence=warn) where the app would stop it; the plant section's stop rows ask for the stop
QUIET = [
    "kinematics.backend=fused",
    "logging.tensorboard=false",
    "logging.figures=false",
    "logging.progress=false",
    "safety.on_divergence=warn",
]


def compose_config(config_name: str, overrides: list[str]):
    """conf/``config_name``.yaml with ``overrides``, validated against the schemas."""
    from hydra import compose, initialize_config_dir

    from ..config import register_configs

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
        return compose(config_name=config_name, overrides=overrides)


def run_app(overrides: list[str], config_name: str = "config"):
    """One `baornn` run through the app's run(cfg) in a temporary directory → (cfg, its metrics), or (cfg, the
    one-line error of a run the app refused). A run the safety monitor stopped gives the metrics of its steps
    so far, with ``stopped``: the app's line."""
    from ..app import run

    cfg = compose_config(config_name, overrides)
    with tempfile.TemporaryDirectory() as out, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return cfg, run(cfg, output_dir=out)
        except RunInterrupted as exc:  # the results so far were written before the stop was raised
            metrics = Path(out) / "metrics.json"
            if not metrics.is_file():
                return cfg, str(exc)
            return cfg, json.loads(metrics.read_text()) | {"stopped": str(exc)}
        except BAORNNError as exc:
            return cfg, str(exc)


def number(value, spec: str) -> str:
    """A table cell: ``value`` formatted, or – where there is none."""
    return "–" if value is None else format(value, spec)


def mm(value) -> str:
    """An error in mm: four decimals, or two significant figures where those would show 0.0000."""
    if value is None:
        return "–"
    return format(value, ".4f") if value == 0 or abs(value) >= 5e-5 else format(value, ".1e")
