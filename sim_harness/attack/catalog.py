"""The threat catalog: every misbehaviour of the field as a pure, seeded transformation of
the beacon stream one sender's receivers get.

F2MD's attack types (its names, and its default parameters where it has them) on the
platoon's one route coordinate, plus the attacks that hurt a CACC platoon most (falsified
acceleration, feigned braking, the paper's boiling frog over any field). One
:class:`Threat` per attack and run: the virtual world's link and the live injector
(``platoon-attack``) both hand it each genuine beacon of the attacked sender and get back
the beacons to deliver instead, so an attack is written once. Every draw is
``uniform(seed, counter, STREAM_THREAT)``: the same beacons on every replay.

What an attacker may use is what it can hear: the genuine beacons of every platoon member
(``hear``), the newest of each; nothing of the ground truth.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum

from onboard.core.messages import Beacon
from onboard.core.rng import uniform

STREAM_THREAT = 4  # the catalog's draws (the attacker's P(a) draws are STREAM_ATTACKER)
GHOST_ID_BASE = 1000  # pseudonyms of injected vehicles: 1000 + 16 * sender + slot
VEHICLE_LENGTH_M = 4.0  # of a ghost, as the platoon's vehicles (sim_harness.model.dynamics)


# what an attack does to one attacked genuine beacon: (threat, genuine, its number, where
# the receiver says it is) -> the beacons delivered instead
Transform = Callable[["Threat", Beacon, int, "float | None"], "list[Beacon]"]


class ThreatError(ValueError):
    """An unknown attack, or a parameter it does not take or cannot have."""


class Family(StrEnum):
    F2MD = "f2md"  # F2MD's AttackTypes, its defaults where it has them
    PLATOON = "platoon"  # the attacks on a CACC platoon's own fields


@dataclass(frozen=True, slots=True)
class Param:
    name: str
    default: float | str
    doc: str
    lo: float | None = None  # inclusive bounds of a number
    hi: float | None = None
    choices: tuple[str, ...] = ()  # the values of a text parameter

    def check(self, attack: str, value: object) -> float | str:
        """``value`` as this parameter takes it, or a ThreatError naming what is wrong."""
        if self.choices:
            if value not in self.choices:
                raise ThreatError(f"{attack}: {self.name} must be one of "
                                  f"{', '.join(self.choices)}, not {value!r}")
            return str(value)
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ThreatError(f"{attack}: {self.name} must be a number, not {value!r}") from None
        if not math.isfinite(number):
            raise ThreatError(f"{attack}: {self.name} must be a finite number, not {value!r}")
        if (self.lo is not None and number < self.lo) or (self.hi is not None and number > self.hi):
            raise ThreatError(f"{attack}: {self.name} must be in [{self.lo}, {self.hi}], "
                              f"not {number:g}")
        return number


@dataclass(frozen=True, slots=True)
class ThreatSpec:
    name: str
    family: Family
    summary: str
    veremi_code: int  # VeReMi's attackType (F2MD's AttackTypes; ours from 21 on)
    params: tuple[Param, ...] = ()
    # it injects beacons under pseudonyms of its own: under [auth] it has no key for them
    needs_keys: bool = False
    listens: bool = False  # it uses what it hears of the others (``Threat.hear``)
    floods: bool = False  # it sends several beacons in the sender's interval (a DoS)
    # what it does to each attacked genuine beacon: (threat, genuine, number, receiver_m)
    # -> the beacons delivered instead; and the value it draws once (F2MD's init), if any
    transform: Transform | None = None
    draw_once: Callable[[Threat], float] | None = None

    def resolve(self, given: Mapping[str, object]) -> dict[str, float | str]:
        """Every parameter's value: the given ones checked, the others at their default."""
        known = {p.name: p for p in self.params}
        for name in given:
            if name not in known:
                valid = ", ".join(known) or "none"
                raise ThreatError(f"{self.name} takes no parameter {name!r}; its parameters: "
                                  f"{valid}")
        return {p.name: p.check(self.name, given[p.name]) if p.name in given else p.default
                for p in self.params}


# F2MD's defaults (F2MDParameters.h): the position offset, the speed range and offset, the
# stop probability, the stale buffer, the DoS factor, the replay sequence, the Sybils
_POS_OFFSET = Param("offset_m", 70.0, "the offset's range (F2MD RandomPosOffset)", 0.0, 1e4)
_SPEED_RANGE = Param("speed_max_mps", 40.0, "claimed speeds are drawn in [0, this] (F2MD "
                     "RandomSpeed)", 0.0, 100.0)
_SPEED_OFFSET = Param("offset_mps", 7.0, "the offset's range (F2MD RandomSpeedOffset)",
                      0.0, 100.0)
_AREA = Param("area_m", 5000.0, "claimed positions are drawn along [0, this] of the route "
              "(F2MD draws in its playground)", 1.0, 1e6)
_DOS = Param("factor", 4.0, "beacons sent per genuine interval (F2MD DosMultipleFreq)", 2.0,
             50.0)
_SYBILS = Param("sybils", 5.0, "ghost vehicles (F2MD SybilVehNumber)", 1.0, 15.0)
_REPLAY_SEQ = Param("replay_sequence", 6.0, "beacons replayed under one pseudonym before the "
                    "next (F2MD ReplaySeqNum)", 1.0, 1e4)
_SYBIL_GAP = Param("sybil_gap_m", 2.0, "between the ghosts behind the first (F2MD "
                   "SybilDistanceX)", 0.0, 100.0)


def _spec(name: str, family: Family, code: int, summary: str, *params: Param,
          keys: bool = False, listens: bool = False, floods: bool = False,
          transform: Transform | None = None,
          draw_once: Callable[[Threat], float] | None = None) -> ThreatSpec:
    return ThreatSpec(name, family, summary, code, params, keys, listens, floods,
                      transform, draw_once)


# ------------------------------------------------------------- each attack's transform
# (threat, the genuine beacon, its number, where the receiver says it is) -> what is sent


def _set_position(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(position_m=t.const)]


def _shift_position(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(position_m=b.position_m + t.const)]


def _random_position(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(position_m=t.draw(n, 0) * float(t.p["area_m"]))]


def _random_position_offset(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    offset = (t.draw(n, 0) - 0.5) * float(t.p["offset_m"])
    return [b._replace(position_m=b.position_m + offset)]


def _set_speed(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(speed_mps=t.const)]


def _shift_speed(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(speed_mps=b.speed_mps + t.const)]


def _random_speed(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(speed_mps=t.draw(n, 0) * float(t.p["speed_max_mps"]))]


def _random_speed_offset(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    offset = (t.draw(n, 0) - 0.5) * float(t.p["offset_mps"])
    return [b._replace(speed_mps=b.speed_mps + offset)]


def _eventual_stop(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    if t.stopped is None and t.draw(n, 0) < float(t.p["stop_probability"]):
        t.stopped = b._replace(speed_mps=0.0, accel_mps2=0.0)
    if t.stopped is None:
        return [b]
    return [b._replace(position_m=t.stopped.position_m, speed_mps=0.0, accel_mps2=0.0)]


def _disruptive(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    other = t.random_heard(b.sender_id, n, 0)
    return [b if other is None else _content(b, other)]


def _data_replay(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    other = t.heard.get(t.victim_of(b))
    return [b if other is None else _content(b, other)]


def _stale(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    old = t.own[0] if len(t.own) == t.own.maxlen else b
    return [_content(b, old)]


def _dos(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return t.flood(b, n, None)


def _dos_random(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return t.flood(b, n, "random")


def _dos_disruptive(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return t.flood(b, n, "disruptive")


def _grid_sybil(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b, *t.ghosts(b, n, r)]


def _replay_sybil(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b, *t.replayed_under_pseudonym(b, n)]


def _accel_offset(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(accel_mps2=b.accel_mps2 + float(t.p["offset_mps2"]))]


def _accel_multiply(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    return [b._replace(accel_mps2=b.accel_mps2 * float(t.p["factor"]))]


def _feigned_braking(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    assert t.first_s is not None
    since = b.sent_s - t.first_s
    period = float(t.p["period_s"])
    if period > 0.0:
        since %= period
    if since >= float(t.p["duration_s"]):
        return [b]
    decel = float(t.p["decel_mps2"])
    return [b._replace(speed_mps=max(0.0, b.speed_mps - decel * since), accel_mps2=-decel)]


def _boiling_frog(t: Threat, b: Beacon, n: int, r: float | None) -> list[Beacon]:
    t.offset = boiling_frog_offset(t.attacked, t.gamma_per_beacon, float(t.p["vmax"]))
    field = t.p["field"]
    if field == "speed":
        return [b._replace(speed_mps=b.speed_mps + t.offset)]
    if field == "position":
        return [b._replace(position_m=b.position_m + t.offset)]
    return [b._replace(accel_mps2=b.accel_mps2 + t.offset)]


# the values drawn once (F2MD's init): a constant position or speed, or a constant offset
def _once_position(t: Threat) -> float:
    return t.draw(-1, 0) * float(t.p["area_m"])


def _once_position_offset(t: Threat) -> float:
    return _fifth_to_full(t.draw(-1, 1), float(t.p["offset_m"]))


def _once_speed(t: Threat) -> float:
    return t.draw(-1, 2) * float(t.p["speed_max_mps"])


def _once_speed_offset(t: Threat) -> float:
    return _fifth_to_full(t.draw(-1, 3), float(t.p["offset_mps"]))



F, P = Family.F2MD, Family.PLATOON
CATALOG: dict[str, ThreatSpec] = {s.name: s for s in (
    _spec("ConstPos", F, 1, "a fixed position, drawn once along the route", _AREA,
          transform=_set_position, draw_once=_once_position),
    _spec("ConstPosOffset", F, 2, "the true position plus a fixed offset drawn once in "
          "[offset/5, offset]", _POS_OFFSET,
          transform=_shift_position, draw_once=_once_position_offset),
    _spec("RandomPos", F, 3, "a random position along the route, each beacon", _AREA,
          transform=_random_position),
    _spec("RandomPosOffset", F, 4, "the true position plus a random offset in "
          "[-offset/2, offset/2], each beacon", _POS_OFFSET, transform=_random_position_offset),
    _spec("ConstSpeed", F, 5, "a fixed speed, drawn once in [0, speed_max]", _SPEED_RANGE,
          transform=_set_speed, draw_once=_once_speed),
    _spec("ConstSpeedOffset", F, 6, "the true speed plus a fixed offset drawn once in "
          "[offset/5, offset]", _SPEED_OFFSET,
          transform=_shift_speed, draw_once=_once_speed_offset),
    _spec("RandomSpeed", F, 7, "a random speed in [0, speed_max], each beacon", _SPEED_RANGE,
          transform=_random_speed),
    _spec("RandomSpeedOffset", F, 8, "the true speed plus a random offset in "
          "[-offset/2, offset/2], each beacon", _SPEED_OFFSET, transform=_random_speed_offset),
    _spec("EventualStop", F, 9, "with stop_probability a beacon, it claims to have stopped "
          "where it is, and keeps claiming so",
          Param("stop_probability", 0.05, "per beacon, until it stops (F2MD StopProb)",
                0.0, 1.0), transform=_eventual_stop),
    _spec("Disruptive", F, 10, "each beacon, the newest heard beacon of a random other "
          "vehicle as its own", listens=True, transform=_disruptive),
    _spec("DataReplay", F, 11, "the newest heard beacon of one other vehicle (the one ahead, "
          "or behind the leader) as its own",
          Param("victim", 0.0, "the vehicle whose data it replays (0: the nearest one "
                "ahead, or the one behind the leader)", 0.0, 1000.0), listens=True,
          transform=_data_replay),
    _spec("StaleMessages", F, 12, "its own beacon of `buffer` beacons ago, under a fresh "
          "header (delayed data)",
          Param("buffer", 60.0, "beacons of delay (F2MD StaleMessages_Buffer)", 1.0, 1e5),
          transform=_stale),
    _spec("DoS", F, 13, "genuine beacons at `factor` times the rate", _DOS, floods=True,
          transform=_dos),
    _spec("DoSRandom", F, 14, "beacons of random position and speed at `factor` times the "
          "rate", _DOS, _AREA, _SPEED_RANGE, floods=True, transform=_dos_random),
    _spec("DoSDisruptive", F, 15, "heard beacons of random other vehicles as its own, at "
          "`factor` times the rate", _DOS, listens=True, floods=True, transform=_dos_disruptive),
    _spec("GridSybil", F, 16, "its genuine beacons plus `sybils` ghost vehicles: the first "
          "between it and the vehicle behind, the others behind that",
          _SYBILS, _SYBIL_GAP, keys=True, listens=True, transform=_grid_sybil),
    _spec("DataReplaySybil", F, 17, "its genuine beacons plus another vehicle's data "
          "replayed under a pseudonym changed every replay_sequence beacons", _REPLAY_SEQ,
          keys=True, listens=True, transform=_replay_sybil),
    _spec("DoSRandomSybil", F, 18, "DoSRandom under a new pseudonym each beacon", _DOS, _AREA,
          _SPEED_RANGE, keys=True, floods=True, transform=_dos_random),
    _spec("DoSDisruptiveSybil", F, 19, "DoSDisruptive under a new pseudonym each beacon", _DOS,
          keys=True, listens=True, floods=True, transform=_dos_disruptive),
    _spec("AccelOffset", P, 21, "the true acceleration plus an offset",
          Param("offset_mps2", 2.0, "added to the acceleration field", -20.0, 20.0),
          transform=_accel_offset),
    _spec("AccelMultiply", P, 22, "the true acceleration times a factor (VeReMi NextGen's "
          "acceleration multiplication)",
          Param("factor", 3.0, "the acceleration field's multiplier", -20.0, 20.0),
          transform=_accel_multiply),
    _spec("FeignedBraking", P, 23, "claims hard braking it does not do: the acceleration "
          "field at -decel and the speed falling with it, for duration_s, every period_s",
          Param("decel_mps2", 8.0, "the claimed deceleration (Plexe's emergency braking)",
                0.1, 20.0),
          Param("duration_s", 2.0, "of each feigned brake", 0.01, 1e4),
          Param("period_s", 0.0, "between the starts of feigned brakes (0: once)", 0.0,
                1e5), transform=_feigned_braking),
    _spec("BoilingFrog", P, 24, "the paper's eq. 1: an offset growing by gamma * vmax each "
          "10 ms of falsified beacons, capped at vmax, on one field (greedy or intelligent)",
          Param("field", "speed", "the falsified field", choices=("speed", "position",
                                                                   "accel")),
          Param("gamma", 0.001, "growth per 10 ms of falsified beacons (the paper's)",
                1e-9, 1.0),
          Param("vmax", 10.0 / 3.6, "the cap, in the field's unit: m/s, m or m/s^2 "
                "(the paper's 10 km/h on speed)", 1e-6, 1e4), transform=_boiling_frog),
)}
del F, P

# the sets every listing, the injector and the matrix read, derived from the entries
DOS_ATTACKS = frozenset(name for name, s in CATALOG.items() if s.floods)
# the attacks that inject beacons under pseudonyms of their own (not the sender's identity)
SYBIL_ATTACKS = frozenset(name for name, s in CATALOG.items() if s.needs_keys)
# the attacks that use what they hear of the others (replays, and the ghost placed by the
# receiver's position)
LISTENING = frozenset(name for name, s in CATALOG.items() if s.listens)
# VeReMi's attackType of each attack (0 is genuine; F2MD's 20 is its MAStress)
ATTACK_CODES: dict[str, int] = {name: s.veremi_code for name, s in CATALOG.items()}


def threat_spec(name: str) -> ThreatSpec:
    spec = CATALOG.get(name)
    if spec is None:
        lowered = {n.lower(): s for n, s in CATALOG.items()}
        spec = lowered.get(name.lower().replace("-", "").replace("_", ""))
    if spec is None:
        raise ThreatError(f"unknown attack {name!r}; the catalog (platoon-sim attacks): "
                          f"{', '.join(CATALOG)}")
    return spec


def parse_params(items: list[str] | tuple[str, ...]) -> dict[str, str]:
    """``KEY=VALUE`` items (the CLI's ``--attack-param``) as a mapping, refusing the rest."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ThreatError(f"attack parameter {item!r} is not KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def boiling_frog_offset(steps_attacked: int, gamma: float, vmax: float) -> float:
    """Eq. 1 with ``min``: the offset grows by gamma * vmax a step and is capped at vmax."""
    return min(steps_attacked * gamma * vmax, vmax)


# ------------------------------------------------------------------------ the transformation


class Threat:
    """One attack on one sender's beacons, for one run: ``emit`` gives what the attacked
    receivers get in place of each genuine beacon (none, the genuine one, a falsified one,
    several), by its catalog entry's transform; ``hear`` takes in what the attacker hears of
    the other vehicles.

    ``gamma_per_beacon``: the boiling frog's growth per falsified beacon at this radio's
    rate (gamma * interval / 10 ms), so the ramp takes the paper's time at any rate.
    """

    def __init__(self, spec: ThreatSpec, params: Mapping[str, float | str], seed: int,
                 interval_s: float, gamma_per_beacon: float | None = None) -> None:
        if spec.transform is None:
            raise ThreatError(f"attack {spec.name!r} has no transformation")
        self.spec, self.name = spec, spec.name
        self.p = dict(params)
        self.seed = seed
        self.interval_s = interval_s
        self.heard: dict[int, Beacon] = {}  # the newest genuine beacon of each other vehicle
        self.attacked = 0  # beacons falsified so far (eq. 1's step count)
        self.offset = 0.0  # the boiling frog's current offset
        self.injected = 0  # beacons it sent that the sender would not have
        # its own genuine beacons of the last ``buffer`` (the stale attack's delay)
        self.own: deque[Beacon] = deque(maxlen=int(self.p.get("buffer", 0)) + 1)
        self.stopped: Beacon | None = None  # where the eventual stop claims to have stopped
        self.first_s: float | None = None  # the first attacked beacon's time
        self.gamma_per_beacon = float(self.p.get("gamma", 0.0)) if gamma_per_beacon is None \
            else gamma_per_beacon
        self._victim: int | None = None
        # the value drawn once (F2MD's init): a constant position, speed or offset
        self.const = 0.0 if spec.draw_once is None else spec.draw_once(self)

    @property
    def listens(self) -> bool:
        """Whether it needs the other vehicles' beacons (``hear``)."""
        return self.spec.listens

    def draw(self, number: int, slot: int) -> float:
        """The attack's seeded draw for beacon ``number`` (-1: at its start) and ``slot``."""
        return uniform(self.seed, (number + 1) * 64 + slot, STREAM_THREAT)

    def hear(self, beacon: Beacon) -> None:
        """A genuine beacon of another vehicle, heard from the air."""
        self.heard[beacon.sender_id] = beacon

    def observe(self, own: Beacon) -> None:
        """The sender's own genuine beacon, whether or not this one is attacked (the stale
        buffer fills before the onset)."""
        if self.own.maxlen is not None and self.own.maxlen > 1:
            self.own.append(own)

    def emit(self, genuine: Beacon, number: int, receiver_m: float | None = None
             ) -> list[Beacon]:
        """The beacons the attacked receivers get for the sender's beacon ``number`` (its
        sequence number already set), from the onset on and when the strategy attacks it.
        ``receiver_m``: where the attacked receiver says it is (its own beacon, heard), for
        the ghost between the sender and it."""
        if self.first_s is None:
            self.first_s = genuine.sent_s
        self.attacked += 1
        transform = self.spec.transform
        assert transform is not None
        return transform(self, genuine, number, receiver_m)

    def victim_of(self, genuine: Beacon) -> int:
        """The vehicle whose data a replay takes: the one configured, else the nearest ahead
        (or the one behind the leader)."""
        if self._victim is None:
            chosen = int(self.p.get("victim", 0.0))
            sender = genuine.sender_id
            self._victim = chosen if chosen else (sender - 1 if sender > 1 else sender + 1)
        return self._victim

    def random_heard(self, sender: int, number: int, slot: int) -> Beacon | None:
        """The newest heard beacon of a random other vehicle (None: nothing heard yet)."""
        others = sorted(vid for vid in self.heard if vid != sender)
        if not others:
            return None
        return self.heard[others[int(self.draw(number, slot) * len(others))]]

    def flood(self, genuine: Beacon, number: int, content: str | None) -> list[Beacon]:
        """``factor`` beacons in the sender's interval, the last at the genuine one's time;
        sequence numbers ``seq * factor + j`` stay increasing across the onset. ``content``:
        the genuine data (None), random positions and speeds, or heard data of others
        (``disruptive``); an attack with pseudonyms of its own sends each under a new one
        beside its genuine beacon."""
        p, sybil = self.p, self.spec.needs_keys
        m = int(p["factor"])
        out: list[Beacon] = []
        for j in range(m):
            t = genuine.sent_s - self.interval_s * (m - 1 - j) / m
            b = genuine._replace(seq=genuine.seq * m + j, sent_s=t)
            if content == "random":
                b = b._replace(position_m=self.draw(number, 2 * j) * float(p["area_m"]),
                               speed_mps=self.draw(number, 2 * j + 1)
                               * float(p["speed_max_mps"]))
            elif content == "disruptive":
                other = self.random_heard(genuine.sender_id, number, j)
                if other is not None:
                    b = _content(b, other)
            if sybil:  # a new pseudonym each beacon
                b = b._replace(sender_id=self.pseudonym(genuine.sender_id, number * m + j),
                               seq=number * m + j + 1)
            out.append(b)
        self.injected += m if sybil else m - 1
        if sybil:
            out.insert(0, genuine)  # its own identity keeps beaconing honestly
        return out

    def pseudonym(self, sender: int, k: int) -> int:
        return GHOST_ID_BASE + 16 * sender + k % 16

    def replayed_under_pseudonym(self, genuine: Beacon, number: int) -> list[Beacon]:
        """Another vehicle's data replayed under a pseudonym changed every
        ``replay_sequence`` beacons (none before anything is heard)."""
        other = self.heard.get(self.victim_of(genuine))
        if other is None:
            return []
        k = number // int(self.p["replay_sequence"])
        self.injected += 1
        return [_content(genuine, other)._replace(
            sender_id=self.pseudonym(genuine.sender_id, k), seq=number + 1)]

    def ghosts(self, genuine: Beacon, number: int, receiver_m: float | None
               ) -> list[Beacon]:
        """``sybils`` ghost vehicles behind the sender, the first between it and the
        receiver."""
        p = self.p
        n = int(p["sybils"])
        length, spacing = VEHICLE_LENGTH_M, VEHICLE_LENGTH_M + float(p["sybil_gap_m"])
        # the first ghost centred in the gap to the vehicle behind, as the attacker hears it
        # (at a CACC gap of 2 m it overlaps both: a ghost need not be physical)
        rear = genuine.position_m - length
        behind = receiver_m if receiver_m is not None else rear - 2.0 * length
        first = (rear + behind + length) / 2.0
        ghosts = []
        for j in range(n):
            jitter = self.draw(number, j) - 0.5  # F2MD's +-0.5 m
            ghosts.append(genuine._replace(sender_id=self.pseudonym(genuine.sender_id, j),
                                           position_m=first - j * spacing + jitter))
        self.injected += n
        return ghosts


def _fifth_to_full(u: float, full: float) -> float:
    """F2MD's constant offsets: uniform in [full / 5, full]."""
    return full / 5.0 + u * (full - full / 5.0)


def _content(header: Beacon, data: Beacon) -> Beacon:
    """``data``'s position, speed and acceleration under ``header``'s identity, sequence
    number and time: what a replay with a fresh header claims."""
    return header._replace(position_m=data.position_m, speed_mps=data.speed_mps,
                           accel_mps2=data.accel_mps2)


def make_threat(name: str, params: Mapping[str, object], seed: int, interval_s: float,
                gamma_per_beacon: float | None = None) -> Threat:
    spec = threat_spec(name)
    return Threat(spec, spec.resolve(params), seed, interval_s, gamma_per_beacon)
