"""What a worker does: a batch of a study's runs, each to one row of the results.

A run's key is the hash of what decides its outcome: the scenario, the defender, every
parameter the study sets, the seed, the code version (the package version and a hash of the
sources that make a run) and, for an ONNX detector, the model file's hash. The same key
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

import onboard
import sim_harness
from sim_harness.study.params import plan
from sim_harness.summary import detection_columns, run_summary
from sim_harness.world import RunResult, run

# the sources a run's numbers depend on (the CLI, the live harness, plots and the study's
# own engine and reports do not: changing them keeps every finished run)
_RUN_SOURCES = (("onboard", "core/**/*.py"), ("onboard", "runtime/onnx_scorer.py"),
                ("onboard", "runtime/model_card.py"), ("onboard", "runtime/scorers.py"),
                ("sim_harness", "*.py"),
                ("sim_harness", "detectors/*.py"), ("sim_harness", "study/params.py"),
                ("sim_harness", "study/run.py"))
_NOT_RUN = {"plots.py", "gambit_tree.py", "string_stability.py"}


@functools.cache
def code_version() -> str:
    """``VERSION+SHA12``: the package version and the hash of the sources of a run."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        package = version("platoon-guard")
    except PackageNotFoundError:
        package = "0+unknown"
    digest = hashlib.sha256()
    for module, pattern in _RUN_SOURCES:
        root = Path((onboard if module == "onboard" else sim_harness).__file__).parent
        for path in sorted(root.glob(pattern)):
            if path.name in _NOT_RUN and path.parent == root:
                continue
            digest.update(f"{module}/{path.relative_to(root)}".encode())
            digest.update(path.read_bytes())
    return f"{package}+{digest.hexdigest()[:12]}"


@functools.lru_cache(maxsize=32)
def _file_sha256(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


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
    if model in CHECK_DETECTORS:  # the checks are code: the code version keys them
        return f"checks-{model}"
    return None if model is None else _file_sha256(model)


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
