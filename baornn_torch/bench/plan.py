"""Planning: reach map and port map wall times (with Drake's IK on the same targets where pydrake is
installed), agreement with the extended-Jacobian peer, how often a default "no" is overturned by a 4×
larger search, and the pre-flight check of every bench scene and of an infeasible one.

Rows by ``kind``: ``reach_map`` and ``port_map`` {variant (the model robot without and with the S-R-S proofs,
in the same run), device, ports, targets, starts, iterations, reachable, proven, wall_s, target_s,
best_fraction, worst_fraction; with pydrake, drake_solver, drake_starts, drake_wall_s | drake_sample_pairs,
drake_sample_wall_s, drake_sample_reachable, ours_sample_reachable, drake_scaled_wall_s, drake_agreement,
speedup, target_speedup}; ``agreement`` {peer, peer_starts, starts, pairs, agree, agreement, disagreements};
``no_check`` (full runs) {pairs, no, larger_starts, larger_iterations, overturned, overturned_pairs};
``feasibility`` {scene, trajectory, feasible, checked, points, wall_s, reason}; ``refusal_cli`` (full runs)
{exit_code, line, wall_s}. Sizes: 1024 ports × 64 targets and 8 ports × 75 targets for the agreement in a
full run; 16 ports and 1 port with ``--quick``. ``--device cuda`` runs their batches on a GPU.
"""

from __future__ import annotations

import copy
import os
import sys
import time

import torch

from ..errors import BAORNNError
from ..kinematics import build_kinematics
from .accuracy import OTHER_SCENES
from .common import HOME, RCM, ROOT

NAME = "plan"
HEADING = "## Planning"


def run(mode: str, select, device: str = "cpu") -> list[dict]:
    """This section's rows at ``mode``'s sizes (``full``, ``quick`` or ``tiny``), the rows ``select`` wants."""
    return plan_table(quick=mode == "quick", tiny=mode == "tiny", device=device)


#: plan rows: the reach map's targets (75 around the default port) and the port map's (64)
REACH_GRID = dict(center=(0.55, 0.0, 0.25), size=(0.12, 0.12, 0.08), n=(5, 5, 3))
PORT_TARGETS = dict(center=(0.55, 0.0, 0.25), size=(0.09, 0.09, 0.06), n=(4, 4, 4))
#: an infeasible scene: joint 6 would need more than its 120° on part of the circle
INFEASIBLE = ["scene.rcm_point=[0.60,-0.10,0.40]", "scene.tip_length=0.35", "trajectory.radius=0.04"]


def _scene_overrides(rcm, tool, radius, line_scale) -> dict:
    line = [
        f"trajectory.start_offset=[{-0.04 * line_scale},{-0.03 * line_scale},-0.10]",
        f"trajectory.end_offset=[{0.04 * line_scale},{0.03 * line_scale},-0.10]",
    ]
    base = [f"scene.rcm_point=[{rcm[0]},{rcm[1]},{rcm[2]}]", f"scene.tip_length={tool}"]
    return {"circle": base + [f"trajectory.radius={radius}"], "line": base + ["trajectory=line", *line]}


def _drake_peer(kin):
    """Drake's IK on the planner's arm, or None (with a line saying so) where pydrake is not installed."""
    try:
        from ..planning.drake_peer import DrakeReach

        return DrakeReach("urdf/iiwa14.urdf", copy.deepcopy(kin).cpu())
    except BAORNNError as error:
        print(f"plan: {error}: the Drake peer's columns are left out", flush=True)
        return None


def plan_table(quick: bool = False, tiny: bool = False, device: str = "cpu") -> list[dict]:
    """The plan rows: reach map and port map wall times, agreement with the extended-Jacobian
    peer, how often a default "no" is overturned by a 4× larger search, and the pre-flight check of every
    bench scene and of the infeasible one."""
    import subprocess

    from ..planning import ReachOptions, search_reach
    from ..planning.peer import jacobian_reach
    from ..planning.sets import port_disc, target_grid

    dtype = torch.float64
    kin = build_kinematics("urdf/iiwa14.urdf", backend="fused", tool_length=0.30, dtype=dtype, device=device)
    home = torch.tensor(HOME, dtype=dtype, device=device)
    rcm = torch.tensor(RCM, dtype=dtype, device=device)
    options = ReachOptions()
    drake = _drake_peer(kin)
    rows = []
    grid = dict(REACH_GRID, n=(2, 2, 2)) if tiny else REACH_GRID
    targets = target_grid(**grid).to(device)
    search_reach(kin, rcm, targets[:2], home, options)  # the first call's one-off costs (allocator, thread pool) out of the timing
    n_ports = 4 if tiny else 16 if quick else 1024
    port_targets = target_grid(**(dict(PORT_TARGETS, n=(2, 2, 2)) if tiny else PORT_TARGETS)).to(device)
    ports, _ = port_disc(RCM, (0.0, 0.0, 1.0), 0.05, n_ports, dtype=dtype, device=device)
    # Drake's IK on the reach map's targets and on a fixed random sample of the port map's pairs, scaled
    n_pairs = n_ports * len(port_targets)
    sample = torch.randperm(n_pairs, generator=torch.Generator().manual_seed(0))[: min(n_pairs, 8 if tiny else 64 if quick else 512)]
    sample_pairs = [(int(k) // len(port_targets), int(k) % len(port_targets)) for k in sample]
    if drake is not None:
        drake_reach = drake.solve(rcm, targets, home, starts=options.starts)
        drake_ports = drake.solve(ports, port_targets, home, starts=options.starts, pairs=sample_pairs)
        print(
            f"plan Drake ({drake.solver_name}): reach map {drake_reach.wall_s:.3f} s, {len(sample_pairs)} port-map pairs "
            f"{drake_ports.wall_s:.2f} s",
            flush=True,
        )
    # each change measured in the same run: the model robot without the S-R-S proofs, then with them
    for variant, variant_options in (("model robot, no proofs", ReachOptions(proofs=False)), ("model robot + S-R-S proofs", options)):
        t = time.perf_counter()
        reach = search_reach(kin, rcm, targets, home, variant_options)
        wall = time.perf_counter() - t
        row = {
            "kind": "reach_map",
            "variant": variant,
            "device": device,
            "ports": 1,
            "targets": len(targets),
            "starts": variant_options.starts,
            "iterations": variant_options.iterations,
            "reachable": int(reach.reachable.sum()),
            "proven": int(reach.proven.sum()),
            "wall_s": wall,
            "target_s": 0.2,
        }
        if drake is not None:
            row.update(
                drake_solver=drake_reach.solver,
                drake_starts=options.starts,
                drake_wall_s=drake_reach.wall_s,
                drake_reachable=int(drake_reach.reachable.sum()),
                drake_agreement=float((drake_reach.reachable == reach.reachable.cpu()).double().mean()),
                speedup=drake_reach.wall_s / wall,
                target_speedup=5,
            )
        rows.append(row)
        print(
            f"plan reach map ({variant}): {row['reachable']}/{len(targets)} reachable ({row['proven']} proven no) in {wall:.3f} s"
            + (f"; Drake {row['drake_wall_s']:.3f} s, agreement {row['drake_agreement']:.3f}" if "drake_wall_s" in row else ""),
            flush=True,
        )
        t = time.perf_counter()
        port_map = search_reach(kin, ports, port_targets, home, variant_options)
        wall = time.perf_counter() - t
        fraction = port_map.reachable.to(dtype).mean(1)
        row = {
            "kind": "port_map",
            "variant": variant,
            "device": device,
            "ports": n_ports,
            "targets": len(port_targets),
            "starts": variant_options.starts,
            "iterations": variant_options.iterations,
            "reachable": int(port_map.reachable.sum()),
            "proven": int(port_map.proven.sum()),
            "best_fraction": float(fraction.max()),
            "worst_fraction": float(fraction.min()),
            "wall_s": wall,
            "target_s": 30 if n_ports == 1024 else None,
        }
        if drake is not None:
            agree = sum(bool(drake_ports.reachable[i, j]) == bool(port_map.reachable[i, j]) for i, j in sample_pairs)
            scaled = drake_ports.wall_s * n_pairs / len(sample_pairs)
            row.update(
                drake_solver=drake_ports.solver,
                drake_starts=options.starts,
                drake_sample_pairs=len(sample_pairs),
                drake_sample_wall_s=drake_ports.wall_s,
                drake_sample_reachable=int(sum(bool(drake_ports.reachable[i, j]) for i, j in sample_pairs)),
                ours_sample_reachable=int(sum(bool(port_map.reachable[i, j]) for i, j in sample_pairs)),
                drake_scaled_wall_s=scaled,
                drake_agreement=agree / len(sample_pairs),
                speedup=scaled / wall,
                target_speedup=10,
            )
        rows.append(row)
        print(
            f"plan port map ({variant}): {n_ports} ports × {len(port_targets)} targets in {wall:.2f} s"
            + (
                f"; Drake {row['drake_sample_wall_s']:.2f} s on {row['drake_sample_pairs']} pairs (scaled {row['drake_scaled_wall_s']:.1f} s), "
                f"agreement {row['drake_agreement']:.3f}"
                if "drake_scaled_wall_s" in row
                else ""
            ),
            flush=True,
        )

    # the same pairs decided by the peer and by a 4× larger search of our own
    n_check = 1 if tiny or quick else 8
    check_ports, _ = port_disc(RCM, (0.0, 0.0, 1.0), 0.05, n_check, dtype=dtype, device=device)
    check_ports = torch.cat([rcm[None], check_ports[: n_check - 1]])
    ours = search_reach(kin, check_ports, targets, home, options)
    # --quick leaves the larger search out (it alone would take a fifth of --quick's budget)
    larger_options = ReachOptions(starts=4 * options.starts, iterations=4 * options.iterations, seed=1, proofs=False)
    larger = None if quick else search_reach(kin, check_ports, targets, home, larger_options)
    peer_starts = 8 if tiny else 32 if quick else 64
    pk_kin = build_kinematics("urdf/iiwa14.urdf", backend="pk", tool_length=0.30, dtype=dtype, device=device)
    disagreements, agree, overturned = [], 0, []
    t = time.perf_counter()
    for i, port in enumerate(check_ports):
        peer = jacobian_reach(pk_kin, port, targets, starts=peer_starts, iterations=200, home=home)
        for j in range(len(targets)):
            a, b = bool(ours.reachable[i, j]), bool(peer.reachable[j])
            agree += a == b
            if a != b:
                disagreements.append(
                    {
                        "port": port.tolist(),
                        "target": targets[j].tolist(),
                        "baornn": a,
                        "jacobian": b,
                        "baornn_tip_mm": float(ours.tip_error[i, j]) * 1e3,
                        "baornn_d_perp_mm": float(ours.d_perp[i, j]) * 1e3,
                        "jacobian_tip_mm": float(peer.tip_error[j]) * 1e3,
                        "jacobian_d_perp_mm": float(peer.d_perp[j]) * 1e3,
                    }
                )
            if larger is not None and not a and bool(larger.reachable[i, j]):
                overturned.append({"port": port.tolist(), "target": targets[j].tolist(), "tip_mm": float(ours.tip_error[i, j]) * 1e3})
    pairs = len(check_ports) * len(targets)
    rows.append(
        {
            "kind": "agreement",
            "peer": "rcm_jacobian (extended Jacobian, DLS, gain 0.5, 200 iterations)",
            "peer_starts": peer_starts,
            "starts": options.starts,
            "pairs": pairs,
            "agree": agree,
            "agreement": agree / pairs,
            "disagreements": disagreements,
            "peer_wall_s": time.perf_counter() - t,
        }
    )
    no = int((~ours.reachable).sum())
    if larger is not None:
        rows.append(
            {
                "kind": "no_check",
                "pairs": pairs,
                "no": no,
                "proven": int(ours.proven.sum()),
                "larger_starts": larger_options.starts,
                "larger_iterations": larger_options.iterations,
                "larger_proofs": False,
                "overturned": len(overturned),
                "overturned_pairs": overturned,
            }
        )
    print(
        f"plan agreement with the Jacobian peer: {agree}/{pairs}; 'no's overturned by a 4x search: "
        f"{'not run' if larger is None else f'{len(overturned)}/{no}'}",
        flush=True,
    )

    # the pre-flight check of each bench scene, as a run does it, and the CLI's refusal of the infeasible scene
    from hydra import compose, initialize_config_dir

    from ..config import register_configs
    from ..experiment import build_experiment, preflight

    register_configs()
    scenes = {"default": _scene_overrides(RCM, 0.30, 0.03, 1.0)}
    scenes.update({name: _scene_overrides(rcm_, tool, radius, scale) for name, rcm_, tool, radius, scale in OTHER_SCENES})
    cases = [(name, path, overrides) for name, paths in scenes.items() for path, overrides in paths.items()]
    cases.append(("rcm(0.60,-0.10,0.40) tool 0.35 r 0.04 (infeasible)", "circle", INFEASIBLE))
    if tiny or quick:
        cases = cases[:1] + ([] if tiny else cases[-1:])
    for name, path, overrides in cases:
        with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "conf")):
            cfg = compose(config_name="config", overrides=[*overrides, "steps=100" if tiny else "steps=1000"])
        t = time.perf_counter()
        record = preflight(cfg, build_experiment(cfg))
        rows.append(
            {
                "kind": "feasibility",
                "scene": name,
                "trajectory": path,
                "feasible": record["feasible"],
                "checked": record["checked"],
                "points": record["points"],
                "wall_s": time.perf_counter() - t,
                "reason": record.get("reason", ""),
            }
        )
        print(
            f"plan feasibility {name} {path}: {'feasible' if record['feasible'] else 'refused'} in {rows[-1]['wall_s']:.3f} s", flush=True
        )
    if not (tiny or quick):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        t = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "run.py"), *INFEASIBLE, "hydra.run.dir=outputs/bench/refused"],
            capture_output=True,
            text=True,
            env=env,
            cwd=ROOT,
        )
        line = next((x for x in proc.stderr.splitlines() if x.startswith("baornn: error:")), proc.stderr.strip()[-300:])
        rows.append(
            {
                "kind": "refusal_cli",
                "scene": cases[-1][0],
                "exit_code": proc.returncode,
                "line": line,
                "wall_s": time.perf_counter() - t,
                "target_s": 10,
            }
        )
        print(f"plan refusal through the CLI: exit {proc.returncode} in {rows[-1]['wall_s']:.1f} s", flush=True)
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [HEADING + " (reachability through the incision; 16 starts per pair unless stated)", ""]
    for r in rows:
        kind = r["kind"]
        if kind in ("reach_map", "port_map"):
            extra = (
                f"{r['reachable']} reachable"
                if kind == "reach_map"
                else f"best port {r['best_fraction'] * 100:.1f}%, worst {r['worst_fraction'] * 100:.1f}%"
            )
            extra += f", {r.get('proven', 0)} pairs proven unreachable before any search"
            target = f" (target ≤ {r['target_s']} s)" if r.get("target_s") else ""
            variant = f" [{r['variant']}]" if r.get("variant") else ""
            out.append(
                f"- {kind.replace('_', ' ')}{variant}: {r['ports']} port(s) × {r['targets']} targets on {r['device']}: "
                f"{r['wall_s']:.3f} s{target}; {extra}"
            )
            if "drake_wall_s" in r:
                out.append(
                    f"  - Drake's IK ({r['drake_solver']}, {r['drake_starts']} starts) on the same targets: {r['drake_wall_s']:.3f} s, "
                    f"{r['drake_reachable']} reachable; agreement {r['drake_agreement'] * 100:.1f}%; "
                    f"baornn {r['speedup']:.1f}× faster (target ≥ {r['target_speedup']}×)"
                )
            if "drake_scaled_wall_s" in r:
                out.append(
                    f"  - Drake's IK ({r['drake_solver']}, {r['drake_starts']} starts) on a fixed random sample of {r['drake_sample_pairs']} "
                    f"pairs: {r['drake_sample_wall_s']:.2f} s ({r['drake_sample_reachable']} reachable; baornn says "
                    f"{r['ours_sample_reachable']}), scaled to all pairs {r['drake_scaled_wall_s']:.0f} s; agreement "
                    f"{r['drake_agreement'] * 100:.1f}%; baornn {r['speedup']:.0f}× faster (target ≥ {r['target_speedup']}×)"
                )
        elif kind == "agreement":
            out.append(
                f"- agreement with {r['peer']} from {r['peer_starts']} starts: {r['agree']} of {r['pairs']} pairs "
                f"({r['agreement'] * 100:.1f}%)"
            )
            for d in r["disagreements"]:
                out.append(
                    f"  - port {d['port']}, target {d['target']}: baornn {d['baornn']} (tip {d['baornn_tip_mm']:.4f} mm, "
                    f"d⊥ {d['baornn_d_perp_mm']:.4f} mm), jacobian {d['jacobian']} (tip {d['jacobian_tip_mm']:.4f} mm, "
                    f"d⊥ {d['jacobian_d_perp_mm']:.4f} mm)"
                )
        elif kind == "no_check":
            out.append(
                f"- 'no' verdicts overturned by a search with {r['larger_starts']} starts × {r['larger_iterations']} iterations"
                f"{' and no proofs' if r.get('larger_proofs') is False else ''}: {r['overturned']} of {r['no']}"
                + (f" ({r['proven']} of them proven)" if "proven" in r else "")
            )
        elif kind == "feasibility":
            verdict = "feasible" if r["feasible"] else f"refused: {r['reason']}"
            out.append(
                f"- pre-flight check, {r['scene']} {r['trajectory']}: {verdict} ({r['checked']} of {r['points']} points checked, {r['wall_s']:.3f} s)"
            )
        elif kind == "refusal_cli":
            out.append(
                f"- the CLI on the infeasible scene: exit {r['exit_code']} in {r['wall_s']:.1f} s (target ≤ {r['target_s']} s, "
                f"process start included)"
            )
    return out
