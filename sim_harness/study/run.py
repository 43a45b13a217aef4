"""What a worker does: a batch of a study's runs, each to one row of the results.

A run's key is the hash of what decides its outcome: the scenario, the defender, every
parameter the study sets, the seed, the code version (the package version and a hash of the
sources a run executes: :mod:`sim_harness.study.version`) and, for a detector, its model
file's and its card's hashes. The same key
means the same numbers, on any worker, so a finished key is never run again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import socket
import time
from enum import Enum
from pathlib import Path
from typing import Any

from onboard.runtime.model_card import card_path, checks_card_path
from sim_harness.model.result import RunResult
from sim_harness.plan.params import plan
from sim_harness.virtual.summary import detection_columns, run_summary
from sim_harness.virtual.world import run


@functools.lru_cache(maxsize=32)
def _file_sha256(path: str) -> str:
    """The file's hash, or of its absence (a model without a card)."""
    p = Path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.exists() else "absent"


def plain(value: Any) -> Any:
    """A parameter value as the results hold it: enums by name, tuples as lists."""
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, tuple):
        return list(value)
    return value


def run_key(scenario: str, defender: str, params: dict[str, Any], seed: int,
            version: str, model_sha256: str | None = None) -> str:
    blob = json.dumps({"scenario": scenario.upper(), "defender": defender,
                       "params": {k: plain(v) for k, v in sorted(params.items())},
                       "seed": seed, "code": version, "model": model_sha256},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def model_sha256(scenario: str, defender: str, params: dict[str, Any]) -> str | None:
    from onboard.core.checks import CHECK_DETECTORS

    model = plan(scenario, defender, params, 0).defence.detector_model
    if model in CHECK_DETECTORS:  # the checks are code; their card gives the chance rates
        return f"checks-{model}-{_file_sha256(str(checks_card_path()))}"
    if model is None:
        return None
    # the graph, and the card that gives its threshold and chance rates
    return _file_sha256(model) + _file_sha256(str(card_path(Path(model))))[:16]


def metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The compare JSON of one run, flat: per pair ``min_gap_3_2_m``, per vehicle
    ``mode_switches_v3``, ``max_spacing_error_v3_m``, ``speed_amplification_l2_v3``."""
    out: dict[str, Any] = {}
    for key, value in summary.items():
        if key == "min_gap_by_pair_m":
            for pair, gap in value.items():
                out[f"min_gap_{pair.replace(':', '_')}_m"] = gap
        elif key == "mode_switches_by_vehicle":
            for vid, n in value.items():
                out[f"mode_switches_v{vid}"] = n
        elif key == "string_stability":
            out["string_stable"] = value["string_stable"]
            for vid, f in value["followers"].items():
                out[f"max_spacing_error_v{vid}_m"] = f["max_spacing_error_m"]
                out[f"rms_spacing_error_v{vid}_m"] = f["rms_spacing_error_m"]
                out[f"speed_amplification_linf_v{vid}"] = f["speed_amplification"]["linf"]
                out[f"speed_amplification_l2_v{vid}"] = f["speed_amplification"]["l2"]
        else:
            out[key] = value
    return out


def run_row(result: RunResult) -> dict[str, Any]:
    """One run's metrics as a study's row holds them (and the matrix's cells are made of)."""
    return {**metrics(run_summary(result)), **detection_columns(result)}


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """One run: the task's identity, its metrics, its wall time and where it ran."""
    start = time.perf_counter()
    p = plan(task["scenario"], task["defender"], task["params"], task["seed"])
    result = run(p.scenario.world, p.scenario.attack, p.defence, p.seed, record=False)
    row = {"key": task["key"], **run_row(result)}
    row["wall_s"] = time.perf_counter() - start
    row["host"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def run_batch(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The unit of work a Dask worker gets: runs that take about a second or more together."""
    rows = []
    for task in tasks:
        try:
            rows.append(run_one(task))
        except Exception as err:  # one run's failure is reported, not the batch's
            rows.append({"key": task["key"], "error": f"{task['defender']} seed "
                         f"{task['seed']} {task['params']}: {type(err).__name__}: {err}"})
    return rows
