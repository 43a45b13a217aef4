"""``platoon-sim detector``: data, training, evaluation of the ONNX detectors."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from onboard.runtime.cliutil import (
    UsageError,
    int_at_least,
    non_negative_float,
    positive_float,
    positive_int,
)
from onboard.runtime.model_card import ModelCardError
from sim_harness.cli.args import add_channel_arguments, channel_label
from sim_harness.detectors.datagen import (
    RunSpec,
    generate,
    load_dataset,
    manifest_sha256,
    paper_protocol,
    stderr_progress,
    write_dataset,
)
from sim_harness.model.traffic import TrafficLevel

# the models' own names
KINDS = ("paper_dnn", "paper_dnn_cacc", "residual_cusum", "residual_cusum_all")
EVAL_KEYS = ("attack_recall", "benign_false_alarm_rate", "precision", "median_delay_s",
             "detected_runs", "attacked_runs")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detector", help="detector data, training and evaluation")
    dsub = p.add_subparsers(dest="detector_command", required=True)

    d = dsub.add_parser("datagen", help="simulate runs and write a detector dataset")
    d.add_argument("--split", choices=["train", "test"], required=True,
                   help="the paper's protocol: train 6 runs, test 26")
    d.add_argument("--first-seed", type=int_at_least(0),
                   help="default: 0 for train, 10000 for test")
    d.add_argument("--out", type=Path, required=True, help="the .npz to write (+ .json)")
    d.set_defaults(func=datagen_main)

    t = dsub.add_parser("train", help="train one detector and write it as ONNX + card")
    t.add_argument("--kind", choices=KINDS, required=True,
                   help="paper_dnn (the paper's DNN on the beacon fields; needs the train "
                   "extra), paper_dnn_cacc (the same on the CACC law's terms), "
                   "residual_cusum or residual_cusum_all (the same on speed, gap and "
                   "acceleration)")
    t.add_argument("--train", type=Path, required=True, help="training .npz")
    t.add_argument("--test", type=Path, help="test .npz (metrics on the card)")
    t.add_argument("--out", type=Path, required=True, help="the .onnx to write (+ .json)")
    t.add_argument("--epochs", type=positive_int, default=40, help="paper DNN epochs (default 40)")
    t.set_defaults(func=train_main)

    b = dsub.add_parser("build", help="datagen + train the detectors, as committed")
    b.add_argument("--data-dir", type=Path, default=Path("out/data"),
                   help="where the generated datasets go")
    b.add_argument("--out-dir", type=Path, default=Path("models"),
                   help="where the models and cards go (default ./models: the repository's "
                   "when run from its root)")
    b.add_argument("--epochs", type=positive_int, default=40, help="paper DNN epochs")
    b.add_argument("--force", action="store_true",
                   help="overwrite models already in --out-dir (the committed ones, from the "
                   "repository's root)")
    b.set_defaults(func=build_main)

    r = dsub.add_parser("build-road", help="every detector trained or re-thresholded on runs "
                        "of the road (production sensors; plexe, lossy, bursty), as committed")
    r.add_argument("--data-dir", type=Path, default=Path("out/road_data"),
                   help="where the runs' data go (train, calibration, test)")
    r.add_argument("--out-dir", type=Path, default=Path("models"),
                   help="where the models, their cards and checks.json go (default ./models)")
    r.add_argument("--runs", type=positive_int, default=6,
                   help="runs per world, radio and class in each split (default 6)")
    r.add_argument("--epochs", type=positive_int, default=40, help="paper DNN epochs")
    r.add_argument("--workers", type=positive_int, help="processes (default: all cores)")
    r.add_argument("--force", action="store_true",
                   help="overwrite road models already in --out-dir")
    r.set_defaults(func=build_road_main)

    e = dsub.add_parser("eval", help="evaluate a model on freshly simulated runs")
    e.add_argument("--model", required=True, help="an .onnx with its card (or, with "
                   "--veremi, legacy or catch: the plausibility checks)")
    e.add_argument("--veremi", type=Path, metavar="DIR",
                   help="evaluate on VeReMi-style logs (platoon-sim dataset export, or the "
                   "field's) instead of freshly simulated runs")
    e.add_argument("--runs", type=positive_int, default=26, help="runs (default 26, as the paper)")
    e.add_argument("--seed", type=int_at_least(0), default=20_000,
                   help="first seed (default 20000)")
    e.add_argument("--gamma", type=positive_float, default=0.001, help="attack growth per step")
    e.add_argument("--vmax-kmh", type=positive_float, default=10.0, help="attack cap, km/h")
    e.add_argument("--onset-m", type=non_negative_float, default=4900.0,
                   help="attack onset: metres the attacked vehicle has driven (of 5000)")
    e.add_argument("--traffic", choices=["light", "heavy", "mixed"], default="mixed",
                   help="mixed: half light, half heavy (default)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--plot", metavar="DIR", help="write roc_pr.png and delay.png")
    e.set_defaults(func=eval_main)

    c = dsub.add_parser("characterise", help="a detector's rates on each attack of the "
                        "catalog (its card's rates_by_attack, the chance node's choices)")
    c.add_argument("--model", required=True, help="a shipped model's name, a path to an .onnx "
                   "with its card, or legacy or catch (the plausibility checks)")
    c.add_argument("--scenario", default="S1", help="the world (default S1)")
    c.add_argument("--attacks", default="all", metavar="all|A,B",
                   help="attacks of the catalog (default all)")
    c.add_argument("--seeds", type=positive_int, default=20, help="seeds an attack (default 20)")
    c.add_argument("--seed", type=int_at_least(0), default=0, help="first seed (default 0)")
    c.add_argument("--workers", type=positive_int, help="processes (default: all cores)")
    add_channel_arguments(c)
    c.add_argument("--write", action="store_true", help="write the rates into the model's card "
                   "(for the checks: checks.json among the shipped models)")
    c.add_argument("--json", action="store_true", help="print the rates as one JSON object")
    c.set_defaults(func=characterise_main)


def _progress(args: argparse.Namespace) -> Any:
    return None if getattr(args, "json", False) else stderr_progress


def datagen_main(args: argparse.Namespace) -> int:
    specs = paper_protocol(args.split, args.first_seed)
    manifest = write_dataset(specs, args.out, args.split, stderr_progress)
    print(f"wrote {args.out}: {manifest['rows']} rows, {manifest['attacked_rows']} attacked, "
          f"{len(specs)} runs; manifest {manifest_sha256(manifest)[:16]}")
    return 0


def _train(kind: str, train_path: Path, test_path: Path | None, out: Path, epochs: int
           ) -> dict[str, Any]:
    from sim_harness.detectors.train import (
        PaperDnnConfig,
        TrainingError,
        train_paper_dnn,
        train_residual_all_test,
        train_residual_test,
        write_model,
    )

    try:
        train, manifest = load_dataset(train_path)
        test = load_dataset(test_path)[0] if test_path else None
    except (OSError, ValueError, KeyError) as err:
        raise UsageError(f"detector: cannot read the data: {err}") from err
    digest = manifest_sha256(manifest)
    try:
        if kind.startswith("paper_dnn"):
            model, card, diff = train_paper_dnn(train, digest, test, PaperDnnConfig(epochs=epochs),
                                                log=lambda m: print(m, file=sys.stderr),
                                                name=kind)
            print(f"ONNX vs PyTorch, largest difference: {diff:.2e}")
        elif kind == "residual_cusum_all":
            model, card = train_residual_all_test(train, digest, test)
        else:
            model, card = train_residual_test(train, digest, test)
    except TrainingError as err:
        raise UsageError(f"detector: {err}") from err
    write_model(model, card, out)
    split = "test" if "test" in card["metrics"] else "train"
    m = card["metrics"][split]
    print(f"wrote {out}: {split} attack recall {m['attack_recall']:.3f}, benign false alarms "
          f"{m['benign_false_alarm_rate']:.2e}, median delay {m['median_delay_s']} s, "
          f"{m['detected_runs']}/{m['attacked_runs']} runs detected")
    return card


def train_main(args: argparse.Namespace) -> int:
    _train(args.kind, args.train, args.test, args.out, args.epochs)
    return 0


def build_main(args: argparse.Namespace) -> int:
    targets = [args.out_dir / f"{kind}.onnx" for kind in KINDS]
    existing = [str(t) for t in targets if t.exists()]
    if existing and not args.force:
        raise UsageError(f"detector build: would overwrite {', '.join(existing)} (the "
                         "committed models when run from the repository's root): give "
                         "--out-dir elsewhere, or --force")
    print(f"detector build: the models go to {args.out_dir}", file=sys.stderr)
    paths = {split: args.data_dir / f"{split}.npz" for split in ("train", "test")}
    for split, path in paths.items():
        print(f"{split} data -> {path}")
        write_dataset(paper_protocol(split), path, split, stderr_progress)
    _train("residual_cusum", paths["train"], paths["test"], args.out_dir / "residual_cusum.onnx",
           args.epochs)
    for kind in ("residual_cusum_all", "paper_dnn", "paper_dnn_cacc"):
        _train(kind, paths["train"], paths["test"], args.out_dir / f"{kind}.onnx", args.epochs)
    from sim_harness.cli.threat_cmd import matrix_progress
    from sim_harness.detectors.characterise import characterise, write_rates
    from sim_harness.experiments.matrix import MatrixSpec

    for target in targets:  # the cards' per-attack rates, at the defaults of characterise
        spec = MatrixSpec("S1", detector_model=str(target))
        section = characterise(spec, progress=matrix_progress(
            (len(spec.attacks) + 1) * spec.seeds, f"characterising {target.stem}"))
        print(f"wrote {write_rates(str(target), section)}: rates by attack")
    return 0


def build_road_main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from sim_harness.detectors.road import ROAD_MODELS, RoadConfig, build, table
    from sim_harness.detectors.train import TrainingError

    targets = [args.out_dir / f"{name}.onnx" for name in ROAD_MODELS]
    existing = [str(t) for t in targets if t.exists()]
    if existing and not args.force:
        raise UsageError(f"detector build-road: would overwrite {', '.join(existing)}: give "
                         "--out-dir elsewhere, or --force")
    cfg = RoadConfig(runs=args.runs)
    cfg = replace(cfg, dnn=replace(cfg.dnn, epochs=args.epochs))
    try:
        summary = build(args.out_dir, args.data_dir, cfg, args.workers,
                        log=lambda m: print(m, file=sys.stderr), progress=stderr_progress)
    except TrainingError as err:
        raise UsageError(f"detector build-road: {err}") from err
    print(table(summary))
    return 0


def characterise_main(args: argparse.Namespace) -> int:
    from sim_harness.attack.catalog import SYBIL_ATTACKS, ThreatError
    from sim_harness.cli.args import (
        channel_overrides,
        detector_model_from_args,
        sensor_overrides,
        vehicle_overrides,
    )
    from sim_harness.detectors.characterise import characterise, describe, write_rates
    from sim_harness.experiments.matrix import MatrixSpec, attack_names
    from sim_harness.plan.scenarios import ScenarioError, scenario

    args.detector = args.model
    if args.model == "stochastic":
        raise UsageError("detector characterise: the stochastic model is the paper's detector "
                         "by construction; name an ONNX model or legacy or catch")
    model = detector_model_from_args(args)
    assert model is not None
    try:
        attacks = attack_names(args.attacks)
        sc = scenario(args.scenario)
    except (ThreatError, ScenarioError) as err:
        raise UsageError(str(err)) from None
    from sim_harness.cli.threat_cmd import matrix_progress

    progress = matrix_progress((len(attacks) + 1) * args.seeds, args.model)
    section = characterise(MatrixSpec(sc.name, attacks, seeds=args.seeds, seed=args.seed,
                                      detector_model=model,
                                      overrides={**channel_overrides(args),
                                                 **sensor_overrides(args),
                                                 **vehicle_overrides(args)}),
                           channel_label(args),
                           None if args.json else progress, args.workers)
    written = write_rates(model, section) if args.write else None
    if args.json:
        print(json.dumps(section, indent=2))
        return 0
    print(f"{args.model} over the catalog: {describe(sc, args.seeds, channel_label(args))}")
    print(f"  {'attack':20s} {'tpr':>6s} {'fpr':>8s} {'precision':>9s} {'delay':>8s} "
          f"{'detected':>8s}")
    for name, r in section["attacks"].items():
        mark = "*" if name in SYBIL_ATTACKS else " "
        delay = "-" if r["median_delay_s"] is None else f"{r['median_delay_s']:.2f} s"
        print(f"  {name + mark:20s} {_fmt(r['tpr']):>6s} {_fmt(r['fpr'], 5):>8s} "
              f"{_fmt(r['precision']):>9s} {delay:>8s} {r['detected_runs']:>4d}/{r['runs']}")
    benign = section["benign"]
    print(f"  no attack: fpr {_fmt(benign['fpr'], 5)} over {benign['cycles']} cycles")
    least = section["minimum"]
    if least is not None:
        print(f"  least recall: {least['attack']} {least['tpr']:.3f} (chance rates min)")
    if section["not_scored"]:
        print(f"  no beacon of theirs reached the detector: {', '.join(section['not_scored'])}")
    if written is not None:
        print(f"wrote {written}")
    return 0


def _seconds(value: float | None) -> str:
    return "-" if value is None or value != value else f"{value:.2f} s"


def eval_specs(args: argparse.Namespace) -> list[RunSpec]:
    if args.onset_m >= 5000.0:
        raise UsageError("detector eval: --onset-m must be below the 5,000 m run")
    specs = []
    for i in range(args.runs):
        if args.traffic == "mixed":
            level = TrafficLevel.LIGHT if i < (args.runs + 1) // 2 else TrafficLevel.HEAVY
        else:
            level = TrafficLevel(args.traffic)
        specs.append(RunSpec(args.seed + i, level, gamma=args.gamma, vmax_kmh=args.vmax_kmh,
                             onset_m=args.onset_m))
    return specs


def evaluate_model(model: Path, specs: list[RunSpec], progress: Any = None
                   ) -> tuple[dict[str, Any], Any, dict]:
    from onboard.core.config import CycleConfig
    from onboard.runtime.onnx_scorer import OnnxScorer
    from sim_harness.detectors.evaluate import evaluate
    from sim_harness.detectors.train import matrix

    try:
        scorer = OnnxScorer(model, CycleConfig().window)
    except ModelCardError as err:
        raise UsageError(f"detector: {err}") from err
    columns, _ = generate(specs, progress)
    scores = scorer.score_batch(matrix(columns, scorer.card.features))
    metrics = evaluate(scores, scorer.threshold, columns)
    return metrics, scores, columns


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def eval_main(args: argparse.Namespace) -> int:
    if args.veremi is not None:
        return _eval_veremi(args)
    args.model = Path(args.model)
    specs = eval_specs(args)
    metrics, scores, columns = evaluate_model(args.model, specs, _progress(args))
    if args.plot:
        from onboard.runtime.plotting import PlotUnavailable
        from sim_harness.detectors.evaluate import plot_evaluation

        try:
            settings = (f"gamma {args.gamma:g}, Vmax {args.vmax_kmh:g} km/h, onset "
                        f"{args.onset_m:g} m, {args.traffic} traffic, {args.runs} runs from "
                        f"seed {args.seed}")
            from onboard.runtime.model_card import load_card

            threshold = load_card(args.model)[0].threshold
            written = plot_evaluation({args.model.stem: (scores, columns, metrics)},
                                      Path(args.plot), settings, {args.model.stem: threshold})
        except PlotUnavailable as err:
            raise UsageError(f"{err}") from err
    if args.json:
        out = {key: _clean(metrics[key]) for key in EVAL_KEYS}
        out.update({k: _clean(v) for k, v in metrics.items() if k not in EVAL_KEYS})
        print(json.dumps(out, indent=2))
        return 0
    print(f"{args.model}: {metrics['attacked_runs']} attacked runs, gamma {args.gamma}, "
          f"Vmax {args.vmax_kmh} km/h, onset {args.onset_m} m, traffic {args.traffic}")
    print(f"  attack recall        {metrics['attack_recall']:.4f} (per sample)")
    print(f"  benign false alarms  {metrics['benign_false_alarm_rate']:.2e} per sample, "
          f"{metrics['false_alarms_per_hour']:.1f} per hour of driving")
    print(f"  precision            {metrics['precision']:.4f}")
    print(f"  detected runs        {metrics['detected_runs']}/{metrics['attacked_runs']}")
    print(f"  delay to detection   median {_seconds(metrics['median_delay_s'])}, "
          f"max {_seconds(metrics['max_delay_s'])}")
    if args.plot:
        for path in written:
            print(f"wrote {path}")
    return 0


def _eval_veremi(args: argparse.Namespace) -> int:
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.resources import ResourceError
    from sim_harness.experiments.veremi import VeremiError, evaluate

    try:
        result = evaluate(args.veremi, str(args.model))
    except (VeremiError, ModelCardError, ResourceError) as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{args.model} on {args.veremi}: {result['messages']} predecessor beacons, "
          f"{result['attacked']} the attacker's")
    print(f"  {'attack':20s} {'messages':>9s} {'precision':>9s} {'recall':>7s} {'F1':>6s} "
          f"{'MCC':>6s}")
    rows = [("all", result), *result["by_attack"].items()]
    for name, r in rows:
        cells = [_fmt(r[k]) for k in ("precision", "recall", "f1", "mcc")]
        print(f"  {name:20s} {r['attacked']:9d} {cells[0]:>9s} {cells[1]:>7s} {cells[2]:>6s} "
              f"{cells[3]:>6s}")
    refused = result["refused_unknown_sender"]
    if refused["messages"]:
        print(f"  and {refused['messages']} beacons under pseudonyms of no member, refused "
              f"by the core before any detector ({refused['attacked']} the attacker's)")
    return 0


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"
