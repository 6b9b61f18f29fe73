"""Write the documentation's generated pages into docs/generated/: nothing here is typed by hand.

* ``bench-<kind>.md``: each kind of benchmark run (the part of a file name after its date,
  ``benchmarks/2026-12-16-plan.json`` is ``plan``; a file with no suffix is ``full``), its latest file
  only, rendered by ``scripts/bench.py``'s own Markdown writer, with the run's date, machine, torch
  version and commit beside it;
* ``benchmarks.md``: every file in ``benchmarks/``, newest first, with what each holds;
* ``benchmarks/*.png``: the figures in ``benchmarks/``, which the pages show;
* ``config.md``: every key of ``baornn`` and ``baornn-plan``, read from the structured configs in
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
#: each section's heading in bench.py's Markdown, in the order a page shows them
SECTIONS = {
    "accuracy": "## Accuracy",
    "seed_study": "## BAORNN+ over cell seeds",
    "plant": "## Physics in the loop",
    "scenario": "## Clinical scenarios",
    "fault": "## Faults in the loop",
    "plan": "## Planning",
    "speed": "## Speed of one BAORNN iteration",
    "tick": "## Control tick latency",
}


def benchmark_files() -> dict[str, list[Path]]:
    """Each kind's files, oldest first."""
    kinds: dict[str, list[Path]] = {}
    for path in sorted((ROOT / "benchmarks").glob("*.json")):
        match = BENCH_FILE.match(path.name)
        if match:
            kinds.setdefault(match.group(2) or "full", []).append(path)
    return kinds


def _sections(text: str) -> dict[str, str]:
    """bench.py's Markdown split at its ``## `` headings → {heading line: block}."""
    blocks, heading, lines = {}, None, []
    for line in text.splitlines():
        if line.startswith("## "):
            if heading is not None:
                blocks[heading] = "\n".join(lines).strip()
            heading, lines = line, [line]
        elif heading is not None:
            lines.append(line)
    if heading is not None:
        blocks[heading] = "\n".join(lines).strip()
    return blocks


def bench_page(path: Path) -> str:
    """One run's tables: its non-empty sections as bench.py writes them, under a line saying where they came from."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench

    result = json.loads(path.read_text())
    present = [key for key in SECTIONS if result.get(key)]
    blocks = _sections(bench.markdown({"accuracy": [], "speed": [], "tick": [], **result}))
    machine = result.get("machine", {})
    commit = result.get("commit") or "not recorded"
    out = [
        f"*Run `{path.name}`: {result.get('date', '?')}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, "
        f"torch {machine.get('torch', '?')}, commit {commit}{', quick' if result.get('quick') else ''}. "
        f"Raw rows: `benchmarks/{path.name}`.*",
        "",
    ]
    for key in present:
        block = next((b for h, b in blocks.items() if h.startswith(SECTIONS[key])), None)
        if block:
            out += ["#" + block, ""]  # one level down: the page owns the ## level
    return "\n".join(out).rstrip() + "\n"


def archive_page(kinds: dict[str, list[Path]]) -> str:
    rows = []
    for kind, paths in kinds.items():
        for path in paths:
            result = json.loads(path.read_text())
            held = ", ".join(f"{key} ({len(result[key])})" for key in SECTIONS if result.get(key))
            rows.append((result.get("date", ""), path.name, kind, held, path is paths[-1]))
    out = ["| file | date | kind | sections (rows) | shown |", "|---|---|---|---|---|"]
    for date, name, kind, held, latest in sorted(rows, reverse=True):
        out.append(f"| `{name}` | {date} | {kind} | {held} | {'yes' if latest else 'older'} |")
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
    ]
    return "\n".join(page) + "\n"


def generate() -> list[Path]:
    """Write every generated page → their paths."""
    sys.path.insert(0, str(ROOT))
    OUT.mkdir(parents=True, exist_ok=True)
    written = []
    kinds = benchmark_files()
    for kind, paths in kinds.items():
        target = OUT / f"bench-{kind}.md"
        target.write_text(bench_page(paths[-1]))
        written.append(target)
    images = OUT / "benchmarks"
    images.mkdir(exist_ok=True)
    for picture in (ROOT / "benchmarks").glob("*.png"):  # the pages' figures: docs/ cannot link outside itself
        (images / picture.name).write_bytes(picture.read_bytes())
        written.append(images / picture.name)
    for name, text in (("benchmarks.md", archive_page(kinds)), ("config.md", config_page())):
        (OUT / name).write_text(text)
        written.append(OUT / name)
    return written


if __name__ == "__main__":
    for path in generate():
        print(path.relative_to(ROOT))
