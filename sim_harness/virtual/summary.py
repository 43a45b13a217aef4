"""Run results as the stable JSON objects the CLI prints."""

from __future__ import annotations

import math
from typing import Any

from sim_harness.model.result import RunResult


def _round(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(value, digits)


def run_summary(result: RunResult) -> dict[str, Any]:
    after = None
    if result.collision_time_s is not None and result.onset_time_s is not None:
        after = result.collision_time_s - result.onset_time_s
    return {
        "min_gap_m": _round(result.min_gap_m),
        "min_gap_target_m": _round(result.min_gap_target_m),
        "min_gap_by_pair_m": {pair: _round(g) for pair, g in result.min_gap_by_pair_m.items()},
        "collided": result.collided,
        "collision_time_s": _round(result.collision_time_s, 2),
        "fallback_fraction_pre_onset": _round(result.fallback_fraction_pre_onset, 6),
        "fallback_fraction_post_onset": _round(result.fallback_fraction_post_onset, 6),
        "fallback_fraction_loss_pre_onset": _round(result.fallback_fraction_loss_pre_onset, 6),
        "fallback_fraction_guard_pre_onset": _round(result.fallback_fraction_guard_pre_onset,
                                                    6),
        "fallback_fraction_loss_post_onset": _round(result.fallback_fraction_loss_post_onset,
                                                    6),
        "fallback_fraction_guard_post_onset": _round(
            result.fallback_fraction_guard_post_onset, 6),
        "onset_time_s": _round(result.onset_time_s, 2),
        "collision_after_onset_s": _round(after, 2),
        "first_fallback_after_onset_s": _round(result.first_fallback_after_onset_s, 2),
        "first_report_after_onset_s": _round(result.first_report_after_onset_s, 2),
        "mode_switches": result.mode_switches,
        "mode_switches_by_vehicle": result.mode_switches_by_vehicle,
        "string_stability": _rounded_tree(result.string_stability),
    }


def detection_columns(result: RunResult) -> dict[str, int]:
    """The target's detection counts and its core's rejects, as flat columns
    (``detection_tp`` ... ``detection_tn``, ``rejects_<reason>``): what a study's rows and
    the matrix's cells are made of."""
    out = {f"detection_{k}": n for k, n in result.detection_counts.items()}
    out.update({f"rejects_{reason}": n for reason, n in result.rejects.items()})
    return out


def _rounded_tree(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _rounded_tree(v) for k, v in value.items()}
    if isinstance(value, float):
        return _round(value, 6)
    return value


def _mean(values: list[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return _round(sum(kept) / len(kept)) if kept else None


def _merged(values: list[Any]) -> Any:
    """Nested per-pair or per-vehicle values over runs: numbers averaged, flags all()."""
    first = values[0]
    if isinstance(first, dict):
        return {k: _merged([v[k] for v in values]) for k in first}
    if isinstance(first, bool):
        return all(values)
    return _mean(values)


def seeds_summary(results: list[RunResult], first_seed: int) -> dict[str, Any]:
    """One seed: that run's summary. Several: the same keys over all of them (mean of
    gaps and fractions, ``collided`` if any collided, mean collision time of those that
    did), with each run under ``runs``."""
    runs = [run_summary(r) for r in results]
    if len(runs) == 1:
        return runs[0]
    out: dict[str, Any] = {}
    for key in runs[0]:
        if key == "collided":
            out[key] = any(r[key] for r in runs)
            continue
        if isinstance(runs[0][key], dict):  # per pair or vehicle: the mean of each
            out[key] = _merged([r[key] for r in runs])
            continue
        values = [r[key] for r in runs if r[key] is not None]
        out[key] = _round(sum(values) / len(values)) if values else None
    for key in ("min_gap_m", "min_gap_target_m"):
        out[f"{key}_range"] = [min(r[key] for r in runs), max(r[key] for r in runs)]
    out["collided_runs"] = sum(r["collided"] for r in runs)
    out["runs"] = [{"seed": first_seed + i, **r} for i, r in enumerate(runs)]
    return out
