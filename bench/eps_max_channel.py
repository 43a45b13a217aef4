"""The game's eps_max on Plexe's 10 Hz radio: false fallbacks in heavy traffic without
attack (S3) against the gap it keeps under attack (S1), the rule beside it.

    python bench/eps_max_channel.py [--seeds 5] [--channel plexe] [--json]

At 100 Hz eps_max = 0.1 m (the paper's) gives no false fallback; at 10 Hz CACC's spacing
error is several times larger and eq. 6's spacing term reads it as an attack.
"""

from __future__ import annotations

import argparse
import json
import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from sim_harness.experiments.pool import run_job
from sim_harness.model.channel import PROFILES

EPS_MAX_M = (0.1, 0.2, 0.3, 0.5)


def one(job: tuple[str, str, float | None, int, str]) -> dict[str, Any]:
    name, baseline, eps, seed, channel = job
    overrides: dict[str, Any] = {"channel.profile": channel}
    if name == "S3":
        overrides["attack.kind"] = "none"
    if eps is not None:
        overrides["payoffs.eps_max_m"] = eps
    r = run_job(job(name, baseline, seed, overrides, record=False))
    return {"scenario": name, "baseline": baseline, "eps_max_m": eps, "seed": seed,
            "min_gap_m": r.min_gap_m, "collided": r.collided,
            "fallback_guard_pre_onset": r.fallback_fraction_guard_pre_onset,
            "first_fallback_after_onset_s": r.first_fallback_after_onset_s}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--channel", default="plexe", choices=sorted(PROFILES))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    jobs = [(name, "game_am30", eps, seed, args.channel) for name in ("S3", "S1")
            for eps in EPS_MAX_M for seed in range(args.seeds)]
    jobs += [("S1", "rule", None, seed, args.channel) for seed in range(args.seeds)]
    with ProcessPoolExecutor() as pool:
        rows = list(pool.map(one, jobs))
    table = []
    for eps in EPS_MAX_M:
        s3 = [r for r in rows if r["scenario"] == "S3" and r["eps_max_m"] == eps]
        s1 = [r for r in rows if r["scenario"] == "S1" and r["eps_max_m"] == eps]
        table.append({"eps_max_m": eps,
                      "s3_no_attack_guard_fallback": statistics.mean(
                          r["fallback_guard_pre_onset"] for r in s3),
                      "s3_collided": sum(r["collided"] for r in s3),
                      "s1_game_min_gap_m": statistics.mean(r["min_gap_m"] for r in s1),
                      "s1_game_collided": sum(r["collided"] for r in s1)})
    rule = [r for r in rows if r["baseline"] == "rule"]
    out = {"channel": args.channel, "seeds": args.seeds, "game": table,
           "s1_rule_min_gap_m": statistics.mean(r["min_gap_m"] for r in rule)}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"channel {args.channel}, {args.seeds} seeds; S1 rule: min gap "
          f"{out['s1_rule_min_gap_m']:.2f} m")
    print("| eps_max | S3 no attack: game's own fallbacks | S3 collisions | S1 attack: game "
          "min gap |")
    print("|---|---|---|---|")
    for t in table:
        print(f"| {t['eps_max_m']} m | {100 * t['s3_no_attack_guard_fallback']:.2f}% | "
              f"{t['s3_collided']}/{args.seeds} | {t['s1_game_min_gap_m']:.2f} m |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
