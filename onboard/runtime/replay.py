"""``onboard replay``: a recording's inputs through the same cycle, every output compared."""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from onboard.core.config import CycleConfig, DetectorRates
from onboard.core.detector import Scorer
from onboard.runtime.onnx_scorer import OnnxScorer
from onboard.runtime.recorder import RecordingError, decode_inputs, encode_outputs, read
from onboard.runtime.scorers import is_checks, open_scorer
from onboard.runtime.tick import Cycle, RecordedEdges


def add_parser(sub: Any) -> None:
    y = sub.add_parser("replay", help="feed a recording through the core; compare outputs")
    y.add_argument("recording", type=Path, help="a recording ([recorder] path of a daemon)")
    y.set_defaults(func=replay_main)


def load_recording(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]], CycleConfig,
                                         Scorer]:
    """Header, rows, and the cycle config and scorer the recording was made with."""
    from onboard.runtime import daemon_config

    header, rows = read(path)
    cfg = daemon_config.parse(header["config"])
    name = header.get("model_path", cfg.model)
    if is_checks(name):  # the core's plausibility checks: no model file
        checks, info = open_scorer(name, cfg.cycle.window, cfg.chance_rates, cfg.chance_world)
        return header, rows, replace(cfg.cycle, rates=DetectorRates(info.tpr, info.fpr)), checks
    model = Path(name)
    try:
        digest = hashlib.sha256(model.read_bytes()).hexdigest()
    except OSError as err:
        raise RecordingError(f"{path}: the model it was made with: {err}") from err
    if digest != header["model_sha256"]:
        raise RecordingError(f"{model} is not the model the recording was made with")
    scorer = OnnxScorer(model, cfg.cycle.window)
    cycle_cfg = replace(cfg.cycle, rates=DetectorRates(*scorer.card.chance_rates(
        cfg.chance_rates, cfg.chance_world)))
    return header, rows, cycle_cfg, scorer


def recorded_cycle(path: Path, cycles: int | None = None
                   ) -> tuple[Cycle, RecordedEdges, list[dict[str, Any]], dict[str, Any]]:
    """The cycle as it was recorded, its edges playing the recorded inputs; rows, header."""
    header, rows, cfg, scorer = load_recording(path)
    rows = rows if cycles is None else rows[:cycles]
    edges = RecordedEdges([decode_inputs(r["in"]) for r in rows])
    return Cycle(cfg, scorer, edges, header["t0"]), edges, rows, header


def replay_main(args: argparse.Namespace) -> int:
    cycle, edges, rows, header = recorded_cycle(args.recording)
    if not rows:
        raise RecordingError(f"{args.recording}: no cycle recorded")
    for row in rows:
        out = cycle.tick(edges.now_s())
        replayed = json.dumps(encode_outputs(out))
        if replayed != json.dumps(row["out"]):
            print(f"cycle {row['k']}: outputs differ\n  recorded {row['out']}\n  replayed "
                  f"{json.loads(replayed)}", file=sys.stderr)
            return 1
    if header["complete"]:
        dropped = header.get("dropped", 0)
        print(f"{args.recording}: {len(rows)} cycles reproduced bit for bit"
              + (f" ({dropped} later cycles were not recorded: max_cycles)" if dropped else ""))
    else:
        tail = "its last line was cut in the middle" if header["torn_line"] else "no trailer"
        print(f"{args.recording}: {len(rows)} cycles reproduced bit for bit; the recording "
              f"ends without its trailer ({tail}): the daemon did not stop cleanly")
    return 0
