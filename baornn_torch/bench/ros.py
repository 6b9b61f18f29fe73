"""The controller on a ROS 2 bus: ``baornn-ros`` against ``baornn-ros-sim`` (the MuJoCo plant) in two
processes over loopback Cyclone DDS, beside the in-process closed loop on the same plant, path and controller.

Rows {controller, transport ("dds, free-running sim" | "dds, free-running sim, node stopped 50 ms" |
"dds, lockstep sim" | "in-process"), dt, steps, overrides, time, steps_done, stopped, tracking_rms_mm,
tracking_max_mm, rcm_max_mm, rcm_max_every_state_mm, incision_violation_steps, incision_violation_states, command_clamped_steps, ticks, missed_deadlines,
missed_deadline_fraction, cycle_p50_ms, cycle_p99_ms, latency_p50_ms, latency_p99_ms,
latency_beyond_cycle_p50_ms, latency_beyond_cycle_p99_ms, approach_s, approach_mode, ready_s,
tick_build, tick_build_s, states_rejected, periods_held, reconciled_periods, wall_s}. ``ready_s``: from the
node's start to its waiting for joint states (the experiment built and the tick compiled, or loaded:
``tick_build``, in ``tick_build_s``; the section's rows share one compile cache, empty at its start, so a
configuration's first row builds its tick and the next ones load it); the stall's row stops the node
(SIGSTOP, then SIGCONT) for 50 ms, 5 s into the path, at 10 ms.

The cycle is the node's own work on a tick (from taking the joint state to publishing its command: the
controller's tick, the command path and the safety monitor; the last step's record comes after); the latency runs
from the state's DDS source timestamp (the sim's write) to the command's publication, on one clock; a
missed deadline is a command published after the arm's next state (its source timestamp, the sim's clock). A free-running sim publishes
every dt and holds the last command when none came in the period, as a robot does; a lockstep sim waits
for each period's command, so its rows show what the bus itself does to the loop, whatever the machine's
load. Each path takes 10 s whatever dt: 1000 steps at 10 ms, 5000 at 2 ms. The in-process rows run the
node's config through ``baornn`` eagerly (no compiled tick: their timing is not measured). The RCM max is
at the states the ticks used; ``rcm_max_every_state_mm`` at every state the sim sent on the path (a node that
commands every n-th period sees the arm mid-hold between its ticks).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..rollout.settle import SETTLE_CACHE_VARIABLE
from .common import QUIET, mm, now, number, run_app

NAME = "ros"
HEADING = "## On a ROS 2 bus"
#: the default controller commanding every third of the arm's periods, the arm holding each: free-running only
#: (a lockstep sim waits for a command every period, and an in-process run has no faster arm)
EVERY_THIRD = "baornn_plus P=16 K=5, a command every 3 periods"

#: the node's controllers: BAORNN+ as baornn-ros runs it by default (16 pairs, 5 iterations, its tick
#: compiled), and the Jacobian peer (its tick compiled too)
CONTROLLERS = {
    "baornn_plus P=16 K=5 (the node's default)": [],
    "rcm_jacobian": ["controller=rcm_jacobian"],
    "baornn_plus P=8 K=2 (a 2 ms budget)": ["controller.pairs=8", "controller.iterations_per_step=2"],
    EVERY_THIRD: ["ros.command_every=3"],
}
#: the controllers measured at one rate only
ONLY_AT = {"baornn_plus P=8 K=2 (a 2 ms budget)": 0.002, EVERY_THIRD: 0.002}
#: (dt, steps): the same 10 s circle
RATES = ((0.01, 1000), (0.002, 5000))
ROW_KEYS = (
    "tracking_rms_mm",
    "tracking_max_mm",
    "rcm_max_mm",
    "rcm_max_every_state_mm",
    "incision_violation_steps",
    "incision_violation_states",
    "command_clamped_steps",
    "ticks",
    "missed_deadlines",
    "missed_deadline_fraction",
    "cycle_p50_ms",
    "cycle_p99_ms",
    "latency_p50_ms",
    "latency_p99_ms",
    "latency_beyond_cycle_p50_ms",
    "latency_beyond_cycle_p99_ms",
    "states_rejected",
    "periods_held",
    "reconciled_periods",
    "wall_s",
)


def run(mode: str, select) -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    extra = []
    if mode == "tiny":  # the suite's: eager, no tick to build
        specs, extra = [("rcm_jacobian", 0.05, 20)], ["kinematics.compile_tick=false"]
    elif mode == "quick":
        specs = [(name, 0.01, 1000) for name in CONTROLLERS if ONLY_AT.get(name, 0.01) == 0.01]
    else:
        specs = [(name, dt, steps) for dt, steps in RATES for name in CONTROLLERS if ONLY_AT.get(name, dt) == dt]
    rows = []
    # empty: each configuration's first start builds its tick, the next ones load it; removed at the end
    with tempfile.TemporaryDirectory(prefix="baornn-bench-compile-") as cache:
        for name, dt, steps in specs:
            for transport in TRANSPORTS:
                if transport == STALLED and (mode == "tiny" or dt != 0.01):
                    continue  # the stall's row: at 10 ms
                if name == EVERY_THIRD and transport != TRANSPORTS[0]:
                    continue
                if select.wants(name, transport):
                    rows.append(ros_row(name, transport, dt, steps, cache, extra))
    return rows


STALLED = "dds, free-running sim, node stopped 50 ms"
TRANSPORTS = ("dds, free-running sim", STALLED, "dds, lockstep sim", "in-process")
#: the stall: SIGSTOP, then SIGCONT, this long after the path's start (its 1 s lead-in after the approach)
STALL_AT_S, STALL_S = 5.0, 0.05


def _domain() -> int:
    """A DDS domain in 1..99: the test suite's DDS tests draw theirs from 100..219, so the section's tiny
    run inside the suite never shares one with them."""
    return 1 + os.getpid() % 99


def _spawn(program: str, args: list[str], log: Path):
    # the shipped loopback configuration; and every start settles (its time to ready is a figure here)
    env = {k: v for k, v in os.environ.items() if k not in ("CYCLONEDDS_URI", SETTLE_CACHE_VARIABLE)}
    env["PYTHONUNBUFFERED"] = "1"
    code = f"import sys; from baornn_torch.ros.{program} import main; sys.argv = ['{program}', *sys.argv[1:]]; main()"
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)


def _log_time(log: Path, text: str, process, timeout: float) -> float | None:
    """Seconds until ``text`` is in ``log`` (polled every 20 ms), or None where ``process`` ended first."""
    started = time.monotonic()
    while time.monotonic() - started < timeout:
        if log.is_file() and text in log.read_text():
            return time.monotonic() - started
        if process.poll() is not None:
            return None
        time.sleep(0.02)
    return None


def dds_run(overrides: list[str], dt: float, lockstep: bool, timeout: float = 1200.0, stall: bool = False) -> dict | str:
    """``baornn-ros-sim`` and ``baornn-ros`` with ``overrides`` in two processes → the node's metrics (with
    ``ready_s``, from its start to waiting for joint states), or the tail of its log where it failed.
    ``stall``: the node stopped (SIGSTOP) for ``STALL_S`` at ``STALL_AT_S`` into the path."""
    domain = _domain()
    with tempfile.TemporaryDirectory() as out:
        out = Path(out)
        sim_args = [f"ros.domain_id={domain}", f"dt={dt}", f"sim.lockstep={str(lockstep).lower()}", f"hydra.run.dir={out / 'sim'}"]
        sim = _spawn("sim", sim_args, out / "sim.log")
        node = _spawn("node", [f"ros.domain_id={domain}", *overrides, f"hydra.run.dir={out / 'node'}"], out / "node.log")
        try:
            ready = _log_time(out / "node.log", "waiting for joint states", node, timeout)
            if stall and _log_time(out / "node.log", "approach:", node, timeout) is not None:
                time.sleep(1.0 + STALL_AT_S)
                node.send_signal(signal.SIGSTOP)
                time.sleep(STALL_S)
                node.send_signal(signal.SIGCONT)
            code = node.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            node.send_signal(signal.SIGINT)
            code = node.wait(timeout=60)
        finally:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(timeout=30)
            except subprocess.TimeoutExpired:
                sim.kill()
        metrics = out / "node" / "metrics.json"
        if not metrics.is_file():
            return f"exit {code}: " + (out / "node.log").read_text()[-400:].replace("\n", " ")
        result = json.loads(metrics.read_text())
        log = (out / "node.log").read_text()
        result["log_approach"] = next((line for line in log.splitlines() if "approach:" in line), None)
        result["ready_s"] = ready
        return result


def ros_row(name: str, transport: str, dt: float, steps: int, cache: str, extra=()) -> dict:
    """One row: the node over DDS, or the same config's in-process closed loop (``cache``: the compiled
    ticks' folder, shared by the section's rows; ``extra``: overrides after the controller's)."""
    overrides = [*QUIET, *CONTROLLERS[name], *extra, f"dt={dt}", f"steps={steps}", f"kinematics.compile_cache={cache}"]
    started = time.perf_counter()
    if transport.startswith("dds"):
        metrics = dds_run(overrides, dt, lockstep="lockstep" in transport, stall=transport == STALLED)
    else:
        _, metrics = run_app([*overrides, "kinematics.compile_tick=false"], config_name="ros_node")
    row = {"controller": name, "transport": transport, "dt": dt, "steps": steps, "overrides": overrides, "time": now()}
    if isinstance(metrics, str):
        print(f"ros {name} {transport} dt={dt}: FAILED: {metrics}", flush=True)
        return row | {"error": metrics}
    approach = (metrics.get("approach") or [{}])[0]
    row.update(
        steps_done=metrics.get("steps_done", steps),
        stopped=metrics.get("stopped"),
        approach_s=approach.get("seconds"),
        approach_mode=approach.get("mode"),
        ready_s=metrics.get("ready_s"),
        tick_build=(metrics.get("tick_build") or {}).get("how"),  # built (and stored) or loaded, where the tick is compiled
        tick_build_s=(metrics.get("tick_build") or {}).get("seconds"),
        **{key: metrics.get(key) for key in ROW_KEYS},
    )
    row["wall_s"] = time.perf_counter() - started
    print(
        f"ros {name:42s} {transport:22s} dt={dt}: track max {mm(row['tracking_max_mm'])} rcm max {mm(row['rcm_max_mm'])} mm | "
        f"missed {row['missed_deadlines']} | cycle p99 {number(row['cycle_p99_ms'], '.2f')} ms | latency p99 {number(row['latency_p99_ms'], '.2f')} ms",
        flush=True,
    )
    return row


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (baornn-ros against baornn-ros-sim over loopback DDS, two processes; errors of the simulated arm, mm; times ms)",
        "",
        "| controller | transport | dt | steps | tracking RMS | tracking max | RCM max | RCM max, every state | incision violations | clamped | "
        "missed deadlines | periods held | cycle p50 | cycle p99 | latency p50 | latency p99 | latency beyond the cycle p99 | ready (s) | tick |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['controller']} | {r['transport']} | {r['dt']} | failed: {r['error']} |")
            continue
        steps = r["steps"] if not r.get("stopped") else f"{r['steps_done']} of {r['steps']} (stopped)"
        if not r.get("stopped") and r.get("steps_done") not in (None, r["steps"]):  # commanding every n periods
            steps = f"{r['steps_done']} commands over {r['steps']} periods"
        missed = (
            "–"
            if r["missed_deadlines"] is None
            else f"{r['missed_deadlines']} of {r['ticks']} ({100 * r['missed_deadline_fraction']:.2f} %)"
        )
        out.append(
            f"| {r['controller']} | {r['transport']} | {r['dt']} | {steps} | {mm(r['tracking_rms_mm'])} | {mm(r['tracking_max_mm'])} | "
            f"{mm(r['rcm_max_mm'])} | {mm(r.get('rcm_max_every_state_mm'))} | {number(r['incision_violation_steps'], 'd')} | {number(r['command_clamped_steps'], 'd')} | {missed} | "
            f"{number(r.get('periods_held'), 'd')} | {number(r['cycle_p50_ms'], '.2f')} | {number(r['cycle_p99_ms'], '.2f')} | "
            f"{number(r['latency_p50_ms'], '.2f')} | {number(r['latency_p99_ms'], '.2f')} | {number(r['latency_beyond_cycle_p99_ms'], '.2f')} | "
            f"{number(r.get('ready_s'), '.1f')} | {_tick(r)} |"
        )
    return out


def _tick(row: dict) -> str:
    """How the row's compiled tick came to be: built or loaded, in how long (– where none is compiled)."""
    if not row.get("tick_build"):
        return "–"
    return f"{row['tick_build']} in {row['tick_build_s']:.1f} s"
