"""Recheck the searched "no"s of the benchmark's port map (1024 ports × 64 targets around the default port).

Runs the map twice, with and without the S-R-S proofs, and re-decides every pair the two disagree on and
every "no" that the search (not a proof) gave, with a 16× larger search of our own (256 starts × 240
iterations, proofs off) and with Drake's IK from 256 starts (when pydrake is installed). Prints one line
per pair; the planning page (docs/planning.md) quotes it.

    python scripts/recheck_no.py [--ports N]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from baornn_torch import build_kinematics  # noqa: E402
from baornn_torch.errors import BAORNNError  # noqa: E402
from baornn_torch.planning import ReachOptions, search_reach  # noqa: E402
from baornn_torch.planning.sets import port_disc, target_grid  # noqa: E402

sys.path.insert(0, str(ROOT / "scripts"))
from bench import HOME, PORT_TARGETS, RCM  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ports", type=int, default=1024)
    args = parser.parse_args(argv)
    kin = build_kinematics(ROOT / "urdf" / "iiwa14.urdf", backend="fused", tool_length=0.30, dtype=torch.float64)
    home = torch.tensor(HOME, dtype=torch.float64)
    targets = target_grid(**PORT_TARGETS)
    ports, _ = port_disc(RCM, (0.0, 0.0, 1.0), 0.05, args.ports)
    alone = search_reach(kin, ports, targets, home, ReachOptions(proofs=False))
    full = search_reach(kin, ports, targets, home, ReachOptions())
    searched_no = ~full.reachable & ~full.proven & ~full.too_deep & ~full.beyond_reach
    pairs = sorted(set(map(tuple, ((alone.reachable != full.reachable) | searched_no).nonzero().tolist())))
    print(
        f"{args.ports} ports × {len(targets)} targets: {int(full.reachable.sum())} reachable, {int(full.proven.sum())} proven out, "
        f"{int(searched_no.sum())} searched no; without the proofs {int(alone.reachable.sum())} reachable; rechecking {len(pairs)} pairs"
    )
    try:
        from baornn_torch.planning.drake_peer import DrakeReach

        drake = DrakeReach(ROOT / "urdf" / "iiwa14.urdf", kin)
    except BAORNNError as error:
        print(f"no Drake peer: {error}")
        drake = None
    larger = ReachOptions(starts=256, iterations=240, proofs=False, seed=5)
    for i, j in pairs:
        big = search_reach(kin, ports[i], targets[j][None], home, larger)
        peer = "–" if drake is None else bool(drake.solve(ports[i], targets[j][None], home, starts=256).reachable[0, 0])
        print(
            f"port {i} target {j}: with proofs {bool(full.reachable[i, j])}, without {bool(alone.reachable[i, j])}, "
            f"256 starts {bool(big.reachable[0, 0])}, Drake 256 starts {peer}; best tip error {float(full.tip_error[i, j]) * 1e3:.4f} mm, "
            f"{full.binding(i, j, kin) or 'reachable'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
