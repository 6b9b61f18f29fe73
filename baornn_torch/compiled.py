"""``torch.compile`` for the BAORNN cell: its iteration, its real-time tick, and the eager fallback.

:meth:`BAORNNCell.compile <baornn_torch.cell.BAORNNCell.compile>` and
:meth:`~baornn_torch.cell.BAORNNCell.compile_tick` put a :class:`CompiledCell` beside the cell; the
cell asks it for the callables to run and runs its own eager code where none is compiled.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import torch

from .errors import ConfigError, require

#: Inductor's options for a real-time tick, one arm (batch 1), where each of a tick's tensors holds a
#: few dozen numbers and the cost is in the generated wrapper, not in arithmetic:
#:
#: * a concatenation is computed where it is read (``force_pointwise_cat``) instead of into a buffer of
#:   its own, which takes one aliasing view per input, each a Python call in the wrapper Inductor
#:   generates: 111 of them in the paper's K=5 tick (the packed rows), 2 with this option;
#: * scalar C++ loops (``cpp.simdlen`` 0): vectors of 4 or 8 lanes buy nothing on rows of 7, and the
#:   scalar kernels compile faster.
#:
#: Pass ``options=`` (or ``mode=``) to :meth:`~baornn_torch.cell.BAORNNCell.compile_tick` for others,
#: say Inductor's defaults for a large batch.
TICK_INDUCTOR_OPTIONS = {"force_pointwise_cat": True, "max_pointwise_cat_inputs": 64, "cpp.simdlen": 0}


def solve(matrix: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``torch.linalg.solve`` for matrices made positive definite by a damping term, less its error
    check: in a compiled graph that check is a side effect, and Inductor stores no graph with one, so
    every start would compile the tick anew. The same factorisation, the same bits."""
    return torch.linalg.solve_ex(matrix, rhs).result


class CompiledCell:
    """The compiled pieces of one cell.

    * ``iteration``: ``cell._contiguous_iteration`` (one iteration, with the counter stream's draw inside
      its graph, returning contiguous fields); compiled at its first call, where a failure falls back to
      eager, loudly, once.
    * ``ticks[K]``: ``cell._whole_tick`` for K iterations, the per-step layer (curvature probe, shaped
      antennae, prediction) included, as one graph, built with :data:`TICK_INDUCTOR_OPTIONS`.
    """

    def __init__(self) -> None:
        self.iteration = None
        self.iteration_ran = False  # the compiled iteration has run once (later failures are real errors)
        self.ticks: dict[int, object] = {}

    def compile_iteration(self, cell, **options) -> None:
        """``torch.compile`` one cell iteration (fullgraph), falling back to eager with a warning where it cannot."""
        options.setdefault("fullgraph", True)
        try:
            self.iteration_ran = False
            self.iteration = torch.compile(cell._contiguous_iteration, **options)
        except Exception as exc:  # pragma: no cover - depends on the platform
            self.iteration = None
            raise ConfigError(f"torch.compile is unavailable here ({type(exc).__name__}: {exc}); use the eager cell") from None

    def run_iteration(self, cell, state, x_ref, directions, bounds):
        """The compiled iteration, or the cell's eager one where compiling failed at the first call."""
        if self.iteration_ran:
            return self.iteration(state, x_ref, directions, bounds)
        try:  # torch.compile compiles at the first call: a failure there falls back to eager, loudly
            counter = cell.directions.get_state() if cell.directions.in_graph else None
            result = self.iteration(state, x_ref, directions, bounds)
        except Exception as exc:
            warnings.warn(f"torch.compile of the BAORNN step failed ({type(exc).__name__}: {str(exc)[:200]}); running eager", stacklevel=3)
            self.iteration = None
            if counter is not None:  # the failed attempt may have advanced the stream
                cell.directions.set_state(counter)
            return cell._iteration(state, x_ref, directions, bounds)
        self.iteration_ran = True
        return result

    def compile_tick(self, cell, iterations: int, package: str | os.PathLike | None = None, **options) -> None:
        """``torch.compile`` a whole control tick (per-step layer and K iterations) as one graph, with Inductor
        options for one arm; with a ``package`` folder, compiled ahead of time instead and stored there
        (:class:`~baornn_torch.packaged.PackagedGraph`: the next start loads it without tracing)."""
        if package is not None:
            from .packaged import PackagedGraph

            inductor = options.pop("options", dict(TICK_INDUCTOR_OPTIONS))
            require(not options, ConfigError, f"a tick compiled ahead of time takes Inductor's options alone, got {sorted(options)}")
            self.ticks[int(iterations)] = PackagedGraph(
                cell._whole_tick, cell, f"{type(cell).__name__}-tick{int(iterations)}", package, inductor
            )
            return
        options.setdefault("fullgraph", True)
        if "mode" not in options:
            options.setdefault("options", dict(TICK_INDUCTOR_OPTIONS))
        self.ticks[int(iterations)] = torch.compile(cell._whole_tick, **options)


def use_compile_cache(folder: str | os.PathLike | None) -> Path:
    """Store and look up compiled graphs under ``folder`` (None: ``TORCHINDUCTOR_CACHE_DIR``, else
    Inductor's default under the system's temporary folder, which a reboot may empty) → the folder.

    Inductor keys each stored graph by the graph, its options, the torch version and the CPU's
    instruction set, so one folder serves every configuration and machine. Set it before the process's
    first compile: Inductor reads it at each look-up, and this is its one setting."""
    if folder is not None:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(Path(folder).expanduser().absolute())
    from torch._inductor.runtime.cache_dir_utils import cache_dir

    return Path(cache_dir())


class Build(NamedTuple):
    """How a compiled piece came to be: ``seconds`` of tracing and compiling, its graphs ``built`` (and
    stored), ``loaded`` from the cache, or built and not storable (``unstored``: a graph with a side
    effect, which Inductor will not store)."""

    seconds: float
    built: int
    loaded: int
    unstored: int

    @property
    def verb(self) -> str:
        """``loaded`` where every graph came from the cache, else ``built``."""
        return "loaded" if self.loaded and not (self.built or self.unstored) else "built"


def measured_build(first_calls) -> Build:
    """Run ``first_calls()`` (the calls that compile) and count what Inductor's graph cache and the
    packages compiled ahead of time (:mod:`~baornn_torch.packaged`) did meanwhile."""
    from torch._dynamo.utils import counters

    from .packaged import COUNTS

    def count() -> tuple[int, int, int]:  # built, loaded, unstored: Inductor's cache and the packages together
        graphs = counters["inductor"]
        return (
            graphs["fxgraph_cache_miss"] + COUNTS["built"],
            graphs["fxgraph_cache_hit"] + COUNTS["loaded"],
            graphs["fxgraph_cache_bypass"],
        )

    before = count()
    started = time.perf_counter()
    first_calls()
    seconds = time.perf_counter() - started
    return Build(seconds, *(int(after - earlier) for after, earlier in zip(count(), before, strict=True)))
