"""Detectors for the road: the checks' gates, the thresholds' rules, the rates by world a card
carries and the chance node that takes them (sim_harness.detectors.road,
onboard.runtime.model_card)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.checks import CHECK_FEATURES, ChecksScorer
from onboard.core.features import FEATURE_NAMES, Features, WindowConfig
from onboard.runtime.model_card import ModelCardError, chance_rates, world_key
from sim_harness.detectors.road import (
    CHANNELS,
    RoadConfig,
    check_gates,
    dnn_threshold,
    rates_by_world,
    road_window,
    train_cusum_all_road,
    train_cusum_road,
)


def features(**z: float) -> Features:
    values = {name: 0.0 for name in FEATURE_NAMES}
    values.update(z)
    return Features(**values)


def test_a_gate_moves_where_a_check_fails() -> None:
    gates = tuple(2.0 if n == "check_gap_radar_z" else 1.0 for n in CHECK_FEATURES)
    road = ChecksScorer("legacy_road", gates=gates)
    paper = ChecksScorer("legacy")
    honest_gnss = features(check_gap_radar_z=1.8)
    assert paper.score(honest_gnss, 0).report and not road.score(honest_gnss, 0).report
    assert road.score(features(check_gap_radar_z=2.1), 0).report
    # the other checks keep their gate of 1
    assert road.score(features(check_speed_radar_z=1.1), 0).report
    catch = ChecksScorer("catch_road", gates=tuple(2 * g for g in gates))
    assert not catch.score(features(check_gap_radar_z=1.8), 0).report
    assert ChecksScorer("catch").score(features(check_gap_radar_z=1.8), 0).report


def test_a_road_rule_needs_its_gates_and_gates_are_checked() -> None:
    with pytest.raises(ValueError, match="give gates"):
        ChecksScorer("legacy_road")
    with pytest.raises(ValueError, match="gates must be"):
        ChecksScorer("legacy_road", gates=(1.0, 2.0))
    with pytest.raises(ValueError, match="gates must be"):
        ChecksScorer("legacy_road", gates=(0.5,) * len(CHECK_FEATURES))
    with pytest.raises(ValueError, match="gates must be"):
        ChecksScorer("legacy_road", gates=(math.nan,) * len(CHECK_FEATURES))


def test_the_chance_node_takes_the_worlds_rates_where_the_card_has_them() -> None:
    by_world = {"worlds": {"production/plexe": {"tpr": 0.9, "fpr": 0.001}}}
    own = (0.7, 0.0)
    assert chance_rates("m", own, None, "card", by_world, "production/plexe") == (0.9, 0.001)
    assert chance_rates("m", own, None, "card", by_world, "production/bursty") == own
    assert chance_rates("m", own, None, "card", by_world, "") == own
    assert chance_rates("m", own, None, "card", None, "production/plexe") == own
    bad = {"worlds": {"production/plexe": {"tpr": 1.5, "fpr": 0.0}}}
    with pytest.raises(ModelCardError, match=r"rates_by_world\['production/plexe'\]"):
        chance_rates("m", own, None, "card", bad, "production/plexe")
    assert world_key("production", "lossy") == "production/lossy"


def test_a_dnn_threshold_clears_the_largest_honest_score() -> None:
    cfg = RoadConfig()
    assert dnn_threshold(np.asarray([0.2, 0.5]), cfg) == 0.9  # never below the paper's
    top = 0.99
    thr = dnn_threshold(np.asarray([top]), cfg)
    assert thr > top
    assert math.log(thr / (1 - thr)) - math.log(top / (1 - top)) == pytest.approx(1.0)
    assert dnn_threshold(np.asarray([1.0]), cfg) == 1.0


def _columns(runs: list[tuple[np.ndarray, np.ndarray, int, int]]) -> dict[str, np.ndarray]:
    """Synthetic rows: per run (speed residual, label, world, channel)."""
    out: dict[str, list[np.ndarray]] = {name: [] for name in
                                        ("run", "world", "channel", "t_s", "label",
                                         "offset_mps", *FEATURE_NAMES)}
    for i, (residual, label, world, channel) in enumerate(runs):
        n = len(residual)
        up = np.zeros(n)
        down = np.zeros(n)
        for k in range(1, n):
            up[k] = max(0.0, up[k - 1] + residual[k] - 0.3)
            down[k] = max(0.0, down[k - 1] - residual[k] - 0.3)
        cols = {"run": np.full(n, i), "world": np.full(n, world),
                "channel": np.full(n, channel), "t_s": np.arange(n) * 0.1,
                "label": label, "offset_mps": label * 2.0}
        for name in FEATURE_NAMES:
            cols[name] = np.zeros(n)
        cols.update(speed_residual_mps=residual, residual_cusum_up_mps=up,
                    residual_cusum_down_mps=down, check_kalman_z=np.abs(residual),
                    check_gap_radar_z=np.full(n, 1.6))
        for name, value in cols.items():
            out[name].append(np.asarray(value, float))
    return {name: np.concatenate(v) for name, v in out.items()}


def _runs(seed: int, attacked: bool) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    runs = []
    for world in (0, 1):
        for channel in range(len(CHANNELS)):
            bias = rng.normal(0, 0.1)
            residual = bias + rng.normal(0, 0.05, 400)
            label = np.zeros(400)
            if attacked:
                label[300:] = 1
                residual[300:] += 2.0
            runs.append((residual, label, world, channel))
    return _columns(runs)


def test_the_road_window_drifts_over_the_largest_honest_bias() -> None:
    train = _runs(1, attacked=True)
    window, bias = road_window(train, RoadConfig())
    benign = train["label"] == 0
    biases = [abs(train["speed_residual_mps"][benign & (train["run"] == r)].mean())
              for r in np.unique(train["run"])]
    assert bias == pytest.approx(max(biases))
    assert window.cusum_drift_mps >= 1.5 * bias
    assert window.cusum_drift_mps < 1.5 * bias + 0.011
    assert window.samples == WindowConfig().samples


def test_thresholds_come_from_the_calibration_runs_and_rates_from_the_test_runs() -> None:
    train, calibration, test = _runs(1, True), _runs(2, False), _runs(3, True)
    window = WindowConfig(cusum_drift_mps=0.3)
    world = {"sensors": "production"}
    _, card = train_cusum_road(train, calibration, test, window, 0.1, world, RoadConfig())
    largest = max(calibration["residual_cusum_up_mps"].max(),
                  calibration["residual_cusum_down_mps"].max())
    assert card["training"]["cusum_threshold_mps"] == pytest.approx(1.25 * largest)
    assert card["window"]["cusum_drift_mps"] == 0.3
    worlds = card["rates_by_world"]["worlds"]
    assert set(worlds) == {world_key("production", c) for c in CHANNELS}
    for key, rates in worlds.items():
        assert 0.0 <= rates["fpr"] <= 1.0 and rates["tpr"] > 0.9, key
        assert rates["attacked_cycles"] == 2 * 100  # both worlds' last 100 rows
        assert set(rates["by_scenario"]) == {"road", "S3"}
    assert card["rates"]["tpr"] > 0.9
    _, card_all = train_cusum_all_road(train, calibration, test, window, 0.1, world,
                                       RoadConfig())
    assert card_all["features"] == ["residual_cusum_up_mps", "residual_cusum_down_mps",
                                    "accel_cusum_up_mps2", "accel_cusum_down_mps2"]
    assert card_all["training"]["thresholds"]["accel_cusum_up_mps2"] == 1.0  # the floor


def test_a_checks_gate_is_its_largest_honest_z_by_the_margin() -> None:
    calibration = _runs(2, False)
    gates = check_gates(calibration, "legacy_road", RoadConfig())
    assert gates["check_gap_radar_z"] == pytest.approx(1.25 * 1.6)
    assert gates["check_speed_z"] == 1.0  # never below 1
    catch = check_gates(calibration, "catch_road", RoadConfig())
    assert catch["check_gap_radar_z"] == pytest.approx(2 * 1.25 * 1.6)


def test_rates_by_world_count_per_radio() -> None:
    test = _runs(3, True)
    scores = np.where(test["label"] == 1, 1.0, 0.0)
    scores[0] = 1.0  # one false alarm, in world 0 on the first radio
    by_world = rates_by_world(scores, 0.5, test)["worlds"]
    first = by_world[world_key("production", CHANNELS[0])]
    assert first["fpr"] == pytest.approx(1 / 600, abs=1e-8) and first["tpr"] == 1.0
    assert first["benign_runs_with_fp"] == 1
    assert first["by_scenario"]["road"]["fpr"] == pytest.approx(1 / 300, abs=1e-8)
    assert first["by_scenario"]["S3"]["fpr"] == 0.0
    assert by_world[world_key("production", CHANNELS[1])]["fpr"] == 0.0
