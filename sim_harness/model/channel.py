"""The V2V channel: when each vehicle beacons, which beacons reach which receiver, and when.

One model for the virtual world and the live radio medium alike. Every draw is a function
of the seed, the sender, the receiver and the beacon's number (a counter-based hash, not a
stream), so both worlds lose, delay and jam exactly the same beacons of a seeded run
whatever order they ask in; the one state kept, the Gilbert-Elliott chain of a link, is
advanced beacon number by beacon number from the link's own draws.

Layers, each optional:

- timing: a beacon every ``beacon_interval_s`` per sender (``desynchronised``: the first at
  a seeded offset within the interval), delivered after the access delay (AIFS plus a uniform
  backoff of ``0..cw_slots`` slots) and the frame's airtime at ``bitrate_bps``;
- path loss (``path_loss = true``): log-distance path loss from the carrier frequency and
  the exponent (Friis at exponent 2, as Plexe's example), received power against the noise
  floor plus any jammer's received power, and the NIST error-rate model's packet error for
  802.11p at 6 Mbps (QPSK, rate-1/2 convolutional code) at that SINR;
- random loss on top: ``none``, ``bernoulli`` (``p_loss``) or ``gilbert_elliott`` (good and
  bad states, their transition probabilities and their loss probabilities);
- a jammer: a transmitter at ``jammer_position_m`` along the route with its power, on
  between ``jammer_on_s`` and ``jammer_off_s``.

Profiles: ``ideal`` (every beacon, every step, no delay: the paper's radio and the default
of S1-S3), ``plexe`` (Plexe's platooning example: 10 Hz, 200 bytes, 6 Mbps, free space at
5.89 GHz, 100 mW, -95 dBm), ``lossy`` (plexe and Bernoulli 0.1), ``bursty`` (plexe and a
Gilbert-Elliott chain losing 1 in 10 on average in bursts of about 4), ``jammed`` (plexe and
a 23 dBm jammer beside the route from 30 s to 60 s).
"""

from __future__ import annotations

import dataclasses
import hashlib
import heapq
import math
import struct
from dataclasses import dataclass, field, replace
from enum import Enum, StrEnum
from typing import Any

SPEED_OF_LIGHT_MPS = 299_792_458.0

# 802.11p in a 10 MHz channel (IEEE 802.11-2016, clause 17, half-clocked OFDM)
SLOT_S = 13e-6
SIFS_S = 32e-6
SYMBOL_S = 8e-6
PREAMBLE_S = 40e-6  # PLCP preamble (32 us) and SIGNAL field (8 us)
MAC_OVERHEAD_BYTES = 28  # MAC header (24) and FCS (4)
SERVICE_TAIL_BITS = 22  # SERVICE (16) and tail (6)


class ChannelError(ValueError):
    """A channel parameter that cannot be: the message names it."""


class LossModel(StrEnum):
    NONE = "none"
    BERNOULLI = "bernoulli"
    GILBERT_ELLIOTT = "gilbert_elliott"


@dataclass(frozen=True, slots=True)
class ChannelConfig:
    beacon_interval_s: float = 0.01
    desynchronised: bool = False  # each sender's first beacon at a seeded offset in [0, interval)
    payload_bytes: int = 200
    bitrate_bps: float = 6e6
    aifsn: int = 6  # AC_BE: AIFS = SIFS + 6 slots = 110 us
    cw_slots: int = 0  # a uniform backoff of 0..cw_slots slots (AC_BE's CWmin is 15)
    delay: bool = False  # False: a beacon arrives in the step it is sent (the ideal radio)
    path_loss: bool = False
    path_loss_exponent: float = 2.0
    carrier_hz: float = 5.89e9
    tx_power_dbm: float = 20.0
    noise_floor_dbm: float = -95.0
    loss: LossModel = LossModel.NONE
    p_loss: float = 0.0
    p_good_to_bad: float = 0.0
    p_bad_to_good: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0
    jammer: bool = False
    jammer_position_m: float = 0.0
    jammer_offset_m: float = 5.0  # its distance from the lane
    jammer_power_dbm: float = 23.0
    jammer_on_s: float = 0.0
    jammer_off_s: float = math.inf

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and math.isnan(value):
                raise ChannelError(f"channel.{f.name} = nan: must be a number")
        positive = ("beacon_interval_s", "bitrate_bps", "carrier_hz", "path_loss_exponent")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ChannelError(f"channel.{name} = {value!r}: must be positive and finite")
        for name in ("p_loss", "p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ChannelError(f"channel.{name} = {value!r}: a probability, in [0, 1]")
        for name in ("payload_bytes", "aifsn", "cw_slots"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ChannelError(f"channel.{name} = {value!r}: a whole number >= 0")
        for name in ("tx_power_dbm", "noise_floor_dbm", "jammer_power_dbm",
                     "jammer_position_m", "jammer_offset_m", "jammer_on_s"):
            if not math.isfinite(getattr(self, name)):
                raise ChannelError(f"channel.{name} = {getattr(self, name)!r}: must be finite")
        if self.jammer_off_s < self.jammer_on_s:
            raise ChannelError(f"channel.jammer_off_s = {self.jammer_off_s!r}: before "
                               f"jammer_on_s = {self.jammer_on_s!r}")
        if self.loss is LossModel.GILBERT_ELLIOTT and self.p_bad_to_good == 0.0 \
                and self.p_good_to_bad > 0.0:
            raise ChannelError("channel.p_bad_to_good = 0: the bad state would never end")

    def check_period(self, period_s: float) -> None:
        """Refuses a beacon interval shorter than the world's step (one beacon a step at most)."""
        if self.beacon_interval_s < period_s - 1e-12:
            raise ChannelError(f"channel.beacon_interval_s = {self.beacon_interval_s}: "
                               f"shorter than the step of {period_s} s")

    @property
    def airtime_s(self) -> float:
        """The frame's time on air: preamble, SIGNAL, then whole OFDM symbols."""
        bits = SERVICE_TAIL_BITS + 8 * (self.payload_bytes + MAC_OVERHEAD_BYTES)
        per_symbol = self.bitrate_bps * SYMBOL_S
        return PREAMBLE_S + math.ceil(bits / per_symbol) * SYMBOL_S


PLEXE = ChannelConfig(beacon_interval_s=0.1, desynchronised=True, cw_slots=15, delay=True,
                      path_loss=True)
PROFILES: dict[str, ChannelConfig] = {
    "ideal": ChannelConfig(),
    "plexe": PLEXE,
    "lossy": replace(PLEXE, loss=LossModel.BERNOULLI, p_loss=0.1),
    # the bad state a share 0.0385 / (0.0385 + 0.3) = 0.114 of the time, 1 / 0.3 = 3.3
    # beacons at a stretch; loss in the long run 0.114 * 0.8 + 0.886 * 0.01 = 0.10
    "bursty": replace(PLEXE, loss=LossModel.GILBERT_ELLIOTT, p_good_to_bad=0.0385,
                      p_bad_to_good=0.3, loss_good=0.01, loss_bad=0.8),
    "jammed": replace(PLEXE, jammer=True, jammer_position_m=700.0, jammer_on_s=30.0,
                      jammer_off_s=60.0),
}


def channel_config(spec: str | dict[str, Any] | ChannelConfig) -> ChannelConfig:
    """A profile by name, or a table: ``profile`` (default ideal) and overrides by field."""
    if isinstance(spec, ChannelConfig):
        return spec
    if isinstance(spec, str):
        if spec not in PROFILES:
            raise ChannelError(f"unknown channel profile {spec!r}; known: "
                               f"{', '.join(PROFILES)}")
        return PROFILES[spec]
    table = dict(spec)
    base = channel_config(str(table.pop("profile", "ideal")))
    names = {f.name: f for f in dataclasses.fields(ChannelConfig)}
    changes: dict[str, Any] = {}
    for key, value in table.items():
        if key not in names:
            raise ChannelError(f"unknown channel parameter {key!r}; known: "
                               f"{', '.join(sorted(names))}")
        current = getattr(base, key)
        if isinstance(current, Enum):
            try:
                value = type(current)(value)
            except ValueError:
                raise ChannelError(f"channel.{key} = {value!r}: one of "
                                   f"{', '.join(m.value for m in type(current))}") from None
        elif isinstance(current, bool):
            if not isinstance(value, bool):
                raise ChannelError(f"channel.{key} = {value!r}: true or false")
        elif isinstance(current, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ChannelError(f"channel.{key} = {value!r}: a whole number")
        elif isinstance(current, float):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ChannelError(f"channel.{key} = {value!r}: a number")
            value = float(value)
        changes[key] = value
    return replace(base, **changes)


# -- draws ------------------------------------------------------------------------------

_OFFSET, _BACKOFF, _LOSS, _CHAIN, _PER = range(5)


def uniform(seed: int, sender: int, receiver: int, number: int, stream: int) -> float:
    """A uniform draw in [0, 1) that depends on nothing but its five arguments."""
    digest = hashlib.blake2b(struct.pack("<qqqqq", seed, sender, receiver, number, stream),
                             digest_size=8).digest()
    return int.from_bytes(digest, "little") / 2.0**64


# -- the physical layer -----------------------------------------------------------------

def received_dbm(cfg: ChannelConfig, distance_m: float, power_dbm: float) -> float:
    """Log-distance path loss from a reference of 1 m (free space, Friis, below that)."""
    wavelength = SPEED_OF_LIGHT_MPS / cfg.carrier_hz
    d = max(distance_m, 1.0)
    return (power_dbm + 20.0 * math.log10(wavelength / (4.0 * math.pi))
            - 10.0 * cfg.path_loss_exponent * math.log10(d))


# rate-1/2 K=7 convolutional code (133, 171): the number of bit errors of the error events
# at free distance 10..16 (the NIST error-rate model's coefficients)
_BETA_HALF = ((10, 36.0), (11, 0.0), (12, 211.0), (13, 0.0), (14, 1404.0), (15, 0.0),
              (16, 11633.0))


def _pairwise(p: float, d: int) -> float:
    """Hard-decision Viterbi: the chance that d coded bits decode to the wrong path."""
    total = 0.0
    if d % 2:
        for k in range((d + 1) // 2, d + 1):
            total += math.comb(d, k) * p**k * (1 - p) ** (d - k)
    else:
        half = d // 2
        total += 0.5 * math.comb(d, half) * p**half * (1 - p) ** half
        for k in range(half + 1, d + 1):
            total += math.comb(d, k) * p**k * (1 - p) ** (d - k)
    return total


# At and above this SINR the model's packet error is 0.0 in double precision (1e-12 at
# 11 dB for a 200-byte beacon): the sums are skipped. Free space at 20 dBm, -95 dBm, stays
# above it to ~570 m, so a platoon's own links never pay for them without a jammer.
SINR_ERROR_FREE_DB = 12.0


def packet_error(sinr_db: float, payload_bytes: int) -> float:
    """The NIST error-rate model's packet error for QPSK at code rate 1/2 (802.11p at 6 Mbps
    in 10 MHz): the uncoded QPSK bit error at this SINR, its union bound through the code,
    and a frame of the payload and MAC overhead that must arrive without one."""
    if sinr_db >= SINR_ERROR_FREE_DB:
        return 0.0
    snr = 10.0 ** (sinr_db / 10.0)
    p = 0.5 * math.erfc(math.sqrt(snr / 2.0))
    pe = min(1.0, sum(beta * _pairwise(p, d) for d, beta in _BETA_HALF))
    bits = 8 * (payload_bytes + MAC_OVERHEAD_BYTES)
    return 1.0 - (1.0 - pe) ** bits


def sinr_db(cfg: ChannelConfig, distance_m: float, t_s: float,
            receiver_position_m: float | None = None) -> float:
    signal = received_dbm(cfg, distance_m, cfg.tx_power_dbm)
    noise_mw = 10.0 ** (cfg.noise_floor_dbm / 10.0)
    if jamming(cfg, t_s) and receiver_position_m is not None:
        gap = math.hypot(receiver_position_m - cfg.jammer_position_m, cfg.jammer_offset_m)
        noise_mw += 10.0 ** (received_dbm(cfg, gap, cfg.jammer_power_dbm) / 10.0)
    return signal - 10.0 * math.log10(noise_mw)


def jamming(cfg: ChannelConfig, t_s: float) -> bool:
    return cfg.jammer and cfg.jammer_on_s <= t_s < cfg.jammer_off_s


# -- the channel of a run ---------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Delivery:
    delivered: bool
    delay_s: float
    cause: str  # "ok", or why it was lost: "loss", "burst", "sinr", "jammed"


@dataclass(slots=True)
class _Chain:
    number: int = -1
    bad: bool = False


@dataclass
class Channel:
    """The channel of one seeded run: beacon times per sender and each beacon's fate on
    each link."""

    cfg: ChannelConfig
    seed: int
    _chains: dict[tuple[int, int], _Chain] = field(default_factory=dict, repr=False)

    def offset_s(self, sender: int) -> float:
        if not self.cfg.desynchronised:
            return 0.0
        return uniform(self.seed, sender, 0, 0, _OFFSET) * self.cfg.beacon_interval_s

    def beacons_in(self, sender: int, t0_s: float, t1_s: float) -> list[tuple[int, float]]:
        """The beacons ``sender`` sends in [t0, t1): their numbers and times."""
        interval, offset = self.cfg.beacon_interval_s, self.offset_s(sender)
        first = max(0, math.ceil((t0_s - offset) / interval - 1e-9))
        out = []
        n = first
        while (t := offset + n * interval) < t1_s - 1e-12:
            if t >= t0_s - 1e-12:
                out.append((n, t))
            n += 1
        return out

    def transmit(self, sender: int, receiver: int, number: int, t_s: float,
                 distance_m: float, receiver_position_m: float | None = None) -> Delivery:
        """Beacon ``number`` of ``sender``, sent at ``t_s`` over ``distance_m``: whether
        ``receiver`` gets it and after how long."""
        cfg, seed = self.cfg, self.seed
        delay = 0.0
        if cfg.delay:
            backoff = math.floor(uniform(seed, sender, receiver, number, _BACKOFF)
                                 * (cfg.cw_slots + 1))
            delay = SIFS_S + (cfg.aifsn + backoff) * SLOT_S + cfg.airtime_s
        if cfg.path_loss:
            per = packet_error(sinr_db(cfg, distance_m, t_s, receiver_position_m),
                               cfg.payload_bytes)
            if uniform(seed, sender, receiver, number, _PER) < per:
                return Delivery(False, delay, "jammed" if jamming(cfg, t_s) else "sinr")
        if cfg.loss is LossModel.BERNOULLI:
            if uniform(seed, sender, receiver, number, _LOSS) < cfg.p_loss:
                return Delivery(False, delay, "loss")
        elif cfg.loss is LossModel.GILBERT_ELLIOTT:
            bad = self._bad(sender, receiver, number)
            if uniform(seed, sender, receiver, number, _LOSS) < (cfg.loss_bad if bad
                                                                 else cfg.loss_good):
                return Delivery(False, delay, "burst" if bad else "loss")
        return Delivery(True, delay, "ok")

    def _bad(self, sender: int, receiver: int, number: int) -> bool:
        """The link's Gilbert-Elliott state at beacon ``number`` (good before beacon 0),
        stepped through every beacon number up to it."""
        chain = self._chains.setdefault((sender, receiver), _Chain())
        if number < chain.number:  # asked again for an earlier beacon: replay from the start
            chain.number, chain.bad = -1, False
        while chain.number < number:
            chain.number += 1
            u = uniform(self.seed, sender, receiver, chain.number, _CHAIN)
            chain.bad = (u >= self.cfg.p_bad_to_good) if chain.bad else \
                (u < self.cfg.p_good_to_bad)
        return chain.bad


def stationary_loss(cfg: ChannelConfig) -> float:
    """The long-run share of beacons the random-loss layer drops (path loss aside)."""
    if cfg.loss is LossModel.BERNOULLI:
        return cfg.p_loss
    if cfg.loss is LossModel.GILBERT_ELLIOTT:
        if cfg.p_good_to_bad == 0.0:
            return cfg.loss_good
        bad = cfg.p_good_to_bad / (cfg.p_good_to_bad + cfg.p_bad_to_good)
        return bad * cfg.loss_bad + (1 - bad) * cfg.loss_good
    return 0.0


# -- the air of a run: who beacons in a step, and each beacon's fate on each link ------

@dataclass(frozen=True, slots=True)
class Fate:
    """One beacon on one link: whether it arrives, and when (scenario time)."""

    sender: int
    receiver: int
    number: int  # the sender's beacon count, from 0
    sent_s: float
    delivered: bool
    arrive_s: float
    cause: str  # "ok" or why it was lost (see :class:`Delivery`)


class Air:
    """The channel of one run on the world's step grid, the same for the virtual world and
    the live radio medium: in step ``k`` (time ``k * dt``) a sender puts on air the beacons
    whose times fall in ``[k dt, (k+1) dt)`` (at most one: the interval is at least a step),
    carrying its state of that step and sent at the step's time; each is delivered to each
    of its receivers ``delay`` later or lost. A receiver takes in a beacon at the first step
    at or after its arrival: with the delays of 802.11p (well under a step) that is the next
    step; on the ideal radio, the same step.

    ``links``: sender -> the receivers that listen to it."""

    def __init__(self, cfg: ChannelConfig, seed: int, links: dict[int, tuple[int, ...]],
                 dt_s: float) -> None:
        cfg.check_period(dt_s)
        self.cfg = cfg
        self.channel = Channel(cfg, seed)
        self.links = {s: tuple(rs) for s, rs in links.items()}
        self.dt_s = dt_s
        # the ideal radio: every sender, every step, every beacon at once
        self.every_step = (abs(cfg.beacon_interval_s - dt_s) < 1e-12
                           and not cfg.desynchronised and not cfg.delay
                           and not cfg.path_loss and not cfg.jammer
                           and cfg.loss is LossModel.NONE)
        self._offsets = {s: self.channel.offset_s(s) for s in self.links}
        # each sender's next beacon: (step, number), so a step costs a comparison
        self._next: dict[int, tuple[int, int]] = {}

    def sending(self, sender: int, k: int) -> int | None:
        """:meth:`beacon_number`, for steps asked in increasing order (each world's loop):
        the sender's next beacon step is kept, so most steps cost one comparison."""
        if self.every_step:
            return k
        step, number = self._next.get(sender, (-1, -1))
        if k > step:  # the first call, or steps skipped: find the next beacon from k on
            n = max(0, math.ceil((k * self.dt_s - self._offsets.get(sender, 0.0))
                                 / self.cfg.beacon_interval_s - 1e-9))
            step, number = self._step_of(sender, n)
            if step < k:  # rounding at a step's edge
                step, number = self._step_of(sender, n + 1)
            self._next[sender] = (step, number)
        if k < step:
            return None
        self._next[sender] = self._step_of(sender, number + 1)
        return number

    def _guess(self, sender: int, number: int) -> int:
        t = self._offsets.get(sender, 0.0) + number * self.cfg.beacon_interval_s
        return math.floor(t / self.dt_s)

    def _step_of(self, sender: int, number: int) -> tuple[int, int]:
        """(the step beacon ``number`` is sent in, number), as :meth:`beacon_number` has it."""
        guess = self._guess(sender, number)
        for k in (guess, guess + 1, guess - 1):
            if k >= 0 and self.beacon_number(sender, k) == number:
                return k, number
        raise AssertionError(f"beacon {number} of sender {sender} falls in no step")

    def beacon_number(self, sender: int, k: int) -> int | None:
        """The number of the beacon ``sender`` sends in step ``k``, or None: none this step."""
        if self.every_step:
            return k
        t0, t1 = k * self.dt_s, (k + 1) * self.dt_s
        interval, offset = self.cfg.beacon_interval_s, self._offsets.get(sender, 0.0)
        n = max(0, math.ceil((t0 - offset) / interval - 1e-9))
        t = offset + n * interval
        return n if t0 - 1e-12 <= t < t1 - 1e-12 else None

    def fates(self, sender: int, number: int, k: int, position_m: dict[int, float] | list[float]
              ) -> list[Fate]:
        """Beacon ``number`` of ``sender``, sent in step ``k``, on each of its links;
        ``position_m``: each vehicle's front position by id (a list: index = id - 1)."""
        t = k * self.dt_s
        receivers = self.links.get(sender, ())
        if self.every_step:
            return [Fate(sender, r, number, t, True, t, "ok") for r in receivers]
        pos = (position_m.__getitem__ if isinstance(position_m, dict)
               else lambda vid: position_m[vid - 1])
        out = []
        for r in receivers:
            xr = pos(r)
            d = self.channel.transmit(sender, r, number, t, abs(pos(sender) - xr), xr)
            out.append(Fate(sender, r, number, t, d.delivered, t + d.delay_s, d.cause))
        return out

    def due_step(self, arrive_s: float) -> int:
        """The first step at or after a beacon's arrival."""
        return math.ceil(arrive_s / self.dt_s - 1e-9)


class InFlight:
    """Beacons on their way, released at the step they arrive (both worlds keep one)."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, int, int, Any]] = []
        self._count = 0

    def push(self, due_step: int, sender: int, receiver: int, item: Any) -> None:
        self._count += 1
        heapq.heappush(self._heap, (due_step, self._count, sender, receiver, item))

    def due(self, k: int) -> list[tuple[int, int, Any]]:
        """(sender, receiver, item) of every beacon due by step ``k``, in the order sent."""
        heap, out = self._heap, []
        while heap and heap[0][0] <= k:
            _, _, s, r, item = heapq.heappop(heap)
            out.append((s, r, item))
        return out

    def __len__(self) -> int:
        return len(self._heap)
