"""A python-can Bus that carries CAN frames over zenoh, for machines without SocketCAN.

Registered as the ``zenoh`` interface (entry point group ``can.interface``), so the
daemon's code is the same as on vcan0: ``can.Bus(interface="zenoh", channel="vehicle3",
connect=["tcp/127.0.0.1:7447"])``. Every bus on one channel sees the frames the others
send (not its own, as on SocketCAN), in order, through a bounded ring.
"""

from __future__ import annotations

import os
import struct
import time
from typing import Any

import can

from onboard.runtime.zenoh_config import ZenohConfig, ZenohConfigError, open_session

_HEADER = struct.Struct("<8sIBBd")  # sender token, id, dlc, flags, timestamp
_EXTENDED, _REMOTE, _ERROR, _FD = 1, 2, 4, 8


def endpoints(value: str | list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """One endpoint as a string, several as a comma-separated string or a list: python-can's
    and cantools' tools (``--bus-kwargs connect=tcp/127.0.0.1:7448``) pass strings."""
    if value is None:
        return ()
    if isinstance(value, str):
        return tuple(part.strip() for part in value.split(",") if part.strip())
    return tuple(str(v) for v in value)


class ZenohBus(can.BusABC):
    def __init__(self, channel: str = "can0", connect: str | list[str] | tuple[str, ...] = (),
                 listen: str | list[str] | tuple[str, ...] = (), mode: str = "peer",
                 ring_size: int = 4096, receive_own_messages: bool = False,
                 multicast_scouting: bool = False, wait_for_connect: bool = True,
                 session: Any = None, **kwargs: Any) -> None:
        """``session``: an open zenoh session to carry the frames (in-process users such as
        the live harness share theirs); it stays open at shutdown. Otherwise one of its own
        from ``mode``, ``connect`` and ``listen`` (each one endpoint, a comma-separated
        string of them, or a list)."""
        import zenoh

        self.channel_info = f"zenoh can/{channel}"
        self._channel_name = channel  # a logger writes it in its channel field: one token
        self._token = os.urandom(8)
        self._own = bool(receive_own_messages)
        self._owns_session = session is None
        if session is None:
            cfg = ZenohConfig(mode=str(mode), connect=endpoints(connect),
                              listen=endpoints(listen),
                              multicast_scouting=bool(multicast_scouting),
                              wait_for_connect=bool(wait_for_connect))
            if not (cfg.connect or cfg.listen or cfg.multicast_scouting):
                raise can.CanInitializationError(
                    f"zenoh CAN bus {channel!r}: no endpoint, and scouting is off, so it "
                    "would hear nothing: give connect=tcp/HOST:PORT (the daemon's [can] "
                    "options listen endpoint, or a router's), listen=..., or "
                    "multicast_scouting=true")
            try:
                session = open_session(cfg)
            except ZenohConfigError as err:
                raise can.CanInitializationError(f"zenoh CAN bus {channel!r}: {err}") from err
        self._session = session
        key = f"can/{channel}"
        self._publisher = self._session.declare_publisher(key)
        self._subscriber = self._session.declare_subscriber(
            key, zenoh.handlers.RingChannel(int(ring_size)))
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame
                 else 0) | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0))
        stamp = msg.timestamp or time.time()
        self._publisher.put(_HEADER.pack(self._token, msg.arbitration_id, msg.dlc, flags, stamp)
                            + bytes(msg.data))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            sample = self._subscriber.try_recv()
            if sample is not None:
                payload = sample.payload.to_bytes()
                token, frame_id, dlc, flags, stamp = _HEADER.unpack_from(payload)
                if token == self._token and not self._own:
                    continue
                return can.Message(timestamp=stamp, arbitration_id=frame_id,
                                   is_extended_id=bool(flags & _EXTENDED),
                                   is_remote_frame=bool(flags & _REMOTE),
                                   is_error_frame=bool(flags & _ERROR),
                                   is_fd=bool(flags & _FD), dlc=dlc,
                                   data=payload[_HEADER.size:], channel=self._channel_name,
                                   is_rx=True), False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False
            time.sleep(0.0002)

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._subscriber.undeclare()
            self._publisher.undeclare()
        finally:
            if self._owns_session:
                self._session.close()
