"""The benchmark (``baornn-bench``) at tiny sizes writes one JSON with every section; runs merge at one commit."""

import json
import os
import subprocess
import sys

import pytest

from baornn_torch.bench import SECTIONS
from baornn_torch.bench.cli import merge
from baornn_torch.kinematics import PROJECT_ROOT

from .conftest import run_console

BENCH = [sys.executable, "-m", "baornn_torch.bench.cli"]


def bench(*args, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    return subprocess.run([*BENCH, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=PROJECT_ROOT)


@pytest.mark.slow
def test_bench_tiny_writes_every_section(tmp_path):
    out = tmp_path / "bench.json"
    proc = bench("--tiny", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["sections"] == list(SECTIONS) and data["mode"] == "tiny"
    assert all(data[name] for name in SECTIONS)  # every section gave rows
    assert {"machine", "date", "commit", "wall_s"} <= set(data)
    assert {r["controller"] for r in data["qp"]} == {"rcm_jacobian", "qp_vfi"} and {r["solver"] for r in data["qp"]} == {"", "daqp"}
    assert {r["cell_seed"] for r in data["seed_study"]} == {0, 1} and {r["controller"] for r in data["seed_study"]} == {"baornn_plus"}
    (scenario,) = data["scenario"]  # the virtual fixture's preset, 40 steps
    assert scenario["scenario"] == "clinical_fixture" and scenario["fixture_steps"] > 0 and "vessel" in scenario["zones"]
    kinds = {r["kind"]: r for r in data["plan"]}
    assert set(kinds) == {"reach_map", "port_map", "agreement", "no_check", "feasibility"}
    assert kinds["agreement"]["agree"] + len(kinds["agreement"]["disagreements"]) == kinds["agreement"]["pairs"]
    assert kinds["feasibility"]["feasible"] is True  # the default scene passes its own check
    plant_keys = {"plant", "controller", "case", "dt", "tracking_rms_mm", "rcm_max_mm", "peak_torque_fraction", "real_time_factor", "time"}
    assert data["plant"] and all(plant_keys <= set(r) for r in data["plant"]) and data["plant"][0]["plant"] == "mujoco"
    assert {"cpu", "cores", "torch"} <= set(data["machine"])
    acc_keys = {
        "controller",
        "trajectory",
        "rcm_weight",
        "iterations_per_step",
        "seeds",
        "tracking_rms_mm",
        "tracking_max_mm",
        "rcm_rms_mm",
        "rcm_max_mm",
        "us_per_step",
    }
    speed_keys = {"backend", "compiled", "dtype", "batch", "us_per_iteration", "trial_iterations_per_s", "fk_us", "overhead_ratio"}
    tick_keys = {"backend", "compiled", "iterations", "pairs", "p50_us", "p99_us"}
    for rows, keys in ((data["accuracy"], acc_keys), (data["speed"], speed_keys), (data["tick"], tick_keys)):
        assert rows and all(keys <= set(r) for r in rows)
    assert {r["controller"] for r in data["accuracy"]} == {
        "baornn",
        "baornn_plus",
        "jmpi",
        "rcm_jacobian",
        "qp_vfi",
        "pinocchio_rcm_jacobian",
    }
    peer = [r for r in data["tick"] if r["cell"] == "pinocchio_rcm_jacobian"]
    assert len(peer) == 1 and peer[0]["backend"] == "pinocchio" and len(peer[0]["rounds"]) == 3
    assert {"qp_vfi", "pinocchio_qp_vfi"} <= {r["cell"] for r in data["tick"]}  # the constrained peer's ticks, in the same rounds
    assert all(r["p99_us"] == max(x["p99_us"] for x in r["rounds"]) for r in data["tick"])  # the worst round's p99
    assert {r["backend"] for r in data["speed"]} == {"pk", "fused"}
    for r in data["speed"]:
        assert r["overhead_ratio"] == r["us_per_iteration"] / r["fk_us"]
        assert r["trial_iterations_per_s"] == r["batch"] / r["us_per_iteration"] * 1e6
    assert all(r["p99_us"] >= r["p50_us"] > 0 for r in data["tick"])
    assert (PROJECT_ROOT / "outputs" / "bench" / "latest.md").read_text().count("\n## ") == len(SECTIONS)  # every section's table


def run_file(tmp_path, name, commit, sections, mode="tiny"):
    path = tmp_path / name
    path.write_text(
        json.dumps(
            {"date": name, "mode": mode, "commit": commit, "sections": sections, "wall_s": 1.0, **{s: [{"row": s}] for s in sections}}
        )
    )
    return path


def test_runs_of_one_commit_merge_into_one_and_others_are_refused(tmp_path):
    a, b = run_file(tmp_path, "a.json", "abc1234", ["tick"]), run_file(tmp_path, "b.json", "abc1234", ["plant", "fault"])
    merged = merge([a, b])
    assert merged["sections"] == ["tick", "plant", "fault"] and merged["commit"] == "abc1234" and merged["wall_s"] == 2.0
    assert [m["file"] for m in merged["merged_from"]] == ["a.json", "b.json"] and merged["plant"] == [{"row": "plant"}]
    for other, words in (
        (run_file(tmp_path, "c.json", "def5678", ["plan"]), "one clean commit"),
        (run_file(tmp_path, "d.json", "abc1234+dirty", ["plan"]), "one clean commit"),
        (run_file(tmp_path, "e.json", "abc1234", ["plan"], mode="full"), "one mode"),
        (run_file(tmp_path, "f.json", "abc1234", ["tick"]), "more than one"),
    ):
        with pytest.raises(SystemExit, match=words):
            merge([a, other])


def test_a_run_is_dirty_where_the_code_differs_and_not_where_the_docs_or_results_do(tmp_path):
    from baornn_torch.bench.common import commit

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    for name in ("code.py", "docs/page.md", "README.md", "benchmarks/run.json"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("first\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "first")
    head = commit(tmp_path)
    assert len(head) >= 7 and not head.endswith("+dirty")
    for name in ("docs/page.md", "README.md", "benchmarks/run.json"):
        (tmp_path / name).write_text("changed\n")
    assert commit(tmp_path) == head  # pages and results written during a run leave it clean
    (tmp_path / "code.py").write_text("changed\n")
    assert commit(tmp_path) == head + "+dirty"


def test_bad_bench_arguments_get_one_line():
    from baornn_torch.bench.cli import main

    proc = run_console(main, "baornn-bench", "--sections", "nowhere")
    assert proc.returncode == 2 and "invalid choice: 'nowhere'" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_console(main, "baornn-bench", "--merge", "missing.json", "--out", "x.json")
    assert proc.returncode == 2 and "no such file: missing.json" in proc.stderr


def test_seed_summary_takes_each_groups_worst_seed_against_the_targets():
    from baornn_torch.bench import markdown
    from baornn_torch.bench.seeds import TARGETS_MM, seed_summary

    def row(seed, rms, peak, rcm, trajectory="circle"):
        return {
            "scene": "default",
            "trajectory": trajectory,
            "pairs": 64,
            "iterations_per_step": 10,
            "seeds": 8,
            "cell_seed": seed,
            "tracking_rms_mm": rms,
            "tracking_max_mm": peak,
            "rcm_max_mm": rcm,
        }

    rows = [row(0, 0.001, 0.004, 0.002), row(1, 0.002, 0.030, 0.001), row(0, 0.001, 0.002, 0.001, "line")]
    circle, line = seed_summary(rows)
    assert (circle["cell_seeds"], circle["trials"]) == (2, 16)
    assert (circle["tracking_rms_mm"], circle["tracking_max_mm"], circle["rcm_max_mm"]) == (0.002, 0.030, 0.002)
    assert not circle["meets_targets"] and TARGETS_MM["tracking_max_mm"] < 0.030  # seed 1's 0.030 mm maximum fails it
    assert line["meets_targets"]
    text = markdown(
        {
            "date": "d",
            "quick": False,
            "machine": {"cpu": "c", "cores": 2, "torch": "t"},
            "sections": ["seed_study"],
            "seed_study": rows,
        }
    )
    assert "| default | circle | 64 | 10 | 2 | 16 | 0.0020 | 0.0300 | 0.0020 | no |" in text
