"""The ONNX detectors: cards, the scorer at the edge, datasets, training, the committed models."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from onboard.core.config import CycleConfig, DefenderKind, PolicyConfig
from onboard.core.cycle import initial_state, step
from onboard.core.features import CACC_FEATURES, FEATURE_NAMES, WindowConfig
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample
from onboard.runtime.model_card import ModelCardError, load_card
from onboard.runtime.onnx_scorer import OnnxScorer
from sim_harness.cli.main import main
from sim_harness.detectors.datagen import (
    RunSpec,
    generate,
    load_dataset,
    manifest_sha256,
    write_dataset,
)
from sim_harness.detectors.evaluate import evaluate
from sim_harness.detectors.train import (
    CUSUM_FEATURES,
    PaperDnnConfig,
    cusum_scores,
    matrix,
    train_paper_dnn,
    train_residual_all_test,
    train_residual_test,
    write_model,
)
from sim_harness.model.traffic import TrafficLevel

MODELS = Path(__file__).resolve().parents[2] / "models"
RESIDUAL = MODELS / "residual_cusum.onnx"
PAPER = MODELS / "paper_dnn.onnx"
PAPER_CACC = MODELS / "paper_dnn_cacc.onnx"
RESIDUAL_ALL = MODELS / "residual_cusum_all.onnx"
SHORT = {"distance_m": 1500.0, "onset_m": 1400.0}  # small runs for fast tests


def _copy_model(tmp_path: Path, model: Path = RESIDUAL) -> Path:
    target = tmp_path / model.name
    shutil.copy(model, target)
    shutil.copy(model.with_suffix(".json"), target.with_suffix(".json"))
    return target


def _edit_card(path: Path, **changes: object) -> None:
    card_file = path.with_suffix(".json")
    card = json.loads(card_file.read_text())
    card.update(changes)
    card_file.write_text(json.dumps(card))


# ----------------------------------------------------------------------- cards


def test_committed_cards_load_and_describe_their_models() -> None:
    for path in (RESIDUAL, PAPER, PAPER_CACC, RESIDUAL_ALL):
        card, model = load_card(path, CycleConfig().window)
        assert card.model_sha256 == hashlib.sha256(model).hexdigest()
        assert set(card.features) <= set(FEATURE_NAMES)
        assert 0 <= card.tpr <= 1 and 0 <= card.fpr <= 1
        raw = card.raw
        for key in ("input", "output", "features", "normalisation", "threshold", "training",
                    "model_sha256", "metrics"):
            assert key in raw
        assert raw["training"]["manifest_sha256"]


@pytest.mark.parametrize(("change", "message"), [
    ({"model_sha256": "0" * 64}, "do not belong together"),
    ({"features": ["pred_speed_mps", "warp_factor"],
      "input": {"name": "features", "shape": [None, 2], "dtype": "float32"}},
     r"\['warp_factor'\] are not computed"),
    ({"input": {"name": "features", "shape": [None, 3], "dtype": "float32"}},
     "does not fit 2 features"),
    ({"input": {"name": "features", "shape": [None, 2], "dtype": "float64"}}, "float32"),
    ({"threshold": 1.5}, "threshold 1.5"),
    ({"format": 99}, "card format 99"),
])
def test_a_card_that_does_not_match_is_refused(tmp_path: Path, change: dict,
                                                message: str) -> None:
    path = _copy_model(tmp_path)
    _edit_card(path, **change)
    with pytest.raises(ModelCardError, match=message):
        OnnxScorer(path, CycleConfig().window)


def test_a_model_trained_on_another_window_is_refused() -> None:
    with pytest.raises(ModelCardError, match="feature window"):
        OnnxScorer(RESIDUAL, WindowConfig(samples=20))


def test_missing_or_broken_cards(tmp_path: Path) -> None:
    path = _copy_model(tmp_path)
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(ModelCardError, match="not JSON"):
        load_card(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(ModelCardError, match="no model card"):
        load_card(path)


def test_a_card_whose_input_name_is_not_the_models_is_refused(tmp_path: Path) -> None:
    path = _copy_model(tmp_path)
    card = json.loads(path.with_suffix(".json").read_text())
    card["input"]["name"] = "x"
    path.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelCardError, match="model inputs"):
        OnnxScorer(path)


# ------------------------------------------------------------------- the scorer


@pytest.fixture(scope="module")
def small_data() -> dict[str, np.ndarray]:
    specs = [RunSpec(500, TrafficLevel.LIGHT, **SHORT), RunSpec(501, TrafficLevel.HEAVY, **SHORT)]
    columns, _ = generate(specs, workers=2)
    return columns


def test_single_row_path_equals_batch_path_and_numpy(small_data: dict) -> None:
    scorer = OnnxScorer(RESIDUAL, CycleConfig().window)
    rows = matrix(small_data, scorer.card.features)
    batch = scorer.score_batch(rows)
    threshold_mps = scorer.card.raw["training"]["cusum_threshold_mps"]
    assert batch == pytest.approx(cusum_scores(small_data, threshold_mps), abs=1e-6)
    from onboard.core.features import Features

    for i in range(0, len(rows), 997):
        values = {name: float(small_data[name][i]) for name in FEATURE_NAMES}
        single = scorer.score_value(Features(**values))
        assert single == pytest.approx(float(batch[i]), abs=1e-7)


def test_the_onnx_scorer_runs_inside_the_cycle() -> None:
    cfg = CycleConfig(policy=PolicyConfig(defender=DefenderKind.RULE))
    scorer = OnnxScorer(RESIDUAL, cfg.window)
    state = initial_state(0.0)
    reports = []
    for k in range(300):
        t = k * 0.01
        claimed = 25.0 + (0.0 if k < 100 else 1.0)  # a 1 m/s lie from cycle 100 on
        inputs = CycleInputs(t, (Beacon(2, k + 1, t, 100.0, claimed, 0.0),
                                 Beacon(1, k + 1, t, 200.0, 25.0, 0.0)),
                             RadarSample(2.0, 0.0, True, t), EgoSample(25.0, 0.0, t))
        state, out = step(state, inputs, cfg, scorer)
        reports.append(out.detection.report)
    assert not any(reports[:100])
    first = reports.index(True)
    assert 100 < first < 130  # the CUSUM passes its threshold within ~0.2 s of a 1 m/s lie
    assert all(reports[first:])


# --------------------------------------------------------------------- datasets


def test_datasets_are_reproducible_byte_for_byte(tmp_path: Path) -> None:
    specs = [RunSpec(7, TrafficLevel.HEAVY, **SHORT)]
    a = write_dataset(specs, tmp_path / "a.npz", "test")
    b = write_dataset(specs, tmp_path / "b.npz", "test")
    assert a["data_sha256"] == b["data_sha256"]
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert manifest_sha256(a) == manifest_sha256(b)
    columns, manifest = load_dataset(tmp_path / "a.npz")
    assert set(manifest["columns"]) == set(columns)
    assert manifest["runs"][0]["seed"] == 7 and manifest["attacked_rows"] > 0
    assert columns["label"].sum() == manifest["attacked_rows"]
    other = write_dataset([RunSpec(8, TrafficLevel.HEAVY, **SHORT)], tmp_path / "c.npz", "test")
    assert other["data_sha256"] != a["data_sha256"]
    # a file that is not what its manifest says is refused
    (tmp_path / "a.npz").write_bytes((tmp_path / "c.npz").read_bytes())
    with pytest.raises(ValueError, match="do not match"):
        load_dataset(tmp_path / "a.npz")


def test_labels_follow_the_falsification(small_data: dict) -> None:
    label = small_data["label"].astype(bool)
    assert (small_data["offset_mps"][label] > 0).all()
    assert (small_data["offset_mps"][~label] == 0).all()
    # honest residual: radar noise around zero
    assert abs(small_data["speed_residual_mps"][~label].mean()) < 0.02
    assert small_data["speed_residual_mps"][~label].std() == pytest.approx(0.3, abs=0.03)


# --------------------------------------------------------------------- training


@pytest.mark.slow
def test_training_pipeline_from_scratch(tmp_path: Path, small_data: dict,
                                       fresh_test_runs: dict) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    model, card, diff = train_paper_dnn(small_data, "test-manifest", small_data,
                                        PaperDnnConfig(epochs=3))
    assert diff < 1e-5  # ONNX equals PyTorch
    write_model(model, card, tmp_path / "paper.onnx")
    scorer = OnnxScorer(tmp_path / "paper.onnx", CycleConfig().window)
    assert scorer.card.features == tuple(FEATURE_NAMES[:6])
    assert scorer.card.threshold == 0.9
    assert card["training"]["hyperparameters"]["batch_size"] == 2048

    model, card, diff = train_paper_dnn(small_data, "test-manifest", small_data,
                                        PaperDnnConfig(epochs=2), name="paper_dnn_cacc")
    assert diff < 1e-5 and card["features"] == list(CACC_FEATURES)

    model, card = train_residual_all_test(small_data, "test-manifest", small_data)
    write_model(model, card, tmp_path / "all.onnx")
    scorer = OnnxScorer(tmp_path / "all.onnx", CycleConfig().window)
    rows = matrix(small_data, scorer.card.features)
    h = np.asarray(list(card["training"]["thresholds"].values()))
    assert len(h) == 6 and (h > 0).all()
    ratio = (rows / h).max(axis=1)
    assert scorer.score_batch(rows) == pytest.approx(1 / (1 + np.exp(-8 * (ratio - 1))),
                                                     abs=1e-5)

    model, card = train_residual_test(small_data, "test-manifest", small_data)
    write_model(model, card, tmp_path / "residual.onnx")
    scorer = OnnxScorer(tmp_path / "residual.onnx", CycleConfig().window)
    assert scorer.card.features == CUSUM_FEATURES
    # trained on two short runs (3 km), judged on four full runs it never saw: the
    # threshold, 1.25 x the largest benign excursion in training, mostly holds (heavy traffic
    # over 20 km reaches excursions 3 km did not: why the committed model trains on six full
    # runs; it meets its card on the same runs, test_committed_residual_detector_meets_...)
    held_out = fresh_test_runs
    scores = scorer.score_batch(matrix(held_out, scorer.card.features))
    benign = held_out["label"] == 0
    assert benign.sum() > 50_000
    assert (scores[benign] >= 0.5).mean() < 1e-3  # measured: 16 of 85,014
    assert (scores[~benign] >= 0.5).mean() > 0.6  # and it reports the attacks (0.80)


# --------------------------------------------------------- the committed models, fresh data


@pytest.fixture(scope="module")
def fresh_test_runs() -> dict[str, np.ndarray]:
    specs = [RunSpec(30_000 + i, level) for i, level in
             enumerate([TrafficLevel.LIGHT, TrafficLevel.LIGHT, TrafficLevel.HEAVY,
                        TrafficLevel.HEAVY])]
    columns, _ = generate(specs, workers=2)
    return columns


def test_committed_residual_detector_meets_its_card_on_fresh_runs(fresh_test_runs: dict
                                                                  ) -> None:
    scorer = OnnxScorer(RESIDUAL, CycleConfig().window)
    metrics = evaluate(scorer.score_batch(matrix(fresh_test_runs, scorer.card.features)),
                       scorer.threshold, fresh_test_runs)
    card = scorer.card.raw["metrics"]["test"]
    assert metrics["detected_runs"] == metrics["attacked_runs"] == 4
    assert metrics["attack_recall"] >= 0.75
    assert metrics["attack_recall"] == pytest.approx(card["attack_recall"], abs=0.05)
    assert metrics["benign_false_alarm_rate"] <= 1e-4
    assert metrics["median_delay_s"] <= 1.1


def _per_run(reported: np.ndarray, runs: np.ndarray, rows: np.ndarray) -> np.ndarray:
    return np.array([reported[(runs == r) & rows].mean() for r in np.unique(runs)])


def _three_sigma(per_run: np.ndarray, card_runs: int, rate: float, samples: int) -> float:
    """Three standard errors of the difference between two means of per-run rates, the
    fresh runs' and the card's (``card_runs`` runs, the same spread between runs assumed):
    detections cluster within runs, so the runs, not the samples, are what varies; never
    below the binomial error of ``rate`` over ``samples`` (a spread of zero over few runs)."""
    spread = float(per_run.var(ddof=1)) * (1 / len(per_run) + 1 / card_runs)
    return 3.0 * max(np.sqrt(spread), np.sqrt(rate * (1 - rate) / samples))


@pytest.mark.parametrize("model", [PAPER, PAPER_CACC, RESIDUAL_ALL], ids=lambda p: p.stem)
def test_committed_models_meet_their_cards_on_fresh_runs(fresh_test_runs: dict, model: Path
                                                         ) -> None:
    """The card's recall within three standard errors (from the runs' own spread) of what
    the model does on fresh runs, and no more false alarms than that bound allows above the
    card's: paper_dnn 0.953 against its card's 0.873 (bound 0.087), paper_dnn_cacc 0.998
    against 0.996 (0.005), residual_cusum_all 0.775 against 0.767 (0.034)."""
    scorer = OnnxScorer(model, CycleConfig().window)
    scores = scorer.score_batch(matrix(fresh_test_runs, scorer.card.features))
    metrics = evaluate(scores, scorer.threshold, fresh_test_runs)
    card = scorer.card.raw["metrics"]["test"]
    reported, runs = scores >= scorer.threshold, fresh_test_runs["run"]
    attacked = fresh_test_runs["label"] == 1
    recall, alarms = card["attack_recall"], card["benign_false_alarm_rate"]
    assert abs(metrics["attack_recall"] - recall) <= _three_sigma(
        _per_run(reported, runs, attacked), card["attacked_runs"], recall, int(attacked.sum()))
    assert metrics["benign_false_alarm_rate"] <= alarms + _three_sigma(
        _per_run(reported, runs, ~attacked), card["attacked_runs"], alarms,
        int((~attacked).sum()))


def test_eval_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["detector", "eval", "--model", str(RESIDUAL), "--runs", "2", "--seed", "5",
                 "--onset-m", "3000", "--gamma", "0.002", "--traffic", "heavy", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("attack_recall", "benign_false_alarm_rate", "precision", "median_delay_s",
                "detected_runs", "attacked_runs"):
        assert key in out
    assert out["detected_runs"] == out["attacked_runs"] == 2  # attack parameters not trained on


def test_compare_with_an_onnx_detector(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "S1", "--detector", "residual_cusum", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["none"]["collided"] and not out["rule"]["collided"]
    assert out["rule"]["first_fallback_after_onset_s"] < 1.5  # the early detector's rule
    assert main(["compare", "S1", "--detector", "nonexistent"]) == 2
    assert "no shipped detector 'nonexistent'" in capsys.readouterr().err
    assert main(["compare", "S1", "--detector", "elsewhere/nonexistent.onnx"]) == 2
    assert "no such model file" in capsys.readouterr().err


def test_bad_eval_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["detector", "eval", "--model", str(RESIDUAL), "--onset-m", "6000"]) == 2
    assert "onset-m must be below" in capsys.readouterr().err
    assert main(["detector", "eval", "--model", str(MODELS / "README.md")]) == 2
    assert "no model card" in capsys.readouterr().err


def test_the_committed_cusum_models_are_what_the_builders_make_of_their_cards() -> None:
    """Byte for byte: the graphs in models/ are the code's (the flat layout), from the
    thresholds their cards record."""
    from onboard.runtime.resources import model_path
    from sim_harness.detectors.onnx_build import cusum_ratio_model, cusum_test_model

    card = load_card(model_path("residual_cusum"))[0].raw
    h = card["training"]["cusum_threshold_mps"]
    assert cusum_test_model(h, h / 8.0, "residual_cusum") == model_path(
        "residual_cusum").read_bytes()
    card = load_card(model_path("residual_cusum_all"))[0].raw
    thresholds = [card["training"]["thresholds"][f] for f in card["features"]]
    assert cusum_ratio_model(thresholds, "residual_cusum_all") == model_path(
        "residual_cusum_all").read_bytes()
