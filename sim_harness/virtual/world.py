"""The platoon world in virtual time: the platoon model (:mod:`sim_harness.model.platoon`) driven
by an in-process V2V channel with the attacker on its link, and the cycle core (the same
``onboard.core.cycle.step`` as the daemon) in-process for each defended follower.

Every 10 ms: each vehicle beacons its state; the attacker may falsify the beacons on its
link; each defended follower runs the cycle core on what it received and on its radar;
every follower's controller obeys its mode; the engines lag; a collision ends the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from onboard.core.config import CycleConfig, DetectorRates, Fallback
from onboard.core.cycle import CycleOutputs, CycleState, initial_state, step
from onboard.core.detector import Scorer
from onboard.core.messages import Beacon, CycleInputs, EgoSample, Mode, RadarSample, Reject
from sim_harness.attack.attacker import Attacker, Onset
from sim_harness.attack.catalog import ATTACK_CODES
from sim_harness.attack.strategy import (
    AttackConfig,
)
from sim_harness.detectors.stochastic import StochasticDetector, StochasticDetectorModel
from sim_harness.model.channel import Air, ChannelConfig, Fate, InFlight
from sim_harness.model.platoon import (
    LEADER_ID,
    Disturbances,
    Platoon,
    SimulationError,
    VirtualClock,
    WorldConfig,
    both_records,
    disturbances,
    drive,
    initial_positions,
    v2v_links,
)
from sim_harness.model.result import RunResult, result_of, step_recorder

__all__ = ["LEADER_ID", "CoreModes", "DefenceConfig", "Disturbances", "InProcessLink",
           "RunObserver", "SimulationError", "WorldConfig", "disturbances",
           "initial_positions", "run"]


@dataclass(frozen=True, slots=True)
class DefenceConfig:
    """Which followers run the cycle core, and with what configuration."""

    cycle: CycleConfig = field(default_factory=CycleConfig)
    defended: tuple[int, ...] = (3,)
    detector_centre_mps: float = 1.8  # the stochastic model of the paper's detector
    detector_width_mps: float = 0.1
    # an ONNX detector (with its card) or the plausibility checks ("legacy", "catch")
    # instead of the stochastic model; the game's chance node then takes the rates the
    # card characterises (onboard.core.checks.CHECK_RATES for the checks)
    detector_model: str | None = None
    # which of them: card, min or an attack's name (onboard.runtime.model_card.chance_rates)
    chance_rates: str = "card"
    # the world the rates are of (onboard.runtime.model_card.world_key: the run's sensor and
    # radio profiles; the plan names it), "" for the card's own
    detector_world: str = ""

    def for_vehicle(self, vehicle_id: int) -> CycleConfig:
        return replace(self.cycle, vehicle_id=vehicle_id, predecessor_id=vehicle_id - 1,
                       leader_id=LEADER_ID)

    def scorer_and_config(self, vehicle_id: int, seed: int) -> tuple[Scorer, CycleConfig]:
        """The vehicle's detector and its cycle's configuration, the chance node's rates
        those of the detector (as the daemon opens them), the stand-in's as configured."""
        cfg = self.for_vehicle(vehicle_id)
        if self.detector_model is None:
            return StochasticDetector(StochasticDetectorModel(
                self.detector_centre_mps, self.detector_width_mps, seed=seed * 31 + vehicle_id)
            ), cfg
        from onboard.runtime.scorers import open_scorer

        scorer, info = open_scorer(self.detector_model, cfg.window, self.chance_rates,
                                   self.detector_world)
        return scorer, replace(cfg, rates=DetectorRates(info.tpr, info.fpr))


class InProcessLink:
    """The V2V channel in virtual time: each vehicle's beacons through the run's
    :class:`sim_harness.model.channel.Air` (on the ideal radio every beacon arrives in the step it
    is sent), each follower holding the newest beacon it received from its predecessor and
    from the leader (by the sender id the beacon carries). The attacker
    (:class:`sim_harness.attack.attacker.Attacker`, the live injector's too) hears every
    beacon sent on the air and decides, beacon by beacon of the sender, what the attacked
    receivers get instead. The copies and ghosts an attack adds share the genuine beacon's
    fate on the air. The link keeps the truth the attacker never sees: which beacons were
    falsified and by how much, and when the target passed the configured onset (for the
    metrics)."""

    def __init__(self, attack: AttackConfig, seed: int, n_vehicles: int,
                 channel: ChannelConfig | None = None, dt_s: float = 0.01) -> None:
        target, sender = attack.receiver_id, attack.sender_id
        links = v2v_links(n_vehicles)
        if target not in links.get(sender, ()):
            raise ValueError(f"attack link {sender}->{target} is not a V2V link of a "
                             f"{n_vehicles}-platoon (predecessor->follower or "
                             f"leader->follower)")
        self.attack = attack
        self.target = target
        self.sender = sender
        self.onset_step: int | None = None  # when the target passed the configured onset
        self._onset_s: float | None = None
        self.offset_mps = 0.0  # speed falsification of the newest predecessor beacon held
        self.malicious = False  # whether the target got an attacker's beacon this step
        self._held_malicious = False  # whether its held predecessor beacon is one
        self.p_attack = 0.0  # the attacker's P(a) this step
        self.air = Air(channel or ChannelConfig(), seed, links, dt_s)
        self.in_flight = InFlight()
        # the attacker knows the radio's beacon rate; it hears where the receiver is, so
        # its onset by distance is the receiver's start plus onset_m (Platoon.start_x),
        # made at the first step
        self._attack_cfg = replace(attack, seed=seed * 7919 + 1)
        self.attacker: Attacker | None = None
        self._attacked = frozenset(links[sender]) if attack.all_links else frozenset({target})
        self._links = list(self.air.links.items())
        # the newest beacon each follower holds from its predecessor and from the leader,
        # by vehicle id (index 0 and 1 unused)
        self._pred: list[Beacon | None] = [None] * (n_vehicles + 1)
        self._lead: list[Beacon | None] = [None] * (n_vehicles + 1)
        self._new: list[list[Beacon]] = [[] for _ in range(n_vehicles + 1)]
        self.record_fates = False  # keep every fate in ``fates`` (tests, the live parity)
        self.fates: list[Fate] = []
        # every message and reception, for a dataset (sim_harness.experiments.veremi.BeaconLog)
        self.log: Any = None
        self.log_code = 0  # the attack's code in the log's ground truth

    @property
    def attacked_steps(self) -> int:
        """Beacons the attacker transformed so far."""
        return 0 if self.attacker is None else self.attacker.threat.attacked

    def _attacker(self, platoon: Platoon) -> Attacker:
        attacker = self.attacker
        if attacker is None:
            attack = self.attack
            onset = Onset(attack.onset_s, platoon.start_x[self.target - 1] + attack.onset_m)
            attacker = self.attacker = Attacker(self._attack_cfg, onset, 0.0,
                                                self.air.cfg.beacon_interval_s)
        return attacker

    def _passed_onset(self, platoon: Platoon) -> None:
        """The configured onset, from the world's truth, for the metrics (the attacker
        decides its own onset from what it hears: on the ideal radio the same step)."""
        if self.onset_step is None:
            attack, k = self.attack, platoon.k
            if platoon.driven_m(self.target) >= attack.onset_m or (
                    attack.onset_s is not None and k * platoon.dt_s >= attack.onset_s):
                self.onset_step = k
                self._onset_s = k * platoon.dt_s

    def transmit(self, beacons: list[Beacon], platoon: Platoon) -> None:
        """One step of the air: ``beacons`` are every vehicle's beacon of this step's state
        (``Platoon.beacons``), of which the radio sends those due now (every one on the
        ideal radio; at each sender's beacon times otherwise), numbered by the sender's
        beacon count. Each sent beacon meets its fate on each link (lost, delayed, on time);
        the attacker hears what is sent and replaces the sender's beacons to the attacked
        receivers. Afterwards ``received`` holds each follower's newest predecessor and
        leader beacons, ``delivered`` what reached it this step (its daemon's drain), and
        ``malicious``/``offset_mps`` the truth of what the target holds. Assumes it is called
        once a step, in step order; returns nothing."""
        air, k = self.air, platoon.k
        for received in self._new:
            if received:
                received.clear()
        self._passed_onset(platoon)
        attacker = self._attacker(platoon)
        self.malicious = False
        log = self.log
        if log is not None:
            for b in beacons:
                log.own.append((platoon.t_s, b))
        if air.every_step:  # the ideal radio: every beacon to every receiver, now
            for b in beacons:  # what the attacker hears of the others, this step
                if b.sender_id != self.sender:
                    attacker.hear(b)
            self._every_step(beacons, k, platoon.t_s)
            self.p_attack = attacker.status.p_attack
            return
        if self.in_flight:
            for sender, receiver, (beacon, bad, offset) in self.in_flight.due(k):
                if log is not None:
                    log.receive(platoon.t_s, receiver,
                                log.ids[(sender, beacon.sender_id, beacon.seq, beacon.sent_s)])
                self._deliver(receiver, beacon, bad, offset)
        sent = [(sender, number) for sender in self.air.links
                if (number := air.sending(sender, k)) is not None]
        for sender, _ in sent:  # the attacker hears what is sent this step
            if sender != self.sender:
                attacker.hear(beacons[sender - 1])
        for sender, number in sent:
            beacon = beacons[sender - 1]._replace(seq=number + 1)
            emitted = self._emit(beacon, sender, number, platoon.t_s)
            for fate in air.fates(sender, number, k, platoon.x):
                if self.record_fates:
                    self.fates.append(fate)
                if not fate.delivered:
                    continue
                items = emitted if emitted is not None and fate.receiver in self._attacked \
                    else ((beacon, False, 0.0),)
                due = air.due_step(fate.arrive_s)
                for item in items:
                    if log is not None:
                        mid = log.sent(sender, item[0], beacon, self.log_code if item[1] else 0)
                    if due <= k:
                        if log is not None:
                            log.receive(platoon.t_s, fate.receiver, mid)
                        self._deliver(fate.receiver, *item)
                    else:
                        self.in_flight.push(due, sender, fate.receiver, item)
        if self._held_malicious:
            self.malicious = True
        self.p_attack = attacker.status.p_attack

    def _emit(self, beacon: Beacon, sender: int, number: int, t_s: float
              ) -> list[tuple[Beacon, bool, float]] | None:
        """What the attacked receivers get for this beacon (with whether each is the
        attacker's and how far its speed was falsified), or None: the genuine beacon."""
        if sender != self.sender:
            return None
        attacker = self.attacker
        assert attacker is not None
        out = attacker.emit(beacon, number, t_s)
        if out is None:
            return None
        if attacker.speed_ramp:  # exactly the ramp's offset (the stochastic detector's truth)
            return [(b, True, attacker.threat.offset) for b in out]
        return [(b, b is not beacon, b.speed_mps - beacon.speed_mps
                 if b.sender_id == sender else 0.0) for b in out]

    def _every_step(self, beacons: list[Beacon], k: int, t_s: float) -> None:
        """The ideal radio: every beacon to every receiver in the step it is sent (logged
        message by message when a dataset is taken)."""
        pred, lead, new, attacked, log = self._pred, self._lead, self._new, self._attacked, \
            self.log
        for sender, receivers in self._links:
            beacon = beacons[sender - 1]
            emitted = self._emit(beacon, sender, k, t_s) if sender == self.sender else None
            for r in receivers:
                if emitted is not None and r in attacked:
                    for item in emitted:
                        if log is not None:
                            log.receive(t_s, r, log.sent(sender, item[0], beacon,
                                                         self.log_code if item[1] else 0))
                        self._deliver(r, *item)
                    continue
                if log is not None:
                    log.receive(t_s, r, log.sent(sender, beacon, beacon, 0))
                if sender == r - 1:
                    pred[r] = beacon
                    if r == self.target:
                        self.offset_mps, self._held_malicious = 0.0, False
                if sender == LEADER_ID:
                    lead[r] = beacon
                new[r].append(beacon)
        if self._held_malicious:
            self.malicious = True

    def _deliver(self, receiver: int, beacon: Beacon, bad: bool, offset: float) -> None:
        sender = beacon.sender_id
        if sender == receiver - 1:
            self._pred[receiver] = beacon
            if receiver == self.target:
                self.offset_mps, self._held_malicious = offset, bad
        if sender == LEADER_ID:
            self._lead[receiver] = beacon
        if bad and receiver == self.target:
            self.malicious = True
        self._new[receiver].append(beacon)

    def received(self, vehicle_id: int) -> tuple[Beacon | None, Beacon | None]:
        return self._pred[vehicle_id], self._lead[vehicle_id]

    def delivered(self, vehicle_id: int) -> list[Beacon]:
        """The beacons that reached ``vehicle_id`` this step (what its daemon would drain)."""
        return self._new[vehicle_id]

    def truth_offset_mps(self, vehicle_id: int) -> float:
        """How far the newest beacon ``vehicle_id`` holds from its predecessor was falsified."""
        return self.offset_mps if vehicle_id == self.target else 0.0

    def onset_s(self) -> float | None:
        return self._onset_s

    def attacker_p(self) -> float:
        return self.p_attack


_new = tuple.__new__


class CoreModes:
    """Each defended follower's mode from the cycle core, run in-process on what the vehicle
    received and sensed; the others always trust their beacons (CACC)."""

    def __init__(self, defence: DefenceConfig, seed: int, n_vehicles: int, target: int,
                 beacon_interval_s: float | None = None,
                 spacing_policy: tuple[float, float] | None = None,
                 radar_timeout_s: float | None = None,
                 lengths_m: tuple[float, ...] | None = None,
                 radar_noise: tuple[float, float] | None = None,
                 lags_s: tuple[float, ...] | None = None) -> None:
        """``beacon_interval_s``, ``spacing_policy`` (the cooperative law's, see
        :attr:`WorldConfig.spacing_policy`) and ``radar_timeout_s`` (the least its radar's
        track period needs, :meth:`SensorConfig.radar_timeout_s`) and ``lengths_m`` (each
        vehicle's, for the gap its checks claim from a beacon) and ``radar_noise`` (the
        radar's stated noise, :attr:`WorldConfig.stated_radar_noise`) and ``lags_s`` (each
        vehicle's response to a command, :attr:`WorldConfig.lags_s`, the lag its checks follow
        the predecessor's claimed commands through): what each defended
        vehicle's core is configured with from the world it drives in, over the defence's
        own configuration."""
        for vid in defence.defended:
            if not 2 <= vid <= n_vehicles:
                raise ValueError(f"defended vehicle {vid} is not a follower of a "
                                 f"{n_vehicles}-platoon")
        self.target = target
        self.scorers: dict[int, Scorer] = {}
        self.configs: dict[int, CycleConfig] = {}
        for vid in defence.defended:
            scorer, cfg = defence.scorer_and_config(vid, seed)
            if beacon_interval_s is not None:  # each vehicle knows its radio's beacon rate
                cfg = replace(cfg, validity=replace(cfg.validity,
                                                    beacon_interval_s=beacon_interval_s))
            if radar_timeout_s is not None and radar_timeout_s > cfg.validity.radar_timeout_s:
                cfg = replace(cfg, validity=replace(cfg.validity,  # and its radar's rate
                                                    radar_timeout_s=radar_timeout_s))
            if lengths_m is not None:  # the predecessor's length, its claimed gap's
                cfg = replace(cfg, checks=replace(cfg.checks,
                                                  vehicle_length_m=lengths_m[vid - 2]))
            if lags_s is not None:  # and how the predecessor follows its commands
                cfg = replace(cfg, checks=replace(cfg.checks, engine_lag_s=lags_s[vid - 2]))
            if spacing_policy is not None:  # and the spacing policy of the law it drives
                standstill_m, time_gap_s = spacing_policy
                cfg = replace(cfg, spacing=replace(cfg.spacing, desired_gap_m=standstill_m,
                                                   time_gap_s=time_gap_s))
            if radar_noise is not None:  # and what its radar states of its noise
                cfg = replace(cfg, spacing=replace(cfg.spacing, radar_gap_sd_m=radar_noise[0],
                                                   radar_rel_sd_mps=radar_noise[1]))
            self.scorers[vid], self.configs[vid] = scorer, cfg
        self.states: dict[int, CycleState] = {vid: initial_state(0.0) for vid in self.configs}
        self.outputs: dict[int, CycleOutputs] = {}
        self.inputs: dict[int, CycleInputs] = {}  # what each core was given this step
        self._modes = [Mode.CACC] * n_vehicles
        # (vehicle id, config, scorer, whether it needs the ground truth), once per run
        self._cores = [(vid, cfg, self.scorers[vid],
                        isinstance(self.scorers[vid], StochasticDetector))
                       for vid, cfg in self.configs.items()]
        self.confusion = [0, 0, 0, 0]  # the target's detector: tp, fp, fn, tn

    def modes(self, platoon: Platoon, link: InProcessLink) -> list[Mode]:
        t = platoon.t_s
        modes, states, outputs, given = self._modes, self.states, self.outputs, self.inputs
        sensing = platoon.sensing  # what each vehicle measures, not the truth
        v, a, x = sensing.speed_mps, sensing.accel_mps2, sensing.position_m
        fresh, exact_clock = sensing.radar_fresh, sensing.exact["clock"]
        # the in-process link knows which beacons were the attacker's; the live radio's
        # injectors are processes of their own, so a live run counts no confusion
        truth: bool | None = getattr(link, "malicious", None)
        for vid, cfg, scorer, needs_truth in self._cores:
            i = vid - 1
            now = t if exact_clock else sensing.clock(vid, t)  # the vehicle's own clock
            radar = None  # a new track, or none this cycle (a tracker's period, dropouts)
            if fresh[i]:
                gap, rel = platoon.radar(vid)
                # no target beyond the radar's range: the status the daemon would get
                radar = _new(RadarSample, (max(gap, 0.0), rel, platoon.radar_sees(vid), now))
            # tuple.__new__: the same NamedTuples without their Python-level __new__ (hot)
            delivered = link.delivered(vid)
            inputs = _new(CycleInputs, (
                now, tuple(delivered) if delivered else (), radar,
                _new(EgoSample, (v[i], a[i], now, x[i])), ()))
            if needs_truth:
                scorer.set_truth(link.truth_offset_mps(vid))  # type: ignore[attr-defined]
            states[vid], out = step(states[vid], inputs, cfg, scorer)
            outputs[vid] = out
            given[vid] = inputs
            modes[i] = out.mode
            if vid == self.target and out.features is not None and truth is not None:
                report = out.detection.report
                self.confusion[(0 if report else 2) + (0 if truth else 1)] += 1
        return modes

    def detection_counts(self) -> dict[str, int]:
        tp, fp, fn, tn = self.confusion
        return {"tp": tp, "fp": fp, "fn": fn, "tn": tn}

    def rejects(self) -> dict[str, int]:
        state = self.states.get(self.target)
        if state is None:
            return {}
        return {Reject(i).name.lower(): n for i, n in enumerate(state.rejects) if n}

    def reported(self) -> bool:
        out = self.outputs.get(self.target)
        return out is not None and out.detection.report

    def reason(self, vehicle_id: int) -> int:
        out = self.outputs.get(vehicle_id)
        return 0 if out is None else int(out.reason)

    def outputs_of(self, vehicle_id: int) -> CycleOutputs | None:
        return self.outputs.get(vehicle_id)


class RunObserver(Protocol):
    """Sees a run as it goes (a recording, :mod:`sim_harness.viz`): ``start`` once the parts
    are made, before the first step (where it may ask the link for every beacon's fate or
    hand it a log), ``step`` after each step's decisions, before the vehicles move."""

    def start(self, platoon: Platoon, link: InProcessLink, modes: CoreModes) -> None: ...

    def step(self, platoon: Platoon, link: InProcessLink, modes: CoreModes) -> None: ...


def run(world: WorldConfig, attack: AttackConfig, defence: DefenceConfig, seed: int,
        record: bool = True, log: Any = None, observer: RunObserver | None = None
        ) -> RunResult:
    """One run; ``seed`` fixes radar noise, traffic, detector and decision draws; ``log``
    (a :class:`sim_harness.experiments.veremi.BeaconLog`) takes every message and reception;
    ``observer`` sees every step (it changes nothing of the run)."""
    target = attack.receiver_id
    link = InProcessLink(attack, seed, world.n_vehicles, world.channel, world.dt_s)
    if log is not None:
        link.log, link.log_code = log, ATTACK_CODES[attack.threat]
    modes = CoreModes(defence, seed, world.n_vehicles, target,
                      world.channel.beacon_interval_s, world.spacing_policy,
                      world.sensors.radar_timeout_s(world.dt_s),
                      world.lengths_m, world.stated_radar_noise, world.lags_s)
    platoon = Platoon(world, seed, target)
    platoon.estimate_pred_accel = platoon.estimate_pred_accel or any(
        cfg.policy.fallback is Fallback.DCACC for cfg in modes.configs.values())
    recorder, record_step = step_recorder(world.n_vehicles, target) if record else (None, None)
    if observer is not None:
        observer.start(platoon, link, modes)
        record_step = both_records(record_step, observer.step)  # type: ignore[arg-type]
    outcome = drive(platoon, link, modes, VirtualClock(), record_step)  # type: ignore[arg-type]
    if outcome == "timeout":
        raise SimulationError(f"run did not reach {world.distance_m} m in {world.max_time_s} s")
    onset = link.onset_s()
    trace = recorder.finish(onset) if recorder is not None else None
    return result_of(platoon, outcome, trace, onset, modes.detection_counts(), modes.rejects())

