"""What the road does to today's results, in virtual time, in one run: S1-S3, every
baseline, under the paper's world and under real sensors (``production``) and trucks, and
every detector's benign false-positive rate and recall over the catalog under the
``paper``, ``veremi`` and ``production`` sensors (what ``platoon-sim detector characterise
--sensors`` measures).

    python bench/road_results.py [--seeds 5] [--detector-seeds 5] [--json]
                                 [--out docs/road_results.json]

Seeds 0..N-1. The scenarios keep the paper's radio (``ideal``), the paper's ACC and the
paper's guard (``--guard paper``), so the only change from docs/results.json's S1-S3 table
is the sensors or the vehicles. Prints
markdown tables (docs/results.md, "On the road: sensors and trucks").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from results import batch, cell

from sim_harness.experiments.pool import job
from sim_harness.plan.baselines import BASELINES

# the paper's guard throughout (--guard paper): what the road does to the paper's model
# (bench/road_goals.py measures the road's guard)
PAPER_GUARD = {"guard.profile": "paper"}
WORLDS: dict[str, dict[str, Any]] = {
    "paper": dict(PAPER_GUARD),
    "production": {"sensors.profile": "production", **PAPER_GUARD},
    "truck": {"vehicle.type": "truck", **PAPER_GUARD},
    "production + truck": {"sensors.profile": "production", "vehicle.type": "truck",
                           **PAPER_GUARD},
}
PROFILES = ("paper", "veremi", "production")
DETECTORS = ("residual_cusum", "residual_cusum_all", "paper_dnn", "paper_dnn_cacc", "legacy",
             "catch")


def scenarios(seeds: int) -> dict[str, Any]:
    jobs, keys = [], []
    for world, overrides in WORLDS.items():
        for name in ("S1", "S2", "S3"):
            for baseline in BASELINES:
                for seed in range(seeds):
                    jobs.append(job(name, baseline, seed, overrides, record=False))
                    keys.append((world, name, baseline))
    out = {}
    for key, results in batch(jobs, keys, "S1-S3 by world").items():
        c = cell(results)
        c["mode_switches"] = round(sum(r.mode_switches for r in results) / len(results), 1)
        out[" | ".join(key)] = c
    return out


def detectors(seeds: int) -> dict[str, Any]:
    from sim_harness.cli.args import UsageError, detector_model_from_args
    from sim_harness.detectors.characterise import characterise
    from sim_harness.experiments.matrix import MatrixSpec, attack_names

    attacks = attack_names("all")
    out: dict[str, Any] = {}
    for model_name in DETECTORS:
        try:
            model = detector_model_from_args(argparse.Namespace(detector=model_name))
        except UsageError as err:
            raise SystemExit(f"road_results: {err}") from None
        assert model is not None
        for profile in PROFILES:
            t0 = time.monotonic()
            section = characterise(MatrixSpec("S1", attacks, seeds=seeds, seed=0,
                                              detector_model=model,
                                              overrides={"sensors.profile": profile,
                                                         **PAPER_GUARD}))
            scored = {a: r["tpr"] for a, r in section["attacks"].items()
                      if a not in section["not_scored"]}
            out[f"{model_name} | {profile}"] = {
                "benign_fpr": section["benign"]["fpr"],
                "attacked_fpr": _mean([r["fpr"] for r in section["attacks"].values()]),
                "mean_recall": _mean(list(scored.values())),
                "minimum": section["minimum"],
                "recall": scored, "runs": (len(attacks) + 1) * seeds}
            print(f"road_results: {model_name} under {profile}: "
                  f"{time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    return out


def _mean(values: list[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return round(sum(kept) / len(kept), 4) if kept else None


def markdown(out: dict[str, Any]) -> str:
    lines = ["| world | scenario | baseline | min gap m (mean, range) | collided | ACC pre | "
             "switches |", "|---|---|---|---|---|---|---|"]
    for key, c in out["scenarios"].items():
        world, name, baseline = key.split(" | ")
        gap = c["min_gap_m"]
        lines.append(f"| {world} | {name} | {baseline} | {gap['mean']:.2f} ({gap['min']:.2f}-"
                     f"{gap['max']:.2f}) | {c['collided_runs']}/{c['runs']} | "
                     f"{c['fallback_fraction_pre_onset']['mean']:.1%} | {c['mode_switches']:g} |")
    lines += ["", "| detector | sensors | benign FPR | mean recall | least recall |",
              "|---|---|---|---|---|"]
    for key, d in out["detectors"].items():
        model, profile = key.split(" | ")
        least = d["minimum"]
        least_text = "-" if least is None else f"{least['tpr']:.3f} ({least['attack']})"
        recall = "-" if d["mean_recall"] is None else f"{d['mean_recall']:.3f}"
        lines.append(f"| {model} | {profile} | {d['benign_fpr']:.4f} | {recall} | "
                     f"{least_text} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--detector-seeds", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    out = {"seeds": list(range(args.seeds)), "detector_seeds": list(range(args.detector_seeds)),
           "scenarios": scenarios(args.seeds), "detectors": detectors(args.detector_seeds)}
    if args.out is not None:
        args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2) if args.json else markdown(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
