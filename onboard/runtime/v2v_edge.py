"""The V2V edge: beacons of the predecessor and the leader from zenoh, drained from bounded
rings in the loop (the zenoh callback thread only enqueues; nothing is decoded there)."""

from __future__ import annotations

import logging
from collections import deque
from typing import Any, Protocol

from onboard.core.messages import Beacon, Reject
from onboard.runtime.beacon_wire import (
    BeaconAuthError,
    BeaconFormatError,
    KeyFileError,
    Verifier,
    decode_beacon,
)
from onboard.runtime.ratelog import RateLimitedLog
from onboard.runtime.zenoh_config import ZenohConfig, open_session

log = logging.getLogger(__name__)

# Where a sender's beacons are heard. A car hears the sender's own key; a rig with a
# simulated radio medium (sim_harness.live) delivers to one key per receiver instead.
DEFAULT_BEACON_KEY = "platoon/{platoon}/v2v/{sender}"
_FIELDS = ("platoon", "sender", "receiver")


class BeaconKeyError(ValueError):
    pass


def check_beacon_key(template: str) -> str:
    """The template must name ``{sender}`` and may name ``{platoon}`` and ``{receiver}``."""
    import string

    try:
        names = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
    except ValueError as err:
        raise BeaconKeyError(f"beacon key {template!r}: {err}") from None
    if "sender" not in names or not names <= set(_FIELDS):
        raise BeaconKeyError(f"beacon key {template!r} must contain {{sender}} and only "
                             "{platoon}, {sender} and {receiver}")
    if any(c in template for c in "*$?#") or template.startswith("/") or template.endswith("/"):
        raise BeaconKeyError(f"beacon key {template!r} is not one zenoh key expression")
    return template


def beacon_key(platoon_id: int, sender_id: int, receiver_id: int = 0,
               template: str = DEFAULT_BEACON_KEY) -> str:
    return template.format(platoon=platoon_id, sender=sender_id, receiver=receiver_id)


def decode_payloads(payloads: list[bytes], keys: Verifier,
                    log: RateLimitedLog | None = None,
                    senders: list[int | None] | None = None,
                    kept: dict[int, deque[bytes]] | None = None
                    ) -> tuple[list[Beacon], list[Reject]]:
    """Each payload becomes a beacon or exactly one reject (the edge's half of validity).
    ``senders``: per payload, the sender its key expression names (None: not known); a
    beacon that claims another is refused (BEACON_WRONG_KEY): a member may publish only on
    its own key, and the key, not the claim, is what a router's access control checks."""
    beacons: list[Beacon] = []
    rejects: list[Reject] = []
    for k, payload in enumerate(payloads):
        try:
            beacon = decode_beacon(payload, keys)
            want = None if senders is None else senders[k]
            if want is not None and beacon.sender_id != want:
                rejects.append(Reject.BEACON_WRONG_KEY)
                if log is not None:
                    log.warning("wrong-key", "beacon claiming sender %d on sender %d's key "
                                "rejected", beacon.sender_id, want)
                continue
            beacons.append(beacon)
            if kept is not None and beacon.sender_id in kept:
                kept[beacon.sender_id].append(payload)  # as it came: evidence for reports
        except BeaconAuthError as err:
            rejects.append(Reject.BEACON_UNAUTHENTICATED)
            if log is not None:
                log.warning("auth", "beacon rejected: %s", err)
        except BeaconFormatError as err:
            rejects.append(Reject.BEACON_MALFORMED)
            if log is not None:
                log.warning("malformed", "beacon rejected: %s", err)
    return beacons, rejects


class PayloadSource(Protocol):
    """Where a V2V edge's payloads come from: every payload received since the last take,
    each with the sender its key expression names (None where it has no such key)."""

    def take(self) -> list[tuple[int | None, bytes]]: ...

    def close(self) -> None: ...


class ZenohBeacons:
    """Beacons heard on zenoh, one bounded ring per sender's key, pulled with try_recv (the
    zenoh callback thread only enqueues)."""

    def __init__(self, cfg: ZenohConfig, keys: list[str], ring_size: int = 64,
                 senders: list[int | None] | None = None) -> None:
        """``senders``: the sender each key names, in the order of ``keys``."""
        import zenoh

        self.keys = keys
        self.senders = senders or [None] * len(keys)
        self.session = open_session(cfg)
        self._subscribers = [self.session.declare_subscriber(
            key, zenoh.handlers.RingChannel(ring_size)) for key in keys]

    def take(self) -> list[tuple[int | None, bytes]]:
        payloads: list[tuple[int | None, bytes]] = []
        for sender, sub in zip(self.senders, self._subscribers, strict=True):
            while (sample := sub.try_recv()) is not None:
                payloads.append((sender, sample.payload.to_bytes()))
        return payloads

    def close(self) -> None:
        try:
            for sub in self._subscribers:
                sub.undeclare()
        finally:
            self.session.close()


class QueuedPayloads:
    """A payload source fed by hand: tests, the fuzz rig and in-process rigs put payloads,
    the edge takes them as it would from zenoh."""

    def __init__(self) -> None:
        self._queue: deque[tuple[int | None, bytes]] = deque()

    def put(self, payload: bytes, sender: int | None = None) -> None:
        """``sender``: the sender of the key it came on, where there is one."""
        self._queue.append((sender, payload))

    def take(self) -> list[tuple[int | None, bytes]]:
        payloads = list(self._queue)
        self._queue.clear()
        return payloads

    def close(self) -> None:
        self._queue.clear()


class V2VEdge:
    """Payloads in, beacons or counted rejects out (the edge's half of validity)."""

    def __init__(self, source: PayloadSource, beacon_keys: Verifier = None) -> None:
        """``beacon_keys``: HMAC keys by sender, a certificate trust store, or None."""
        self.source = source
        self.beacon_keys = beacon_keys
        self._log = RateLimitedLog(log)
        self.last_payloads: list[bytes] = []
        self._last_senders: list[int | None] = []
        # each sender's last decoded beacons as they came on the wire (misbehaviour
        # reports carry them as evidence); senders are added by keep_recent
        self.recent: dict[int, deque[bytes]] = {}

    def keep_recent(self, sender: int, n: int = 5) -> None:
        self.recent[sender] = deque(maxlen=n)

    @classmethod
    def over_zenoh(cls, cfg: ZenohConfig, platoon_id: int, senders: tuple[int, ...],
                   ring_size: int = 64, receiver_id: int = 0,
                   key_template: str = DEFAULT_BEACON_KEY,
                   beacon_keys: Verifier = None) -> V2VEdge:
        """The beacons of ``senders`` as ``receiver_id`` hears them on zenoh."""
        check_beacon_key(key_template)
        if isinstance(beacon_keys, dict):
            missing = set(senders) - set(beacon_keys)
            if missing:
                raise KeyFileError(f"no beacon key for senders {sorted(missing)}: every "
                                   "sender heard must have one")
        heard: list[int | None] = [s for s in sorted(set(senders))]
        keys = [beacon_key(platoon_id, s, receiver_id, key_template) for s in heard]
        return cls(ZenohBeacons(cfg, keys, ring_size, heard), beacon_keys)

    @property
    def keys(self) -> list[str]:
        return list(getattr(self.source, "keys", []))

    def drain(self) -> tuple[tuple[Beacon, ...], list[Reject]]:
        taken = self.source.take()
        if not taken:
            return (), []
        senders = [sender for sender, _ in taken]
        payloads = [payload for _, payload in taken]
        beacons, rejects = decode_payloads(payloads, self.beacon_keys, self._log, senders,
                                           self.recent or None)
        self.last_payloads, self._last_senders = payloads, senders
        return tuple(beacons), rejects

    def warm(self) -> None:
        """Decode the last drain's payloads again, results dropped (pure: nothing counted,
        nothing logged), to bring the decoder back into the caches before a deadline. The
        signatures are not verified again: an ECDSA verification costs 70-150 us, twice a
        cycle, and its native code does not need warming."""
        decode_payloads(self.last_payloads, None, None, self._last_senders)

    def close(self) -> None:
        self.source.close()


def open_publisher(session: Any, platoon_id: int, sender_id: int) -> Any:
    return session.declare_publisher(beacon_key(platoon_id, sender_id))
