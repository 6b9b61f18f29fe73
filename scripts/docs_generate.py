"""Write the documentation's generated pages into docs/generated/: nothing here is typed by hand.

* ``section-<name>.md``: each section of the benchmark (``baornn_torch.bench.SECTIONS``: accuracy, tick,
  plant, ...; and ``ON_ITS_OWN``: ros), from the newest run in ``benchmarks/`` that holds it, rendered by the
  section's own Markdown writer, with the run's file, date, machine, torch version and commit beside it;
* ``benchmarks.md``: every file in ``benchmarks/``, newest first, with what each holds and which one the
  pages show;
* ``benchmarks/*.png``: the figures in ``benchmarks/``, which the pages show;
* ``config.md``: every key of ``baornn``, ``baornn-plan`` and ``baornn-ros``, read from the structured configs in
  ``baornn_torch/config.py`` (type, default and the comment beside it) and the groups' choices in ``conf/``.

``mkdocs build`` runs it first (the hook in ``docs/hooks.py``); ``python scripts/docs_generate.py`` runs it alone.
"""

from __future__ import annotations

import ast
import dataclasses
import io
import json
import re
import sys
import tokenize
import typing
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "generated"
BENCH_FILE = re.compile(r"^(\d{4}-\d{2}-\d{2})(?:-(.+))?\.json$")
#: the sections a run written before the benchmark moved into the package may hold (their rows are listed, not shown)
OLD_SECTIONS = ("accuracy", "seed_study", "plant", "scenario", "fault", "plan", "speed", "tick")


def benchmark_runs() -> list[tuple[Path, dict]]:
    """Every run in benchmarks/, oldest first (by the date in its name, then its recorded date)."""
    runs = [(path, json.loads(path.read_text())) for path in (ROOT / "benchmarks").glob("*.json") if BENCH_FILE.match(path.name)]
    return sorted(runs, key=lambda run: (BENCH_FILE.match(run[0].name).group(1), run[1].get("date", "")))


def shown_runs(runs: list[tuple[Path, dict]], sections=None) -> dict[str, tuple[Path, dict]]:
    """Each section's run: the newest of the package's benchmark (a run that lists its ``sections``) holding
    it, for ``sections`` (default: a whole run's, ``SECTIONS``; the ones run on their own, ``ON_ITS_OWN``,
    are shown from their own newest run)."""
    from baornn_torch.bench import SECTIONS

    sections = SECTIONS if sections is None else sections
    shown = {}
    for path, run in runs:
        for name in run.get("sections", []):
            if name in sections and run.get(name):
                shown[name] = (path, run)
    return shown


def section_page(name: str, path: Path, run: dict) -> str:
    """One section's tables as its module writes them, under a line saying which run they came from."""
    from baornn_torch.bench import ALL_SECTIONS

    machine = run.get("machine", {})
    lines = ALL_SECTIONS[name].markdown(run[name])
    out = [
        f"*Run `{path.name}`: {run.get('date', '?')}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, "
        f"torch {machine.get('torch', '?')}, commit {run.get('commit') or 'not recorded'}"
        f"{', ' + run['mode'] + ' sizes' if run.get('mode', 'full') != 'full' else ''}. Raw rows: `benchmarks/{path.name}`.*",
        "",
        "#" + lines[0],  # one level down: the page owns the ## level
        *lines[1:],
    ]
    return "\n".join(out).rstrip() + "\n"


def archive_page(runs: list[tuple[Path, dict]], shown: dict[str, tuple[Path, dict]]) -> str:
    rows = []
    shown_files = {path.name: [] for path, _ in shown.values()}
    for name, (path, _) in shown.items():
        shown_files[path.name].append(name)
    for path, run in runs:
        names = run.get("sections") or [key for key in OLD_SECTIONS if run.get(key)]
        held = ", ".join(f"{key} ({len(run[key])})" for key in names if run.get(key))
        where = ", ".join(shown_files.get(path.name, [])) or "older"
        rows.append((run.get("date", ""), path.name, run.get("commit") or "not recorded", held, where))
    out = ["| file | date | commit | sections (rows) | the pages show |", "|---|---|---|---|---|"]
    for date, name, commit, held, where in sorted(rows, reverse=True):
        out.append(f"| `{name}` | {date} | {commit} | {held} | {where} |")
    return "\n".join(out) + "\n"


def _comments(source: str) -> dict[int, str]:
    """Line number → the ``#`` comment on it."""
    found = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            found[token.start[0]] = token.string.lstrip("#").strip()
    return found


def _field_lines(source: str) -> dict[tuple[str, str], int]:
    """(class name, field name) → the line it is declared on."""
    lines = {}
    for node in ast.parse(source).body:
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    lines[(node.name, item.target.id)] = item.lineno
    return lines


def _type_name(annotation) -> str:
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    return str(text).replace("typing.", "").replace("NoneType", "None")


def config_page() -> str:
    from baornn_torch import config as schema

    source = Path(schema.__file__).read_text()
    comments, lines = _comments(source), _field_lines(source)
    hints_cache: dict[type, dict] = {}

    def rows(cls, prefix: str) -> list[str]:
        out = []
        hints = hints_cache.setdefault(cls, typing.get_type_hints(cls))
        for f in dataclasses.fields(cls):
            key = f"{prefix}{f.name}"
            kind = hints.get(f.name)
            if dataclasses.is_dataclass(kind):
                group = ROOT / "conf" / key
                if group.is_dir():
                    choices = ", ".join(sorted(p.stem for p in group.glob("*.yaml")))
                    out.append(f"| `{key}=` | config group | | choices: {choices} (`conf/{key}/`) |")
                out += rows(kind, f"{key}.")
                continue
            if f.default is not dataclasses.MISSING and f.default != "???":
                default = repr(f.default)
            elif f.default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
                default = repr(f.default_factory())
            else:
                default = "(from the group's YAML)"
            comment = comments.get(lines.get((cls.__name__, f.name), -1), "").replace("|", "\\|")
            kind_text = _type_name(f.type).replace("|", "\\|")
            default = default if default.startswith("(") else f"`{default}`"
            out.append(f"| `{key}` | `{kind_text}` | {default.replace('|', '/')} | {comment} |")
        return out

    header = ["| key | type | default | meaning |", "|---|---|---|---|"]
    page = [
        "## `baornn` (conf/config.yaml)",
        "",
        *header,
        *rows(schema.Config, ""),
        "",
        "## `baornn-plan` (conf/plan.yaml)",
        "",
        *header,
        *rows(schema.PlanConfig, ""),
        "",
        "## `baornn-ros` and `baornn-ros-sim` (conf/ros_node.yaml, conf/ros_sim.yaml)",
        "",
        "Every key of `baornn` above, and these:",
        "",
        *header,
        *rows(schema.RosConfig, "ros."),
        *rows(schema.SimConfig, "sim."),
    ]
    return "\n".join(page) + "\n"


def generate() -> list[Path]:
    """Write every generated page → their paths."""
    sys.path.insert(0, str(ROOT))
    OUT.mkdir(parents=True, exist_ok=True)
    for stale in OUT.glob("*.md"):  # a section no longer shown leaves no page behind
        stale.unlink()
    written = []
    from baornn_torch.bench import ON_ITS_OWN

    runs = benchmark_runs()
    shown = {**shown_runs(runs), **shown_runs(runs, ON_ITS_OWN)}
    for name, (path, run) in shown.items():
        target = OUT / f"section-{name}.md"
        target.write_text(section_page(name, path, run))
        written.append(target)
    images = OUT / "benchmarks"
    images.mkdir(exist_ok=True)
    for picture in (ROOT / "benchmarks").glob("*.png"):  # the pages' figures: docs/ cannot link outside itself
        (images / picture.name).write_bytes(picture.read_bytes())
        written.append(images / picture.name)
    for name, text in (("benchmarks.md", archive_page(runs, shown)), ("config.md", config_page())):
        (OUT / name).write_text(text)
        written.append(OUT / name)
    return written


if __name__ == "__main__":
    for path in generate():
        print(path.relative_to(ROOT))
