"""A virtual run recorded: every topic of :mod:`onboard.viz.schemas`, step by step, from the
run's own parts (:class:`sim_harness.virtual.world.RunObserver`), the run itself unchanged."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

from onboard.core.messages import Beacon
from onboard.runtime.recorder import encode_outputs
from onboard.viz.guard_topics import GuardTopics
from onboard.viz.sink import Sink
from sim_harness.model.platoon import Platoon
from sim_harness.model.result import RunResult
from sim_harness.plan.params import RunPlan
from sim_harness.virtual.world import CoreModes, InProcessLink, run
from sim_harness.viz.world_topics import (
    WorldTopics,
    attacker_event,
    falsified_fields,
)

KEEP_S = 10.0  # how long a sent beacon's truth is kept for its receptions (delays are ms)


class _AnyId:
    """The link's message ids, which this log does not need (it keys by the beacon)."""

    def __getitem__(self, key: object) -> int:
        return 0


class BeaconTruth:
    """The in-process link's log (``InProcessLink.log``): of every beacon put on air, whether
    the attacker made it and the genuine beacon it stands for, by the beacon's fields."""

    def __init__(self) -> None:
        self.own: deque[Any] = deque(maxlen=0)  # each vehicle's own state: not needed
        self.ids = _AnyId()
        self.truth: dict[Beacon, tuple[bool, Beacon]] = {}

    def sent(self, sender: int, beacon: Beacon, genuine: Beacon, attack_code: int) -> int:
        self.truth.pop(beacon, None)  # to the end: the oldest first for prune
        self.truth[beacon] = (attack_code != 0, genuine)
        return 0

    def receive(self, t_s: float, receiver: int, mid: int) -> None:
        pass

    def of(self, beacon: Beacon) -> tuple[bool, Beacon] | None:
        return self.truth.get(beacon)

    def prune(self, before_s: float) -> None:
        truth = self.truth
        while truth:
            first = next(iter(truth))
            if first.sent_s >= before_s:
                return
            del truth[first]


class VirtualRecording:
    """Sees a virtual run and logs every topic to ``sink``."""

    def __init__(self, sink: Sink) -> None:
        self.sink = sink
        self.truth = BeaconTruth()
        self.world: WorldTopics | None = None
        self.guards: dict[int, GuardTopics] = {}
        self._attached = False
        self._suppressed = 0

    def start(self, platoon: Platoon, link: InProcessLink, modes: CoreModes) -> None:
        link.record_fates = True
        link.log, link.log_code = self.truth, 1  # the log's truth: nonzero = the attacker's
        self.world = WorldTopics(platoon.n)
        self.guards = {vid: GuardTopics(vid, cfg) for vid, cfg in modes.configs.items()}

    def step(self, platoon: Platoon, link: InProcessLink, modes: CoreModes) -> None:
        sink, t, k = self.sink, platoon.t_s, platoon.k
        assert self.world is not None, "start() first"
        self.world.log_step(sink, platoon, link.air, link.fates)
        self._attacker(link, platoon, t)
        truth = self.truth
        for vid, topics in self.guards.items():
            inputs = modes.inputs[vid]
            falsified = [None if (known := truth.of(b)) is None else known[0]
                         for b in inputs.beacons]
            sink.log_all(topics.cycle(modes.states[vid].cycle - 1, inputs,
                                      encode_outputs(modes.outputs[vid]), falsified, at_s=t))
        if k % 100 == 0:
            truth.prune(t - KEEP_S)

    def _attacker(self, link: InProcessLink, platoon: Platoon, t: float) -> None:
        attacker = link.attacker
        if attacker is None:
            return
        sink, status, sender = self.sink, attacker.status, link.sender
        if not self._attached and status.onset_s is not None:
            self._attached = True
            sink.log(*attacker_event(t, "attach", sender, link.target,
                                     p_attack=status.p_attack))
        if status.suppressed > self._suppressed:
            for _ in range(status.suppressed - self._suppressed):
                sink.log(*attacker_event(t, "suppress", sender, link.target,
                                         p_attack=status.p_attack))
            self._suppressed = status.suppressed
        truth = self.truth
        for receiver in range(2, platoon.n + 1):
            for beacon in link.delivered(receiver):
                known = truth.of(beacon)
                if known is not None and known[0]:
                    sink.log(*attacker_event(t, "falsify", sender, receiver, int(beacon.seq),
                                             status.p_attack,
                                             falsified_fields(known[1], beacon)))


def recorded_run(p: RunPlan, path: Path | str, record: bool = True) -> RunResult:
    """The planned run, every topic written to the MCAP file ``path`` (with the plan and
    the result as metadata)."""
    from sim_harness.study.version import code_version

    sc = p.scenario
    metadata = {"run": {"scenario": sc.name, "defender": p.defender, "seed": p.seed,
                        "attack": sc.attack.threat, "attack_kind": sc.attack.kind.name,
                        "target": sc.attack.receiver_id, "defended": p.defence.defended,
                        "world": "virtual", "code_version": code_version()}}
    with Sink(mcap=path, metadata=metadata) as sink:
        result = run(sc.world, sc.attack, p.defence, p.seed, record=record,
                     observer=VirtualRecording(sink))
        sink.metadata("result", result_metadata(result, sink))
    return result


def result_metadata(result: RunResult, sink: Sink) -> dict[str, Any]:
    """What a viewer's metadata panel shows of the run, and the counts a reader checks."""
    out = {"collided": result.collided, "collision_time_s": result.collision_time_s,
           "onset_time_s": result.onset_time_s, "end_time_s": result.end_time_s,
           "min_gap_m": result.min_gap_m, "mode_switches": result.mode_switches,
           "mode_switches_by_vehicle": result.mode_switches_by_vehicle,
           "messages": dict(sorted(sink.counts.items()))}
    if result.live is not None:  # scenario time 0 on the wall clock (the daemons' clocks)
        out["start_wall_s"] = result.live.start_wall_s
    return out
