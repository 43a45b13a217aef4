"""Training both detectors and writing them as ONNX with their cards.

* ``paper``: the paper's DNN (section 2.3) on the beacon fields of predecessor and leader:
  3 hidden ReLU layers, dropout 0.3 after the 2nd and 3rd, sigmoid; Adam lr 0.01, binary
  cross-entropy with class weights inverse to the class counts, batch 2048, 20% validation,
  threshold 0.9. Needs PyTorch (the ``train`` extra). The same network and protocol on the
  five terms of the CACC law (what its supplementary materials say it was trained on) is
  ``paper_dnn_cacc``.
* ``residual``: a two-sided CUSUM test on the radar cross-check of the beacon's speed,
  its threshold tuned on benign training data (heavy traffic included). Numpy only.
  ``residual_cusum_all`` adds the same test on the gap the beacons claim and on their
  acceleration, each against the radar's, each statistic against its own threshold.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.features import CACC_FEATURES, PAPER_FEATURES, WindowConfig
from onboard.runtime.model_card import CARD_FORMAT
from sim_harness.detectors.evaluate import evaluate
from sim_harness.detectors.onnx_build import (
    INPUT_NAME,
    OUTPUT_NAME,
    cusum_ratio_model,
    cusum_test_model,
    mlp_model,
)

CUSUM_FEATURES = ("residual_cusum_up_mps", "residual_cusum_down_mps")
GAP_CUSUM_FEATURES = ("gap_cusum_up_m", "gap_cusum_down_m")
ACCEL_CUSUM_FEATURES = ("accel_cusum_up_mps2", "accel_cusum_down_mps2")
# the paper's DNN by its inputs: the beacon fields as received (section 2.3), or the terms of
# the CACC law (its supplementary materials)
DNN_FEATURES: dict[str, tuple[tuple[str, ...], str]] = {
    "paper_dnn": (PAPER_FEATURES, "the paper's DNN, section 2.3"),
    "paper_dnn_cacc": (CACC_FEATURES, "the paper's DNN, section 2.3, on the five terms of "
                       "the CACC law (its supplementary materials)"),
}


@dataclass(frozen=True, slots=True)
class PaperDnnConfig:
    hidden: tuple[int, int, int] = (64, 32, 16)  # the paper does not give the widths
    dropout: float = 0.3
    learning_rate: float = 0.01
    batch_size: int = 2048
    epochs: int = 40
    validation_fraction: float = 0.2
    threshold: float = 0.9
    seed: int = 0


@dataclass(frozen=True, slots=True)
class ResidualTestConfig:
    margin: float = 1.25  # threshold = margin x the largest benign CUSUM in training
    # residual_cusum_all: the least threshold of the gap's and the acceleration's CUSUMs,
    # whose drifts honest residuals rarely pass (none did in training for the acceleration)
    gap_floor_m: float = 1.0
    accel_floor_mps2: float = 1.0
    window: WindowConfig = field(default_factory=WindowConfig)


class TrainingError(RuntimeError):
    pass


def matrix(columns: dict[str, np.ndarray], features: tuple[str, ...]) -> np.ndarray:
    return np.column_stack([columns[f] for f in features]).astype(np.float32)


def _card(name: str, features: tuple[str, ...], threshold: float, window: WindowConfig | None,
          model: bytes, training: dict[str, Any], metrics: dict[str, Any]) -> dict[str, Any]:
    test = metrics.get("test") or metrics["train"]
    return {
        "format": CARD_FORMAT,
        "name": name,
        "input": {"name": INPUT_NAME, "shape": [None, len(features)], "dtype": "float32"},
        "output": {"name": OUTPUT_NAME, "shape": [None, 1], "dtype": "float32",
                   "meaning": "anomaly score in [0, 1]; report when >= threshold"},
        "features": list(features),
        "normalisation": training.pop("normalisation", "none: the model takes raw features"),
        "threshold": threshold,
        "window": None if window is None else {
            "samples": window.samples, "cusum_drift_mps": window.cusum_drift_mps,
            "cusum_cap_mps": window.cusum_cap_mps,
            "gap_cusum_drift_m": window.gap_cusum_drift_m,
            "accel_cusum_drift_mps2": window.accel_cusum_drift_mps2},
        "rates": {"tpr": round(float(test["attack_recall"]), 6),
                  "fpr": round(float(test["benign_false_alarm_rate"]), 8),
                  "source": "per-sample rates on the test split: the game's chance node"},
        "training": training,
        "model_sha256": hashlib.sha256(model).hexdigest(),
        "metrics": metrics,
    }


def _summary(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k != "delays_s"}


# ------------------------------------------------------------------ the residual test


def _largest_benign(train: dict[str, np.ndarray], pair: tuple[str, str]) -> float:
    """The largest statistic of a two-sided CUSUM (its ``pair`` of columns) over the benign
    rows."""
    benign = train["label"] == 0
    return float(np.max(np.maximum(train[pair[0]][benign], train[pair[1]][benign])))


def train_residual_test(train: dict[str, np.ndarray], train_manifest_sha256: str,
                        test: dict[str, np.ndarray] | None = None,
                        cfg: ResidualTestConfig = ResidualTestConfig()
                        ) -> tuple[bytes, dict[str, Any]]:
    largest = _largest_benign(train, CUSUM_FEATURES)
    if largest <= 0:
        raise TrainingError("no benign CUSUM excursion in the training data")
    threshold_mps = cfg.margin * largest
    model = cusum_test_model(threshold_mps, threshold_mps / 8.0, "residual_cusum")
    metrics = {"train": _summary(evaluate(cusum_scores(train, threshold_mps), 0.5, train))}
    if test is not None:
        metrics["test"] = _summary(evaluate(cusum_scores(test, threshold_mps), 0.5, test))
    training = {"manifest_sha256": train_manifest_sha256, "rows": len(train["t_s"]),
                "method": "two-sided CUSUM of the radar cross-check residual; threshold = "
                          f"{cfg.margin} x the largest benign statistic in training",
                "largest_benign_cusum_mps": largest, "cusum_threshold_mps": threshold_mps}
    card = _card("residual_cusum", CUSUM_FEATURES, 0.5, cfg.window, model, training, metrics)
    return model, card


def train_residual_all_test(train: dict[str, np.ndarray], train_manifest_sha256: str,
                            test: dict[str, np.ndarray] | None = None,
                            cfg: ResidualTestConfig = ResidualTestConfig()
                            ) -> tuple[bytes, dict[str, Any]]:
    """The residual test on the speed, gap and acceleration residuals: each side's
    threshold ``margin`` x the largest benign statistic of its residual in training."""
    features = CUSUM_FEATURES + GAP_CUSUM_FEATURES + ACCEL_CUSUM_FEATURES
    missing = [f for f in features if f not in train]
    if missing:
        raise TrainingError(f"the training data has no column {', '.join(missing)} (made by "
                            "older code: run detector datagen again)")
    largest, thresholds = cusum_thresholds(
        train, (("speed_mps", CUSUM_FEATURES, 0.0), ("gap_m", GAP_CUSUM_FEATURES, cfg.gap_floor_m),
                ("accel_mps2", ACCEL_CUSUM_FEATURES, cfg.accel_floor_mps2)), cfg.margin,
        "training data")
    model = cusum_ratio_model(thresholds, "residual_cusum_all")

    def scores(columns: dict[str, np.ndarray]) -> np.ndarray:
        return ratio_scores(columns, features, thresholds)

    metrics = {"train": _summary(evaluate(scores(train), 0.5, train))}
    if test is not None:
        metrics["test"] = _summary(evaluate(scores(test), 0.5, test))
    training = {"manifest_sha256": train_manifest_sha256, "rows": len(train["t_s"]),
                "method": "two-sided CUSUMs of the radar cross-checks of speed, gap and "
                          f"acceleration; each threshold = {cfg.margin} x the largest benign "
                          "statistic of its residual in training, at least "
                          f"{cfg.gap_floor_m} m for the gap and {cfg.accel_floor_mps2} m/s^2 "
                          "for the acceleration",
                "largest_benign_cusum": largest,
                "thresholds": dict(zip(features, thresholds, strict=True)),
                "cusum_threshold_mps": thresholds[0]}
    card = _card("residual_cusum_all", features, 0.5, cfg.window, model, training, metrics)
    return model, card


def cusum_thresholds(columns: dict[str, np.ndarray],
                     residuals: tuple[tuple[str, tuple[str, str], float], ...], margin: float,
                     where: str) -> tuple[dict[str, float], list[float]]:
    """Per residual (name, its CUSUM pair, a floor): the largest benign statistic in
    ``columns``, and each side's threshold, ``margin`` x that and at least the floor."""
    largest: dict[str, float] = {}
    thresholds: list[float] = []
    for residual, pair, floor in residuals:
        largest[residual] = _largest_benign(columns, pair)
        threshold = max(margin * largest[residual], floor)
        if threshold <= 0:
            raise TrainingError(f"no benign {residual} CUSUM excursion in the {where}")
        thresholds += [threshold] * 2
    return largest, thresholds


def ratio_scores(columns: dict[str, np.ndarray], features: tuple[str, ...],
                 thresholds: list[float]) -> np.ndarray:
    """The ratio test's score computed with numpy (cusum_ratio_model must agree)."""
    ratio = (matrix(columns, features) / np.asarray(thresholds, np.float32)).max(axis=1)
    return 1.0 / (1.0 + np.exp(-8.0 * (ratio - 1.0)))


def cusum_scores(columns: dict[str, np.ndarray], threshold_mps: float) -> np.ndarray:
    """The residual test's score computed with numpy (the ONNX model must agree)."""
    largest = np.maximum(columns[CUSUM_FEATURES[0]], columns[CUSUM_FEATURES[1]])
    return 1.0 / (1.0 + np.exp(-(largest - threshold_mps) / (threshold_mps / 8.0)))


# ------------------------------------------------------------------ the paper's DNN


def train_paper_dnn(train: dict[str, np.ndarray], train_manifest_sha256: str,
                    test: dict[str, np.ndarray] | None = None,
                    cfg: PaperDnnConfig = PaperDnnConfig(),
                    log: Any = None, name: str = "paper_dnn"
                    ) -> tuple[bytes, dict[str, Any], float]:
    """(ONNX bytes, card, largest |ONNX - PyTorch| on the evaluation rows); ``name`` picks
    the inputs (DNN_FEATURES)."""
    try:
        import torch
    except ImportError as err:
        raise TrainingError("the paper's DNN needs PyTorch: pip install -e '.[train]'") from err

    if name not in DNN_FEATURES:
        raise TrainingError(f"no DNN {name!r}; known: {', '.join(DNN_FEATURES)}")
    features, method = DNN_FEATURES[name]
    missing = [f for f in features if f not in train]
    if missing:
        raise TrainingError(f"the training data has no column {', '.join(missing)} (made by "
                            "older code: run detector datagen again)")
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(cfg.seed)
    x_all = matrix(train, features)
    y_all = train["label"].astype(np.float32)
    order = rng.permutation(len(y_all))
    n_val = round(cfg.validation_fraction * len(y_all))
    val_idx, fit_idx = order[:n_val], order[n_val:]
    mean = x_all[fit_idx].mean(axis=0)
    std = x_all[fit_idx].std(axis=0)
    std[std == 0] = 1.0

    def normalised(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy((x - mean) / std)

    n_pos = float(y_all[fit_idx].sum())
    n_neg = float(len(fit_idx) - n_pos)
    if n_pos == 0 or n_neg == 0:
        raise TrainingError("training data needs both benign and attacked samples")
    weight = {1.0: len(fit_idx) / (2 * n_pos), 0.0: len(fit_idx) / (2 * n_neg)}

    h1, h2, h3 = cfg.hidden
    net = torch.nn.Sequential(
        torch.nn.Linear(len(features), h1), torch.nn.ReLU(),
        torch.nn.Linear(h1, h2), torch.nn.ReLU(), torch.nn.Dropout(cfg.dropout),
        torch.nn.Linear(h2, h3), torch.nn.ReLU(), torch.nn.Dropout(cfg.dropout),
        torch.nn.Linear(h3, 1))
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
    x_fit, y_fit = normalised(x_all[fit_idx]), torch.from_numpy(y_all[fit_idx])
    x_val, y_val = normalised(x_all[val_idx]), torch.from_numpy(y_all[val_idx])
    w_fit = torch.where(y_fit > 0.5, weight[1.0], weight[0.0])
    w_val = torch.where(y_val > 0.5, weight[1.0], weight[0.0])
    loss_fn = torch.nn.functional.binary_cross_entropy_with_logits
    best = (float("inf"), None, -1)
    for epoch in range(cfg.epochs):
        net.train()
        perm = torch.from_numpy(rng.permutation(len(y_fit)))
        for start in range(0, len(perm), cfg.batch_size):
            idx = perm[start:start + cfg.batch_size]
            optimiser.zero_grad()
            loss = loss_fn(net(x_fit[idx]).squeeze(1), y_fit[idx], weight=w_fit[idx])
            loss.backward()
            optimiser.step()
        net.eval()
        with torch.no_grad():
            val_loss = float(loss_fn(net(x_val).squeeze(1), y_val, weight=w_val))
        if log:
            log(f"  epoch {epoch + 1:3d}/{cfg.epochs}: validation loss {val_loss:.4f}")
        if val_loss < best[0]:
            best = (val_loss, {k: v.clone() for k, v in net.state_dict().items()}, epoch + 1)
    net.load_state_dict(best[1])
    net.eval()

    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    layers = [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
              for m in linears]
    model = mlp_model(layers, mean, std, name)

    def torch_scores(columns: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            return torch.sigmoid(net(normalised(matrix(columns, features)))).numpy()[:, 0]

    check_rows = test if test is not None else train
    onnx_out = onnx_scores(model, matrix(check_rows, features))
    max_diff = float(np.max(np.abs(onnx_out - torch_scores(check_rows))))
    metrics = {"train": _summary(evaluate(torch_scores(train), cfg.threshold, train))}
    if test is not None:
        metrics["test"] = _summary(evaluate(onnx_out, cfg.threshold, test))
    training = {
        "manifest_sha256": train_manifest_sha256, "rows": len(y_all),
        "method": method,
        "hyperparameters": {"hidden": list(cfg.hidden), "dropout": cfg.dropout,
                            "optimiser": "Adam", "learning_rate": cfg.learning_rate,
                            "batch_size": cfg.batch_size, "epochs": cfg.epochs,
                            "best_epoch": best[2], "validation_fraction":
                            cfg.validation_fraction, "class_weights": "inverse class counts",
                            "seed": cfg.seed},
        "validation_loss": best[0],
        "onnx_vs_pytorch_max_abs_diff": max_diff,
        "normalisation": {"mean": mean.tolist(), "std": std.tolist(),
                          "applied": "inside the model: (x - mean) / std"},
    }
    card = _card(name, features, cfg.threshold, None, model, training, metrics)
    return model, card, max_diff


def onnx_scores(model: bytes, rows: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(model, sess_options=options,
                                   providers=["CPUExecutionProvider"])
    (y,) = session.run([OUTPUT_NAME], {INPUT_NAME: np.ascontiguousarray(rows, np.float32)})
    return y.reshape(-1)


def write_model(model: bytes, card: dict[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(model)
    out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
