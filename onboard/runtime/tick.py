"""One cycle of the daemon, the same wherever it runs: drain -> step (with its output guard)
-> send -> record, every stage timed.

The daemon calls :meth:`Cycle.tick` on its deadlines (:mod:`onboard.runtime.daemon`), the
fuzz rig on an in-process bus, ``onboard profile`` and ``onboard replay`` on a recording's
inputs, and the tests with a clock of their own. What differs is only the :class:`Edges`
it drains and writes: the live CAN and V2V edges, or a recording's rows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from onboard.core.config import CycleConfig
from onboard.core.cycle import (
    STAGE_DETECT,
    STAGE_FEATURES,
    STAGE_SOLVE,
    CycleOutputs,
    CycleState,
    initial_state,
    input_health,
    step,
)
from onboard.core.detector import Scorer
from onboard.core.guard import ModeCommand
from onboard.core.messages import (
    Beacon,
    CycleInputs,
    EgoSample,
    RadarSample,
    Reject,
)
from onboard.runtime.can_edge import CanEdge
from onboard.runtime.timing import LatencyHistogram
from onboard.runtime.v2v_edge import V2VEdge

STAGES = ("drain_v2v", "drain_can", "features", "detect", "solve", "decide", "encode_send")


class Edges(Protocol):
    """What one cycle drains and writes."""

    def drain_v2v(self) -> tuple[tuple[Beacon, ...], list[Reject]]: ...

    def drain_can(self, now_s: float
                  ) -> tuple[RadarSample | None, EgoSample | None, list[Reject]]: ...

    def send_mode(self, command: ModeCommand) -> None: ...

    def send_status(self, values: dict[str, float]) -> None: ...

    def warm(self, command: ModeCommand | None) -> None: ...


class BusEdges:
    """The daemon's edges: beacons from a V2V edge, sensor frames from and mode frames to a
    CAN edge."""

    def __init__(self, v2v: V2VEdge, can: CanEdge) -> None:
        self.v2v = v2v
        self.can = can

    def drain_v2v(self) -> tuple[tuple[Beacon, ...], list[Reject]]:
        return self.v2v.drain()

    def drain_can(self, now_s: float
                  ) -> tuple[RadarSample | None, EgoSample | None, list[Reject]]:
        return self.can.drain(now_s)

    def send_mode(self, command: ModeCommand) -> None:
        self.can.send_mode(command)

    def send_status(self, values: dict[str, float]) -> None:
        self.can.send_status(values)

    def warm(self, command: ModeCommand | None) -> None:
        self.v2v.warm()
        self.can.warm(command)


class RecordedEdges:
    """A recording's inputs played into the cycle; what it sends is kept, not written."""

    def __init__(self, inputs: list[CycleInputs]) -> None:
        self._inputs = inputs
        self._next = 0
        self.current: CycleInputs | None = None
        self.commands: list[ModeCommand] = []
        self.statuses: list[dict[str, float]] = []

    def now_s(self) -> float:
        """The recorded time of the next cycle."""
        return self._inputs[self._next].now_s

    def __len__(self) -> int:
        return len(self._inputs) - self._next

    def drain_v2v(self) -> tuple[tuple[Beacon, ...], list[Reject]]:
        self.current = self._inputs[self._next]
        self._next += 1
        return self.current.beacons, list(self.current.edge_rejects)

    def drain_can(self, now_s: float
                  ) -> tuple[RadarSample | None, EgoSample | None, list[Reject]]:
        assert self.current is not None
        return self.current.radar, self.current.ego, []

    def send_mode(self, command: ModeCommand) -> None:
        self.commands.append(command)

    def send_status(self, values: dict[str, float]) -> None:
        self.statuses.append(values)

    def warm(self, command: ModeCommand | None) -> None:
        pass


@dataclass
class LoopStats:
    stages: dict[str, LatencyHistogram] = field(
        default_factory=lambda: {name: LatencyHistogram() for name in STAGES})
    total: LatencyHistogram = field(default_factory=LatencyHistogram)
    lateness: LatencyHistogram = field(default_factory=LatencyHistogram)
    # the recorders' time a cycle, after its frames are sent (empty: none recording)
    record: LatencyHistogram = field(default_factory=LatencyHistogram)
    cycles: int = 0
    deadline_misses: int = 0
    skipped_deadlines: int = 0
    first_cycle_s: float | None = None
    cpu_s: float = 0.0  # the process's CPU time (all threads) over the loop
    wall_s: float = 0.0

    def report(self) -> dict[str, Any]:
        return {"stages": {k: h.summary() for k, h in self.stages.items()},
                "total": self.total.summary(), "wake_lateness": self.lateness.summary(),
                "record": self.record.summary(),
                "cycles": self.cycles, "deadline_misses": self.deadline_misses,
                "skipped_deadlines": self.skipped_deadlines,
                "first_cycle_s": self.first_cycle_s,
                "cpu_percent": 100.0 * self.cpu_s / self.wall_s if self.wall_s else 0.0}


class Recording(Protocol):
    def add(self, cycle: int, inputs: CycleInputs, outputs: CycleOutputs) -> None: ...


class Cycle:
    """The daemon's cycle state and the one function that advances it."""

    def __init__(self, cfg: CycleConfig, scorer: Scorer, edges: Edges, t0_s: float,
                 status_every: int = 10, recorder: Recording | None = None,
                 states: dict[str, int] | None = None, keep_last: bool = False,
                 clock_ns: Callable[[], int] = time.perf_counter_ns,
                 beacon_auth: int = 0) -> None:
        """``states``: GUARD_STATUS's state values by name (the DBC's value table);
        ``keep_last``: keep each cycle's inputs for :meth:`warm`; ``beacon_auth``: how
        beacons are authenticated, as GUARD_STATUS says it (0 none, 1 HMAC, 2 ECDSA)."""
        self.cfg = cfg
        self.scorer = scorer
        self.edges = edges
        self.state: CycleState = initial_state(t0_s)
        self.status_every = status_every
        self.recorder = recorder
        self.states = states or {"STARTING": 0, "RUNNING": 1, "DEGRADED": 2, "STOPPING": 3}
        self.keep_last = keep_last
        self.clock_ns = clock_ns
        self.beacon_auth = beacon_auth
        self.stats = LoopStats()
        self.last: tuple[CycleState, CycleInputs] | None = None
        self.last_outputs: CycleOutputs | None = None
        # fault injection (tests and rigs): called between the core and the send
        self.inject: Callable[[], None] | None = None
        self._missed_since_status = False
        self._longest_ns = 0
        self._marks = [0, 0, 0, 0]
        self._stages = [self.stats.stages[name] for name in STAGES]

    def _probe(self, stage: int) -> None:
        self._marks[stage] = self.clock_ns()

    def tick(self, now_s: float) -> CycleOutputs:
        """One cycle at ``now_s`` (the time the inputs are judged against)."""
        clock, edges, marks, stats = self.clock_ns, self.edges, self._marks, self.stats
        t0 = clock()
        beacons, v2v_rejects = edges.drain_v2v()
        t1 = clock()
        radar, ego, can_rejects = edges.drain_can(now_s)
        t2 = clock()
        inputs = CycleInputs(now_s, beacons, radar, ego, tuple(v2v_rejects + can_rejects))
        before = self.state
        self.state, out = step(before, inputs, self.cfg, self.scorer, self._probe)
        if self.inject is not None:
            self.inject()
        t3 = clock()
        edges.send_mode(out.command)
        if stats.cycles % self.status_every == 0:
            edges.send_status(self.status_values(now_s))
        t4 = clock()
        for hist, ns in zip(self._stages, (t1 - t0, t2 - t1, marks[STAGE_FEATURES] - t2,
                                           marks[STAGE_DETECT] - marks[STAGE_FEATURES],
                                           marks[STAGE_SOLVE] - marks[STAGE_DETECT],
                                           t3 - marks[STAGE_SOLVE], t4 - t3), strict=True):
            hist.record(ns)
        stats.total.record(t4 - t0)
        if t4 - t0 > self._longest_ns:
            self._longest_ns = t4 - t0
        if self.recorder is not None:
            self.recorder.add(stats.cycles, inputs, out)
            stats.record.record(clock() - t4)
        stats.cycles += 1
        if self.keep_last:
            self.last = (before, inputs)
        self.last_outputs = out
        return out

    def warm(self) -> None:
        """The last cycle once more, its result dropped: the core is pure, so this only
        brings the code and data of the next cycle back into the caches before its
        deadline (a vCPU that slept comes back cold)."""
        if self.last is None:
            return
        state, inputs = self.last
        _, out = step(state, inputs, self.cfg, self.scorer)
        self.edges.warm(out.command)

    def missed(self) -> None:
        """The scheduler says the last cycle overran: the next status frame says so."""
        self.stats.deadline_misses += 1
        self._missed_since_status = True

    def status_values(self, now_s: float) -> dict[str, float]:
        """GUARD_STATUS: the heartbeat, whether a deadline was missed since the last one,
        the saturating totals and the longest cycle since the last one (10 us steps). Each
        flag comes from the state it names: STARTING until the inputs have been valid once,
        DEGRADED while any input stream is invalid or stale, else RUNNING."""
        health = input_health(self.state, now_s, self.cfg)
        if not self.state.mode.was_valid:
            state = "STARTING"
        elif health.radar_valid and health.ego_valid and health.beacons_fresh:
            state = "RUNNING"
        else:
            state = "DEGRADED"
        longest, self._longest_ns = self._longest_ns, 0
        missed, self._missed_since_status = self._missed_since_status, False
        return {"state": self.states[state], "deadline_miss": int(missed), "model_loaded": 1,
                "beacons_fresh": int(health.beacons_fresh),
                "radar_valid": int(health.radar_valid),
                "deadline_misses": min(self.stats.deadline_misses, 65535),
                "rejects": min(sum(self.state.rejects), 65535),
                "cycle_max": min(2550.0, 10.0 * round(longest / 1e4)),
                "beacon_auth": self.beacon_auth}

    def stopping_values(self) -> dict[str, float]:
        """The last GUARD_STATUS: STOPPING, so the vehicle stops listening at once."""
        return {"state": self.states["STOPPING"], "deadline_miss": 0, "model_loaded": 1,
                "beacons_fresh": 0, "radar_valid": 0,
                "deadline_misses": min(self.stats.deadline_misses, 65535),
                "rejects": min(sum(self.state.rejects), 65535), "cycle_max": 0,
                "beacon_auth": self.beacon_auth}
