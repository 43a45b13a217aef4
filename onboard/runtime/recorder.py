"""Per-cycle recordings (inputs and outputs, bounded) and their exact replay.

JSON lines: a header (format, the daemon's TOML, the model's sha256), then one line a
cycle, then a trailer with the counts at a clean shutdown. Each cycle's line is written to
the file as the cycle ends (one write, no buffer in the process), so a daemon killed with
SIGKILL, or a host that loses power after the kernel wrote back, loses nothing it had
recorded; a recording without its trailer was cut short and still replays. Floats are
written by repr, so a replay compares outputs exactly, bit for bit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, TextIO

from onboard.core.cycle import CycleOutputs
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample, Reject

FORMAT = "platoon-guard-recording"
VERSION = 2  # 2: inputs without the simulator's ground truth


class RecordingError(ValueError):
    pass


def encode_inputs(inputs: CycleInputs) -> list[Any]:
    return [inputs.now_s, [list(b) for b in inputs.beacons],
            None if inputs.radar is None else list(inputs.radar),
            None if inputs.ego is None else list(inputs.ego),
            [int(r) for r in inputs.edge_rejects]]


def decode_inputs(raw: list[Any]) -> CycleInputs:
    now, beacons, radar, ego, rejects = raw
    return CycleInputs(now, tuple(Beacon(*b) for b in beacons),
                       None if radar is None else RadarSample(*radar),
                       None if ego is None else EgoSample(*ego),
                       tuple(Reject(r) for r in rejects))


def encode_outputs(out: CycleOutputs) -> list[Any]:
    profile = None if out.profile is None else [None if v is None else float(v)
                                                for v in out.profile]
    return [int(out.mode), int(out.reason), out.p_acc, profile, out.beta_s, out.eps_filt_m,
            [out.detection.score, out.detection.report], [int(r) for r in out.rejected],
            None if out.features is None else list(out.features)]


class Recorder:
    """Writes the first ``max_cycles`` cycles through to ``path`` as they happen."""

    def __init__(self, path: Path, header: dict[str, Any], max_cycles: int) -> None:
        self.path = path
        self.header = {"format": FORMAT, "version": VERSION, **header}
        self.max_cycles = max_cycles
        self.written = 0
        self.dropped = 0
        try:
            self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                                           | os.O_APPEND, 0o644)
        except OSError as err:
            raise RecordingError(f"cannot record to {path}: {err}") from err
        self._write(json.dumps(self.header))

    def _write(self, line: str) -> None:
        if self._fd is not None:
            os.write(self._fd, (line + "\n").encode())

    def add(self, cycle: int, inputs: CycleInputs, outputs: CycleOutputs) -> None:
        if self.written >= self.max_cycles:
            self.dropped += 1
            return
        self._write(json.dumps({"k": cycle, "in": encode_inputs(inputs),
                                "out": encode_outputs(outputs)}))
        self.written += 1

    def flush(self) -> None:
        """The trailer (a clean end), and the file closed; idempotent."""
        if self._fd is None:
            return
        self._write(json.dumps({"end": True, "cycles": self.written, "dropped": self.dropped}))
        os.fsync(self._fd)
        os.close(self._fd)
        self._fd = None


def read(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Header and cycle rows; ``header["complete"]`` says whether the trailer was there."""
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
        header["complete"] = False
        for n, line in enumerate(fh, start=2):
            try:
                row = json.loads(line)
            except json.JSONDecodeError as err:
                raise RecordingError(f"{path}:{n}: {err}") from err
            if row.get("end"):
                header.update(complete=True, cycles=row["cycles"], dropped=row["dropped"])
                break
            rows.append(row)
    return header, rows
