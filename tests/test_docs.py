"""The documentation: every public name documented, no result table typed by hand, the generated pages
complete, and every output a page quotes reproduced by running its command (so a quoted line that
drifts fails here)."""

import ast
import re
import sys
from pathlib import Path

import pytest

from .conftest import DEFAULT_RUN, run_documented

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
#: the tables a page may type: what is in the box and how the parts map, never a measurement
STRUCTURAL_TABLES = {
    "| part (`baornn_torch.plus`) | plugs in as | switch |",
    "| `controller=` | what it is | Jacobian? |",
    "| kind | what happens (`baornn_torch/plant/faults.py`) | its keys |",
    "| Figure 3 | eq. | class | what it does |",
    "| what | where | page |",
    "| mode | what the backward pass differentiates | graph kept | memory |",
    "| ROS 2 side | Setup | Tested |",
}
#: a quoted output: a marker naming the command, then a fenced block of lines its output must contain
QUOTED = re.compile(r"<!-- output: (?P<command>.+?) -->\s*```[a-z]*\n(?P<lines>.*?)```", re.DOTALL)
#: a duration varies from run to run ("| 16.9 s", "in 2.7 s"): compared as a placeholder
DURATION = re.compile(r"\d+(\.\d+)? s\b")


def _public_without_docstring(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    missing = [] if ast.get_docstring(tree) else ["<module>"]

    def walk(node, prefix=""):
        for child in node.body:
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and not child.name.startswith("_"):
                if not ast.get_docstring(child):
                    missing.append(prefix + child.name)
                if isinstance(child, ast.ClassDef):
                    walk(child, prefix + child.name + ".")

    walk(tree)
    return missing


def test_every_public_class_and_function_has_a_docstring():
    missing = {
        str(p.relative_to(ROOT)): names for p in sorted((ROOT / "baornn_torch").rglob("*.py")) if (names := _public_without_docstring(p))
    }
    assert missing == {}


def test_the_docstring_check_can_fail(tmp_path):
    module = tmp_path / "bare.py"
    module.write_text('"""A module."""\n\ndef shown():\n    return 1\n\ndef _hidden():\n    return 2\n')
    assert _public_without_docstring(module) == ["shown"]


def test_no_page_types_a_result_table():
    typed = {}
    for page in PAGES:
        lines = page.read_text().splitlines()
        for i, line in enumerate(lines):
            starts = line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|"))
            if starts and line.strip() not in STRUCTURAL_TABLES:
                typed.setdefault(page.name, []).append(line.strip())
    assert typed == {}  # a result table comes from benchmarks/*.json through docs/generated/


def test_the_generated_pages_show_every_section_from_one_commit_and_every_config_key():
    sys.path.insert(0, str(ROOT / "scripts"))
    import docs_generate

    from baornn_torch.bench import ON_ITS_OWN, SECTIONS

    written = {p.name for p in docs_generate.generate()}
    shown = docs_generate.shown_runs(docs_generate.benchmark_runs())
    assert {f"section-{name}.md" for name in {**SECTIONS, **ON_ITS_OWN}} <= written and {"config.md", "benchmarks.md"} <= written
    for name, (_, run) in docs_generate.shown_runs(docs_generate.benchmark_runs(), ON_ITS_OWN).items():
        assert not run["commit"].endswith("+dirty") and run.get("mode", "full") == "full", name  # a section on its own: one clean run
    commits = {run["commit"] for _, run in shown.values()}
    assert len(commits) == 1 and not next(iter(commits)).endswith("+dirty"), commits  # every table of the site at one commit
    assert all(run.get("mode", "full") == "full" for _, run in shown.values())  # and at full sizes
    plan = (docs_generate.OUT / "section-plan.md").read_text()
    assert f"Run `{shown['plan'][0].name}`" in plan and f"commit {next(iter(commits))}" in plan and "torch " in plan  # where it came from
    assert "Drake's IK" in plan  # the table itself, as the section writes it
    archive = (docs_generate.OUT / "benchmarks.md").read_text()
    assert all(f"`{path.name}`" in archive for path in (ROOT / "benchmarks").glob("*.json"))  # every file listed
    config = (docs_generate.OUT / "config.md").read_text()
    for key in (
        "`plant.faults`",
        "`feasibility.search.proofs`",
        "`plan.search.retry_starts`",
        "`controller.rcm_weight`",
        "`scene.port_motion.kind`",
        "`ros.state_timeout`",
        "`sim.start`",
        "`kinematics.compile_tick`",
    ):
        assert key in config
    # every include a page names exists after generation
    for page in PAGES:
        for included in re.findall(r'--8<-- "([^"]+)"', page.read_text()):
            assert (ROOT / included).is_file(), f"{page.name} includes {included}, which is not generated"


def quoted_outputs():
    """One case per command, with the lines every page quotes from it (README and index quote the same)."""
    quoted: dict[str, list[str]] = {}
    for page in PAGES:
        for match in QUOTED.finditer(page.read_text()):
            lines = [line for line in match.group("lines").splitlines() if line.strip() and not line.startswith("$ ")]
            quoted.setdefault(match.group("command"), []).extend(
                line for line in lines if line not in quoted.get(match.group("command"), [])
            )
    return [pytest.param(command, lines, id=command[:70]) for command, lines in quoted.items()]


@pytest.mark.slow
@pytest.mark.parametrize("command, lines", quoted_outputs())
def test_a_quoted_output_is_what_its_command_prints(command, lines, tmp_path, request):
    if command == DEFAULT_RUN:  # the suite's one default run, which the paper's Figure 8 test reads too
        _, output, _ = request.getfixturevalue("default_run")
    else:
        proc = run_documented(command, tmp_path)
        output = proc.stdout + proc.stderr
    printed = [DURATION.sub("<s>", line.strip()) for line in output.splitlines()]
    factor = CHAOTIC_OUTPUTS.get(command)
    for line in lines:
        quoted = DURATION.sub("<s>", line.strip())
        assert any(same_output(quoted, out, factor) for out in printed), f"{command!r} no longer prints {line!r}"


#: commands whose figures come from BAORNN+'s search, whose if-gate turns a last-bit difference between CPUs
#: into another path: their quoted numbers must hold within this factor (the text around them exactly)
CHAOTIC_OUTPUTS = {
    "python docs/examples/plus.py": 3.0,
    "python docs/examples/gradient.py": 3.0,  # BAORNN+'s poses, and the gradient of the task at them
    "python docs/examples/port_gradient.py": 1.01,  # eight Adam steps through the Jacobian peer's rollouts
}
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def same_output(quoted: str, printed: str, factor: float | None) -> bool:
    """The line as quoted; with a ``factor``, its numbers may differ by up to that factor either way."""
    if factor is None:
        return quoted == printed
    if NUMBER.sub("#", quoted) != NUMBER.sub("#", printed):
        return False
    pairs = zip(map(float, NUMBER.findall(quoted)), map(float, NUMBER.findall(printed)), strict=True)
    return all(a == b or (a * b > 0 and max(a / b, b / a) <= factor) for a, b in pairs)


def test_a_chaotic_output_is_matched_within_its_factor_and_no_further():
    assert same_output("RMS 4.6e-08 mm", "RMS 5.1e-08 mm", 3.0) and not same_output("RMS 4.6e-08 mm", "RMS 1.6e-07 mm", 3.0)
    assert not same_output("RMS 4.6e-08 mm", "d 4.6e-08 mm", 3.0) and not same_output("RMS 4.6e-08 mm", "RMS 5.1e-08 mm", None)


def test_the_readme_shows_the_example_that_runs():
    readme, example = (ROOT / "README.md").read_text(), (ROOT / "docs" / "examples" / "ten_lines.py").read_text()
    assert example.strip() in readme  # the ten lines the README shows are the ones the quoted-output test runs
    assert len(readme.splitlines()) <= 200


def test_every_quoted_command_is_found():
    commands = [p.values[0] for p in quoted_outputs()]
    assert len(commands) >= 5 and any("docs/examples/ten_lines.py" in c for c in commands)
