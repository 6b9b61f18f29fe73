"""The benchmark: every figure the documentation quotes, one module a section, one JSON a run.

    baornn-bench [--quick | --tiny] [--sections NAME ...] [--out FILE.json] [--controllers NAME ...] [--cases WORD ...]
    baornn-bench --merge A.json B.json ... --out FILE.json   # sections run as separate processes, at one commit

Sections, in the order a run takes them (each module's docstring gives its rows' fields, a stable format
read by people's own tooling): :mod:`~.speed` (FK speed), :mod:`~.tick` (the control tick),
:mod:`~.accuracy`, :mod:`~.seeds` (BAORNN+ over cell seeds), :mod:`~.qp` (the constrained peer), :mod:`~.plant`
(physics in the loop), :mod:`~.scenario` (the clinical presets), :mod:`~.fault` and :mod:`~.plan`; :mod:`~.ros` (the node on a ROS 2 bus) and :mod:`~.grad` (gradients through the controller) run on their
own, by name. A section
is a module with ``NAME``, ``HEADING``, ``run(mode, select) -> rows`` and ``markdown(rows) -> lines``.

A run's JSON: ``date``, ``quick``, ``mode``, ``machine`` {cpu, cores, cpu_capability, torch, threads, python},
``commit`` (the short hash, ``+dirty`` where the tree's code differs from it), ``sections`` (those it ran),
``wall_s`` and a list of rows under each section's NAME. Timings are medians of repeats after warm-up; the
sides that are compared run interleaved, so a noisy machine treats them alike.
"""

from __future__ import annotations

from . import accuracy, fault, grad, plan, plant, qp, ros, scenario, seeds, speed, tick

#: the sections, in the order a run takes them: the timed ones first, on a machine not yet warm from the rest
SECTIONS = {module.NAME: module for module in (speed, tick, accuracy, seeds, qp, plant, scenario, fault, plan)}
#: sections run on their own (``--sections NAME``), never by a default run, and their pages name their own
#: run: the ros section's two processes need the machine to themselves in real time; the grad section
#: measures a capability the other sections do not exercise (their rows run no backward pass)
ON_ITS_OWN = {module.NAME: module for module in (ros, grad)}
ALL_SECTIONS = SECTIONS | ON_ITS_OWN
#: how a page shows them (each section's heading, in the order of the Markdown copy)
ORDER = ("accuracy", "seed_study", "qp", "plant", "ros", "scenario", "fault", "plan", "grad", "speed", "tick")


def markdown(result: dict) -> str:
    """One run's Markdown copy: a header naming the run, then every section it holds."""
    m = result.get("machine", {})
    out = [
        f"# baornn_torch benchmark, {result.get('date', '?')}",
        "",
        f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, torch {m.get('torch', '?')}, mode {result.get('mode', 'full')}, "
        f"commit {result.get('commit', 'not recorded')}",
    ]
    for name in ORDER:
        if result.get(name):
            out += ["", *ALL_SECTIONS[name].markdown(result[name])]
    return "\n".join(out) + "\n"


__all__ = ["SECTIONS", "ON_ITS_OWN", "ALL_SECTIONS", "ORDER", "markdown"]
