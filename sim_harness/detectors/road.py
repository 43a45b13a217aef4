"""Detectors for the road: every shipped detector trained or re-thresholded on runs of the
worlds it is to run in, production sensors on Plexe's three radios (docs/design.md,
"Detectors for the road").

The worlds: ``road`` (four trucks) and S3 with the paper's cars on production sensors,
each on ``plexe``, ``lossy`` and ``bursty``. Three splits of runs, disjoint in seeds:
*train* (benign and attacked: what a model learns from, and the CUSUMs' drift), *calibration*
(benign, held out: where every threshold is chosen, so that no honest statistic of a run the
model has not seen passes it by less than a stated margin) and *test* (benign and attacked,
held out again: the rates each card states, per sensor profile and radio, the chance node's
in that world). The attack is each scenario's own boiling frog (2 -> 3 after 4 km).

What each becomes (``<name>_road``):

* ``residual_cusum_road``: the speed residual's CUSUM with a drift above the honest bias of
  production odometers (each vehicle's scale error, 0.5 % sd, makes the beacon's speed and
  the radar's differ by a constant a pair: a CUSUM whose drift is below it adds it up for
  ever), the drift ``bias_margin`` x the largest per-run benign bias in training; the
  threshold ``margin`` x the largest benign statistic of the calibration runs;
* ``residual_cusum_all_road``: the speed's and the acceleration's CUSUMs, each against its
  own threshold so chosen; the gap's is left out: the claimed gap comes from two GNSS fixes,
  whose errors (2.5 m CEP each) are metres apart, and no threshold both clears them and
  catches a speed falsification;
* ``paper_dnn_road``, ``paper_dnn_cacc_road``: the paper's network and protocol trained on
  the road's training runs; the threshold the least above 0.9 that clears every benign score
  of the calibration runs by ``logit_margin`` (in log-odds), or 1 where an honest score
  saturates at 1 (then a report needs a saturated score);
* ``legacy_road``, ``catch_road``: the core's checks, each judged against a gate (z > gate
  fails) of ``margin`` x its largest benign z in calibration, at least 1 (catch's gates
  twice that: its confidence starts at half a gate, and no honest check should add to it).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.checks import CHECK_FEATURES, ROAD_CHECKS, ChecksScorer
from onboard.core.features import FEATURE_NAMES, WindowConfig
from onboard.runtime.model_card import CARD_FORMAT, world_key
from sim_harness.detectors.evaluate import evaluate
from sim_harness.detectors.npz import write_npz
from sim_harness.detectors.onnx_build import cusum_ratio_model, cusum_test_model
from sim_harness.detectors.train import (
    ACCEL_CUSUM_FEATURES,
    CUSUM_FEATURES,
    PaperDnnConfig,
    _card,
    _summary,
    cusum_scores,
    cusum_thresholds,
    matrix,
    onnx_scores,
    ratio_scores,
    train_paper_dnn,
    write_model,
)

SENSORS = "production"
CHANNELS = ("plexe", "lossy", "bursty")
# name -> (scenario, overrides): the road's trucks, and S3's cars on production sensors
WORLDS: dict[str, tuple[str, dict[str, Any]]] = {
    "road": ("road", {}),
    "S3": ("S3", {"sensors.profile": SENSORS, "guard.profile": "road"}),
}
SPLITS = {"train": 10_000, "calibration": 11_000, "test": 12_000}  # first seeds: clear of
# the seeds the studies and bench/road_goals.py run (0 up)
ROAD_MODELS = ("residual_cusum_road", "residual_cusum_all_road", "paper_dnn_road",
               "paper_dnn_cacc_road")
ROAD_RULES = tuple(ROAD_CHECKS)
COLUMNS = ("world", "channel", "t_s", *FEATURE_NAMES, "offset_mps", "label")


@dataclass(frozen=True, slots=True)
class RoadConfig:
    runs: int = 6  # per world, radio and class (benign / attacked) in each split
    margin: float = 1.25  # a threshold (or a gate) over the largest honest statistic
    bias_margin: float = 1.5  # the speed CUSUM's drift over the largest honest bias
    logit_margin: float = 1.0  # a DNN's threshold over its largest honest score, log-odds
    accel_floor_mps2: float = 1.0  # the acceleration CUSUM's least threshold
    window: WindowConfig = field(default_factory=WindowConfig)
    dnn: PaperDnnConfig = field(default_factory=PaperDnnConfig)


@dataclass(frozen=True, slots=True)
class RoadRun:
    world: str  # a key of WORLDS
    channel: str
    seed: int
    attacked: bool
    window: WindowConfig


def runs_of(split: str, cfg: RoadConfig, window: WindowConfig) -> list[RoadRun]:
    """A split's runs: ``cfg.runs`` benign (and, but for calibration, attacked) per world
    and radio, seeds from the split's first."""
    base = SPLITS[split]
    kinds = (False,) if split == "calibration" else (False, True)
    return [RoadRun(world, channel, base + i, attacked, window)
            for world in WORLDS for channel in CHANNELS for attacked in kinds
            for i in range(cfg.runs)]


def simulate(spec: RoadRun) -> dict[str, np.ndarray]:
    """One run's rows: every cycle the target (vehicle 3) scored, undefended."""
    from sim_harness.plan.params import coerce, plan
    from sim_harness.virtual.world import run

    scenario, overrides = WORLDS[spec.world]
    params = {**overrides, "channel.profile": spec.channel,
              **{f"window.{k}": v for k, v in asdict(spec.window).items()}}
    if not spec.attacked:
        params["attack.kind"] = "none"
    p = plan(scenario, "none", {k: coerce(k, v) for k, v in params.items()}, spec.seed)
    result = run(p.scenario.world, p.scenario.attack, p.defence, spec.seed, record=True)
    trace = result.trace
    assert trace is not None
    scored = ~np.isnan(trace.features[:, 0])
    n = int(scored.sum())
    return {"world": np.full(n, list(WORLDS).index(spec.world), np.int8),
            "channel": np.full(n, CHANNELS.index(spec.channel), np.int8),
            "t_s": trace.t_s[scored],
            **{name: trace.features[scored, i] for i, name in enumerate(FEATURE_NAMES)},
            "offset_mps": trace.offset_mps[scored],
            "label": (trace.offset_mps[scored] != 0.0).astype(np.uint8)}


def generate(specs: list[RoadRun], workers: int | None = None,
             progress: Callable[[int, int], None] | None = None) -> dict[str, np.ndarray]:
    """Every run's rows, concatenated in order, with ``run`` (its index)."""
    per_run: list[dict[str, np.ndarray]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, rows in enumerate(pool.map(simulate, specs, chunksize=1)):
            per_run.append(rows)
            if progress:
                progress(i + 1, len(specs))
    out = {"run": np.concatenate([np.full(len(r["t_s"]), i, np.int32)
                                  for i, r in enumerate(per_run)])}
    for name in COLUMNS:
        out[name] = np.concatenate([r[name] for r in per_run])
    return out


def write_split(columns: dict[str, np.ndarray], specs: list[RoadRun], out: Path, split: str
                ) -> str:
    """The split as .npz with its manifest beside it; the manifest's sha256."""
    write_npz(out, columns)
    manifest = {"split": split, "sensors": SENSORS, "worlds": {k: v[0] for k, v in
                                                                WORLDS.items()},
                "channels": list(CHANNELS),
                "runs": [{**asdict(s), "window": asdict(s.window)} for s in specs],
                "rows": len(columns["t_s"]), "attacked_rows": int(columns["label"].sum()),
                "data_sha256": hashlib.sha256(out.read_bytes()).hexdigest()}
    text = json.dumps(manifest, indent=1, sort_keys=True)
    out.with_suffix(".json").write_text(text + "\n")
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------ choices


def road_window(train: dict[str, np.ndarray], cfg: RoadConfig) -> tuple[WindowConfig, float]:
    """The window of the road's CUSUMs: the speed residual's drift over the largest honest
    per-run bias in training; (window, that bias)."""
    benign = train["label"] == 0
    bias = 0.0
    for r in np.unique(train["run"][benign]):
        rows = benign & (train["run"] == r)
        bias = max(bias, abs(float(np.mean(train["speed_residual_mps"][rows]))))
    drift = max(cfg.window.cusum_drift_mps, math.ceil(100 * cfg.bias_margin * bias) / 100)
    return replace(cfg.window, cusum_drift_mps=drift), bias


def dnn_threshold(benign_scores: np.ndarray, cfg: RoadConfig) -> float:
    """The least threshold of at least the paper's 0.9 that clears every honest score by
    ``logit_margin`` in log-odds. Where an honest score reaches 1 (the float32 sigmoid
    saturates) no threshold clears it: 1.0, a report only on a saturated score, and the
    card's test rates say what false alarms that leaves."""
    top = float(np.max(benign_scores)) if benign_scores.size else 0.0
    if top >= 1.0:
        return 1.0
    logit = math.log(top / (1.0 - top)) if top > 0 else -math.inf
    return max(cfg.dnn.threshold, 1.0 / (1.0 + math.exp(-(logit + cfg.logit_margin))))


def check_gates(calibration: dict[str, np.ndarray], rule: str, cfg: RoadConfig
                ) -> dict[str, float]:
    """Each check's gate: ``margin`` x its largest honest z in calibration, at least 1
    (catch_road's twice that)."""
    benign = calibration["label"] == 0
    factor = 2.0 if ROAD_CHECKS[rule] == "catch" else 1.0
    return {name: round(max(1.0, factor * cfg.margin * float(np.max(
        calibration[name][benign]))), 3) for name in CHECK_FEATURES}


# ------------------------------------------------------------------ rates by world


def rates_by_world(scores: np.ndarray, threshold: float, test: dict[str, np.ndarray]
                   ) -> dict[str, Any]:
    """Per-cycle rates on the held-out test runs, per sensor profile and radio (both worlds
    of each radio together), and per scenario beside."""
    report = scores >= threshold
    label = test["label"].astype(bool)

    def rates(rows: np.ndarray) -> dict[str, Any]:
        attacked, benign = rows & label, rows & ~label
        n_a, n_b = int(attacked.sum()), int(benign.sum())
        runs = test["run"]
        benign_runs = np.unique(runs[benign])
        return {"tpr": round(float(report[attacked].mean()), 6) if n_a else 0.0,
                "fpr": round(float(report[benign].mean()), 8) if n_b else 0.0,
                "attacked_cycles": n_a, "benign_cycles": n_b,
                "benign_runs": int(benign_runs.size),
                "benign_runs_with_fp": int(sum(bool(report[benign & (runs == r)].any())
                                               for r in benign_runs))}

    worlds: dict[str, Any] = {}
    for c, channel in enumerate(CHANNELS):
        on = test["channel"] == c
        worlds[world_key(SENSORS, channel)] = {
            **rates(on), "by_scenario": {name: rates(on & (test["world"] == w))
                                         for w, name in enumerate(WORLDS)}}
    return {"source": "per-cycle rates on the held-out test runs (sim_harness.detectors."
                      "road): tpr of the cycles an attacker's beacon reached the target, fpr "
                      "of the benign cycles; the chance node's in that world",
            "worlds": worlds}


def _world_section(split_sha: dict[str, str], cfg: RoadConfig) -> dict[str, Any]:
    return {"sensors": SENSORS, "channels": list(CHANNELS),
            "scenarios": {k: v[0] for k, v in WORLDS.items()},
            "runs_per_cell": cfg.runs, "splits": {s: {"first_seed": SPLITS[s],
                                                      "manifest_sha256": split_sha[s]}
                                                  for s in SPLITS}}


# ------------------------------------------------------------------ the models


def _metrics(scores: Callable[[dict[str, np.ndarray]], np.ndarray], threshold: float,
             train: dict[str, np.ndarray], test: dict[str, np.ndarray]) -> dict[str, Any]:
    return {"train": _summary(evaluate(scores(train), threshold, train)),
            "test": _summary(evaluate(scores(test), threshold, test))}


def _finish_card(card: dict[str, Any], scores_test: np.ndarray, threshold: float,
                 test: dict[str, np.ndarray], world: dict[str, Any],
                 calibration: dict[str, Any]) -> dict[str, Any]:
    card["world"] = world
    card["calibration"] = calibration
    by_world = rates_by_world(scores_test, threshold, test)
    card["rates_by_world"] = by_world
    pooled = evaluate(scores_test, threshold, {**test, "run": test["run"]})
    card["rates"] = {"tpr": round(float(pooled["attack_recall"]), 6),
                     "fpr": round(float(pooled["benign_false_alarm_rate"]), 8),
                     "source": "per-cycle rates on the held-out test runs of every road world "
                               "together (rates_by_world has each)"}
    return card


def train_cusum_road(train: dict[str, np.ndarray], calibration: dict[str, np.ndarray],
                     test: dict[str, np.ndarray], window: WindowConfig, bias: float,
                     world: dict[str, Any], cfg: RoadConfig) -> tuple[bytes, dict[str, Any]]:
    by_residual, (threshold, _) = cusum_thresholds(
        calibration, (("speed_mps", CUSUM_FEATURES, 0.0),), cfg.margin, "calibration runs")
    largest = by_residual["speed_mps"]
    model = cusum_test_model(threshold, threshold / 8.0, "residual_cusum_road")

    def scores(c: dict[str, np.ndarray]) -> np.ndarray:
        return cusum_scores(c, threshold)

    metrics = _metrics(scores, 0.5, train, test)
    training = {"rows": len(train["t_s"]),
                "method": "two-sided CUSUM of the radar cross-check of the speed; drift "
                          f"{cfg.bias_margin} x the largest honest per-run bias in training "
                          f"({bias:.3f} m/s), threshold {cfg.margin} x the largest honest "
                          "statistic in the calibration runs",
                "largest_benign_bias_mps": bias, "largest_benign_cusum_mps": largest,
                "cusum_threshold_mps": threshold}
    card = _card("residual_cusum_road", CUSUM_FEATURES, 0.5, window, model, training, metrics)
    return model, _finish_card(card, scores(test), 0.5, test, world,
                               {"largest_benign_cusum_mps": largest})


ALL_ROAD_FEATURES = CUSUM_FEATURES + ACCEL_CUSUM_FEATURES


def train_cusum_all_road(train: dict[str, np.ndarray], calibration: dict[str, np.ndarray],
                         test: dict[str, np.ndarray], window: WindowConfig, bias: float,
                         world: dict[str, Any], cfg: RoadConfig
                         ) -> tuple[bytes, dict[str, Any]]:
    largest, thresholds = cusum_thresholds(
        calibration, (("speed_mps", CUSUM_FEATURES, 0.0),
                      ("accel_mps2", ACCEL_CUSUM_FEATURES, cfg.accel_floor_mps2)),
        cfg.margin, "calibration runs")
    model = cusum_ratio_model(thresholds, "residual_cusum_all_road")

    def scores(c: dict[str, np.ndarray]) -> np.ndarray:
        return ratio_scores(c, ALL_ROAD_FEATURES, thresholds)

    metrics = _metrics(scores, 0.5, train, test)
    training = {"rows": len(train["t_s"]),
                "method": "two-sided CUSUMs of the radar cross-checks of speed and "
                          f"acceleration (the speed's drift {window.cusum_drift_mps} m/s, as "
                          f"residual_cusum_road's); each threshold {cfg.margin} x the largest "
                          "honest statistic of its residual in the calibration runs, at least "
                          f"{cfg.accel_floor_mps2} m/s^2 for the acceleration; the gap's left "
                          "out (it carries two GNSS errors, metres apart)",
                "largest_benign_bias_mps": bias, "largest_benign_cusum": largest,
                "thresholds": dict(zip(ALL_ROAD_FEATURES, thresholds, strict=True)),
                "cusum_threshold_mps": thresholds[0]}
    card = _card("residual_cusum_all_road", ALL_ROAD_FEATURES, 0.5, window, model, training,
                 metrics)
    return model, _finish_card(card, scores(test), 0.5, test, world,
                               {"largest_benign_cusum": largest})


def train_dnn_road(kind: str, train: dict[str, np.ndarray], calibration: dict[str, np.ndarray],
                   test: dict[str, np.ndarray], world: dict[str, Any], cfg: RoadConfig,
                   log: Any = None) -> tuple[bytes, dict[str, Any]]:
    """``kind``: paper_dnn or paper_dnn_cacc, trained on the road's runs as ``<kind>_road``."""
    name = f"{kind}_road"
    model, card, _ = train_paper_dnn(train, "", test, cfg.dnn, log=log, name=kind)
    features = tuple(card["features"])
    calib_benign = calibration["label"] == 0
    top = float(np.max(onnx_scores(model, matrix(calibration, features)[calib_benign])))
    threshold = dnn_threshold(np.asarray([top]), cfg)
    train_scores = onnx_scores(model, matrix(train, features))
    test_scores = onnx_scores(model, matrix(test, features))
    card["name"] = name
    card["threshold"] = threshold
    card["metrics"] = _metrics(lambda c: train_scores if c is train else test_scores,
                               threshold, train, test)
    card["training"]["method"] += (f"; trained on the road's runs, the threshold the least of "
                                   f"at least {cfg.dnn.threshold} clearing every honest score "
                                   f"of the calibration runs by {cfg.logit_margin} in log-odds")
    card["training"].pop("manifest_sha256", None)
    card["training"]["rows"] = len(train["t_s"])
    return model, _finish_card(card, test_scores, threshold, test, world,
                               {"largest_benign_score": top})


def road_rule(rule: str, calibration: dict[str, np.ndarray], test: dict[str, np.ndarray],
              world: dict[str, Any], cfg: RoadConfig) -> dict[str, Any]:
    """A road rule's entry of models/checks.json: its gates, rates and rates by world."""
    gates = check_gates(calibration, rule, cfg)
    scorer = ChecksScorer(rule, gates=tuple(gates[n] for n in CHECK_FEATURES))
    scores = checks_scores(scorer, test)
    entry: dict[str, Any] = {
        "gates": gates,
        "method": f"the core's checks ({ROAD_CHECKS[rule]}), each judged against a gate: "
                  f"{cfg.margin} x its largest honest z in the calibration runs, at least 1"
                  + (" (twice that for catch: its confidence starts at half a gate)"
                     if ROAD_CHECKS[rule] == "catch" else ""),
        "world": world}
    return _finish_card(entry, scores, 0.5, test, world, {
        "largest_benign_z": {n: float(np.max(calibration[n][calibration["label"] == 0]))
                             for n in CHECK_FEATURES}})


def checks_scores(scorer: ChecksScorer, columns: dict[str, np.ndarray]) -> np.ndarray:
    """The checks' scores of every row (1.0 where they report, else their score)."""
    from onboard.core.features import Features

    z = np.column_stack([columns[n] for n in CHECK_FEATURES])
    base = [0.0] * (len(FEATURE_NAMES) - len(CHECK_FEATURES))
    out = np.empty(len(z))
    for i, row in enumerate(z):
        result = scorer.score(Features(*base, *row.tolist()), i)
        out[i] = 1.0 if result.report else min(result.score, 0.49)
    return out


# ------------------------------------------------------------------ build


def build(out_dir: Path, data_dir: Path, cfg: RoadConfig = RoadConfig(),
          workers: int | None = None, log: Callable[[str], None] = print,
          progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Generate the splits, choose, train, write every road model beside its card in
    ``out_dir`` and the road rules into ``out_dir``/checks.json; a summary by name."""
    log("road detectors: the training runs, at the default window (for the drift)")
    first = runs_of("train", cfg, cfg.window)
    window, bias = road_window(generate(first, workers, progress), cfg)
    log(f"road window: the speed CUSUM's drift {window.cusum_drift_mps} m/s (largest honest "
        f"bias {bias:.3f} m/s)")
    data: dict[str, dict[str, np.ndarray]] = {}
    shas: dict[str, str] = {}
    for split in SPLITS:
        specs = runs_of(split, cfg, window)
        log(f"{split}: {len(specs)} runs")
        data[split] = generate(specs, workers, progress)
        shas[split] = write_split(data[split], specs, data_dir / f"{split}.npz", split)
    world = _world_section(shas, cfg)
    train, calibration, test = data["train"], data["calibration"], data["test"]
    summary: dict[str, Any] = {}
    for name, make in (
            ("residual_cusum_road", lambda: train_cusum_road(train, calibration, test, window,
                                                             bias, world, cfg)),
            ("residual_cusum_all_road", lambda: train_cusum_all_road(
                train, calibration, test, window, bias, world, cfg)),
            ("paper_dnn_road", lambda: train_dnn_road("paper_dnn", train, calibration, test,
                                                      world, cfg)),
            ("paper_dnn_cacc_road", lambda: train_dnn_road("paper_dnn_cacc", train,
                                                           calibration, test, world, cfg))):
        log(f"training {name}")
        model, card = make()
        write_model(model, card, out_dir / f"{name}.onnx")
        summary[name] = card
    checks_path = out_dir / "checks.json"
    raw = json.loads(checks_path.read_text()) if checks_path.exists() else {
        "format": CARD_FORMAT, "name": "checks", "rules": {}}
    for rule in ROAD_RULES:
        raw.setdefault("rules", {})[rule] = road_rule(rule, calibration, test, world, cfg)
        summary[rule] = raw["rules"][rule]
    checks_path.write_text(json.dumps(raw, indent=2) + "\n")
    return summary


def table(summary: dict[str, Any]) -> str:
    """Markdown: per detector, each world's false alarms and recall a cycle (test runs)."""
    keys = [world_key(SENSORS, c) for c in CHANNELS]
    lines = ["| detector | " + " | ".join(f"{k} fpr / tpr" for k in keys) + " |",
             "|---|" + "---|" * len(keys)]
    for name, card in summary.items():
        cells = []
        for k in keys:
            r = card["rates_by_world"]["worlds"][k]
            cells.append(f"{100 * r['fpr']:.3f} % ({r['benign_runs_with_fp']}/"
                         f"{r['benign_runs']}) / {r['tpr']:.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
