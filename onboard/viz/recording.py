"""A daemon's cycles as MCAP (``[recorder] mcap``), and a JSON-lines recording turned into
one (``onboard export --mcap``): the same guard topics either way, on the cycle's clock.

The daemon logs a cycle after its mode frame is on the bus, in the cycle's own thread (no
queue to a writer thread that would take the GIL from the next cycle): foxglove-sdk
serialises and compresses in native code, so the cost is a few microseconds a message,
measured by ``bench/bench_mcap.py``. The first ``max_cycles`` cycles are recorded, as the
JSON-lines recorder does.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from onboard.core.config import CycleConfig
from onboard.core.cycle import CycleOutputs
from onboard.core.messages import CycleInputs
from onboard.runtime.recorder import CycleCap, decode_inputs, encode_outputs
from onboard.viz.guard_topics import GuardTopics
from onboard.viz.sink import Sink

log = logging.getLogger(__name__)


class McapRecorder(CycleCap):
    """Writes the first ``max_cycles`` cycles' topics to ``path`` as they happen."""

    def __init__(self, path: Path, cfg: CycleConfig, max_cycles: int,
                 metadata: dict[str, Any]) -> None:
        super().__init__(path, max_cycles)
        self.sink: Sink | None = Sink(mcap=path, metadata={"recording": metadata})
        self.topics = GuardTopics(cfg.vehicle_id, cfg)

    def add(self, cycle: int, inputs: CycleInputs, outputs: CycleOutputs) -> None:
        sink = self.sink
        if sink is not None and self.take():
            sink.log_all(self.topics.cycle(cycle, inputs, encode_outputs(outputs)))

    def flush(self) -> None:
        """The counts as metadata and the file finished; idempotent."""
        if self.sink is None:
            return
        self.sink.metadata("end", {"cycles": self.written, "dropped": self.dropped})
        self.sink.close()
        self.sink = None


class Recorders:
    """Several recorders as one (the daemon's JSON lines and its MCAP)."""

    def __init__(self, *recorders: Any) -> None:
        self.recorders = [r for r in recorders if r is not None]

    def add(self, cycle: int, inputs: CycleInputs, outputs: CycleOutputs) -> None:
        for recorder in self.recorders:
            recorder.add(cycle, inputs, outputs)

    def flush(self) -> None:
        for recorder in self.recorders:
            recorder.flush()


def export_mcap(recording: Path, out: Path) -> dict[str, int]:
    """A JSON-lines recording's cycles as MCAP at ``out``; the messages by topic. The
    cycle configuration is the recording's own (its header's TOML)."""
    from onboard.runtime import daemon_config
    from onboard.runtime.recorder import read

    header, rows = read(recording)
    cfg = daemon_config.parse(header["config"])
    topics = GuardTopics(cfg.cycle.vehicle_id, cycle_config_of(cfg, header))
    metadata = {"recording": {"source": str(recording), "model_path": header.get("model_path"),
                              "model_sha256": header.get("model_sha256"),
                              "complete": header["complete"], "cycles": len(rows)}}
    with Sink(mcap=out, metadata=metadata) as sink:
        for row in rows:
            sink.log_all(topics.cycle(row["k"], decode_inputs(row["in"]), row["out"]))
        return dict(sink.counts)


def cycle_config_of(cfg: Any, header: dict[str, Any]) -> CycleConfig:
    """The cycle configuration with the chance node's rates the daemon took (its detector's
    card), where the model is at hand; the TOML's otherwise."""
    from dataclasses import replace

    from onboard.core.config import DetectorRates
    from onboard.runtime.model_card import ModelCardError
    from onboard.runtime.resources import ResourceError
    from onboard.runtime.scorers import open_scorer

    try:
        _, info = open_scorer(header.get("model_path", cfg.model), cfg.cycle.window,
                              cfg.chance_rates, cfg.chance_world)
    except (ModelCardError, ResourceError, OSError) as err:  # a recording from elsewhere
        log.warning("export: the detector's card is not at hand (%s): the chance rates are "
                    "the configuration's", err)
        return cfg.cycle  # type: ignore[no-any-return]
    return replace(cfg.cycle, rates=DetectorRates(info.tpr, info.fpr))
