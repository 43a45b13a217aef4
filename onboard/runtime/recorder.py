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
import logging
import os
from pathlib import Path
from typing import Any

from onboard.core.cycle import CycleOutputs
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample, Reject

log = logging.getLogger(__name__)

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


class CycleCap:
    """A recording's first ``max_cycles`` cycles: each later one counted as dropped, which
    is said once (the JSON lines' recorder and the MCAP one keep the same count)."""

    def __init__(self, path: Path, max_cycles: int) -> None:
        self.path = path
        self.max_cycles = max_cycles
        self.written = 0
        self.dropped = 0

    def take(self) -> bool:
        """Whether this cycle is recorded (counted as written if so, as dropped if not)."""
        if self.written >= self.max_cycles:
            if not self.dropped:
                log.warning("recorder: %s holds its %d cycles (max_cycles); the cycles after "
                            "them are not recorded", self.path, self.max_cycles)
            self.dropped += 1
            return False
        self.written += 1
        return True


class Recorder(CycleCap):
    """Writes the first ``max_cycles`` cycles through to ``path`` as they happen."""

    def __init__(self, path: Path, header: dict[str, Any], max_cycles: int) -> None:
        super().__init__(path, max_cycles)
        self.header = {"format": FORMAT, "version": VERSION, **header}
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
        if self.take():
            self._write(json.dumps({"k": cycle, "in": encode_inputs(inputs),
                                    "out": encode_outputs(outputs)}))

    def flush(self) -> None:
        """The trailer (a clean end), and the file closed; idempotent."""
        if self._fd is None:
            return
        self._write(json.dumps({"end": True, "cycles": self.written, "dropped": self.dropped}))
        os.fsync(self._fd)
        os.close(self._fd)
        self._fd = None


def _row(raw: Any, where: str) -> dict[str, Any]:
    """One cycle row, checked for shape: what replay needs, or an error naming the line."""
    if not (isinstance(raw, dict) and isinstance(raw.get("k"), int)
            and isinstance(raw.get("in"), list) and isinstance(raw.get("out"), list)):
        raise RecordingError(f"{where}: not a cycle row (an object with k, in and out)")
    try:
        decode_inputs(raw["in"])
    except (TypeError, ValueError) as err:
        raise RecordingError(f"{where}: the cycle's inputs do not decode: {err}") from None
    if len(raw["out"]) != len(_OUTPUT_FIELDS):
        raise RecordingError(f"{where}: the cycle's outputs have {len(raw['out'])} fields, "
                             f"expected {len(_OUTPUT_FIELDS)}")
    return raw


_OUTPUT_FIELDS = ("mode", "reason", "p_acc", "profile", "beta_s", "eps_filt_m", "detection",
                  "rejected", "features")


def read(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Header and cycle rows, every line checked; an error names the line.

    ``header["complete"]``: the trailer was there and its count is the rows'.
    ``header["torn"]``: the file ends without a trailer (the daemon was killed), its last
    line possibly cut in the middle: the complete rows before it are returned.
    Cycle numbers must run 0, 1, 2, ... without a gap; a trailer whose count is not the
    rows' means the file was cut (or rows were removed), and is an error."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise RecordingError(f"{path}: {err}") from err
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    if not lines:
        raise RecordingError(f"{path}: empty, not a {FORMAT} file")
    try:
        header = json.loads(lines[0].decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RecordingError(f"{path}:1: no header line ({err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT \
            or header.get("version") != VERSION:
        raise RecordingError(f"{path}: not a {FORMAT} v{VERSION} file")
    rows: list[dict[str, Any]] = []
    trailer: dict[str, Any] | None = None
    torn = False
    for n, line in enumerate(lines[1:], start=2):
        where = f"{path}:{n}"
        last = n == len(lines)
        if trailer is not None:
            raise RecordingError(f"{where}: a line after the trailer")
        try:
            raw = json.loads(line.decode())
        except UnicodeDecodeError:
            raise RecordingError(f"{where}: not UTF-8 text") from None
        except json.JSONDecodeError as err:
            if last:  # a daemon killed while it wrote its last line
                torn = True
                break
            raise RecordingError(f"{where}: not JSON ({err})") from None
        if isinstance(raw, dict) and raw.get("end") is True:
            trailer = raw
            continue
        rows.append(_row(raw, where))
    ks = [row["k"] for row in rows]
    if ks != list(range(len(ks))):
        expected = set(range(max(ks) + 1)) if ks else set()
        missing = sorted(expected - set(ks))
        if missing:
            shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
            raise RecordingError(f"{path}: cycles {shown} are missing ({len(missing)} of "
                                 f"{len(expected)})")
        raise RecordingError(f"{path}: cycle numbers out of order or repeated")
    if trailer is not None and trailer.get("cycles") != len(rows):
        raise RecordingError(f"{path}: the trailer says {trailer.get('cycles')} cycles were "
                             f"recorded, the file holds {len(rows)}: it was cut or edited")
    header["complete"] = trailer is not None
    header["torn"] = trailer is None
    header["torn_line"] = torn
    if trailer is not None:
        header.update(cycles=trailer["cycles"], dropped=trailer.get("dropped", 0))
    return header, rows
