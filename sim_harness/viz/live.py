"""A live run recorded or served: the same topics as a virtual run's, from the rig's parts.

The world's topics come from the rig's platoon model, its radio (each beacon's fate, each
reception that was not what its sender sent) and its medium (which links an injector
holds: attach and detach). Each guard's topics come from its daemon's own recording
(``[recorder] path``), read as it grows: the very cycles the daemon ran, on its clock less
the run's start (scenario time), each beacon judged falsified or not against what the
radio's sender transmitted with its number. The mode frames are the ones the rig read off
each bus.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from onboard.core.messages import Beacon
from onboard.runtime.can_codec import CanCodec, FrameError
from onboard.runtime.recorder import RecordingError, decode_inputs
from onboard.viz.guard_topics import GuardTopics, mode_frame_message
from onboard.viz.schemas import vehicle_topic
from onboard.viz.sink import Sink
from sim_harness.model.platoon import Platoon
from sim_harness.viz.world_topics import (
    WorldTopics,
    attacker_event,
    falsified_fields,
)

log = logging.getLogger(__name__)


class RecordingTail:
    """A daemon's JSON-lines recording as it grows: its header, then each complete line
    once. A line that is not JSON is skipped and counted (``bad``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.header: dict[str, Any] | None = None
        self.bad = 0
        self._file: Any = None
        self._rest = b""

    def rows(self) -> list[dict[str, Any]]:
        if self._file is None:
            try:
                self._file = self.path.open("rb")
            except FileNotFoundError:
                return []  # the daemon has not made it yet
        data = self._file.read()
        if not data:
            return []
        lines = (self._rest + data).split(b"\n")
        self._rest = lines.pop()  # a line the daemon is still writing
        out = []
        for line in lines:
            try:
                obj = json.loads(line)
            except (UnicodeDecodeError, json.JSONDecodeError):
                self.bad += 1
                continue
            if self.header is None:
                self.header = obj
            elif isinstance(obj, dict) and "k" in obj:
                out.append(obj)
        return out

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class LiveRecording:
    """Sees a live run (``LiveWorld.run(observer=...)``) and logs every topic to ``sink``.
    ``recordings``: each defended vehicle's daemon recording."""

    def __init__(self, sink: Sink, recordings: dict[int, Path], clock: Any) -> None:
        """``clock``: the world's (its ``start_wall_s``, scenario time 0 on the wall clock,
        is what each daemon's cycle clock is read against)."""
        self.sink = sink
        self.tails = {vid: RecordingTail(path) for vid, path in recordings.items()}
        self.guards: dict[int, GuardTopics] = {}
        self.world: WorldTopics | None = None
        self.codec = CanCodec()
        self.clock = clock
        self._platoon: Platoon | None = None
        self._pending: list[tuple[float, str, dict[str, Any]]] = []
        self._diverted: set[tuple[int, int]] = set()
        self._medium: Any = None
        self._sent: Any = None  # the radio's (sender, seq) -> the beacon it transmitted
        self.frames_refused = 0
        self.rows_refused = 0

    def start(self, platoon: Platoon, link: Any, modes: Any) -> None:
        self.world = WorldTopics(platoon.n)
        self._platoon = platoon
        link.record_fates = True
        link.on_falsified = self._falsified
        modes.on_mode_frame = self._mode_frame
        self._medium = getattr(link, "medium", None)
        self._sent = getattr(link, "sent_beacon", None)

    def _now(self) -> float:
        return 0.0 if self._platoon is None else self._platoon.t_s

    def _falsified(self, link: tuple[int, int], beacon: Beacon, genuine: Beacon | None
                   ) -> None:
        self._pending.append(attacker_event(self._now(), "falsify", link[0], link[1],
                                            int(beacon.seq),
                                            fields=falsified_fields(genuine, beacon)))

    def _mode_frame(self, vehicle: int, data: bytes) -> None:
        t = self._now()
        try:
            message = mode_frame_message(self.codec, t, vehicle, data)
        except FrameError:
            self.frames_refused += 1  # the rig refused it too: it is counted there
            return
        self._pending.append((t, vehicle_topic(vehicle, "can/GUARD_MODE"), message))

    def step(self, platoon: Platoon, link: Any, modes: Any) -> None:
        sink, t = self.sink, platoon.t_s
        assert self.world is not None, "start() first"
        self.world.log_step(sink, platoon, link.air, link.fates)
        self._attachments(t)
        sink.log_all(self._pending)
        self._pending.clear()
        self.guard_rows()

    def _attachments(self, t: float) -> None:
        if self._medium is None:
            return
        now = set(self._medium.diverted())
        for sender, receiver in sorted(now - self._diverted):
            self.sink.log(*attacker_event(t, "attach", sender, receiver))
        for sender, receiver in sorted(self._diverted - now):
            self.sink.log(*attacker_event(t, "detach", sender, receiver))
        self._diverted = now

    def guard_rows(self) -> None:
        """Every cycle the daemons recorded since the last call, from scenario time 0 on
        (the cycles while the platoon stood still are judged, for the beacons' verdicts,
        and not logged)."""
        start = getattr(self.clock, "start_wall_s", 0.0)
        if not start:
            return  # the run's clock has not started
        for vid, tail in self.tails.items():
            rows = tail.rows()
            topics = self.guards.get(vid)
            if topics is None:
                if tail.header is None:
                    continue
                topics = self.guards[vid] = self._topics(vid, tail.header, start)
            for row in rows:
                try:
                    inputs = decode_inputs(row["in"])
                except (KeyError, TypeError, ValueError):
                    self.rows_refused += 1
                    continue
                messages = topics.cycle(row["k"], inputs, row["out"],
                                        self._falsified_flags(inputs), frame=False)
                if messages[0][0] >= 0.0:
                    self.sink.log_all(messages)

    def _falsified_flags(self, inputs: Any) -> list[bool | None] | None:
        """Whether each beacon the daemon took in differs from what its sender transmitted
        with that number (None where the radio no longer remembers it)."""
        sent_beacon = self._sent
        if sent_beacon is None:
            return None
        flags: list[bool | None] = []
        for beacon in inputs.beacons:
            sent = sent_beacon(beacon.sender_id, beacon.seq)
            flags.append(None if sent is None else sent != beacon)
        return flags

    def _topics(self, vid: int, header: dict[str, Any], start_wall_s: float) -> GuardTopics:
        from onboard.runtime import daemon_config
        from onboard.viz.recording import cycle_config_of

        try:
            cfg = daemon_config.parse(header["config"])
        except (KeyError, TypeError, ValueError) as err:  # ConfigError is a ValueError
            raise RecordingError(f"vehicle {vid}'s recording: no configuration in its "
                                 f"header ({err})") from err
        return GuardTopics(vid, cycle_config_of(cfg, header), self.codec,
                           time_offset_s=start_wall_s + cfg.clock.offset_s)

    def finish(self) -> None:
        """The daemons' last cycles (call once they have stopped), the files closed."""
        self.guard_rows()
        for tail in self.tails.values():
            tail.close()
        if self.rows_refused or self.frames_refused:
            log.warning("recording: %d recorded cycles and %d mode frames not understood",
                        self.rows_refused, self.frames_refused)
