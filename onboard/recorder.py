"""Per-cycle recordings (inputs and outputs, bounded) and their exact replay.

JSON lines: a header (format, the daemon's TOML, the model's sha256), then one line a cycle.
Floats are written by repr, so a replay compares outputs exactly, bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TextIO

from onboard.cycle import CycleOutputs
from onboard.messages import Beacon, CycleInputs, EgoSample, RadarSample, Reject

FORMAT = "platoon-guard-recording"
VERSION = 1


class RecordingError(ValueError):
    pass


def encode_inputs(inputs: CycleInputs) -> list[Any]:
    return [inputs.now_s, [list(b) for b in inputs.beacons],
            None if inputs.radar is None else list(inputs.radar),
            None if inputs.ego is None else list(inputs.ego), inputs.oracle_offset_mps,
            [int(r) for r in inputs.edge_rejects]]


def decode_inputs(raw: list[Any]) -> CycleInputs:
    now, beacons, radar, ego, oracle, rejects = raw
    return CycleInputs(now, tuple(Beacon(*b) for b in beacons),
                       None if radar is None else RadarSample(*radar),
                       None if ego is None else EgoSample(*ego), oracle,
                       tuple(Reject(r) for r in rejects))


def encode_outputs(out: CycleOutputs) -> list[Any]:
    profile = None if out.profile is None else [None if v is None else float(v)
                                                for v in out.profile]
    return [int(out.mode), int(out.reason), out.p_acc, profile, out.beta_s, out.eps_filt_m,
            [out.detection.score, out.detection.report], [int(r) for r in out.rejected],
            None if out.features is None else list(out.features)]


class Recorder:
    """Keeps the first ``max_cycles`` cycles in memory; ``flush`` writes them out."""

    def __init__(self, path: Path, header: dict[str, Any], max_cycles: int) -> None:
        self.path = path
        self.header = {"format": FORMAT, "version": VERSION, **header}
        self.max_cycles = max_cycles
        self.rows: list[str] = []
        self.dropped = 0

    def add(self, cycle: int, inputs: CycleInputs, outputs: CycleOutputs) -> None:
        if len(self.rows) >= self.max_cycles:
            self.dropped += 1
            return
        self.rows.append(json.dumps({"k": cycle, "in": encode_inputs(inputs),
                                     "out": encode_outputs(outputs)}))

    def flush(self) -> None:
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        with tmp.open("w") as fh:
            fh.write(json.dumps({**self.header, "cycles": len(self.rows),
                                 "dropped": self.dropped}) + "\n")
            for row in self.rows:
                fh.write(row + "\n")
        tmp.replace(self.path)


def read(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    try:
        fh: TextIO = path.open()
    except OSError as err:
        raise RecordingError(f"{path}: {err}") from err
    with fh:
        try:
            header = json.loads(fh.readline())
        except json.JSONDecodeError as err:
            raise RecordingError(f"{path}: no header line ({err})") from err
        if header.get("format") != FORMAT or header.get("version") != VERSION:
            raise RecordingError(f"{path}: not a {FORMAT} v{VERSION} file")
        rows = []
        for n, line in enumerate(fh, start=2):
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as err:
                raise RecordingError(f"{path}:{n}: {err}") from err
    return header, rows
