"""The committed ONNX detectors on freshly simulated held-out runs, with the training attack
and with attack parameters they were not trained on.

    python bench/detector_generalisation.py [--runs 26] [--json]
"""

from __future__ import annotations

import argparse
import json

from onboard.core.config import CycleConfig
from onboard.runtime.onnx_scorer import OnnxScorer
from onboard.runtime.resources import model_path
from sim_harness.detectors.datagen import RunSpec, generate
from sim_harness.detectors.evaluate import evaluate
from sim_harness.detectors.train import matrix
from sim_harness.model.traffic import TrafficLevel

SETTINGS = (  # (label, RunSpec overrides)
    ("as trained: gamma 0.001, Vmax 10 km/h, onset 4,900 m", {}),
    ("gamma 0.002 (twice as fast)", {"gamma": 0.002}),
    ("gamma 0.0005 (half as fast)", {"gamma": 0.0005}),
    ("Vmax 5 km/h, onset 4,000 m (reaches its cap)", {"vmax_kmh": 5.0, "onset_m": 4000.0}),
    ("onset 3,000 m", {"onset_m": 3000.0}),
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=26)
    parser.add_argument("--seed", type=int, default=40_000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    scorers = {name: OnnxScorer(model_path(name), CycleConfig().window)
               for name in ("paper_dnn", "paper_dnn_cacc", "residual_cusum",
                            "residual_cusum_all")}
    rows = []
    for label, overrides in SETTINGS:
        specs = [RunSpec(args.seed + i, TrafficLevel.LIGHT if i % 2 else TrafficLevel.HEAVY,
                         **overrides) for i in range(args.runs)]
        columns, _ = generate(specs)
        for name, scorer in scorers.items():
            m = evaluate(scorer.score_batch(matrix(columns, scorer.card.features)),
                         scorer.threshold, columns)
            rows.append({"setting": label, "model": name,
                         **{k: v for k, v in m.items() if k != "delays_s"}})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{args.runs} runs per setting (half light, half heavy traffic), seeds from {args.seed}")
    print(f"{'setting':48s} {'model':15s} {'recall':>7s} {'false al.':>10s} {'precision':>9s} "
          f"{'median delay s':>14s} {'detected':>9s}")
    for r in rows:
        delay = "-" if r["median_delay_s"] is None else f"{r['median_delay_s']:.2f}"
        print(f"{r['setting']:48s} {r['model']:15s} {r['attack_recall']:7.3f} "
              f"{r['benign_false_alarm_rate']:10.2e} {r['precision']:9.3f} {delay:>14s} "
              f"{r['detected_runs']:>4d}/{r['attacked_runs']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
