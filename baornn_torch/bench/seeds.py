"""BAORNN+ over cell seeds: the accuracy table's maxima are tail figures of one seed's trials, so each
scene, path and budget gets 8 cell seeds of 8 trials (the settling cell seeded alike).

Rows: accuracy rows with ``cell_seed``; the Markdown adds the worst seed's figures against the targets.
"""

from __future__ import annotations

from ..errors import BAORNNError
from .accuracy import OTHER_SCENES, PLUS, run_spec, scene_spec
from .common import mm

NAME = "seed_study"
HEADING = "## BAORNN+ over cell seeds"
SIZES = {
    "full": dict(cell_seeds=range(8), trials=8),
    "quick": None,
    # 8 steps: a lead-in of 2 (the preset's 50 would reach back along an 8-step line far out of reach)
    "tiny": dict(cell_seeds=range(2), trials=2, steps=8, budgets=((16, 5),), scenes=1, lead_in=2),
}


def run(mode: str, select) -> list[dict]:
    """The full study; --quick leaves it out (it is the longest section), --tiny runs 2 seeds of a few steps."""
    sizes = SIZES[mode]
    if sizes is None or not select.wants("baornn_plus"):
        return []
    budgets = sizes.get("budgets", SEED_STUDY_BUDGETS)
    plus = {**PLUS, "lead_in": sizes.get("lead_in", PLUS["lead_in"])}
    return seed_study(sizes["cell_seeds"], sizes["trials"], budgets, steps=sizes.get("steps", 1000), scenes=sizes.get("scenes"), plus=plus)


#: BAORNN+'s accuracy targets: tracking RMS, tracking max, RCM max [mm]
TARGETS_MM = {"tracking_rms_mm": 0.005, "tracking_max_mm": 0.02, "rcm_max_mm": 0.01}
#: the seed study's budgets (P, K): the preset's, and one that fits the 1 ms tick
SEED_STUDY_BUDGETS = ((64, 10), (16, 5))


def seed_study(
    cell_seeds=range(8), trials: int = 8, budgets=SEED_STUDY_BUDGETS, steps: int = 1000, scenes: int | None = None, plus=None
) -> list[dict]:
    """BAORNN+ over cell seeds on every scene and path, at the preset's budget and a tick-sized one.

    The accuracy table's maxima are tail figures of one seed's trials; this gives each (scene, path,
    budget) 8 cell seeds of 8 trials (the settling cell seeded alike), 64 runs of the path in all
    (``scenes``: only the first so many, the default scene first; ``plus``: BAORNN+'s spec, the preset's by
    default). A run that fails is a row with its error.
    """
    scenes = ([dict(scene="default")] + [scene_spec(*scene) for scene in OTHER_SCENES])[:scenes]
    plus = PLUS if plus is None else plus
    rows = []
    for pairs, k in budgets:
        for scene in scenes:
            for trajectory in ("circle", "line"):
                for seed in cell_seeds:
                    spec = dict(
                        controller="baornn_plus",
                        trajectory=trajectory,
                        rcm_weight=2.5,
                        **{**plus, "pairs": pairs, "iterations": k},
                        **scene,
                        seed=seed,
                    )
                    try:
                        row = run_spec(spec, steps, trials)
                    except BAORNNError as exc:  # the study keeps its other rows
                        rows.append(
                            {
                                **{key: spec[key] for key in ("controller", "scene", "trajectory", "pairs")},
                                "cell_seed": seed,
                                "error": str(exc),
                            }
                        )
                        print(f"seed  P={pairs} K={k} {scene['scene'][:14]} {trajectory} seed={seed}: FAILED: {exc}", flush=True)
                        continue
                    rows.append(row)
                    print(
                        f"seed  P={pairs} K={k} {scene['scene'][:14]:14s} {trajectory:6s} seed={seed}: track rms {row['tracking_rms_mm']:.4f}"
                        f" max {row['tracking_max_mm']:.4f} | rcm max {row['rcm_max_mm']:.4f} mm",
                        flush=True,
                    )
    return rows


def seed_summary(rows: list[dict]) -> list[dict]:
    """Per (scene, path, P, K): the worst over the cell seeds of each target figure, and whether it is met."""
    groups: dict[tuple, list[dict]] = {}
    for r in (r for r in rows if "error" not in r):
        groups.setdefault((r["scene"], r["trajectory"], r["pairs"], r["iterations_per_step"]), []).append(r)
    out = []
    for (scene, trajectory, pairs, k), group in groups.items():
        worst = {key: max(r[key] for r in group) for key in TARGETS_MM}
        out.append(
            {
                "scene": scene,
                "trajectory": trajectory,
                "pairs": pairs,
                "iterations_per_step": k,
                "cell_seeds": len(group),
                "trials": sum(r["seeds"] for r in group),
                **worst,
                "meets_targets": all(worst[key] <= TARGETS_MM[key] for key in TARGETS_MM),
            }
        )
    return out


def markdown(rows: list[dict]) -> list[str]:
    """This section's rows as Markdown lines, its heading first."""
    out = [
        HEADING + " (8 trials each; the worst seed's figures, mm)",
        "",
        "| scene | path | P | K | cell seeds | trials | tracking RMS | tracking max | RCM max | targets met |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in seed_summary(rows):
        out.append(
            f"| {r['scene']} | {r['trajectory']} | {r['pairs']} | {r['iterations_per_step']} | {r['cell_seeds']} | {r['trials']} | "
            f"{mm(r['tracking_rms_mm'])} | {mm(r['tracking_max_mm'])} | {mm(r['rcm_max_mm'])} | {'yes' if r['meets_targets'] else 'no'} |"
        )
    out += [
        "",
        "Per seed:",
        "",
        "| scene | path | P | K | cell seed | tracking RMS | tracking max | RCM max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['scene']} | {r['trajectory']} | {r['pairs']} | – | {r['cell_seed']} | failed: {r['error']} |")
            continue
        out.append(
            f"| {r['scene']} | {r['trajectory']} | {r['pairs']} | {r['iterations_per_step']} | {r['cell_seed']} | "
            f"{mm(r['tracking_rms_mm'])} | {mm(r['tracking_max_mm'])} | {mm(r['rcm_max_mm'])} |"
        )
    return out
