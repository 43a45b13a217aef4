"""The simulated radio medium between the live harness's senders and the daemons.

A car hears a sender's broadcast directly. In a rig, the harness transmits every beacon
into this medium, which delivers it, per receiver, on a key of that receiver's own:

    platoon/{p}/air/{sender}                 every beacon as sent (what anyone in range hears)
    platoon/{p}/rx/{receiver}/v2v/{sender}   what the receiver gets (the daemon's beacon_key)
    platoon/{p}/tap/{sender}/{receiver}      the genuine beacon, for an attached injector
    platoon/{p}/injector/{sender}/{receiver} an injector's liveliness token

Which beacons reach which receiver, and when, is the run's channel model
(:class:`sim_harness.model.channel.Air`, the same as the virtual world's): the harness tells the
medium, beacon by beacon, the receivers it reaches now, and hands it the delayed ones in the
step they arrive; a lost beacon reaches nobody (nor an injector's tap). On the ideal radio
the medium is a plain relay: each beacon goes to each receiver unchanged.

An injector attaches to one link by declaring its liveliness token; from then
on the medium sends that link's genuine beacons to the tap key and no longer to the
receiver, so the receiver gets what the injector publishes on the rx key *instead of* the
genuine beacon. When the token goes (detach, exit, or the injector killed: zenoh drops the
token with its session) the genuine stream is restored at once.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

RX_TEMPLATE = "platoon/{platoon}/rx/{receiver}/v2v/{sender}"


def air_key(platoon: int, sender: int) -> str:
    return f"platoon/{platoon}/air/{sender}"


def rx_key(platoon: int, receiver: int, sender: int) -> str:
    return RX_TEMPLATE.format(platoon=platoon, receiver=receiver, sender=sender)


def tap_key(platoon: int, sender: int, receiver: int) -> str:
    return f"platoon/{platoon}/tap/{sender}/{receiver}"


def injector_key(platoon: int, sender: int, receiver: int) -> str:
    return f"platoon/{platoon}/injector/{sender}/{receiver}"


def link_name(sender: int, receiver: int) -> str:
    """The one way a link is written (CLI, JSON, docs): ``"2->3"``, sender first."""
    return f"{sender}->{receiver}"


def parse_link(text: str) -> tuple[int, int]:
    """``"2->3"`` -> (2, 3): the beacons vehicle 2 sends to vehicle 3 (``"2:3"``, the older
    spelling, is read too)."""
    sep = "->" if "->" in text else ":"
    try:
        sender, receiver = (int(part) for part in text.split(sep))
    except ValueError:
        raise ValueError(f"a link is SENDER->RECEIVER, e.g. 2->3, not {text!r}") from None
    if sender < 1 or receiver < 1 or sender == receiver:
        raise ValueError(f"link {text!r}: two different vehicle ids >= 1")
    return sender, receiver


def listens_to(vehicle: int, leader: int = 1) -> tuple[int, ...]:
    """A follower hears its predecessor and the leader (one sender for vehicle 2)."""
    return tuple(sorted({vehicle - 1, leader}))


@dataclass
class LinkEvents:
    """Attach/detach history of the medium, for reports and tests (wall-clock seconds)."""

    attached: list[tuple[float, tuple[int, int]]] = field(default_factory=list)
    detached: list[tuple[float, tuple[int, int]]] = field(default_factory=list)


class RadioMedium:
    def __init__(self, session: Any, platoon: int, receivers: Iterable[int],
                 leader: int = 1) -> None:

        self.platoon = platoon
        self._links: dict[int, list[int]] = {}
        for r in sorted(set(receivers)):
            for s in listens_to(r, leader):
                self._links.setdefault(s, []).append(r)
        senders = set(self._links) | {leader} | set(receivers)
        self._air = {s: session.declare_publisher(air_key(platoon, s)) for s in senders}
        self._rx = {(s, r): session.declare_publisher(rx_key(platoon, r, s))
                    for s, rs in self._links.items() for r in rs}
        self._tap = {(s, r): session.declare_publisher(tap_key(platoon, s, r))
                     for s, rs in self._links.items() for r in rs}
        self._lock = threading.Lock()
        self._diverted: dict[tuple[int, int], int] = {}  # link -> tokens held on it
        self.events = LinkEvents()
        # the callback runs on zenoh's thread: it only updates the set under the lock
        self._tokens = session.liveliness().declare_subscriber(
            f"platoon/{platoon}/injector/**", self._on_token, history=True)

    def _on_token(self, sample: Any) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        try:
            link = (int(parts[-2]), int(parts[-1]))
        except (ValueError, IndexError):
            log.warning("ignored an injector token with a malformed key %s", sample.key_expr)
            return
        with self._lock:
            held = self._diverted.get(link, 0)
            if sample.kind == zenoh.SampleKind.PUT:
                self._diverted[link] = held + 1
                self.events.attached.append((time.time(), link))
            elif held:
                if held == 1:
                    del self._diverted[link]
                else:
                    self._diverted[link] = held - 1
                self.events.detached.append((time.time(), link))
        log.info("injector %s link %d:%d", "attached to" if sample.kind == zenoh.SampleKind.PUT
                 else "detached from", *link)

    def diverted(self) -> set[tuple[int, int]]:
        with self._lock:
            return set(self._diverted)

    def receivers(self, sender: int) -> tuple[int, ...]:
        return tuple(self._links.get(sender, ()))

    def transmit(self, sender: int, payload: bytes,
                 receivers: Iterable[int] | None = None) -> None:
        """One beacon of ``sender`` into the air, and on to each receiver it reaches now
        (``receivers``: those the channel delivers it to in this step; None: every one) or
        to that receiver's injector."""
        self._air[sender].put(payload)
        listening = self._links.get(sender)
        if not listening:
            return
        self.deliver(sender, listening if receivers is None else receivers, payload)

    def deliver(self, sender: int, receivers: Iterable[int], payload: bytes) -> None:
        """``payload`` of ``sender`` to each of ``receivers`` (or its injector), now."""
        receivers = list(receivers)
        with self._lock:  # never put under the lock: the token callback waits on it
            diverted = [(sender, r) in self._diverted for r in receivers]
        for r, tapped in zip(receivers, diverted, strict=True):
            (self._tap if tapped else self._rx)[(sender, r)].put(payload)

    def close(self) -> None:
        self._tokens.undeclare()
        for pub in (*self._air.values(), *self._rx.values(), *self._tap.values()):
            pub.undeclare()
