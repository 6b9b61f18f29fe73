"""The one shape of this project's Hydra entry points (``baornn``, ``baornn-plan``): compose a config from
``conf/``, call a plain function of it, turn a :class:`~baornn_torch.errors.BAORNNError` into one line on
stderr and exit code 2, and Ctrl-C into exit code 130."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable

from omegaconf import DictConfig

from .errors import BAORNNError, RunInterrupted
from .io import hydra_output_dir
from .kinematics import PROJECT_ROOT


def hydra_entry(program: str, config_name: str, body: Callable[[DictConfig], float | None]) -> None:
    """Run ``body(cfg)`` as the Hydra app ``program`` over ``conf/<config_name>.yaml``; its return value is
    what a Hydra sweeper optimises."""
    import hydra

    from .config import register_configs

    register_configs()

    @hydra.main(version_base="1.3", config_path=str(PROJECT_ROOT / "conf"), config_name=config_name)
    def _main(cfg: DictConfig) -> float | None:
        try:
            return body(cfg)
        except BAORNNError as exc:
            print(f"{program}: error: {exc}", file=sys.stderr)  # one clear line, a non-zero exit
            sys.exit(2)
        except KeyboardInterrupt:
            print(f"{program}: interrupted; partial results are in {hydra_output_dir()}", file=sys.stderr)
            sys.exit(130)

    _main()


class StopOnSignal:
    """Turn SIGTERM into an exception inside the run, so partial results get written (SIGINT already is one)."""

    def __enter__(self):
        self._previous = signal.getsignal(signal.SIGTERM)

        def handler(signum, frame):
            raise RunInterrupted(f"run stopped by signal {signal.Signals(signum).name}")

        try:
            signal.signal(signal.SIGTERM, handler)
        except ValueError:  # not the main thread: leave signals alone
            self._previous = None
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)
        return False
