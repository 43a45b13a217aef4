"""What a live injector does to each genuine beacon on its link: pure, seeded, no I/O.

One ``Falsifier`` per attached injector. It sees every genuine beacon of the link (from the
medium's tap) and, optionally, the receiver's own beacons from the air (its position, for an
onset by distance and for the intelligent attacker's view of the gap). For each genuine
beacon it returns the beacon to deliver instead, or None (suppressed).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

from onboard.core.config import DetectorRates
from onboard.core.messages import Beacon
from onboard.core.payoffs import PayoffConfig
from onboard.core.rng import STREAM_ATTACKER, uniform
from onboard.core.spacing import filter_step
from sim_harness.attack.catalog import LISTENING, Threat, make_threat, threat_spec
from sim_harness.attack.strategy import (
    KMH,
    PAPER_BEACON_INTERVAL_S,
    AttackConfig,
    AttackKind,
    attack_probability,
    attacks_this_step,
    boiling_frog_offset_mps,
)


class Falsification(StrEnum):
    CATALOG = "catalog"  # an attack of the threat catalog, by name (sim_harness.attack.catalog)
    BOILING_FROG = "boiling-frog"  # eq. 1 on the speed field, greedy or intelligent
    OFFSET = "offset"  # a constant speed offset
    ACCEL = "accel"  # a constant offset on the acceleration field
    POSITION = "position"  # a constant shift of the position field
    REPLAY = "replay"  # each beacon replaced by the genuine one of delay_s ago, unchanged
    SUPPRESS = "suppress"  # nothing delivered
    DROP = "drop"  # each beacon lost with probability loss_p (seeded): a bad channel
    BURST = "burst"  # nothing delivered for burst_s out of every period_s: fading


@dataclass(frozen=True, slots=True)
class FalsifierConfig:
    kind: Falsification = Falsification.BOILING_FROG
    strategy: AttackKind = AttackKind.GREEDY  # boiling frog: greedy or intelligent
    gamma: float = 0.001  # per 10 ms of falsified beacons, as the virtual attacker's
    vmax_mps: float = 10.0 * KMH
    speed_offset_mps: float = 2.0
    accel_offset_mps2: float = 1.0
    position_shift_m: float = -3.0
    replay_delay_s: float = 1.0
    loss_p: float = 0.3
    burst_s: float = 0.5
    period_s: float = 3.0
    onset_s: float | None = None  # seconds after attaching; with onset_m, whichever first
    onset_m: float | None = None  # when the receiver's route position reaches this
    vehicle_length_m: float = 4.0  # for the gap the intelligent attacker estimates
    desired_gap_m: float = 2.0
    spacing_tau_s: float = 1.0
    payoffs: PayoffConfig = field(default_factory=lambda: PayoffConfig(alpha_m=30.0))
    rates: DetectorRates = field(default_factory=DetectorRates)
    seed: int = 0
    threat: str = ""  # the catalog's attack (kind CATALOG) and its parameters
    threat_params: tuple[tuple[str, float | str], ...] = ()

    def __post_init__(self) -> None:
        for name in ("gamma", "vmax_mps", "speed_offset_mps", "accel_offset_mps2",
                     "position_shift_m", "replay_delay_s", "loss_p", "burst_s", "period_s",
                     "vehicle_length_m", "desired_gap_m", "spacing_tau_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)}")
        for name in ("onset_s", "onset_m"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value}")
        if self.strategy not in (AttackKind.GREEDY, AttackKind.INTELLIGENT):
            raise ValueError(f"strategy must be greedy or intelligent, not {self.strategy!r}")
        if not 0.0 < self.gamma <= 1.0 or self.vmax_mps <= 0.0:
            raise ValueError("gamma must be in (0, 1] and vmax > 0")
        if not 0.0 <= self.loss_p <= 1.0:
            raise ValueError(f"loss probability must be in [0, 1], got {self.loss_p}")
        if not 0.0 < self.burst_s <= self.period_s:
            raise ValueError("bursts need 0 < burst_s <= period_s")
        if self.replay_delay_s <= 0.0:
            raise ValueError(f"replay delay must be > 0 s, got {self.replay_delay_s}")
        if self.onset_s is not None and self.onset_s < 0.0:
            raise ValueError(f"onset must be >= 0 s, got {self.onset_s}")
        if self.kind is Falsification.CATALOG:
            spec = threat_spec(self.threat)  # refuses an unknown name, listing the catalog
            object.__setattr__(self, "threat", spec.name)
            spec.resolve(dict(self.threat_params))  # and unknown or bad parameters

    @property
    def needs_receiver_position(self) -> bool:
        return (self.onset_m is not None or self.strategy is AttackKind.INTELLIGENT
                or self.needs_the_air)

    @property
    def needs_the_air(self) -> bool:
        """Whether the attack uses what it hears of every vehicle (replays, ghosts)."""
        return self.kind is Falsification.CATALOG and self.threat in LISTENING


@dataclass(slots=True)
class FalsifierStatus:
    onset_wall_s: float | None = None  # the time of the first falsified beacon
    onset_receiver_m: float | None = None
    seen: int = 0
    falsified: int = 0
    suppressed: int = 0
    offset_mps: float = 0.0
    p_attack: float = 0.0


class Falsifier:
    def __init__(self, cfg: FalsifierConfig, attached_s: float) -> None:
        self.cfg = cfg
        self.attached_s = attached_s
        self.status = FalsifierStatus()
        self._receiver_m: float | None = None
        self._eps_m: float | None = None
        self._last_eps_s: float | None = None
        self._attacked = 0  # beacons falsified so far (eq. 1's step count)
        # the link's beacon interval in 10 ms steps: the rig numbers every vehicle's beacons
        # by the step they are sent in, so it is the least sequence-number spacing of the
        # last genuine beacons (a lost beacon only makes one spacing longer)
        self._last_seq: int | None = None
        self._spacings: deque[int] = deque(maxlen=8)
        self._history: deque[Beacon] = deque()
        self._attack = AttackConfig(kind=cfg.strategy, gamma=cfg.gamma, vmax_mps=cfg.vmax_mps,
                                    payoffs=cfg.payoffs, rates=cfg.rates,
                                    seed=cfg.seed)
        self._threat: Threat | None = None
        if cfg.kind is Falsification.CATALOG:
            params = dict(cfg.threat_params)
            self._threat = make_threat(cfg.threat, params, cfg.seed, PAPER_BEACON_INTERVAL_S)
            self._threat_gamma = float(self._threat.p.get("gamma", 0.0))

    @property
    def threat(self) -> Threat | None:
        return self._threat

    def hear(self, beacon: Beacon) -> None:
        """Another vehicle's beacon, heard from the air (the catalog's replays and ghosts)."""
        if self._threat is not None:
            self._threat.hear(beacon)

    def observe_receiver(self, beacon: Beacon) -> None:
        """The attacked vehicle's own broadcast, heard from the air."""
        self._receiver_m = beacon.position_m

    def _started(self, now_s: float) -> bool:
        cfg = self.cfg
        if self.status.onset_wall_s is not None:
            return True
        by_time = cfg.onset_s is not None and now_s - self.attached_s >= cfg.onset_s
        by_distance = (cfg.onset_m is not None and self._receiver_m is not None
                       and self._receiver_m >= cfg.onset_m)
        if by_time or by_distance or (cfg.onset_s is None and cfg.onset_m is None):
            self.status.onset_wall_s = now_s
            self.status.onset_receiver_m = self._receiver_m
            return True
        return False

    def _onset_s(self, now_s: float) -> float:
        onset = self.status.onset_wall_s
        return now_s if onset is None else onset

    def _update_eps(self, genuine: Beacon) -> None:
        if self._receiver_m is None:
            return
        gap = genuine.position_m - self.cfg.vehicle_length_m - self._receiver_m
        dt = 0.01 if self._last_eps_s is None else max(genuine.sent_s - self._last_eps_s, 1e-3)
        self._eps_m = filter_step(self._eps_m, self.cfg.desired_gap_m - gap, dt,
                                  self.cfg.spacing_tau_s)
        self._last_eps_s = genuine.sent_s

    @property
    def interval_steps(self) -> int:
        """The link's beacon interval in 10 ms steps, as observed (1 at the paper's 100 Hz,
        and until two beacons have been seen)."""
        return min(self._spacings) if self._spacings else 1

    def _observe_interval(self, seq: int) -> None:
        last, self._last_seq = self._last_seq, seq
        if last is not None and seq > last:
            self._spacings.append(seq - last)

    def transform(self, genuine: Beacon, now_s: float) -> list[Beacon]:
        """The beacons to deliver for one genuine beacon: none, one, or several (the
        catalog's floods and ghosts)."""
        if self._threat is None:
            out = self.falsify(genuine, now_s)
            return [] if out is None else [out]
        cfg, status, threat = self.cfg, self.status, self._threat
        status.seen += 1
        self._observe_interval(genuine.seq)
        if cfg.strategy is AttackKind.INTELLIGENT:
            self._update_eps(genuine)
        threat.observe(genuine)
        if not self._started(now_s):
            return [genuine]
        p = attack_probability(self._attack, self._eps_m if self._eps_m is not None else 0.0)
        status.p_attack = p
        if not attacks_this_step(self._attack, p, status.seen):
            return [genuine]
        # the link's rate as observed: the flood's spacing and the ramp's growth per beacon
        steps = self.interval_steps
        threat.interval_s = steps * PAPER_BEACON_INTERVAL_S
        threat.gamma_per_beacon = self._threat_gamma * steps
        out = threat.emit(genuine, genuine.seq - 1, self._receiver_m)
        status.falsified += 1
        status.offset_mps = out[0].speed_mps - genuine.speed_mps if out else 0.0
        return out

    def falsify(self, genuine: Beacon, now_s: float) -> Beacon | None:
        cfg, status = self.cfg, self.status
        status.seen += 1
        self._observe_interval(genuine.seq)
        if cfg.kind is Falsification.REPLAY:
            self._history.append(genuine)
        if cfg.strategy is AttackKind.INTELLIGENT:
            self._update_eps(genuine)
        if not self._started(now_s):
            return genuine
        kind = cfg.kind
        if kind is Falsification.SUPPRESS or (
                kind is Falsification.DROP
                and uniform(cfg.seed, status.seen, STREAM_ATTACKER) < cfg.loss_p) or (
                kind is Falsification.BURST
                and (now_s - self._onset_s(now_s)) % cfg.period_s < cfg.burst_s):
            status.suppressed += 1
            return None
        if kind in (Falsification.DROP, Falsification.BURST):
            return genuine
        if kind is Falsification.REPLAY:
            while len(self._history) > 1 and self._history[1].sent_s <= now_s - cfg.replay_delay_s:
                self._history.popleft()
            old = self._history[0]
            if old.sent_s > now_s - cfg.replay_delay_s:  # not delay_s of history yet
                status.suppressed += 1
                return None
            status.falsified += 1
            return old
        if kind is Falsification.BOILING_FROG:
            p = attack_probability(self._attack, self._eps_m if self._eps_m is not None
                                   else 0.0)
            status.p_attack = p
            if not attacks_this_step(self._attack, p, status.seen):
                return genuine
            self._attacked += 1
            # the paper's ramp in time at any beacon rate (sim_harness.attack.strategy)
            offset = boiling_frog_offset_mps(self._attacked, cfg.gamma * self.interval_steps,
                                             cfg.vmax_mps)
            status.offset_mps = offset
            status.falsified += 1
            return genuine._replace(speed_mps=genuine.speed_mps + offset)
        status.falsified += 1
        if kind is Falsification.OFFSET:
            status.offset_mps = cfg.speed_offset_mps
            return genuine._replace(speed_mps=genuine.speed_mps + cfg.speed_offset_mps)
        if kind is Falsification.ACCEL:
            return genuine._replace(accel_mps2=genuine.accel_mps2 + cfg.accel_offset_mps2)
        return genuine._replace(position_m=genuine.position_m + cfg.position_shift_m)
