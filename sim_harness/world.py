"""The platoon world in virtual time: the platoon model (:mod:`sim_harness.platoon`) driven
by an in-process V2V channel with the attacker on its link, and the cycle core (the same
``onboard.core.cycle.step`` as the daemon) in-process for each defended follower.

Every 10 ms: each vehicle beacons its state; the attacker may falsify the beacons on its
link; each defended follower runs the cycle core on what it received and on its radar;
every follower's controller obeys its mode; the engines lag; a collision ends the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from onboard.core.config import CycleConfig, DetectorRates
from onboard.core.cycle import CycleOutputs, CycleState, initial_state, step
from onboard.core.detector import Scorer
from onboard.core.messages import Beacon, CycleInputs, EgoSample, Mode, RadarSample
from onboard.core.spacing import filter_step
from sim_harness.attack import (
    AttackConfig,
    AttackKind,
    attack_probability,
    attacks_this_step,
    boiling_frog_offset_mps,
)
from sim_harness.detectors.stochastic import StochasticDetector, StochasticDetectorModel
from sim_harness.platoon import (
    LEADER_ID,
    Disturbances,
    Platoon,
    RunMetrics,
    SimulationError,
    VirtualClock,
    WorldConfig,
    disturbances,
    drive,
    follower_command,
    initial_positions,
)
from sim_harness.trace import Trace, TraceRecorder

__all__ = ["LEADER_ID", "CoreModes", "DefenceConfig", "Disturbances", "InProcessLink",
           "RunResult", "SimulationError", "WorldConfig", "disturbances", "follower_command",
           "initial_positions", "run"]


@dataclass(frozen=True, slots=True)
class DefenceConfig:
    """Which followers run the cycle core, and with what configuration."""

    cycle: CycleConfig = field(default_factory=CycleConfig)
    defended: tuple[int, ...] = (3,)
    detector_centre_mps: float = 1.8  # the stochastic model of the paper's detector
    detector_width_mps: float = 0.1
    # an ONNX detector (with its card) instead of the stochastic model; the game's chance
    # node then takes the rates the card characterises
    detector_model: str | None = None

    def for_vehicle(self, vehicle_id: int) -> CycleConfig:
        return replace(self.cycle, vehicle_id=vehicle_id, predecessor_id=vehicle_id - 1,
                       leader_id=LEADER_ID)

    def scorer_and_config(self, vehicle_id: int, seed: int) -> tuple[Scorer, CycleConfig]:
        cfg = self.for_vehicle(vehicle_id)
        if self.detector_model is None:
            return StochasticDetector(StochasticDetectorModel(
                self.detector_centre_mps, self.detector_width_mps, seed=seed * 31 + vehicle_id)
            ), cfg
        from onboard.runtime.onnx_scorer import OnnxScorer

        scorer = OnnxScorer(self.detector_model, cfg.window)
        rates = DetectorRates(scorer.card.tpr, scorer.card.fpr)
        return scorer, replace(cfg, rates=rates)


@dataclass(frozen=True, slots=True)
class RunResult:
    collided: bool
    collision_time_s: float | None
    onset_time_s: float | None  # when the target passed the onset distance
    end_time_s: float
    min_gap_m: float  # over every follower pair, the whole run
    min_gap_target_m: float  # of the target (attacked) vehicle to its predecessor
    min_gap_by_pair_m: dict[str, float]  # "3:2": vehicle 3 to vehicle 2
    acc_fraction_pre_onset: float  # of the target vehicle
    acc_fraction_post_onset: float
    first_acc_after_onset_s: float | None  # seconds after onset
    first_report_after_onset_s: float | None
    mode_switches: int  # CACC <-> ACC/FAULT changes of the target vehicle (chattering)
    mode_switches_by_vehicle: dict[str, int]
    trace: Trace | None


class InProcessLink:
    """The V2V channel in virtual time: every beacon arrives in the step it is sent; the
    attacker falsifies the speed field of the beacons on its link (eq. 1), from when the
    target has driven ``onset_m``."""

    def __init__(self, attack: AttackConfig, seed: int, n_vehicles: int) -> None:
        target, sender = attack.receiver_id, attack.sender_id
        if not (2 <= target <= n_vehicles and sender == target - 1):
            raise ValueError(f"attack link {sender}->{target} must be predecessor->follower")
        self.attack = attack
        self.target = target
        self.attacker = replace(attack, seed=seed * 7919 + 1)
        self.attacked_steps = 0
        self.onset_step: int | None = None
        self._onset_s: float | None = None
        self._eps: float | None = None  # the intelligent attacker's spacing-error estimate
        self.offset_mps = 0.0  # of the target's received predecessor beacon, this step
        self.p_attack = 0.0  # the attacker's P(a) this step
        self._sent: list[Beacon] = []
        self._falsified: Beacon | None = None

    def transmit(self, beacons: list[Beacon], platoon: Platoon) -> None:
        attack, target = self.attack, self.target
        self._sent = beacons
        offset = p_attack = 0.0
        if self.onset_step is None and platoon.driven_m(target) >= attack.onset_m:
            self.onset_step = platoon.k
            self._onset_s = platoon.k * platoon.dt_s
        if self.onset_step is not None and attack.kind is not AttackKind.NONE:
            raw_eps = platoon.world.cacc.desired_gap_m - platoon.gaps[target - 2]
            self._eps = filter_step(self._eps, raw_eps, platoon.dt_s, attack.spacing_tau_s)
            p_attack = attack_probability(attack, self._eps)
            if attacks_this_step(self.attacker, p_attack, platoon.k):
                self.attacked_steps += 1
                offset = boiling_frog_offset_mps(self.attacked_steps, attack.gamma,
                                                 attack.vmax_mps)
        self.offset_mps, self.p_attack = offset, p_attack
        genuine = beacons[target - 2]
        self._falsified = genuine._replace(speed_mps=genuine.speed_mps + offset) if offset \
            else genuine

    def received(self, vehicle_id: int) -> tuple[Beacon | None, Beacon | None]:
        sent = self._sent
        pred = self._falsified if vehicle_id == self.target else sent[vehicle_id - 2]
        return pred, sent[0]

    def truth_offset_mps(self, vehicle_id: int) -> float:
        """How far the beacon ``vehicle_id`` received from its predecessor was falsified."""
        return self.offset_mps if vehicle_id == self.target else 0.0

    def onset_s(self) -> float | None:
        return self._onset_s


_new = tuple.__new__


class CoreModes:
    """Each defended follower's mode from the cycle core, run in-process on what the vehicle
    received and sensed; the others always trust their beacons (CACC)."""

    def __init__(self, defence: DefenceConfig, seed: int, n_vehicles: int, target: int
                 ) -> None:
        for vid in defence.defended:
            if not 2 <= vid <= n_vehicles:
                raise ValueError(f"defended vehicle {vid} is not a follower of a "
                                 f"{n_vehicles}-platoon")
        self.target = target
        self.scorers: dict[int, Scorer] = {}
        self.configs: dict[int, CycleConfig] = {}
        for vid in defence.defended:
            self.scorers[vid], self.configs[vid] = defence.scorer_and_config(vid, seed)
        self.states: dict[int, CycleState] = {vid: initial_state(0.0) for vid in self.configs}
        self.outputs: dict[int, CycleOutputs] = {}
        self._modes = [Mode.CACC] * n_vehicles
        # (vehicle id, config, scorer, whether it needs the ground truth), once per run
        self._cores = [(vid, cfg, self.scorers[vid],
                        isinstance(self.scorers[vid], StochasticDetector))
                       for vid, cfg in self.configs.items()]

    def modes(self, platoon: Platoon, link: InProcessLink) -> list[Mode]:
        t = platoon.t_s
        modes, states, outputs = self._modes, self.states, self.outputs
        v, a = platoon.v, platoon.a
        for vid, cfg, scorer, needs_truth in self._cores:
            pred, lead = link.received(vid)
            assert pred is not None and lead is not None
            gap, rel = platoon.radar(vid)
            i = vid - 1
            # tuple.__new__: the same NamedTuples without their Python-level __new__ (hot)
            inputs = _new(CycleInputs, (
                t, (pred,) if pred.sender_id == lead.sender_id else (pred, lead),
                _new(RadarSample, (max(gap, 0.0), rel, True, t)),
                _new(EgoSample, (v[i], a[i], t)), ()))
            if needs_truth:
                scorer.set_truth(link.truth_offset_mps(vid))  # type: ignore[attr-defined]
            states[vid], out = step(states[vid], inputs, cfg, scorer)
            outputs[vid] = out
            modes[i] = out.mode
        return modes

    def reported(self) -> bool:
        out = self.outputs.get(self.target)
        return out is not None and out.detection.report


def result_of(platoon: Platoon, outcome: str, trace: Trace | None,
              onset_time_s: float | None) -> RunResult:
    m: RunMetrics = platoon.metrics
    return RunResult(
        collided=outcome == "collided", collision_time_s=m.collision_time_s,
        onset_time_s=onset_time_s, end_time_s=platoon.k * platoon.dt_s,
        min_gap_m=m.min_gap_m, min_gap_target_m=m.min_gap_target_m,
        min_gap_by_pair_m=m.pairs(), acc_fraction_pre_onset=m.acc_fraction_pre_onset,
        acc_fraction_post_onset=m.acc_fraction_post_onset,
        first_acc_after_onset_s=m.first_acc_after_onset_s,
        first_report_after_onset_s=m.first_report_after_onset_s,
        mode_switches=m.mode_switches, mode_switches_by_vehicle=m.switches(), trace=trace)


def trace_recorder(n_vehicles: int, target: int) -> tuple[TraceRecorder, object]:
    """A recorder for :func:`sim_harness.platoon.drive` of the in-process world."""
    recorder = TraceRecorder(n_vehicles)

    def record(platoon: Platoon, link: InProcessLink, modes: CoreModes) -> None:
        recorder.add(platoon.t_s, platoon.x, platoon.v, platoon.gaps, platoon.modes,
                     platoon.modes[target - 1], link.offset_mps, link.p_attack,
                     modes.outputs.get(target))

    return recorder, record


def run(world: WorldConfig, attack: AttackConfig, defence: DefenceConfig, seed: int,
        record: bool = True) -> RunResult:
    """One run; ``seed`` fixes radar noise, traffic, detector and decision draws."""
    target = attack.receiver_id
    link = InProcessLink(attack, seed, world.n_vehicles)
    modes = CoreModes(defence, seed, world.n_vehicles, target)
    platoon = Platoon(world, seed, target)
    recorder, record_step = trace_recorder(world.n_vehicles, target) if record else (None, None)
    outcome = drive(platoon, link, modes, VirtualClock(), record_step)  # type: ignore[arg-type]
    if outcome == "timeout":
        raise SimulationError(f"run did not reach {world.distance_m} m in {world.max_time_s} s")
    onset = link.onset_s()
    trace = recorder.finish(onset) if recorder is not None else None
    return result_of(platoon, outcome, trace, onset)
