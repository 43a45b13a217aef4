"""The results tables of docs/results.md in virtual time, in one run: every baseline of S1,
S2 and S3 under both ACC laws (the paper's, the default, and Rajamani's), S1 and S3 under
the channel profiles, the field's manoeuvres with both cooperative laws, the decision policies, the
scenarios with the ONNX detectors, and Table 1.

    python bench/results.py [--seeds 5] [--json] [--out docs/results.json]

Seeds 0..N-1 (5 by default, as those tables). Minimum gaps are given over every
follower pair (``min_gap_m``) and for the attacked pair (``min_gap_target_m``, vehicle 3
to 2). Each cell is the mean over seeds with the range beside it. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from onboard.core.config import Fallback
from onboard.runtime.resources import model_path
from sim_harness.cli.scenario_cmd import table1_rows
from sim_harness.experiments.pool import Job, job, run_jobs
from sim_harness.model.controllers import AccLaw, Cooperative
from sim_harness.model.result import RunResult
from sim_harness.plan.baselines import BASELINES, DEFENDED

POLICIES = (("sample", 0.0), ("sample", 1.0), ("threshold", 0.0), ("threshold", 1.0))
DETECTORS = ("paper_dnn", "residual_cusum")
DETECTOR_BASELINES = DEFENDED
CHANNELS = ("plexe", "lossy", "bursty")
# (scenario, ACC law, fallback, radar range: None for the law's) under each channel profile;
# dCACC keeps a 1.6 s time gap, beyond the paper's 20 m radar: it gets a 200 m one
CHANNEL_SETS = (("S1", AccLaw.PAPER, Fallback.ACC, None),
                ("S3", AccLaw.PAPER, Fallback.ACC, None),
                ("S3", AccLaw.RAJAMANI, Fallback.ACC, None),
                ("S3", AccLaw.PAPER, Fallback.DCACC, 200.0))
MANOEUVRES = ("sinusoidal", "braking", "accel-brake")


def cell(results: list[RunResult]) -> dict[str, Any]:
    def stats(values: list[float]) -> dict[str, float]:
        return {"mean": round(statistics.mean(values), 3), "min": round(min(values), 3),
                "max": round(max(values), 3)}

    onset = [r for r in results if r.onset_time_s is not None]
    after = [r.collision_time_s - r.onset_time_s for r in onset if r.collision_time_s is not None]
    first_acc = [r.first_fallback_after_onset_s for r in results
                 if r.first_fallback_after_onset_s is not None]
    return {
        "min_gap_m": stats([r.min_gap_m for r in results]),
        "min_gap_target_m": stats([r.min_gap_target_m for r in results]),
        "min_gap_by_pair_m": {p: round(statistics.mean(r.min_gap_by_pair_m[p] for r in results),
                                       3) for p in results[0].min_gap_by_pair_m},
        "collided_runs": sum(r.collided for r in results), "runs": len(results),
        "collision_after_onset_s": stats(after) if after else None,
        "first_fallback_after_onset_s": stats(first_acc) if first_acc else None,
        "fallback_fraction_pre_onset": stats([r.fallback_fraction_pre_onset for r in results]),
        "fallback_fraction_post_onset": stats([r.fallback_fraction_post_onset for r in results]),
        "fallback_fraction_loss_pre_onset": stats(
            [r.fallback_fraction_loss_pre_onset for r in results]),
        "fallback_fraction_loss_post_onset": stats(
            [r.fallback_fraction_loss_post_onset for r in results]),
        "fallback_fraction_guard_post_onset": stats(
            [r.fallback_fraction_guard_post_onset for r in results]),
        "mode_switches": round(statistics.mean(r.mode_switches for r in results), 1),
        "string_stable_runs": sum(bool(r.string_stability.get("string_stable"))
                                  for r in results),
        "max_spacing_error_m": {v: round(statistics.mean(
            r.string_stability["followers"][v]["max_spacing_error_m"] for r in results), 4)
            for v in results[0].string_stability.get("followers", {})},
        "speed_amplification_l2": {v: round(statistics.mean(
            r.string_stability["followers"][v]["speed_amplification"]["l2"] for r in results), 4)
            for v in results[0].string_stability.get("followers", {})},
    }


def batch(jobs: list[Job], keys: list[tuple[str, ...]], label: str
          ) -> dict[tuple[str, ...], list[RunResult]]:
    t0 = time.monotonic()
    results = run_jobs(jobs, progress=lambda _: None)
    print(f"results: {label}: {len(jobs)} runs in {time.monotonic() - t0:.0f} s",
          file=sys.stderr, flush=True)
    grouped: dict[tuple[str, ...], list[RunResult]] = {}
    for key, result in zip(keys, results, strict=True):
        grouped.setdefault(key, []).append(result)
    return grouped


def measure(seeds: int) -> dict[str, Any]:
    out: dict[str, Any] = {"seeds": list(range(seeds))}
    jobs, keys = [], []
    for name in ("S1", "S2", "S3"):
        for baseline in BASELINES:
            for seed in range(seeds):
                jobs.append(job(name, baseline, seed, record=False))
                keys.append((name, baseline))
    out["scenarios"] = {f"{k[0]} {k[1]}": cell(v)
                        for k, v in batch(jobs, keys, "S1-S3 baselines").items()}
    jobs, keys = [], []
    for name in ("S1", "S2", "S3"):
        for baseline in BASELINES:
            for seed in range(seeds):
                jobs.append(job(name, baseline, seed, {"world.acc_law": "rajamani"},
                                record=False))
                keys.append((name, baseline))
    out["scenarios_rajamani"] = {f"{k[0]} {k[1]}": cell(v) for k, v in batch(
        jobs, keys, "S1-S3 baselines, Rajamani's ACC").items()}
    jobs, keys = [], []
    for name, law, fallback, radar_m in CHANNEL_SETS:
        for profile in CHANNELS:
            # the paper's guard on the real radios (--guard paper): what loss does to the
            # paper's model; bench/road_goals.py measures the road's guard
            overrides = {"channel.profile": profile, "world.acc_law": law.value,
                         "policy.fallback": fallback.value, "guard.profile": "paper"}
            if radar_m is not None:
                overrides["sensors.radar_range_m"] = radar_m
            for baseline in BASELINES:
                for seed in range(seeds):
                    jobs.append(job(name, baseline, seed, overrides, record=False))
                    keys.append((name, profile, f"{law.value}/{fallback.value}", baseline))
    out["channels"] = {" ".join(k): cell(v)
                       for k, v in batch(jobs, keys, "channel profiles").items()}
    jobs, keys = [], []
    for name in MANOEUVRES:
        for law in Cooperative:
            for profile in ("ideal", "plexe"):
                overrides = {"world.cooperative": law.value, "channel.profile": profile,
                             "attack.kind": "none", "guard.profile": "paper"}
                for seed in range(seeds):
                    jobs.append(job(name, "none", seed, overrides, record=False))
                    keys.append((name, law.value, profile))
    out["manoeuvres"] = {" ".join(k): cell(v)
                         for k, v in batch(jobs, keys, "manoeuvres").items()}
    jobs, keys = [], []
    for rule, dwell in POLICIES:
        for baseline in ("game_am10", "game_am30"):
            for seed in range(seeds):
                jobs.append(job("S1", baseline, seed,
                                {"policy.rule": rule, "policy.acc_dwell_s": dwell},
                                record=False))
                keys.append((rule, str(dwell), baseline))
    out["policies"] = {" ".join(k): cell(v) for k, v in batch(jobs, keys, "policies").items()}
    jobs, keys = [], []
    for name in ("S1", "S2", "S3"):
        for detector in DETECTORS:
            for baseline in DETECTOR_BASELINES:
                for seed in range(seeds):
                    jobs.append(job(name, baseline, seed,
                                    {"detector.model": str(model_path(detector))},
                                    record=False))
                    keys.append((name, detector, baseline))
    out["detectors"] = {" ".join(k): cell(v)
                        for k, v in batch(jobs, keys, "ONNX detectors").items()}
    t0 = time.monotonic()
    out["table1"] = table1_rows(0, seeds)
    print(f"results: table 1 in {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    return out


def _gap(c: dict[str, Any], key: str = "min_gap_m") -> str:
    if c["collided_runs"] == c["runs"]:
        after = c["collision_after_onset_s"]
        return f"collides {after['mean']:.2f} s after onset" if after else "collides"
    g = c[key]
    text = f"{g['mean']:.2f} m ({g['min']:.2f}-{g['max']:.2f})"
    if c["collided_runs"]:
        text += f", {c['collided_runs']}/{c['runs']} collide"
    return text


def _seconds(stats: dict[str, float] | None) -> str:
    return "-" if stats is None else f"{stats['mean']:.2f} s"


def markdown(out: dict[str, Any]) -> str:
    lines = ["| scenario | baseline | min gap, all pairs | vehicle 3 to 2 | 1st ACC after onset "
             "| ACC before onset | switches |", "|---|---|---|---|---|---|---|"]
    for key, c in out["scenarios"].items():
        name, baseline = key.split()
        first = _seconds(c["first_fallback_after_onset_s"])
        lines.append(f"| {name} | {baseline} | {_gap(c)} | {_gap(c, 'min_gap_target_m')} | "
                     f"{first} | "
                     f"{100 * c['fallback_fraction_pre_onset']['mean']:.3f}% | "
                     f"{c['mode_switches']} |")
    lines += ["", "Rajamani's ACC:", "",
              "| scenario | baseline | min gap, all pairs | vehicle 3 to 2 | 1st ACC after onset |",
              "|---|---|---|---|---|"]
    for key, c in out["scenarios_rajamani"].items():
        name, baseline = key.split()
        lines.append(f"| {name} | {baseline} | {_gap(c)} | {_gap(c, 'min_gap_target_m')} | "
                     f"{_seconds(c['first_fallback_after_onset_s'])} |")
    lines += ["", "| scenario | channel | ACC law / fallback | baseline | min gap, all pairs | "
              "ACC before onset (loss) | ACC after onset: loss / guard | 1st ACC after onset |",
              "|---|---|---|---|---|---|---|---|"]
    for key, c in out["channels"].items():
        name, profile, law, baseline = key.split()
        lines.append(
            f"| {name} | {profile} | {law} | {baseline} | {_gap(c)} | "
            f"{100 * c['fallback_fraction_pre_onset']['mean']:.2f}% "
            f"({100 * c['fallback_fraction_loss_pre_onset']['mean']:.2f}%) | "
            f"{100 * c['fallback_fraction_loss_post_onset']['mean']:.1f}% / "
            f"{100 * c['fallback_fraction_guard_post_onset']['mean']:.1f}% | "
            f"{_seconds(c['first_fallback_after_onset_s'])} |")
    lines += ["", "| manoeuvre | controller | channel | max spacing error, followers 2/3/4 "
              "| speed amplification (L2) | string stable | collided |",
              "|---|---|---|---|---|---|---|"]
    for key, c in out["manoeuvres"].items():
        name, law, profile = key.split()
        errors = " / ".join(f"{1000 * e:.0f} mm" for e in c["max_spacing_error_m"].values())
        amp = " / ".join(f"{a:.3f}" for a in c["speed_amplification_l2"].values())
        lines.append(f"| {name} | {law} | {profile} | {errors} | {amp} | "
                     f"{c['string_stable_runs']}/{c['runs']} | {c['collided_runs']}/{c['runs']} |")
    lines += ["", "| policy | dwell | baseline | min gap, all pairs | vehicle 3 to 2 | switches |",
              "|---|---|---|---|---|---|"]
    for key, c in out["policies"].items():
        rule, dwell, baseline = key.split()
        lines.append(f"| {rule} | {dwell} s | {baseline} | {_gap(c)} | "
                     f"{_gap(c, 'min_gap_target_m')} | {c['mode_switches']} |")
    lines += ["", "| scenario | detector | baseline | min gap, all pairs | vehicle 3 to 2 | "
              "1st ACC after onset |", "|---|---|---|---|---|---|"]
    for key, c in out["detectors"].items():
        name, detector, baseline = key.split()
        first = _seconds(c["first_fallback_after_onset_s"])
        lines.append(f"| {name} | {detector} | {baseline} | {_gap(c)} | "
                     f"{_gap(c, 'min_gap_target_m')} | {first} |")
    lines += ["", "| attacker vs defender | realized | expected | paper | min gap, all pairs |",
              "|---|---|---|---|---|"]
    for r in out["table1"]:
        lines.append(f"| {r['attacker']} vs {r['defender']} | ({r['realized'][0]:.1f}, "
                     f"{r['realized'][1]:.1f}) | ({r['expected'][0]:.1f}, "
                     f"{r['expected'][1]:.1f}) | ({r['paper'][0]}, {r['paper'][1]}) | "
                     f"{r['min_gap_m']:.2f} m |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    out = measure(args.seeds)
    if args.out is not None:
        args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2) if args.json else markdown(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
