"""Which detector trained for the road leaves the fewest collisions under the threat
catalog: a first, cheap pass before bench/road_goals.py measures the best one in full.

    python bench/road_best_detector.py [--detectors A,B,...] [--seeds 2] [--workers 2]

S1 and S3 with the paper's cars on production sensors and the road's guard, on Plexe's
radio, the game defender (alpha_m 30), every attack of the catalog: per detector and
scenario, the runs that collided and which attacks, the least gap of any attack and the
boiling frog's (docs/results.md, "The goals with the road's detector").
"""

from __future__ import annotations

import argparse
import time

from sim_harness.experiments.matrix import MatrixSpec, run_matrix

DETECTORS = "residual_cusum_all_road,legacy_road,catch_road,residual_cusum_road"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--detectors", default=DETECTORS)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    t0 = time.monotonic()
    print("| detector | scenario | collided runs | attacks with a collision | least gap m "
          "(attack) | BoilingFrog least gap m |")
    print("|---|---|---|---|---|---|")
    for detector in args.detectors.split(","):
        for scenario in ("S1", "S3"):
            spec = MatrixSpec(scenario, defenders=("game_am30",), seeds=args.seeds,
                              detector_model=detector,
                              overrides={"sensors.profile": "production",
                                         "guard.profile": "road", "channel.profile": "plexe"})
            matrix = run_matrix(spec, lambda _: None, args.workers)
            cells = {a: by["game_am30"] for a, by in matrix.items() if a != "none"}
            hit = sorted(a for a, c in cells.items() if c["collided"])
            worst = min(cells, key=lambda a: cells[a]["min_gap_m"])
            print(f"| {detector} | {scenario} | "
                  f"{sum(c['collided'] for c in cells.values())}/"
                  f"{sum(c['runs'] for c in cells.values())} | {', '.join(hit) or '-'} | "
                  f"{cells[worst]['min_gap_m']:.2f} ({worst}) | "
                  f"{cells['BoilingFrog']['min_gap_m']:.2f} |", flush=True)
    print(f"{time.monotonic() - t0:.0f} s")


if __name__ == "__main__":
    main()
