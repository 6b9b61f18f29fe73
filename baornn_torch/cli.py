"""The one shape of this project's Hydra entry points (``baornn``, ``baornn-plan``): compose a config from
``conf/``, call a plain function of it, turn a :class:`~baornn_torch.errors.BAORNNError` into one line on
stderr and exit code 2, and Ctrl-C into exit code 130."""

from __future__ import annotations

import logging
import os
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


def exit_at_once(entry: Callable[[], None]) -> None:
    """Run a console script's ``entry``, then end the process without Python's teardown: a node stopped
    in the middle of building its compiled tick otherwise spends 1.5 s freeing the compiler's objects
    before it exits (measured on 2 cores). Its results are written and its output flushed first."""
    code = 0
    try:
        entry()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


class StopOnSignal:
    """Turn SIGTERM into an exception inside the run, so partial results get written (SIGINT already is one).

    ``interrupt``: SIGINT raises KeyboardInterrupt here even where the process was started with it ignored
    (a program started in the background by a shell script inherits SIGINT ignored, and Python then never
    raises it): a node or a sim must stop when told to. ``received``: the signal that arrived, if one did."""

    def __init__(self, interrupt: bool = False) -> None:
        self.interrupt = interrupt
        self.received: str | None = None
        self._previous: dict = {}

    def __enter__(self):
        def terminate(signum, frame):
            self.received = signal.Signals(signum).name
            raise RunInterrupted(f"run stopped by signal {self.received}")

        def interrupt(signum, frame):
            self.received = signal.Signals(signum).name
            signal.default_int_handler(signum, frame)

        handlers = {signal.SIGTERM: terminate}
        if self.interrupt:
            handlers[signal.SIGINT] = interrupt
        try:
            for signum, new in handlers.items():
                self._previous[signum] = signal.signal(signum, new)
        except ValueError:  # not the main thread: leave signals alone
            self._previous = {}
        return self

    def __exit__(self, *exc):
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}
        return False

    def stop_in(self, error: BaseException) -> BaseException:
        """The stop that ``error`` is, once a signal arrived: the KeyboardInterrupt or RunInterrupted it was
        raised in unwinding from (a library stopped mid-call may fail in its own cleanup: torch's export,
        interrupted while it traces, raises an AssertionError of its dispatch modes' stack), or one naming the
        signal. Without a signal, ``error`` itself."""
        if self.received is None or isinstance(error, (KeyboardInterrupt, RunInterrupted)):
            return error
        cause: BaseException | None = error
        while cause is not None:
            if isinstance(cause, (KeyboardInterrupt, RunInterrupted)):
                return cause
            cause = cause.__cause__ or cause.__context__
        stop = KeyboardInterrupt() if self.received == "SIGINT" else RunInterrupted(f"run stopped by signal {self.received}")
        stop.__context__ = error
        return stop


class SignalsHeld:
    """SIGINT and SIGTERM ignored while the results are written (a second Ctrl-C must not lose them)."""

    def __enter__(self):
        try:
            self._previous = {signum: signal.signal(signum, signal.SIG_IGN) for signum in (signal.SIGINT, signal.SIGTERM)}
        except ValueError:  # not the main thread
            self._previous = {}
        return self

    def __exit__(self, *exc):
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        return False
