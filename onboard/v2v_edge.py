"""The V2V edge: beacons of the predecessor and the leader from zenoh, drained from bounded
rings in the loop (the zenoh callback thread only enqueues; nothing is decoded there)."""

from __future__ import annotations

from typing import Any

from onboard.beacon_wire import BeaconFormatError, decode_beacon
from onboard.can_edge import RateLimitedLog
from onboard.messages import Beacon, Reject
from onboard.zenoh_config import ZenohConfig, open_session


def beacon_key(platoon_id: int, sender_id: int) -> str:
    return f"platoon/{platoon_id}/v2v/{sender_id}"


class V2VEdge:
    def __init__(self, cfg: ZenohConfig, platoon_id: int, senders: tuple[int, ...],
                 ring_size: int = 64) -> None:
        import zenoh

        self.session = open_session(cfg)
        self._subscribers = [self.session.declare_subscriber(
            beacon_key(platoon_id, s), zenoh.handlers.RingChannel(ring_size))
            for s in sorted(set(senders))]
        self._log = RateLimitedLog()

    def drain(self) -> tuple[tuple[Beacon, ...], list[Reject]]:
        beacons: list[Beacon] = []
        rejects: list[Reject] = []
        for sub in self._subscribers:
            while (sample := sub.try_recv()) is not None:
                try:
                    beacons.append(decode_beacon(sample.payload.to_bytes()))
                except BeaconFormatError as err:
                    rejects.append(Reject.BEACON_MALFORMED)
                    self._log.warning("malformed", "beacon on %s rejected: %s",
                                      sample.key_expr, err)
        return tuple(beacons), rejects

    def close(self) -> None:
        try:
            for sub in self._subscribers:
                sub.undeclare()
        finally:
            self.session.close()


def open_publisher(session: Any, platoon_id: int, sender_id: int) -> Any:
    return session.declare_publisher(beacon_key(platoon_id, sender_id))
