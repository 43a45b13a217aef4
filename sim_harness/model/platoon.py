"""The one platoon model both worlds drive: the vehicles' state, their sensing (radar with its
noise, ego), their beacons, leader tracking and splits, the controllers' commands per mode,
the integration and the run's metrics, in one loop (:func:`drive`).

Every 10 ms step: each vehicle beacons its state into a :class:`Link` (the virtual world's
in-process channel with its attacker, or the live rig's radio medium over zenoh); each
follower's mode comes from a :class:`ModeSource` (the cycle core in-process, or the daemons'
mode frames); every follower's controller obeys its mode (CACC on the beacons it received,
ACC on its radar; a member that leaves CACC splits the platoon, and those behind it,
told by its beacons, follow their predecessors as their leaders until it rejoins); the
engines lag; a collision ends the run. The drivers (``sim_harness.virtual.world.run``,
``sim_harness.live.harness.LiveWorld``) differ only in the link, the mode source and the
clock (:class:`VirtualClock`, or the wall clock).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple, Protocol

import numpy as np

from onboard.core.cycle import CycleOutputs
from onboard.core.messages import Beacon, Mode, Reason
from sim_harness.model.channel import ChannelConfig
from sim_harness.model.controllers import (
    AccGains,
    AccLaw,
    CaccGains,
    Cooperative,
    DcaccGains,
    ManoeuvreGains,
    PaperAccGains,
    PloegGains,
    RelativeSpeed,
    acc_accel,
    cacc_accel,
    closed_extra_gap_m,
    estimated_pred_accel,
    fallback_accel,
    opened_gap_ref_m,
    paper_acc_accel,
    ploeg_accel,
    smoothed_pred_accel,
    speed_tracking_accel,
)
from sim_harness.model.dynamics import (
    Actuator,
    VehicleParams,
    advance,
    clamp_command,
    engine_alpha,
)
from sim_harness.model.maneuvers import (
    CRUISE_GAIN_PER_S,
    LeaderManeuver,
    Maneuver,
    leader_command,
    maneuver_reference,
)
from sim_harness.model.sensors import Sensing, SensorConfig
from sim_harness.model.traffic import TrafficLevel, leader_reference, sample_merges

LEADER_ID = 1
NO_BEACON = Beacon(0, 0, 0.0, 0.0, 0.0, 0.0)  # what ACC reads of a beacon: nothing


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
    # what the vehicles measure (sim_harness.model.sensors): the paper's by default, a
    # white-noise radar of 0.3 m and 0.3 m/s and everything else exact
    sensors: SensorConfig = field(default_factory=SensorConfig)
    traffic: TrafficLevel = TrafficLevel.NONE
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    # per vehicle (index 0 the leader), a mixed platoon; empty: every vehicle is ``vehicle``
    vehicles: tuple[VehicleParams, ...] = ()
    cacc: CaccGains = field(default_factory=CaccGains)
    acc: AccGains = field(default_factory=AccGains)
    # the cooperative law (PATH: the paper's; Ploeg's), the sensor-only law (Rajamani's time
    # gap, or the paper's own), the degraded CACC a follower may fall back to instead
    cooperative: Cooperative = Cooperative.PATH
    ploeg: PloegGains = field(default_factory=PloegGains)
    acc_law: AccLaw = AccLaw.RAJAMANI
    paper_acc: PaperAccGains = field(default_factory=PaperAccGains)
    dcacc: DcaccGains = field(default_factory=DcaccGains)
    # how a follower leaves and rejoins CACC: the paper's jump by default, or manoeuvres
    manoeuvre: ManoeuvreGains = field(default_factory=ManoeuvreGains)
    # the V2V radio (sim_harness.model.channel): the ideal one by default, the paper's
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    # every follower's CACC controller follows no beacon older than this many of the
    # radio's beacon intervals (the guard's own fail-safe counts the same, by default)
    cacc_timeout_intervals: float = 3.0
    # what the leader drives: the paper's start from rest, or a manoeuvre of the field's
    # (sim_harness.model.maneuvers), which runs for duration_s instead of a distance
    leader: LeaderManeuver = field(default_factory=LeaderManeuver)
    duration_s: float | None = None
    # the paper's start from rest: True starts it at the cruise speed in steady state at
    # the cooperative law's gaps (a platoon formed at speed, as trucks form one), its
    # traffic as from rest
    start_moving: bool = False

    def __post_init__(self) -> None:
        if self.n_vehicles < 3:
            raise ValueError(f"a platoon needs at least 3 vehicles, got {self.n_vehicles}")
        if self.dt_s <= 0 or self.distance_m <= 0 or self.cruise_mps <= 0:
            raise ValueError("dt_s, distance_m and cruise_mps must be > 0")
        self.channel.check_period(self.dt_s)
        if not (math.isfinite(self.cacc_timeout_intervals) and self.cacc_timeout_intervals >= 1):
            raise ValueError(f"cacc_timeout_intervals must be a number >= 1, got "
                             f"{self.cacc_timeout_intervals}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0):
            raise ValueError(f"duration_s must be a finite number > 0, got {self.duration_s}")
        if self.leader.kind is not Maneuver.FROM_REST and self.duration_s is None:
            raise ValueError(f"the {self.leader.kind} manoeuvre runs for a duration_s")
        if not isinstance(self.cooperative, Cooperative) or not isinstance(self.acc_law,
                                                                           AccLaw):
            raise ValueError(f"cooperative {self.cooperative!r} / acc_law {self.acc_law!r}: "
                             f"one of {[c.value for c in Cooperative]} / "
                             f"{[a.value for a in AccLaw]}")
        if self.vehicles and (len(self.vehicles) != self.n_vehicles or not all(
                isinstance(p, VehicleParams) for p in self.vehicles)):
            raise ValueError(f"vehicles: one for each of the {self.n_vehicles} vehicles (the "
                             f"leader first), got {len(self.vehicles)}")
        if not isinstance(self.sensors, SensorConfig):
            raise ValueError(f"sensors must be a SensorConfig, got {self.sensors!r}")
        self.sensors.check_step(self.dt_s)

    @property
    def cacc_timeout_s(self) -> float:
        """How old a beacon a CACC controller still follows."""
        return self.cacc_timeout_intervals * self.channel.beacon_interval_s

    def vehicle_of(self, index: int) -> VehicleParams:
        """The vehicle at ``index`` (0 the leader)."""
        return self.vehicles[index] if self.vehicles else self.vehicle

    @property
    def lengths_m(self) -> tuple[float, ...]:
        return tuple(self.vehicle_of(i).length_m for i in range(self.n_vehicles))

    @property
    def lags_s(self) -> tuple[float, ...]:
        """Each vehicle's response to a command as one first-order lag: its engine lag and
        its dead time together (what the checks follow a claimed command through)."""
        return tuple(self.vehicle_of(i).engine_tau_s + self.vehicle_of(i).actuation_delay_s
                     for i in range(self.n_vehicles))

    @property
    def radar_range(self) -> float:
        if self.sensors.radar_range_m is not None:
            return self.sensors.radar_range_m
        return 20.0 if self.acc_law is AccLaw.PAPER else 200.0

    def cooperative_gap_m(self, v_mps: float) -> float:
        """The gap the cooperative law keeps at a speed (PATH: constant; Ploeg: r + h v)."""
        if self.cooperative is Cooperative.PLOEG:
            return self.ploeg.desired_gap_m(v_mps)
        return self.cacc.desired_gap_m

    @property
    def spacing_policy(self) -> tuple[float, float]:
        """The cooperative law's spacing policy, (gap at standstill m, time gap s): the gap
        the defenders' cores measure eq. 6's spacing error against (constant for PATH, r +
        h v for Ploeg). It stays the cooperative law's when a vehicle falls back: what
        decides whether to leave CACC is how far the CACC gap was closed."""
        if self.cooperative is Cooperative.PLOEG:
            return self.ploeg.standstill_m, self.ploeg.headway_s
        return self.cacc.desired_gap_m, 0.0

    @property
    def stated_radar_noise(self) -> tuple[float, float]:
        """The radar's noise as its data sheet states it, (gap sd m, relative-speed sd m/s),
        as a filter taking each track as independent must weigh it: the larger of the near
        and far gap sd, and, for a tracker whose errors are correlated over ``radar_tau_s``,
        inflated by sqrt((1 + rho) / (1 - rho)), rho = exp(-period / tau), the variance of a
        mean of correlated samples over that of independent ones; 1 cm and 1 cm/s at
        least."""
        sensors = self.sensors
        gap_sd = max(sensors.radar_gap_sd_m, sensors.far_sd_m)
        rel_sd = sensors.radar_rel_speed_sd_mps
        if sensors.radar_tau_s > 0.0:
            rho = math.exp(-(sensors.radar_period_s or self.dt_s) / sensors.radar_tau_s)
            inflate = math.sqrt((1.0 + rho) / (1.0 - rho))
            gap_sd, rel_sd = gap_sd * inflate, rel_sd * inflate
        # an exact radar is stated as a centimetre (and a cm/s): no data sheet states none
        return max(gap_sd, 0.01), max(rel_sd, 0.01)

    @property
    def start_gap_m(self) -> float:
        """The gaps at the start: the cooperative law's at the cruise speed where the
        platoon starts moving in steady state, else ``initial_gap_m`` at rest."""
        if self.starts_moving:
            return self.cooperative_gap_m(self.cruise_mps)
        return self.initial_gap_m

    @property
    def initial_speed_mps(self) -> float:
        """At cruise speed in steady state (sinusoidal, braking), else at rest."""
        return self.cruise_mps if self.starts_moving else 0.0

    @property
    def starts_moving(self) -> bool:
        """At the cruise speed in steady state (a manoeuvre's, or ``start_moving``)."""
        return self.start_moving or self.leader.starts_moving

    @property
    def max_time_s(self) -> float:
        if self.duration_s is not None:
            return self.duration_s + 1.0
        return (self.cruise_mps / self.leader_accel_mps2
                + 2.0 * self.distance_m / self.cruise_mps + 60.0)


class Disturbances(NamedTuple):
    """Everything random about a world, drawn once from its seed, step by step."""

    v_ref_mps: list[float]  # the leader's reference speed and acceleration
    a_ref_mps2: list[float]
    # [step][vehicle index] the standard normals of the radar's errors on gap and relative
    # speed (sim_harness.model.sensors scales and, for a tracker, correlates them)
    radar_gap_z: list[list[float]]
    radar_rel_z: list[list[float]]


def disturbances(world: WorldConfig, seed: int) -> Disturbances:
    """The same draws for a seed in virtual time and in a live run."""
    n_steps = int(world.max_time_s / world.dt_s) + 1
    rng = np.random.default_rng(seed)
    merges = sample_merges(world.traffic, world.max_time_s, rng)
    t_grid = np.arange(n_steps) * world.dt_s
    if world.leader.kind is Maneuver.FROM_REST:
        v_ref, a_ref = leader_reference(t_grid, world.cruise_mps, world.leader_accel_mps2,
                                        merges, from_rest=not world.start_moving)
    else:  # the merges drawn all the same: the radar noise of a seed stays what it was
        v_ref, a_ref = maneuver_reference(world.leader, t_grid, world.cruise_mps)
    shape = (n_steps, world.n_vehicles)
    return Disturbances(v_ref.tolist(), a_ref.tolist(), rng.standard_normal(shape).tolist(),
                        rng.standard_normal(shape).tolist())


def v2v_links(n_vehicles: int, leader: int = LEADER_ID) -> dict[int, tuple[int, ...]]:
    """Sender -> the followers that listen to it: each follower hears its predecessor and
    the leader (vehicle 2, whose predecessor is the leader, one link)."""
    links: dict[int, set[int]] = {}
    for r in range(2, n_vehicles + 1):
        for s in {r - 1, leader}:
            links.setdefault(s, set()).add(r)
    return {s: tuple(sorted(rs)) for s, rs in sorted(links.items())}


def initial_positions(world: WorldConfig) -> list[float]:
    """Front bumpers, the leader (index 0) at 0 m, the start gap between each."""
    if not world.vehicles:  # one type: the positions as they always were
        return [-(world.vehicle.length_m + world.start_gap_m) * i
                for i in range(world.n_vehicles)]
    x = [0.0]
    for i in range(1, world.n_vehicles):
        x.append(x[-1] - world.vehicle_of(i - 1).length_m - world.start_gap_m)
    return x


# ------------------------------------------------------------------------------ metrics

LOSS, GUARD, FAULT = "loss", "guard", "fault"
_GUARD_BITS = Reason.POLICY | Reason.DWELL | Reason.RETURN_HOLD


def fallback_cause(reason: int, no_beacons: bool) -> str:
    """Why a follower is out of CACC: ``loss`` (no fresh beacon: the fail-safe, or nothing
    received yet), ``guard`` (its defender chose ACC, or holds it for the dwell or the
    return hold time: a hold after a loss is the guard's too), or
    ``fault`` (radar or ego invalid, a silent daemon)."""
    if no_beacons or reason & Reason.BEACON_LOSS:
        return LOSS
    if reason & _GUARD_BITS:
        return GUARD
    return FAULT



@dataclass
class RunMetrics:
    """What a run measures, step by step, the same in both worlds. Pairs are indexed by the
    follower (index 0: vehicle 2 to the leader); the target is the attacked follower."""

    target: int  # vehicle id
    n_followers: int
    min_gap_by_pair_m: list[float] = field(default_factory=list)
    collision_time_s: float | None = None
    onset_s: float | None = None  # the attack's onset, as the link tells it
    steps_pre: int = 0
    acc_pre: int = 0
    steps_post: int = 0
    acc_post: int = 0
    # of acc_pre and acc_post: the steps out of CACC for beacon loss, and by the guard
    loss_pre: int = 0
    guard_pre: int = 0
    loss_post: int = 0
    guard_post: int = 0
    first_fallback_after_onset_s: float | None = None
    first_report_after_onset_s: float | None = None
    # CACC <-> ACC/FAULT changes per follower from when it first drove CACC: joining the
    # platoon is not a switch (on a 10 Hz radio a follower starts out of CACC until its
    # first beacons arrive)
    switches_by_vehicle: list[int] = field(default_factory=list)
    _in_acc: list[bool] = field(default_factory=list)
    _joined: list[bool] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.min_gap_by_pair_m = [float("inf")] * self.n_followers
        self.switches_by_vehicle = [0] * self.n_followers
        self._in_acc = [True] * self.n_followers  # not yet in CACC
        self._joined = [False] * self.n_followers

    def step(self, t_s: float, gaps: list[float], modes: list[Mode], onset_s: float | None,
             reported: bool, cause: str | None = None) -> None:
        """``modes``: of every vehicle (index 0 the leader); ``reported``: the target's
        detector reported this step (where the mode source knows it); ``cause``: why the
        target is out of CACC (:func:`fallback_cause`), if it is."""
        in_acc = self._in_acc
        mins = self.min_gap_by_pair_m
        for j in range(self.n_followers):
            now = modes[j + 1] is not Mode.CACC
            if now != in_acc[j]:
                if self._joined[j]:
                    self.switches_by_vehicle[j] += 1
                else:  # its first CACC
                    self._joined[j] = True
                in_acc[j] = now
            if gaps[j] < mins[j]:
                mins[j] = gaps[j]
        target_acc = in_acc[self.target - 2]
        if onset_s is None:
            self.steps_pre += 1
            if target_acc:
                self.acc_pre += 1
                self.loss_pre += cause == LOSS
                self.guard_pre += cause == GUARD
            return
        self.onset_s = onset_s
        self.steps_post += 1
        if target_acc:
            self.acc_post += 1
            self.loss_post += cause == LOSS
            self.guard_post += cause == GUARD
        since = t_s - onset_s
        if target_acc and self.first_fallback_after_onset_s is None:
            self.first_fallback_after_onset_s = since
        if reported and self.first_report_after_onset_s is None:
            self.first_report_after_onset_s = since

    @property
    def min_gap_m(self) -> float:
        """Over every follower pair."""
        return max(min(self.min_gap_by_pair_m), 0.0)

    @property
    def min_gap_target_m(self) -> float:
        return max(self.min_gap_by_pair_m[self.target - 2], 0.0)

    @property
    def mode_switches(self) -> int:
        """CACC <-> ACC/FAULT changes of the target (chattering), from its first CACC."""
        return self.switches_by_vehicle[self.target - 2]

    def pairs(self) -> dict[str, float]:
        """``"3:2"``: the least gap of vehicle 3 to vehicle 2 over the run."""
        return {f"{j + 2}:{j + 1}": max(g, 0.0) for j, g in enumerate(self.min_gap_by_pair_m)}

    def switches(self) -> dict[str, int]:
        return {str(j + 2): n for j, n in enumerate(self.switches_by_vehicle)}

    @property
    def fallback_fraction_pre_onset(self) -> float:
        return self.acc_pre / self.steps_pre if self.steps_pre else 0.0

    @property
    def fallback_fraction_post_onset(self) -> float:
        return self.acc_post / self.steps_post if self.steps_post else 0.0

    def fallback_fractions(self) -> dict[str, float]:
        """The target's time out of CACC before and after onset, split by cause: beacon
        loss (``loss``) and its guard's choice (``guard``); ``fallback_fraction_*`` is the total
        (with faults)."""
        pre, post = max(self.steps_pre, 1), max(self.steps_post, 1)
        return {"fallback_fraction_loss_pre_onset": self.loss_pre / pre,
                "fallback_fraction_guard_pre_onset": self.guard_pre / pre,
                "fallback_fraction_loss_post_onset": self.loss_post / post,
                "fallback_fraction_guard_post_onset": self.guard_post / post}


class StringMetrics:
    """String stability of a run, per follower (the field's measures, as Plexe's users and
    Ploeg et al. report them): the spacing error (the true gap minus the controller's
    desired gap) at its largest and as an RMS, and how the speed deviation from the
    scenario's speed (the cruise speed) grows from each vehicle to the next, in the
    L-infinity and L2 norms over the run. ``string_stable``: no follower amplifies its
    predecessor's deviation in either norm."""

    def __init__(self, n_vehicles: int, reference_mps: float,
                 desired_gap_m: Callable[[float], float]) -> None:
        self.n = n_vehicles
        self.reference_mps = reference_mps
        self.desired_gap_m = desired_gap_m
        self.steps = 0
        self.max_error = [0.0] * (n_vehicles - 1)
        self.sum_sq_error = [0.0] * (n_vehicles - 1)
        self.max_dev = [0.0] * n_vehicles
        self.sum_sq_dev = [0.0] * n_vehicles

    def step(self, gaps: list[float], v: list[float]) -> None:
        ref, desired = self.reference_mps, self.desired_gap_m
        max_error, sq_error, max_dev, sq_dev = (self.max_error, self.sum_sq_error,
                                                self.max_dev, self.sum_sq_dev)
        self.steps += 1
        for i, vi in enumerate(v):
            d = vi - ref
            sq_dev[i] += d * d
            if abs(d) > max_dev[i]:
                max_dev[i] = abs(d)
            if i:
                e = gaps[i - 1] - desired(vi)
                sq_error[i - 1] += e * e
                if abs(e) > max_error[i - 1]:
                    max_error[i - 1] = abs(e)

    def summary(self) -> dict[str, object]:
        """Per follower id: ``max_spacing_error_m``, ``rms_spacing_error_m`` and
        ``speed_amplification`` ({"linf", "l2"}: its deviation over its predecessor's);
        and ``string_stable``."""
        per: dict[str, dict[str, object]] = {}
        stable = True
        tol = 1e-9
        for i in range(1, self.n):
            linf = _ratio(self.max_dev[i], self.max_dev[i - 1])
            l2 = _ratio(math.sqrt(self.sum_sq_dev[i]), math.sqrt(self.sum_sq_dev[i - 1]))
            stable = stable and linf <= 1.0 + tol and l2 <= 1.0 + tol
            per[str(i + 1)] = {
                "max_spacing_error_m": self.max_error[i - 1],
                "rms_spacing_error_m": math.sqrt(self.sum_sq_error[i - 1] / max(self.steps, 1)),
                "speed_amplification": {"linf": linf, "l2": l2}}
        return {"followers": per, "string_stable": stable}


def _ratio(num: float, den: float) -> float:
    if den == 0.0:
        return 0.0 if num == 0.0 else math.inf
    return num / den


# ---------------------------------------------------------------------------- the model


class Platoon:
    """The vehicles of one run (index 0 the leader; vehicle id = index + 1)."""

    def __init__(self, world: WorldConfig, seed: int, target: int) -> None:
        n = world.n_vehicles
        if not 2 <= target <= n:
            raise ValueError(f"target must be a follower 2..{n}, got {target}")
        self.world = world
        self.n = n
        self.dt_s = world.dt_s
        self.v_ref, self.a_ref, gap_z, rel_z = disturbances(world, seed)
        self.n_steps = len(self.v_ref)
        self.sensing = Sensing(world.sensors, seed, n, world.dt_s, (gap_z, rel_z),
                               world.radar_range)
        self._exact_clock = self.sensing.exact["clock"]
        self._confident = self.sensing.reports_confidence  # beacons carry confidences
        self.params = [world.vehicle_of(i) for i in range(n)]
        self.lengths = list(world.lengths_m)
        self.alpha = [engine_alpha(world.dt_s, p.engine_tau_s) for p in self.params]
        # the dead time of each vehicle that has one (None: the command acts at once)
        self.actuators = [Actuator(p.delay_steps(world.dt_s)) if p.delay_steps(world.dt_s)
                          else None for p in self.params]
        self.coefficients = world.cacc.coefficients
        self._desired_gap_m = world.cacc.desired_gap_m
        self._ploeg = world.cooperative is Cooperative.PLOEG
        self._paper_acc = world.acc_law is AccLaw.PAPER
        self._dcacc_gains = world.dcacc.ploeg
        # per vehicle: the controller's last desired acceleration (Ploeg's state, and what a
        # switch to it starts from), dCACC's estimate of the predecessor's acceleration and
        # the relative speed it differentiates (kept warm only where dCACC may be driven)
        self.ctrl_u = [0.0] * n
        self.pred_accel_est = [0.0] * n
        self.prev_rel = [0.0] * n
        # set where a follower may drive dCACC, or falls back by a manoeuvre
        self.estimate_pred_accel = world.manoeuvre.enabled
        self._manoeuvre = world.manoeuvre if world.manoeuvre.enabled else None
        # per vehicle: the opening's reference gap while out of CACC (None: none), and the
        # gap over the cooperative law's own that closes once back in CACC
        self.gap_ref: list[float | None] = [None] * n
        self.extra_gap = [0.0] * n
        # the fallback's estimate: the predecessor's speed and its derivative, low-passed
        self.pred_speed_f: list[float | None] = [None] * n
        self.pred_accel_f = [0.0] * n
        # the fallback opens no further than its radar sees well (a track at 80 % of range)
        self._fallback_max_gap_m = 0.8 * world.radar_range
        # PATH's v - v_pred from the radar's range rate (Ploeg's law takes its own)
        self._radar_rel_speed = (world.cacc.relative_speed is RelativeSpeed.RADAR
                                 and world.cooperative is Cooperative.PATH)
        self.x = initial_positions(world)
        self.start_x = list(self.x)
        self.v = [world.initial_speed_mps] * n
        self.a = [0.0] * n
        self.u_prev = [0.0] * n
        self.seq = 0
        self.k = 0
        self.gaps: list[float] = []
        self.modes: list[Mode] = [Mode.CACC] * n
        # whether each follows someone other than the leader (its beacons say so)
        self.detached = [False] * n
        self.no_beacons = [False] * n  # in ACC this step for want of a fresh beacon
        # what each vehicle's clock reads this step, on the beacons' time base (the world's
        # stamp: scenario time, or the wall clock live): how old a held beacon is
        self.clock_now_s: list[float] = [0.0] * n
        self.cacc_timeout_s = world.cacc_timeout_s
        self.metrics = RunMetrics(target, n - 1)
        self.string = StringMetrics(n, world.cruise_mps, world.cooperative_gap_m)
        self._maneuver = world.leader.kind
        self._duration_steps = (None if world.duration_s is None
                                else round(world.duration_s / world.dt_s))

    @property
    def t_s(self) -> float:
        return self.k * self.dt_s

    def arrived(self) -> bool:
        if self._duration_steps is not None:
            return self.k >= self._duration_steps
        return self.x[0] - self.start_x[0] >= self.world.distance_m

    def driven_m(self, vehicle_id: int) -> float:
        i = vehicle_id - 1
        return self.x[i] - self.start_x[i]

    def beacons(self, stamp_s: float) -> list[Beacon]:
        """Every vehicle's beacon of this step: what it measures of itself (its position
        and speed, :mod:`sim_harness.model.sensors`) and the acceleration it commands, its
        own clock's timestamp, the mode it drove last step and whether it was detached
        (see :meth:`control`); sequence numbers counting up. ``stamp_s``: the world's time
        of sending (virtual or wall time). The true gaps and every measurement of the step
        are taken here."""
        x, v, u = self.x, self.v, self.u_prev
        self.seq += 1
        seq = self.seq
        length = self.lengths
        self.gaps = [x[i - 1] - length[i - 1] - x[i] for i in range(1, self.n)]
        sensing = self.sensing
        sensing.measure(self.k, x, v, self.a, self.gaps)
        px, pv = sensing.position_m, sensing.speed_mps
        new = tuple.__new__  # the NamedTuple without its Python-level __new__ (hot)
        modes, detached = self.modes, self.detached  # what each drove last step
        if self._exact_clock and not self._confident:
            self.clock_now_s = [stamp_s] * self.n
            return [new(Beacon, (i + 1, seq, stamp_s, px[i], pv[i], u[i], 0.0, 0.0, 0.0, 0.0,
                                 modes[i], detached[i])) for i in range(self.n)]
        stamps = self.clock_now_s = sensing.stamps(stamp_s, self.t_s)
        if not self._confident:
            return [new(Beacon, (i + 1, seq, stamps[i], px[i], pv[i], u[i], 0.0, 0.0, 0.0,
                                 0.0, modes[i], detached[i])) for i in range(self.n)]
        conf = sensing.confidences
        return [new(Beacon, (i + 1, seq, stamps[i], px[i], pv[i], u[i], *conf(i + 1, v[i]),
                             modes[i], detached[i])) for i in range(self.n)]

    def radar(self, vehicle_id: int) -> tuple[float, float]:
        """(gap, relative speed) of vehicle ``vehicle_id``'s radar's newest track."""
        i = vehicle_id - 1
        return self.sensing.radar_gap_m[i], self.sensing.radar_rel_mps[i]

    def radar_sees(self, vehicle_id: int) -> bool:
        """Whether the radar's newest track has a target (the vehicle ahead within its
        range)."""
        return self.sensing.radar_seen[vehicle_id - 1]

    def radar_fresh(self, vehicle_id: int) -> bool:
        """Whether the radar put out a new track this step (every step but for a
        tracker's period, latency and dropouts)."""
        return self.sensing.radar_fresh[vehicle_id - 1]

    def ego(self, vehicle_id: int) -> tuple[float, float, float]:
        """What the vehicle measures of itself this step: speed, acceleration, position."""
        i, sensing = vehicle_id - 1, self.sensing
        return sensing.speed_mps[i], sensing.accel_mps2[i], sensing.position_m[i]

    def control(self, modes: list[Mode], received: Callable[[int], tuple[Beacon | None,
                                                                         Beacon | None]]
                ) -> list[float]:
        """The commands of this step. ``modes``: what each follower's mode source says
        (index 0 unused); ``received(vid)``: the newest (predecessor, leader) beacons the
        vehicle holds. What each vehicle drives is left in ``self.modes``, whether it is
        detached in ``self.detached``: its next beacon says both.

        A split is learnt from the beacons, as a platooning message announces it: a
        follower whose predecessor's beacon says it drives out of CACC, or is detached
        itself, takes the predecessor as its leader
        (:func:`onboard.core.messages.leads_split`), and is detached; so is one that
        drives out of CACC. Those behind learn of it by the next beacon (on the ideal
        radio the next step), on a lossy radio later.

        A follower in CACC runs the cooperative law on the beacons it holds, each carried
        forward from when it was sent to now by what it claims (speed by its acceleration,
        position by both: at 10 Hz a held beacon is up to 0.1 s old), and its radar gap
        (beyond the radar's range: the gap from the predecessor's beaconed position, as
        Plexe's GPS option). A beacon older than the controller's own time-out
        (``WorldConfig.cacc_timeout_s``) is not followed, whatever the guard says: every
        follower, defended or not, then drives its sensor law as for no beacon at all (a
        loss fallback). In DCACC the degraded law on its radar; otherwise (ACC, FAULT, or no
        fresh beacon) its ACC law, or, with no radar target, the cruise control at the
        scenario's speed."""
        k, n, dt = self.k, self.n, self.dt_s
        sensing = self.sensing  # the controllers act on what the vehicle measures
        v, a, own_x = sensing.speed_mps, sensing.accel_mps2, sensing.position_m
        radar_gap, radar_rel, radar_seen = (sensing.radar_gap_m, sensing.radar_rel_mps,
                                            sensing.radar_seen)
        radar_fresh, radar_dt = sensing.radar_fresh, sensing.radar_dt_s
        ctrl, est, prev_rel = self.ctrl_u, self.pred_accel_est, self.prev_rel
        world = self.world
        cacc = Mode.CACC
        driven = [cacc] * n
        detached = self.detached
        unfed = self.no_beacons
        clock_now, timeout = self.clock_now_s, self.cacc_timeout_s
        manoeuvre, previous = self._manoeuvre, self.modes  # what each drove last step
        radar_rel_speed = self._radar_rel_speed
        u = [0.0] * n
        if self._maneuver is Maneuver.FROM_REST:
            u[0] = speed_tracking_accel(v[0], self.v_ref[k], self.a_ref[k])
        else:
            u[0] = leader_command(self._maneuver, v[0], self.v_ref[k], self.a_ref[k])
        for i in range(1, n):
            mode = modes[i]
            pred, lead = received(i + 1)
            # a split ahead: the predecessor leads those behind it (leads_split, inlined)
            split = pred is not None and bool(pred.mode or pred.detached)
            if split:
                lead = pred
            detached[i] = split
            seen = radar_seen[i]
            gap = radar_gap[i]
            rel = radar_rel[i]
            if self.estimate_pred_accel and radar_fresh[i]:
                # dCACC's estimate of the predecessor's acceleration, on each new track
                if seen:
                    est[i] = estimated_pred_accel(world.dcacc, est[i], a[i], rel,
                                                  prev_rel[i], radar_dt[i])
                    if manoeuvre is not None:  # and the fallback's, smoother
                        self.pred_speed_f[i], self.pred_accel_f[i] = smoothed_pred_accel(
                            manoeuvre, self.pred_speed_f[i], self.pred_accel_f[i],
                            v[i] + rel, radar_dt[i])
                prev_rel[i] = rel
            unfed[i] = False
            if mode is cacc and pred is not None and lead is not None:
                now = clock_now[i]  # the follower's clock; the beacons' ages by it
                age_p, age_l = now - pred.sent_s, now - lead.sent_s
                if age_p <= timeout and age_l <= timeout:
                    pred_v, lead_v = pred.speed_mps, lead.speed_mps
                    if radar_rel_speed and seen:  # v - v_pred from the radar's range rate
                        pred_v = v[i] + rel
                    elif age_p > 0.0:
                        pred_v += pred.accel_mps2 * age_p
                    if age_l > 0.0:
                        lead_v += lead.accel_mps2 * age_l
                    if not seen:  # no radar target: the gap from the beaconed positions
                        pred_x = pred.position_m
                        if age_p > 0.0:
                            pred_x += (pred.speed_mps + 0.5 * pred.accel_mps2 * age_p) * age_p
                        gap = pred_x - self.lengths[i - 1] - own_x[i]
                    if manoeuvre is not None:
                        if previous[i] is not cacc:  # rejoining: close in from this gap
                            own = world.ploeg.desired_gap_m(v[i]) if self._ploeg \
                                else self._desired_gap_m
                            self.extra_gap[i] = max(0.0, gap - own)
                            self.gap_ref[i] = None
                        if self.extra_gap[i] > 0.0:
                            u[i] = ctrl[i] = self._closing(i, gap, pred_v, lead_v, pred, lead)
                            continue
                    if self._ploeg:
                        u[i] = ctrl[i] = ploeg_accel(world.ploeg, ctrl[i], dt, v[i], a[i], gap,
                                                     pred_v, pred.accel_mps2)
                    else:
                        u[i] = ctrl[i] = cacc_accel(self.coefficients, v[i], gap,
                                                    self._desired_gap_m, pred_v,
                                                    pred.accel_mps2, lead_v, lead.accel_mps2)
                    continue
            if mode is cacc:
                mode = Mode.ACC  # nothing received, or nothing fresh: radar only
                unfed[i] = True
            driven[i] = mode
            detached[i] = True
            if not seen:
                command = CRUISE_GAIN_PER_S * (world.cruise_mps - v[i])
                self.gap_ref[i] = None
            elif manoeuvre is not None:  # the opening, then the fallback's time gap
                ref = self.gap_ref[i]
                a_pred = self.pred_accel_f[i]  # the predecessor's, estimated
                ref = self.gap_ref[i] = opened_gap_ref_m(manoeuvre, v[i], gap, rel, a_pred,
                                                         gap if ref is None else ref,
                                                         self._fallback_max_gap_m)
                command = fallback_accel(manoeuvre, gap, rel, a_pred, ref)
            elif mode is Mode.DCACC:
                command = ploeg_accel(self._dcacc_gains, ctrl[i], dt, v[i], a[i], gap,
                                      v[i] + rel, est[i])
            elif self._paper_acc:
                command = paper_acc_accel(world.paper_acc, gap, rel)
            else:
                command = acc_accel(world.acc, v[i], gap, rel)
            u[i] = ctrl[i] = command
        self.modes = driven
        return u

    def _closing(self, i: int, gap: float, pred_v: float, lead_v: float, pred: Beacon,
                 lead: Beacon) -> float:
        """The cooperative law's command while it closes in from an extra gap over its own
        (:func:`sim_harness.model.controllers.closed_extra_gap_m`), the extra gap updated."""
        world, sensing, dt = self.world, self.sensing, self.dt_s
        v, a = sensing.speed_mps[i], sensing.accel_mps2[i]
        extra = self.extra_gap[i]
        if self._ploeg:
            def law(more: float) -> float:
                gains = replace(world.ploeg, standstill_m=world.ploeg.standstill_m + more)
                return ploeg_accel(gains, self.ctrl_u[i], dt, v, a, gap, pred_v,
                                   pred.accel_mps2)
        else:
            def law(more: float) -> float:
                return cacc_accel(self.coefficients, v, gap, self._desired_gap_m + more,
                                  pred_v, pred.accel_mps2, lead_v, lead.accel_mps2)
        u_extra, u_none = law(extra), law(0.0)
        assert self._manoeuvre is not None
        left = self.extra_gap[i] = closed_extra_gap_m(self._manoeuvre, extra, u_extra, u_none,
                                                      pred.accel_mps2)
        return u_extra + (u_none - u_extra) * (1.0 - left / extra)

    def advance(self, u: list[float]) -> None:
        """The commands go through each vehicle's dead time and lag, the vehicles move one
        step."""
        params, alpha, dt, actuators = self.params, self.alpha, self.dt_s, self.actuators
        x, v, a, u_prev = self.x, self.v, self.a, self.u_prev
        for i, command in enumerate(u):
            command = clamp_command(command, params[i])
            u_prev[i] = command  # what the vehicle commands (and beacons)
            actuator = actuators[i]
            if actuator is not None:
                command = actuator(command)
            x[i], v[i], a[i] = advance(x[i], v[i], a[i], command, alpha[i], dt)
        self.k += 1


# --------------------------------------------------------------------- what drives it


class Link(Protocol):
    """The V2V channel of a run: beacons in, what each follower received out."""

    def transmit(self, beacons: list[Beacon], platoon: Platoon) -> None: ...

    def received(self, vehicle_id: int) -> tuple[Beacon | None, Beacon | None]:
        """The newest (predecessor, leader) beacons the vehicle holds."""
        ...

    def delivered(self, vehicle_id: int) -> list[Beacon]:
        """The beacons that reached the vehicle this step (what its daemon drains)."""
        ...

    def onset_s(self) -> float | None:
        """When the attack began on the target's link (None: not yet)."""
        ...

    def truth_offset_mps(self, vehicle_id: int) -> float:
        """How far the newest predecessor beacon the vehicle holds was falsified in speed
        (0: genuine, or not known)."""
        ...

    def attacker_p(self) -> float:
        """The attacker's P(a) this step, where the link knows it (0 where it does not)."""
        ...


class ModeSource(Protocol):
    """Where the followers' modes come from."""

    def modes(self, platoon: Platoon, link: Link) -> list[Mode]:
        """Each vehicle's mode this step (index 0, the leader, unused)."""
        ...

    def reported(self) -> bool:
        """Whether the target's detector reported this step (False where unknown)."""
        ...

    def reason(self, vehicle_id: int) -> int:
        """The :class:`Reason` bits of the vehicle's mode this step (0 where none known)."""
        ...

    def outputs_of(self, vehicle_id: int) -> CycleOutputs | None:
        """The vehicle's cycle outputs this step where its core runs in-process (None where
        a daemon decides)."""
        ...

    def detection_counts(self) -> dict[str, int]:
        """The target's detector over the run so far, tp/fp/fn/tn ({} where not known)."""
        ...

    def rejects(self) -> dict[str, int]:
        """The target's refused inputs by reason ({} where its daemon counts them)."""
        ...


class StepClock(Protocol):
    def wait(self, k: int) -> None:
        """Until step ``k`` is due."""
        ...

    def stamp(self, t_s: float) -> float:
        """The sender timestamp of a beacon sent at scenario time ``t_s``."""
        ...


class VirtualClock:
    """Virtual time: every step is due at once; beacons carry scenario time."""

    def wait(self, k: int) -> None:
        pass

    def stamp(self, t_s: float) -> float:
        return t_s


@dataclass(frozen=True, slots=True)
class StepView:
    """What an ``on_step`` hook sees: scenario time and where the vehicles are."""

    t_s: float
    k: int
    position_m: tuple[float, ...]
    distance_m: tuple[float, ...]  # driven since the start, per vehicle
    modes: tuple[Mode, ...]


StepRecord = Callable[[Platoon, Link, ModeSource], None]  # what drive() calls each step


def both_records(first: StepRecord | None, second: StepRecord) -> StepRecord:
    """Two step hooks as one, in order (``first`` may be None)."""
    if first is None:
        return second

    def both(platoon: Platoon, link: Link, modes: ModeSource) -> None:
        first(platoon, link, modes)
        second(platoon, link, modes)

    return both


def drive(platoon: Platoon, link: Link, modes: ModeSource, clock: StepClock,
          record: StepRecord | None = None, on_step: Callable[[StepView], None] | None = None,
          stopped: Callable[[], bool] | None = None) -> str:
    """The run, step by step, until the leader arrives ("arrived"), two vehicles touch
    ("collided"), the time limit ("timeout") or ``stopped()`` ("stopped")."""
    metrics = platoon.metrics
    dt = platoon.dt_s
    target = metrics.target
    target_index = target - 1
    while platoon.k < platoon.n_steps:
        if stopped is not None and stopped():
            return "stopped"
        k = platoon.k
        clock.wait(k)
        t = k * dt
        if platoon.arrived():
            return "arrived"
        sent = platoon.beacons(clock.stamp(t))
        link.transmit(sent, platoon)
        u = platoon.control(modes.modes(platoon, link), link.received)
        gaps = platoon.gaps
        cause = None
        if platoon.modes[target_index] is not Mode.CACC:
            cause = fallback_cause(modes.reason(target), platoon.no_beacons[target_index])
        metrics.step(t, gaps, platoon.modes, link.onset_s(), modes.reported(), cause)
        platoon.string.step(gaps, platoon.v)
        if record is not None:
            record(platoon, link, modes)
        if min(gaps) <= 0.0:
            metrics.collision_time_s = t
            return "collided"
        if on_step is not None:
            x, start = platoon.x, platoon.start_x
            on_step(StepView(t, k, tuple(x), tuple(xi - si for xi, si in zip(x, start,
                                                                             strict=True)),
                             tuple(platoon.modes)))
        platoon.advance(u)
    return "timeout"
