import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

# Two workers share two cores (scripts/dev.sh test): a second OpenMP thread per process buys nothing at
# these sizes, and two processes' spinning thread pools slowed the suite several-fold. One thread here,
# and in the app and benchmark runs the tests start as subprocesses (they inherit the environment).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", os.environ["OMP_NUM_THREADS"])
# Inductor builds a graph's C++ in a pool of one process per core: beside a worker that runs the ROS 2 node
# against its sim (two processes of their own, paced by the clock) a pool can starve the node into slow
# ticks (cycle p99 59 ms at dt 50 ms in a CI run whose lockstep test then tracked at 2.8 mm). One at a time.
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
# Most runs of the suite insert the tool from the same home to the same x_r(0) (4 to 9 s of settling each): the
# first settles, the rest find its stored outcome, the same bits (settle.cache). One folder per session, made
# here in pytest's own process before it starts its workers, which inherit it, as do the runs they start.
_SETTLE_CACHE_MADE = "BAORNN_SETTLE_CACHE" not in os.environ
if _SETTLE_CACHE_MADE:
    os.environ["BAORNN_SETTLE_CACHE"] = tempfile.mkdtemp(prefix="baornn-settle-")

import pytest  # noqa: E402
import torch  # noqa: E402

from baornn_torch.kinematics import PROJECT_ROOT, build_kinematics  # noqa: E402

torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


def pytest_unconfigure(config):
    if _SETTLE_CACHE_MADE and not hasattr(config, "workerinput"):  # the process that made it, after its workers
        shutil.rmtree(os.environ["BAORNN_SETTLE_CACHE"], ignore_errors=True)


#: The project's default scene (issue: all results are comparable on it).
RCM_POINT = (0.55, 0.0, 0.35)
#: A ready pose with the tool already through the default incision (κ ≈ 0.65).
READY = (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0)


@pytest.fixture(scope="session")
def iiwa():
    return build_kinematics("urdf/iiwa14.urdf", tool_length=0.30)


@pytest.fixture(scope="session")
def iiwa_fused():
    return build_kinematics("urdf/iiwa14.urdf", tool_length=0.30, backend="fused")


@pytest.fixture(scope="session")
def ur5e():
    return build_kinematics("urdf/ur5e.urdf", tool_length=0.20)


#: the default run as the pages quote it: the paper's cell at Λ = 2.5, K = 30 over the 1000-step circle (Figure 8)
DEFAULT_RUN = "python scripts/run.py hydra.run.dir={tmp}"


def run_documented(command: str, folder: Path) -> subprocess.CompletedProcess:
    """A command as a page gives it (``python …``, ``{tmp}`` standing for ``folder``/run), run as a reader would
    from the project's root: a bare environment but for the suite's one thread a process and settled starts."""
    argv = shlex.split(command.replace("{tmp}", str(folder / "run")))
    assert argv[0] == "python"
    return subprocess.run(
        [sys.executable, *argv[1:]],
        capture_output=True,
        text=True,
        cwd=PROJECT_ROOT,
        timeout=600,
        env={
            "PATH": "/usr/bin:/bin",
            "PYTHONPATH": str(PROJECT_ROOT),
            "HOME": str(folder),
            "MPLBACKEND": "Agg",
            "OMP_NUM_THREADS": os.environ["OMP_NUM_THREADS"],
            "BAORNN_SETTLE_CACHE": os.environ["BAORNN_SETTLE_CACHE"],
        },
    )


def make_config(overrides=(), config_name: str = "config"):
    """conf/``config_name``.yaml with ``overrides``, through Hydra's compose API, the schemas registered: the
    config a run of ``baornn`` (or ``baornn-plan``, ``baornn-ros``) with those overrides would get (the
    benchmark's own :func:`~baornn_torch.bench.common.compose_config`)."""
    from baornn_torch.bench.common import compose_config

    return compose_config(config_name, list(overrides))


class Console(NamedTuple):
    """What a console script did: its exit code and what it printed."""

    returncode: int
    stdout: str
    stderr: str


def run_console(entry, program: str, *argv: str) -> Console:
    """A console script's ``entry`` (what ``pyproject.toml`` names) run with ``argv`` in this process, as its
    program would run it: its output caught, its ``SystemExit`` taken as the exit code, the logging Hydra
    sets up for a run undone after. A test of what a bad input prints runs here rather than in a program
    of its own, which would spend 3 to 5 s importing first (the console route itself: test_app)."""
    import contextlib
    import io
    import logging

    out, err, root = io.StringIO(), io.StringIO(), logging.getLogger()
    handlers, level, saved = root.handlers[:], root.level, sys.argv
    sys.argv, code = [program, *argv], 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = entry() or 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = saved
        for handler in set(root.handlers) - set(handlers):
            handler.close()
        root.handlers[:] = handlers
        root.setLevel(level)
    return Console(code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def default_run(tmp_path_factory):
    """The default run, once a session (its 30 000 iterations are the suite's longest single run): the pages'
    quoted line and the paper's Figure 8 are both checked on it. → (its return code, what it printed, its
    run folder). The workers share it through a lock: the first runs it, the others wait and read it."""
    from filelock import FileLock

    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / "default-run"
    with FileLock(f"{shared}.lock"):
        record = shared / "printed.txt"
        if not record.exists():
            shared.mkdir(exist_ok=True)
            proc = run_documented(DEFAULT_RUN, shared)
            (shared / "returncode").write_text(str(proc.returncode))
            record.write_text(proc.stdout + proc.stderr)
    return int((shared / "returncode").read_text()), record.read_text(), shared / "run"


_DOMAINS_DRAWN = [0]


def dds_domain() -> int:
    """A DDS domain no test running beside this one uses: each pytest-xdist worker draws from its own
    slice of 100..219, in turn (two tests on one domain hear each other's arms: the node then tracks a
    mixture of two robots)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:]
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    size = max(1, 120 // max(1, workers))
    _DOMAINS_DRAWN[0] += 1
    return 100 + (int(worker) if worker.isdigit() else 0) * size % 120 + _DOMAINS_DRAWN[0] % size


def f64(*values):
    return torch.tensor(values, dtype=torch.float64)


def checkpoint_round_trip(network, prepared, cut: int, steps: int, path):
    """Run ``steps`` control steps whole, and again cut at ``cut``: checkpointed there and resumed in a fresh
    controller. ``network()`` → (cell, UnrolledNetwork); ``prepared(net)`` → (state, Recorder).
    → (the whole run's recorder, the cut run's at the cut, the resumed one's)."""
    from baornn_torch.checkpoint import load_checkpoint, save_checkpoint
    from baornn_torch.rollout import Recorder

    _, whole = network()
    state, full = prepared(whole)
    whole.run_steps(state, full, 0, steps)
    cell, first = network()
    state, part = prepared(first)
    first.run_steps(state, part, 0, cut)
    save_checkpoint(path, part, cell)
    cell, second = network()
    resumed = Recorder()
    load_checkpoint(path, resumed, cell)
    second.run_steps(resumed.state, resumed, resumed.steps_done, steps)
    return full, part, resumed
