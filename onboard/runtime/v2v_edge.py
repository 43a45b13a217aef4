"""The V2V edge: beacons of the predecessor and the leader from zenoh, drained from bounded
rings in the loop (the zenoh callback thread only enqueues; nothing is decoded there)."""

from __future__ import annotations

from typing import Any

from onboard.core.messages import Beacon, Reject
from onboard.runtime.beacon_wire import (
    BeaconAuthError,
    BeaconFormatError,
    KeyFileError,
    decode_beacon,
)
from onboard.runtime.can_edge import RateLimitedLog
from onboard.runtime.zenoh_config import ZenohConfig, open_session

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


def decode_payloads(payloads: list[bytes], keys: dict[int, bytes] | None,
                    log: RateLimitedLog | None = None) -> tuple[list[Beacon], list[Reject]]:
    """Each payload becomes a beacon or exactly one reject (the edge's half of validity)."""
    beacons: list[Beacon] = []
    rejects: list[Reject] = []
    for payload in payloads:
        try:
            beacons.append(decode_beacon(payload, keys))
        except BeaconAuthError as err:
            rejects.append(Reject.BEACON_UNAUTHENTICATED)
            if log is not None:
                log.warning("auth", "beacon rejected: %s", err)
        except BeaconFormatError as err:
            rejects.append(Reject.BEACON_MALFORMED)
            if log is not None:
                log.warning("malformed", "beacon rejected: %s", err)
    return beacons, rejects


class V2VEdge:
    def __init__(self, cfg: ZenohConfig, platoon_id: int, senders: tuple[int, ...],
                 ring_size: int = 64, receiver_id: int = 0,
                 key_template: str = DEFAULT_BEACON_KEY,
                 beacon_keys: dict[int, bytes] | None = None) -> None:
        import zenoh

        check_beacon_key(key_template)
        self.beacon_keys = beacon_keys
        if beacon_keys is not None:
            missing = set(senders) - set(beacon_keys)
            if missing:
                raise KeyFileError(f"no beacon key for senders {sorted(missing)}: every "
                                   "sender heard must have one")
        self.keys = [beacon_key(platoon_id, s, receiver_id, key_template)
                     for s in sorted(set(senders))]
        self.session = open_session(cfg)
        self._subscribers = [self.session.declare_subscriber(
            key, zenoh.handlers.RingChannel(ring_size)) for key in self.keys]
        self._log = RateLimitedLog()
        self.last_payloads: list[bytes] = []

    def drain(self) -> tuple[tuple[Beacon, ...], list[Reject]]:
        payloads: list[bytes] = []
        for sub in self._subscribers:
            while (sample := sub.try_recv()) is not None:
                payloads.append(sample.payload.to_bytes())
        beacons, rejects = decode_payloads(payloads, self.beacon_keys, self._log)
        if payloads:
            self.last_payloads = payloads
        return tuple(beacons), rejects

    def warm(self) -> None:
        """Decode the last drain's payloads again, results dropped (pure: nothing counted,
        nothing logged), to bring the decoder back into the caches before a deadline."""
        decode_payloads(self.last_payloads, self.beacon_keys)

    def close(self) -> None:
        try:
            for sub in self._subscribers:
                sub.undeclare()
        finally:
            self.session.close()


def open_publisher(session: Any, platoon_id: int, sender_id: int) -> Any:
    return session.declare_publisher(beacon_key(platoon_id, sender_id))
