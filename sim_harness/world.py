"""The platoon world in virtual time: dynamics, radar, beacons, attacker, defenders.

Every 10 ms: each vehicle beacons its state; the attacker may falsify the beacons on its
link; each follower's radar measures gap and relative speed with Gaussian noise; each
defended follower runs the cycle core (the same ``onboard.core.cycle.step`` as the daemon) on
what it received; every follower's controller obeys its mode (CACC on the received beacons,
ACC on the radar); the engines lag; a collision ends the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from onboard.core.config import CycleConfig, DetectorRates
from onboard.core.cycle import CycleState, initial_state, step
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
from sim_harness.controllers import AccGains, CaccGains, acc_accel, cacc_accel, speed_tracking_accel
from sim_harness.detectors.stochastic import StochasticDetector, StochasticDetectorModel
from sim_harness.dynamics import VehicleParams, advance, clamp_command, engine_alpha
from sim_harness.trace import Trace, TraceRecorder
from sim_harness.traffic import TrafficLevel, leader_reference, sample_merges

LEADER_ID = 1


class SimulationError(RuntimeError):
    """The simulation cannot go on (e.g. it ran past its time limit)."""


@dataclass(frozen=True, slots=True)
class WorldConfig:
    n_vehicles: int = 4
    dt_s: float = 0.01
    distance_m: float = 1000.0  # the run ends when the leader has driven this far
    cruise_mps: float = 25.0
    leader_accel_mps2: float = 2.0  # start from rest at this rate
    initial_gap_m: float = 3.0  # > 2.5 m, settles to the CACC gap
    radar_gap_sd_m: float = 0.3
    radar_rel_speed_sd_mps: float = 0.3
    traffic: TrafficLevel = TrafficLevel.NONE
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    cacc: CaccGains = field(default_factory=CaccGains)
    acc: AccGains = field(default_factory=AccGains)

    def __post_init__(self) -> None:
        if self.n_vehicles < 3:
            raise ValueError(f"a platoon needs at least 3 vehicles, got {self.n_vehicles}")
        if self.dt_s <= 0 or self.distance_m <= 0 or self.cruise_mps <= 0:
            raise ValueError("dt_s, distance_m and cruise_mps must be > 0")

    @property
    def max_time_s(self) -> float:
        return (self.cruise_mps / self.leader_accel_mps2
                + 2.0 * self.distance_m / self.cruise_mps + 60.0)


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
    min_gap_m: float  # of the target (attacked) vehicle, over the whole run
    min_gap_any_m: float  # of any follower
    acc_fraction_pre_onset: float  # of the target vehicle
    acc_fraction_post_onset: float
    first_acc_after_onset_s: float | None  # seconds after onset
    first_report_after_onset_s: float | None
    mode_switches: int  # CACC <-> ACC/FAULT changes of the target vehicle (chattering)
    trace: Trace | None


class Disturbances(NamedTuple):
    """Everything random about a world, drawn once from its seed, step by step."""

    v_ref_mps: list[float]  # the leader's reference speed and acceleration
    a_ref_mps2: list[float]
    gap_noise_m: list[list[float]]  # [step][vehicle index] radar noise
    rel_noise_mps: list[list[float]]


def disturbances(world: WorldConfig, seed: int) -> Disturbances:
    """The same draws for a seed in virtual time and in a live run."""
    n_steps = int(world.max_time_s / world.dt_s) + 1
    rng = np.random.default_rng(seed)
    merges = sample_merges(world.traffic, world.max_time_s, rng)
    t_grid = np.arange(n_steps) * world.dt_s
    v_ref, a_ref = leader_reference(t_grid, world.cruise_mps, world.leader_accel_mps2, merges)
    shape = (n_steps, world.n_vehicles)
    return Disturbances(v_ref.tolist(), a_ref.tolist(),
                        (rng.standard_normal(shape) * world.radar_gap_sd_m).tolist(),
                        (rng.standard_normal(shape) * world.radar_rel_speed_sd_mps).tolist())


def initial_positions(world: WorldConfig) -> list[float]:
    """Front bumpers at rest, the leader (index 0) at 0 m, the initial gap between each."""
    return [-(world.vehicle.length_m + world.initial_gap_m) * i for i in range(world.n_vehicles)]


def follower_command(world: WorldConfig, coefficients: tuple[float, float, float, float, float],
                     mode: Mode, v_mps: float, radar_gap_m: float, radar_rel_mps: float,
                     pred: Beacon, lead: Beacon) -> float:
    """What a follower's controller commands in its mode: CACC on the beacons it received,
    ACC on its radar (the fault state falls back to ACC as well). ``coefficients``:
    ``world.cacc.coefficients``, computed once per run by the caller."""
    if mode is Mode.CACC:
        return cacc_accel(coefficients, v_mps, radar_gap_m, world.cacc.desired_gap_m,
                          pred.speed_mps, pred.accel_mps2, lead.speed_mps, lead.accel_mps2)
    return acc_accel(world.acc, v_mps, radar_gap_m, radar_rel_mps)


def run(world: WorldConfig, attack: AttackConfig, defence: DefenceConfig, seed: int,
        record: bool = True) -> RunResult:
    """One run; ``seed`` fixes radar noise, traffic, detector and decision draws."""
    dt = world.dt_s
    n = world.n_vehicles
    n_steps = int(world.max_time_s / dt) + 1
    v_ref_list, a_ref_list, gap_noise, rel_noise = disturbances(world, seed)

    params = world.vehicle
    alpha = engine_alpha(dt, params.engine_tau_s)
    length = params.length_m
    desired_gap = world.cacc.desired_gap_m
    coefficients = world.cacc.coefficients

    # vehicle i (1-based id i + 1); positions are front bumpers, leader ahead
    x = initial_positions(world)
    v = [0.0] * n
    a = [0.0] * n
    u_prev = [0.0] * n
    start_x = list(x)

    for vid in defence.defended:
        if not 2 <= vid <= n:
            raise ValueError(f"defended vehicle {vid} is not a follower of a {n}-platoon")
    scorers: dict[int, Scorer] = {}
    defended: dict[int, CycleConfig] = {}
    for vid in defence.defended:
        scorers[vid], defended[vid] = defence.scorer_and_config(vid, seed)
    states: dict[int, CycleState] = {vid: initial_state(0.0) for vid in defended}
    modes = [Mode.CACC] * n

    target = attack.receiver_id
    sender = attack.sender_id
    if not (2 <= target <= n and sender == target - 1):
        raise ValueError(f"attack link {sender}->{target} must be predecessor->follower")
    attacker = replace(attack, seed=seed * 7919 + 1)
    attacked_steps = 0
    onset_step: int | None = None
    attacker_eps: float | None = None

    recorder = TraceRecorder(n) if record else None
    min_gap_target = float("inf")
    min_gap_any = float("inf")
    acc_pre = acc_post = steps_pre = steps_post = 0
    first_acc_after: float | None = None
    first_report_after: float | None = None
    switches = 0
    previous_in_acc = False
    collision_time: float | None = None
    seq = 0
    k = 0
    t = 0.0

    while k < n_steps:
        t = k * dt
        if x[0] - start_x[0] >= world.distance_m:
            break
        seq += 1
        beacons = [Beacon(i + 1, seq, t, x[i], v[i], u_prev[i]) for i in range(n)]
        true_gaps = [x[i - 1] - length - x[i] for i in range(1, n)]

        # --- the attacker, on the link sender -> target
        offset = 0.0
        p_attack_now = 0.0
        if onset_step is None and x[target - 1] - start_x[target - 1] >= attack.onset_m:
            onset_step = k
        if onset_step is not None and attack.kind is not AttackKind.NONE:
            raw_eps = desired_gap - true_gaps[target - 2]
            attacker_eps = filter_step(attacker_eps, raw_eps, dt, attack.spacing_tau_s)
            p_attack_now = attack_probability(attack, attacker_eps)
            if attacks_this_step(attacker, p_attack_now, k):
                attacked_steps += 1
                offset = boiling_frog_offset_mps(attacked_steps, attack.gamma, attack.vmax_mps)
        received_pred = beacons[sender - 1]
        if offset:
            received_pred = received_pred._replace(speed_mps=received_pred.speed_mps + offset)

        # --- radar, defenders, controllers
        u = [0.0] * n
        u[0] = speed_tracking_accel(v[0], v_ref_list[k], a_ref_list[k])
        outputs_target = None
        head = 0  # the head of the (sub-)platoon vehicle i follows
        for i in range(1, n):
            vid = i + 1
            leader_beacon = beacons[head]
            radar_gap = true_gaps[i - 1] + gap_noise[k][i]
            radar_rel = (v[i - 1] - v[i]) + rel_noise[k][i]
            pred_beacon = received_pred if vid == target else beacons[i - 1]
            if vid in defended:
                received = (pred_beacon,) if i == 1 else (pred_beacon, beacons[0])
                inputs = CycleInputs(
                    t, received,
                    RadarSample(max(radar_gap, 0.0), radar_rel, True, t),
                    EgoSample(v[i], a[i], t))
                scorer = scorers[vid]
                if isinstance(scorer, StochasticDetector):
                    scorer.set_truth(offset if vid == target else 0.0)
                states[vid], out = step(states[vid], inputs, defended[vid], scorers[vid])
                modes[i] = out.mode
                if vid == target:
                    outputs_target = out
            u[i] = follower_command(world, coefficients, modes[i], v[i], radar_gap, radar_rel,
                                    pred_beacon, leader_beacon)
            if modes[i] is not Mode.CACC:
                # A member that leaves CACC splits the platoon: those behind it follow it
                # as their leader until it rejoins (as a split manoeuvre in Plexe would).
                head = i

        # --- metrics before moving on
        target_mode = modes[target - 1]
        in_acc = target_mode is not Mode.CACC
        switches += in_acc != previous_in_acc
        previous_in_acc = in_acc
        if onset_step is None:
            steps_pre += 1
            acc_pre += in_acc
        else:
            steps_post += 1
            acc_post += in_acc
            since_onset = (k - onset_step) * dt
            if in_acc and first_acc_after is None:
                first_acc_after = since_onset
            if (outputs_target is not None and outputs_target.detection.report
                    and first_report_after is None):
                first_report_after = since_onset
        gap_target = true_gaps[target - 2]
        min_gap_target = min(min_gap_target, gap_target)
        min_gap_any = min(min_gap_any, min(true_gaps))
        if recorder is not None:
            recorder.add(t, x, v, true_gaps, target_mode, offset, p_attack_now, outputs_target)
        if min(true_gaps) <= 0.0:
            collision_time = t
            break

        # --- dynamics
        for i in range(n):
            command = clamp_command(u[i], params)
            u_prev[i] = command
            x[i], v[i], a[i] = advance(x[i], v[i], a[i], command, alpha, dt)
        k += 1
    else:
        raise SimulationError(f"run did not reach {world.distance_m} m in {world.max_time_s} s")

    onset_time = None if onset_step is None else onset_step * dt
    return RunResult(
        collided=collision_time is not None,
        collision_time_s=collision_time,
        onset_time_s=onset_time,
        end_time_s=t,
        min_gap_m=max(min_gap_target, 0.0),
        min_gap_any_m=max(min_gap_any, 0.0),
        acc_fraction_pre_onset=acc_pre / steps_pre if steps_pre else 0.0,
        acc_fraction_post_onset=acc_post / steps_post if steps_post else 0.0,
        first_acc_after_onset_s=first_acc_after,
        first_report_after_onset_s=first_report_after,
        mode_switches=switches,
        trace=recorder.finish(onset_time) if recorder is not None else None,
    )
