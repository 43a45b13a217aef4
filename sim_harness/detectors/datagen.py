"""Detector data from the virtual-time simulator, following the paper's protocol.

Each run: 5 km at 90 km/h in light or heavy traffic, no mitigation, a boiling-frog attack
on the beacons 2 -> 3 from 4,900 m (gamma 0.001, Vmax 10 km/h). One row per beacon vehicle
3 scored: the detector features the cycle core computed (``onboard.core.features``), the true
falsification and the label. Written as a reproducible .npz with a JSON manifest beside it.
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import onboard
import sim_harness
from onboard.core.config import CycleConfig, DefenderKind, PolicyConfig
from onboard.core.features import FEATURE_NAMES
from sim_harness.attack.strategy import KMH, AttackConfig, AttackKind
from sim_harness.detectors.npz import write_npz
from sim_harness.model.traffic import TrafficLevel
from sim_harness.virtual.world import DefenceConfig, WorldConfig, run

SCHEMA_VERSION = 1
TRAFFIC_CODE = {TrafficLevel.NONE: 0, TrafficLevel.LIGHT: 1, TrafficLevel.HEAVY: 2}
COLUMNS: dict[str, tuple[str, str]] = {  # name -> (dtype, unit or meaning)
    "run": ("int32", "index of the run in this file"),
    "traffic": ("int8", "0 none, 1 light, 2 heavy"),
    "t_s": ("float64", "s since the start of the run"),
    **{name: ("float64", name.rsplit("_", 1)[-1]) for name in FEATURE_NAMES},
    "offset_mps": ("float64", "true falsification of the received speed, m/s"),
    "label": ("uint8", "1 if the beacon was falsified"),
}


@dataclass(frozen=True, slots=True)
class RunSpec:
    seed: int
    traffic: TrafficLevel
    gamma: float = 0.001
    vmax_kmh: float = 10.0
    onset_m: float = 4900.0
    distance_m: float = 5000.0
    cruise_mps: float = 90.0 * KMH
    attack: AttackKind = AttackKind.GREEDY


def paper_protocol(split: str, first_seed: int | None = None) -> list[RunSpec]:
    """The paper's split: training 6 runs (3 light, 3 heavy), test 26 (13 + 13)."""
    if split == "train":
        n, base = 3, 0 if first_seed is None else first_seed
    elif split == "test":
        n, base = 13, 10_000 if first_seed is None else first_seed
    else:
        raise ValueError(f"unknown split {split!r}; use train or test")
    return [RunSpec(base + i, level) for i, level in
            enumerate([TrafficLevel.LIGHT] * n + [TrafficLevel.HEAVY] * n)]


def simulate(spec: RunSpec) -> dict[str, np.ndarray]:
    """One run's rows (columns of COLUMNS except ``run``)."""
    world = WorldConfig(distance_m=spec.distance_m, cruise_mps=spec.cruise_mps,
                        traffic=spec.traffic)
    attack = AttackConfig(kind=spec.attack, gamma=spec.gamma, vmax_mps=spec.vmax_kmh * KMH,
                          onset_m=spec.onset_m)
    defence = DefenceConfig(cycle=CycleConfig(policy=PolicyConfig(defender=DefenderKind.NONE)))
    result = run(world, attack, defence, spec.seed, record=True)
    trace = result.trace
    assert trace is not None
    scored = ~np.isnan(trace.features[:, 0])
    rows = {
        "traffic": np.full(int(scored.sum()), TRAFFIC_CODE[spec.traffic], np.int8),
        "t_s": trace.t_s[scored],
        **{name: trace.features[scored, i] for i, name in enumerate(FEATURE_NAMES)},
        "offset_mps": trace.offset_mps[scored],
        "label": (trace.offset_mps[scored] != 0.0).astype(np.uint8),
    }
    rows["onset_time_s"] = np.asarray([np.nan if result.onset_time_s is None
                                       else result.onset_time_s])
    rows["collided"] = np.asarray([result.collided])
    return rows


def generate(specs: list[RunSpec], progress: Callable[[int, int], None] | None = None,
             workers: int | None = None) -> tuple[dict[str, np.ndarray], list[dict]]:
    """All runs, concatenated in order; and one summary per run."""
    per_run: list[dict[str, np.ndarray]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, rows in enumerate(pool.map(simulate, specs)):
            per_run.append(rows)
            if progress:
                progress(i + 1, len(specs))
    columns = {"run": np.concatenate([np.full(len(r["t_s"]), i, np.int32)
                                      for i, r in enumerate(per_run)])}
    for name in COLUMNS:
        if name != "run":
            columns[name] = np.concatenate([r[name] for r in per_run]).astype(COLUMNS[name][0])
    summaries = [{"seed": s.seed, "traffic": s.traffic.value, "rows": len(r["t_s"]),
                  "attacked_rows": int(r["label"].sum()),
                  "onset_time_s": float(r["onset_time_s"][0]),
                  "collided": bool(r["collided"][0])} for s, r in zip(specs, per_run,
                                                                       strict=True)]
    return columns, summaries


def source_sha256() -> str:
    """Hash of the code that makes the data (the cycle core and the simulator)."""
    digest = hashlib.sha256()
    for package in (onboard, sim_harness):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            digest.update(str(path.relative_to(root.parent)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_dataset(specs: list[RunSpec], out: Path, split: str,
                  progress: Callable[[int, int], None] | None = None) -> dict:
    """``out`` (.npz) and ``out`` with .json: the manifest. Returns the manifest."""
    columns, summaries = generate(specs, progress)
    write_npz(out, columns)
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "split": split,
        "columns": {name: {"dtype": d, "unit": u} for name, (d, u) in COLUMNS.items()},
        "feature_names": list(FEATURE_NAMES),
        "feature_window": asdict(CycleConfig().window),
        "runs": [{**asdict(spec), "traffic": spec.traffic.value, "attack": spec.attack.value,
                  **summary} for spec, summary in zip(specs, summaries, strict=True)],
        "rows": len(columns["t_s"]),
        "attacked_rows": int(columns["label"].sum()),
        "code": {"version": getattr(onboard, "__version__", "0"),
                 "source_sha256": source_sha256()},
        "data_sha256": file_sha256(out),
    }
    manifest_path(out).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return manifest


def manifest_path(data_path: Path) -> Path:
    return data_path.with_suffix(".json")


def manifest_sha256(manifest: dict) -> str:
    return hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()


def load_dataset(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Columns and manifest; refuses a file whose bytes are not the manifest's."""
    manifest = json.loads(manifest_path(path).read_text())
    if file_sha256(path) != manifest["data_sha256"]:
        raise ValueError(f"{path}: contents do not match the sha256 in {manifest_path(path)}")
    with np.load(path, allow_pickle=False) as data:
        columns = {name: data[name] for name in data.files}
    return columns, manifest


def stderr_progress(done: int, total: int) -> None:
    width = 30
    filled = int(width * done / total)
    end = "\n" if done == total else ""
    print(f"\r  runs [{'#' * filled}{'.' * (width - filled)}] {done}/{total}", end=end,
          file=sys.stderr, flush=True)
