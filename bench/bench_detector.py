"""Detector inference: single-row latency through the scorer (IOBinding) and batch
throughput, for both committed models, on one core.

    python bench/bench_detector.py [--json]

Target (issue 3): batch throughput >= 5 M rows/s on one core at batch 1024.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from onboard.core.config import CycleConfig
from onboard.core.features import FEATURE_NAMES, Features
from onboard.runtime.onnx_scorer import OnnxScorer
from onboard.runtime.resources import model_path


def single_row(scorer: OnnxScorer, n: int = 20_000) -> dict[str, float]:
    rng = np.random.default_rng(0)
    rows = [Features(*rng.normal(0, 1, len(FEATURE_NAMES)).tolist()) for _ in range(256)]
    for f in rows:  # warm up
        scorer.score_value(f)
    durations = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        f = rows[i & 255]
        t0 = clock()
        scorer.score_value(f)
        durations[i] = clock() - t0
    us = durations / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max())}


def batch(scorer: OnnxScorer, batch_size: int = 1024, seconds: float = 2.0) -> float:
    x = np.random.default_rng(1).normal(0, 1, (batch_size, len(scorer.card.features)))
    x = x.astype(np.float32)
    scorer.score_batch(x)
    done = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        scorer.score_batch(x)
        done += batch_size
    return done / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    report: dict[str, object] = {"machine": f"{platform.machine()}, Python "
                                 f"{platform.python_version()}, intra-op threads 1"}
    for name in ("paper_dnn", "residual_cusum"):
        scorer = OnnxScorer(model_path(name), CycleConfig().window)
        report[name] = {"single_row": single_row(scorer),
                        "batch_1024_rows_per_s": batch(scorer)}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"machine: {report['machine']}")
    for name in ("paper_dnn", "residual_cusum"):
        r = report[name]
        s = r["single_row"]
        print(f"{name:15s} single row p50 {s['p50_us']:.1f} us, p99 {s['p99_us']:.1f} us; "
              f"batch 1024: {r['batch_1024_rows_per_s'] / 1e6:.1f} M rows/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
