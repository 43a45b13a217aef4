"""The spacing-error filter's trade-off: false ACC in heavy traffic without attack against
the minimum gap under attack, for several filter time constants.

    python bench/spacing_filter.py [--seeds N] [--json]
"""

from __future__ import annotations

import argparse
import json

from sim_harness.experiments.pool import job, run_job

TAUS_S = (0.0, 0.2, 0.5, 1.0, 2.0)


def _job(args: tuple[str, float, int, bool]) -> tuple[float, float, bool, float]:
    name, tau, seed, attack = args
    overrides: dict[str, object] = {"spacing.filter_tau_s": tau}
    if not attack:
        overrides["attack.kind"] = "none"
    r = run_job(job(name, "game_am30", seed, overrides, record=False))
    return r.fallback_fraction_pre_onset, r.min_gap_m, r.collided, r.min_gap_target_m


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from concurrent.futures import ProcessPoolExecutor

    rows = []
    with ProcessPoolExecutor() as pool:
        for tau in TAUS_S:
            benign = list(pool.map(_job, [("S3", tau, s, False) for s in range(args.seeds)]))
            attacked = list(pool.map(_job, [("S1", tau, s, True) for s in range(args.seeds)]))
            rows.append({
                "filter_tau_s": tau,
                "s3_heavy_no_attack_acc_fraction_mean": sum(b[0] for b in benign) / len(benign),
                "s3_heavy_no_attack_acc_fraction_max": max(b[0] for b in benign),
                "s1_attack_min_gap_m_mean": sum(a[1] for a in attacked) / len(attacked),
                "s1_attack_min_gap_target_m_mean": sum(a[3] for a in attacked) / len(attacked),
                "s1_attack_collisions": sum(a[2] for a in attacked),
            })
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"game am=30, sample policy, {args.seeds} seeds each")
    print(f"{'tau s':>6s} {'S3 heavy, no attack: ACC mean':>30s} {'max':>8s} "
          f"{'S1 attack: min gap m':>21s} {'3 to 2':>7s} {'collisions':>10s}")
    for r in rows:
        print(f"{r['filter_tau_s']:6.1f} {100 * r['s3_heavy_no_attack_acc_fraction_mean']:29.3f}% "
              f"{100 * r['s3_heavy_no_attack_acc_fraction_max']:7.3f}% "
              f"{r['s1_attack_min_gap_m_mean']:21.3f} {r['s1_attack_min_gap_target_m_mean']:7.3f} "
              f"{r['s1_attack_collisions']:10d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
