"""What a live injector does to each genuine beacon on its link: pure, seeded, no I/O.

One ``Falsifier`` per attached injector. It sees every genuine beacon of the link (from the
medium's tap) and, optionally, the others' beacons from the air (the receiver's position,
for an onset by distance and for the intelligent attacker's view of the gap; every vehicle's
for the replays and ghosts). For each genuine beacon it returns the beacons to deliver
instead. An attack of the catalog is the same :class:`sim_harness.attack.attacker.Attacker`
as the virtual world's.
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
from sim_harness.attack.attacker import Attacker, AttackerStatus, Onset
from sim_harness.attack.catalog import LISTENING, Threat, threat_spec
from sim_harness.attack.strategy import KMH, AttackConfig, AttackKind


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


class Falsifier:
    """One attached injector's part that decides, pure and seeded: an attack of the catalog
    (the boiling frog among them) is the virtual world's :class:`Attacker` itself, fed the
    link's genuine beacons and what the injector hears of the air; the channel impairments
    and the fixed offsets (``offset``, ``accel``, ``position``, ``replay``, ``suppress``,
    ``drop``, ``burst``) are transformed here, from the same :class:`Onset`."""

    def __init__(self, cfg: FalsifierConfig, attached_s: float, receiver_id: int = 3) -> None:
        self.cfg = cfg
        self.attached_s = attached_s
        self.receiver_id = receiver_id
        self.onset = Onset(cfg.onset_s, cfg.onset_m)
        self._attacker: Attacker | None = None
        self._status = AttackerStatus()  # the impairments' (the attacker keeps its own)
        self._receiver_m: float | None = None
        self._history: deque[Beacon] = deque()
        if cfg.kind in (Falsification.CATALOG, Falsification.BOILING_FROG):
            threat, params = cfg.threat, cfg.threat_params
            if cfg.kind is Falsification.BOILING_FROG:  # eq. 1 on the speed field
                threat, params = "BoilingFrog", ()
            attack = AttackConfig(kind=cfg.strategy, gamma=cfg.gamma, vmax_mps=cfg.vmax_mps,
                                  receiver_id=receiver_id, payoffs=cfg.payoffs,
                                  rates=cfg.rates, spacing_tau_s=cfg.spacing_tau_s,
                                  vehicle_length_m=cfg.vehicle_length_m,
                                  desired_gap_m=cfg.desired_gap_m, seed=cfg.seed,
                                  threat=threat, params=params)
            # the link's beacon rate is observed from the genuine beacons' sequence numbers
            self._attacker = Attacker(attack, self.onset, attached_s, interval_s=None)

    @property
    def status(self) -> AttackerStatus:
        return self._status if self._attacker is None else self._attacker.status

    @property
    def threat(self) -> Threat | None:
        return None if self._attacker is None else self._attacker.threat

    @property
    def interval_steps(self) -> int:
        """The link's beacon interval in 10 ms steps, as observed (1 at the paper's 100 Hz,
        and until two beacons have been seen)."""
        return 1 if self._attacker is None else self._attacker.interval_steps

    def hear(self, beacon: Beacon) -> None:
        """A beacon of another vehicle than the sender, heard from the air: the receiver's
        (its position: an onset by distance, the intelligent attacker's gap) or another's
        (the catalog's replays and ghosts)."""
        if beacon.sender_id == self.receiver_id:
            self._receiver_m = beacon.position_m
        if self._attacker is not None:
            self._attacker.hear(beacon)

    def transform(self, genuine: Beacon, now_s: float) -> list[Beacon]:
        """The beacons to deliver for one genuine beacon: none, one, or several (the
        catalog's floods and ghosts)."""
        if self._attacker is None:
            out = self._impair(genuine, now_s)
            return [] if out is None else [out]
        # the rig numbers each beacon by its step: the sequence number less one is the
        # beacon's number, as in the virtual world, for the strategy's draws
        attacked = self._attacker.emit(genuine, genuine.seq - 1, now_s)
        return [genuine] if attacked is None else attacked

    def falsify(self, genuine: Beacon, now_s: float) -> Beacon | None:
        """The one beacon to deliver for a genuine one, or None (suppressed)."""
        out = self.transform(genuine, now_s)
        return out[0] if out else None

    def _impair(self, genuine: Beacon, now_s: float) -> Beacon | None:
        cfg, status = self.cfg, self._status
        status.seen += 1
        if cfg.kind is Falsification.REPLAY:
            self._history.append(genuine)
        if status.onset_s is None:
            if not self.onset.reached(now_s - self.attached_s, self._receiver_m):
                return genuine
            status.onset_s, status.onset_receiver_m = now_s, self._receiver_m
        kind = cfg.kind
        if kind is Falsification.SUPPRESS or (
                kind is Falsification.DROP
                and uniform(cfg.seed, status.seen, STREAM_ATTACKER) < cfg.loss_p) or (
                kind is Falsification.BURST
                and (now_s - status.onset_s) % cfg.period_s < cfg.burst_s):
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
        status.falsified += 1
        if kind is Falsification.OFFSET:
            status.offset_mps = cfg.speed_offset_mps
            return genuine._replace(speed_mps=genuine.speed_mps + cfg.speed_offset_mps)
        if kind is Falsification.ACCEL:
            return genuine._replace(accel_mps2=genuine.accel_mps2 + cfg.accel_offset_mps2)
        return genuine._replace(position_m=genuine.position_m + cfg.position_shift_m)
