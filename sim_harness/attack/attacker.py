"""The attacker of one V2V link, written once for both worlds.

The virtual world's in-process link and the live injector (``platoon-attack``) each hold one
:class:`Attacker` per run and hand it what an attacker on the air could have: every genuine
beacon it hears (``hear``: the receiver's own among them) and each genuine beacon of the
sender it sits on (``emit``). From those alone it decides when its attack starts (the onset:
a time since it started listening, or the receiver's beaconed position reaching a point),
estimates the spacing error the receiver sees (the sender's claimed position minus the
receiver's, less a vehicle length, against the gap it assumes the receiver's law keeps),
plays the strategy (greedy: every beacon; intelligent: each beacon with the game's P(a) at
that estimate) and hands each attacked beacon to the catalog's transform
(:class:`sim_harness.attack.catalog.Threat`). It never reads the world's state: its inputs
are beacons and a clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from onboard.core.messages import Beacon
from onboard.core.spacing import filter_step, policy_gap_m
from sim_harness.attack.catalog import Threat, make_threat
from sim_harness.attack.strategy import (
    PAPER_BEACON_INTERVAL_S,
    AttackConfig,
    AttackKind,
    attack_probability,
    attacks_this_step,
)


@dataclass(slots=True)
class AttackerStatus:
    """What the attacker has done so far, for the runs' records and the injector's lines."""

    onset_s: float | None = None  # its clock when it first attacked (the observed onset)
    onset_receiver_m: float | None = None  # where it heard the receiver then
    seen: int = 0  # genuine beacons of the sender handed to it
    falsified: int = 0  # of those, the ones it attacked
    suppressed: int = 0  # of those, the ones it delivered nothing for
    offset_mps: float = 0.0  # the speed field's falsification of the last attacked beacon
    p_attack: float = 0.0  # its P(a) at the last beacon


@dataclass(frozen=True, slots=True)
class Onset:
    """When an attack starts: ``after_s`` since the attacker started listening, or once the
    receiver's beaconed position reaches ``position_m``, whichever comes first; at once with
    neither."""

    after_s: float | None = None
    position_m: float | None = None

    def reached(self, elapsed_s: float, receiver_m: float | None) -> bool:
        if self.after_s is None and self.position_m is None:
            return True
        if self.after_s is not None and elapsed_s >= self.after_s:
            return True
        return (self.position_m is not None and receiver_m is not None
                and receiver_m >= self.position_m)


class Attacker:
    """One attack on one sender's beacons to one receiver, for one run.

    ``interval_s``: the link's beacon interval where the attacker knows it (the virtual
    world's radio); None: it observes it from the sequence numbers of the genuine beacons
    (the live rig numbers each beacon by its 10 ms step), so the boiling frog's ramp and a
    flood's spacing keep the paper's time at any beacon rate.
    """

    def __init__(self, cfg: AttackConfig, onset: Onset, start_s: float,
                 interval_s: float | None = None) -> None:
        self.cfg = cfg
        self.onset = onset
        self.start_s = start_s
        self.status = AttackerStatus()
        params = cfg.resolved()
        self._gamma = float(params.get("gamma", 0.0))  # the ramp's growth per 10 ms
        self._interval_s = interval_s
        self.threat: Threat = make_threat(cfg.threat, params, cfg.seed,
                                          interval_s or PAPER_BEACON_INTERVAL_S,
                                          self._gamma * self._steps(interval_s))
        self._listens = self.threat.listens
        self.speed_ramp = cfg.threat == "BoilingFrog" and params["field"] == "speed"
        self.receiver_m: float | None = None  # the receiver's position, as last heard
        self._receiver_v: float = 0.0
        self._eps_m: float | None = None  # its filtered estimate of the spacing error
        self._eps_s: float | None = None  # the sender beacon's time it was last updated at
        self._last_seq: int | None = None
        self._spacings: deque[int] = deque(maxlen=8)

    @staticmethod
    def _steps(interval_s: float | None) -> float:
        return 1.0 if interval_s is None else interval_s / PAPER_BEACON_INTERVAL_S

    @property
    def started(self) -> bool:
        return self.status.onset_s is not None

    @property
    def interval_steps(self) -> int:
        """The link's beacon interval in 10 ms steps as observed from the sequence numbers
        (1 until two beacons have been seen)."""
        return min(self._spacings) if self._spacings else 1

    def hear(self, beacon: Beacon) -> None:
        """A genuine beacon of another vehicle than the sender, heard from the air."""
        if beacon.sender_id == self.cfg.receiver_id:
            self.receiver_m, self._receiver_v = beacon.position_m, beacon.speed_mps
        if self._listens:
            self.threat.hear(beacon)

    def _estimate(self, genuine: Beacon) -> None:
        """The spacing error the receiver sees, as the attacker estimates it from the two
        vehicles' beaconed positions, filtered over the sender's beacon times."""
        if self.receiver_m is None:
            return
        cfg = self.cfg
        gap = genuine.position_m - cfg.vehicle_length_m - self.receiver_m
        desired = policy_gap_m(cfg.desired_gap_m, cfg.time_gap_s, self._receiver_v)
        last = self._eps_s
        dt = PAPER_BEACON_INTERVAL_S if last is None else max(genuine.sent_s - last, 1e-3)
        self._eps_m = filter_step(self._eps_m, desired - gap, dt, cfg.spacing_tau_s)
        self._eps_s = genuine.sent_s

    def emit(self, genuine: Beacon, number: int, now_s: float) -> list[Beacon] | None:
        """What the attacked receiver gets for the sender's genuine beacon ``number`` (its
        beacon counter, which seeds the strategy's draw): the beacons the attack delivers
        instead (none, one, several), or None where it lets the genuine one through (before
        the onset, an intelligent attacker's pass, or no attack at all). ``now_s``: the
        attacker's clock."""
        cfg, status, threat = self.cfg, self.status, self.threat
        status.seen += 1
        last, self._last_seq = self._last_seq, genuine.seq
        if last is not None and genuine.seq > last:
            self._spacings.append(genuine.seq - last)
        threat.observe(genuine)
        if cfg.kind is AttackKind.INTELLIGENT:
            self._estimate(genuine)
        if cfg.kind is AttackKind.NONE:
            return None
        if not self.started:
            if not self.onset.reached(now_s - self.start_s, self.receiver_m):
                return None
            status.onset_s, status.onset_receiver_m = now_s, self.receiver_m
        p = attack_probability(cfg, 0.0 if self._eps_m is None else self._eps_m)
        status.p_attack = p
        if not attacks_this_step(cfg, p, number):
            return None
        if self._interval_s is None:  # the rate as observed: a flood's spacing, the ramp
            steps = self.interval_steps
            threat.interval_s = steps * PAPER_BEACON_INTERVAL_S
            threat.gamma_per_beacon = self._gamma * steps
        out = threat.emit(genuine, number, self.receiver_m)
        status.falsified += 1
        if not out:
            status.suppressed += 1
        if self.speed_ramp:
            status.offset_mps = threat.offset
        else:
            status.offset_mps = out[0].speed_mps - genuine.speed_mps if out else 0.0
        return out
