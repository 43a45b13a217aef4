"""Detector inference: single-row latency through the scorer (IOBinding) and batch
throughput, for every shipped model, on one core; and the plausibility checks: their
cost per beacon in the cycle, and the legacy and catch rules' rows a second.

    python bench/bench_detector.py [--json]

Target (issue 3): batch throughput >= 5 M rows/s on one core at batch 1024 (the ONNX
models; the checks' statistics are features beside theirs and cost the models nothing).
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
from onboard.runtime.resources import model_names, model_path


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


def checks() -> dict[str, float]:
    """The checks' step per beacon (a track at 100 Hz) and each rule's rows a second."""
    from onboard.core.checks import (
        EMPTY_CHECKS,
        CheckConfig,
        ChecksScorer,
        check_beacon_track,
        radar_accel_residual,
        radar_accel_step,
        radar_accel_z,
        radar_gap_z,
        radar_speed_z,
    )
    from onboard.core.features import WindowState, window_mean_mps
    from onboard.core.messages import Beacon, RadarSample

    cfg, n = CheckConfig(), 100_000
    beacons = [Beacon(2, k + 1, k * 0.01, 25.0 * k * 0.01, 25.0, 0.0) for k in range(n)]
    residuals = tuple(np.random.default_rng(2).normal(0, 0.3, 50).tolist())
    window = WindowState(residuals, 0.0, 0.0, None)
    radars = [RadarSample(2.0, 0.0, True, k * 0.01) for k in range(n)]
    state, accel = EMPTY_CHECKS, None
    t0 = time.perf_counter()
    for b, r in zip(beacons, radars, strict=True):  # every check: the track's and the radar's
        state = check_beacon_track(state, b, 0.01, cfg)
        radar_speed_z(window_mean_mps(window), len(residuals), 50, cfg)
        radar_gap_z(0.1, cfg)
        accel = radar_accel_step(accel, r, 0.0, b.accel_mps2, cfg)
        radar_accel_z(radar_accel_residual(accel, cfg), cfg)
    step_us = (time.perf_counter() - t0) / n * 1e6
    rng = np.random.default_rng(3)
    rows = [Features(*rng.normal(0, 0.5, len(FEATURE_NAMES)).tolist()) for _ in range(n)]
    out: dict[str, float] = {"track_step_us": step_us}
    for rule in ("legacy", "catch"):
        scorer = ChecksScorer(rule)
        t0 = time.perf_counter()
        for i, f in enumerate(rows):
            scorer.score(f, i)
        out[f"{rule}_rows_per_s"] = n / (time.perf_counter() - t0)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    report: dict[str, object] = {"machine": f"{platform.machine()}, Python "
                                 f"{platform.python_version()}, intra-op threads 1"}
    for name in model_names():
        scorer = OnnxScorer(model_path(name), CycleConfig().window)
        report[name] = {"single_row": single_row(scorer),
                        "batch_1024_rows_per_s": batch(scorer)}
    report["checks"] = checks()
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"machine: {report['machine']}")
    for name in model_names():
        r = report[name]
        s = r["single_row"]
        print(f"{name:18s} single row p50 {s['p50_us']:.1f} us, p99 {s['p99_us']:.1f} us; "
              f"batch 1024: {r['batch_1024_rows_per_s'] / 1e6:.1f} M rows/s")
    c = report["checks"]
    assert isinstance(c, dict)
    print(f"checks          {c['track_step_us']:.1f} us a beacon in the cycle (track + radar); "
          f"legacy {c['legacy_rows_per_s'] / 1e6:.2f} M rows/s, catch "
          f"{c['catch_rows_per_s'] / 1e6:.2f} M rows/s (pure Python, one row at a time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
