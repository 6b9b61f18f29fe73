#!/usr/bin/env python
"""How much room exact tracking leaves in a run's keep-out scene: a nonlinear program per path point.

    python scripts/zone_slack.py RUN_DIR [--every 25] [--start 0] [--stop T] [--starts 5]

For each checked step k of the run in RUN_DIR (its config.yaml and rollout.npz), SciPy's SLSQP maximises
the least (clearance − margin) over every zone and segment of the arm, subject to the tip exactly on
x_r(k), the tool's line exactly through P_rcm(k) (the extended Jacobian's point flange + λ (tip − flange)
on the port, λ ∈ [0, 1]) and the joint limits. It starts from the run's own pose at k, then from that pose
perturbed (σ = 0.3 rad). A positive slack says some pose follows the path exactly and keeps every margin;
a negative one, that the multi-start search found none: there, any controller must give up tracking (or
the margin) to keep out. This is an independent check of a scene's design (no project controller is
involved); the search is local, so a negative slack is evidence, not proof.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from omegaconf import OmegaConf
    from scipy.optimize import minimize

    from baornn_torch.experiment import build_experiment

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--stop", type=int, default=None)
    parser.add_argument("--starts", type=int, default=5, help="the run's pose, then this many less one perturbed starts")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.run_dir / "config.yaml")
    experiment = build_experiment(cfg)
    kin, keep_out = experiment.network.cell.kinematics, experiment.network.keep_out
    if keep_out is None:
        print("zone_slack: the run's scene has no keep-out zones", file=sys.stderr)
        return 2
    rollout = np.load(args.run_dir / "rollout.npz")
    reference, theta, ports = rollout["reference"][:, 0], rollout["theta"][:, 0], rollout["rcm_point"][:, 0]
    lower, upper = kin.lower.numpy(), kin.upper.numpy()
    m = kin.n_joints
    segments = m + 1
    margins = np.repeat([zone.margin for zone in keep_out.zones], segments)

    def clearances(q):
        return keep_out.clearances(kin.link_points(torch.tensor(q[:m])[None])).reshape(-1).numpy()  # (Z · S,)

    rows = []
    stop = args.stop if args.stop is not None else len(reference)
    for k in range(args.start, stop, args.every):
        rng = np.random.default_rng(k)

        def exact(x, k=k):
            flange, tip = (p[0].numpy() for p in kin.tool_points(torch.tensor(x[:m])[None]))
            return np.concatenate([tip - reference[k], flange + x[m] * (tip - flange) - ports[k]])

        def room(x):
            c = clearances(x)
            finite = np.isfinite(c)
            return (c[finite] - margins[finite]) - x[m + 1]

        best, pose = -np.inf, None
        for start in [theta[k]] + [theta[k] + rng.normal(0.0, 0.3, m) for _ in range(args.starts - 1)]:
            x0 = np.concatenate([np.clip(start, lower, upper), [0.6, 0.0]])
            found = minimize(
                lambda x: -x[m + 1],
                x0,
                method="SLSQP",
                bounds=[*zip(lower, upper, strict=True), (0.0, 1.0), (-1.0, 1.0)],
                constraints=[{"type": "eq", "fun": exact}, {"type": "ineq", "fun": room}],
                options={"maxiter": 200, "ftol": 1e-10},
            )
            x = found.x
            if np.abs(exact(x)).max() < 1e-7 and room(x).min() > -1e-7 and x[m + 1] > best:
                best, pose = x[m + 1], x
        per_zone = None
        if pose is not None:
            c = clearances(pose).reshape(len(keep_out.zones), segments)
            per_zone = {name: float(np.min(z[np.isfinite(z)])) * 1e3 for name, z in zip(keep_out.names, c, strict=True)}
        rows.append({"step": k, "slack_mm": float(best) * 1e3 if pose is not None else None, "clearance_mm": per_zone})
        print(f"step {k:5d}: slack {rows[-1]['slack_mm'] if pose is not None else 'none found'} mm | {per_zone}", flush=True)
    found = [r["slack_mm"] for r in rows if r["slack_mm"] is not None]
    print(f"least slack {min(found):.2f} mm over {len(found)} of {len(rows)} checked steps" if found else "no exact pose found")
    (args.run_dir / "zone_slack.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
