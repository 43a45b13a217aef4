"""A python-can Bus that carries CAN frames over zenoh, for machines without SocketCAN.

Registered as the ``zenoh`` interface (entry point group ``can.interface``), so the
daemon's code is the same as on vcan0: ``can.Bus(interface="zenoh", channel="vehicle3",
connect=["tcp/127.0.0.1:7447"])``. Every bus on one channel sees the frames the others
send (not its own, as on SocketCAN), in order, through a bounded ring.

Anyone on the zenoh network can put anything on a channel's key: a payload that is no
frame (shorter than the 22-byte header, unknown flag bits, an id, DLC or data length a CAN
frame cannot have, a timestamp that is not a number) is dropped, counted in
``malformed_frames`` and logged at most once a second, as a controller drops a corrupted
frame: a receiver never raises for what another node sent (the daemon's CAN edge counts
each as a CAN_MALFORMED reject).
"""

from __future__ import annotations

import logging
import math
import os
import struct
import time
from typing import Any

import can

from onboard.runtime.zenoh_config import ZenohConfig, ZenohConfigError, open_session

log = logging.getLogger(__name__)

_HEADER = struct.Struct("<8sIBBd")  # sender token, id, dlc, flags, timestamp
_EXTENDED, _REMOTE, _ERROR, _FD = 1, 2, 4, 8
_FLAGS = _EXTENDED | _REMOTE | _ERROR | _FD
# payloads that are no frame one receive call drops at most before it returns (nothing):
# a flood of them costs a reader's cycle a bounded time
MAX_DROPPED_PER_RECV = 32


class MalformedFrame(ValueError):
    pass


def decode_frame(payload: bytes, channel: str) -> tuple[bytes, can.Message]:
    """(sender token, message) of one payload on the bus's key; MalformedFrame naming what
    is wrong where it is no CAN frame."""
    if len(payload) < _HEADER.size:
        raise MalformedFrame(f"{len(payload)} bytes, the header alone has {_HEADER.size}")
    token, frame_id, dlc, flags, stamp = _HEADER.unpack_from(payload)
    if flags & ~_FLAGS:
        raise MalformedFrame(f"flags 0x{flags:02x}: unknown bits")
    if not math.isfinite(stamp):
        raise MalformedFrame(f"timestamp {stamp!r}")
    data = payload[_HEADER.size:]
    remote = bool(flags & _REMOTE)
    if not remote and len(data) != can.util.dlc2len(can.util.len2dlc(len(data))):
        raise MalformedFrame(f"{len(data)} data bytes")
    try:
        msg = can.Message(timestamp=stamp, arbitration_id=frame_id,
                          is_extended_id=bool(flags & _EXTENDED), is_remote_frame=remote,
                          is_error_frame=bool(flags & _ERROR), is_fd=bool(flags & _FD),
                          dlc=dlc, data=data, channel=channel, is_rx=True, check=True)
    except (ValueError, TypeError) as err:  # python-can's own checks of id, DLC, data
        raise MalformedFrame(str(err)) from None
    return token, msg


def _flag(value: object) -> bool:
    """A boolean option as python-can's tools pass it (a string from the command line)."""
    if isinstance(value, str):
        if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
            raise ValueError(f"{value!r} is not true or false")
        return value.lower() in ("true", "1", "yes")
    return bool(value)


def endpoints(value: str | list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """One endpoint as a string, several as a comma-separated string or a list: python-can's
    and cantools' tools (``--bus-kwargs connect=tcp/127.0.0.1:7448``) pass strings."""
    if value is None:
        return ()
    if isinstance(value, str):
        return tuple(part.strip() for part in value.split(",") if part.strip())
    return tuple(str(v) for v in value)


# the bus's own options, which a daemon's [can] options may set (onboard.runtime.can_edge
# refuses any other there); python-can's tools pass their whole command line as keyword
# arguments besides (log_file, verbosity, ...), so the bus itself takes and ignores the rest
ZENOH_BUS_OPTIONS = frozenset({
    "connect", "listen", "mode", "config_file", "ring_size", "receive_own_messages",
    "multicast_scouting", "wait_for_connect", "listen_on_every_interface", "tls_root_ca",
    "tls_certificate", "tls_private_key", "tls_mutual"})


class ZenohBus(can.BusABC):
    def __init__(self, channel: str = "can0", connect: str | list[str] | tuple[str, ...] = (),
                 listen: str | list[str] | tuple[str, ...] = (), mode: str = "peer",
                 ring_size: int = 4096, receive_own_messages: bool = False,
                 multicast_scouting: bool = False, wait_for_connect: bool = True,
                 config_file: str = "", listen_on_every_interface: bool = False,
                 tls_root_ca: str = "", tls_certificate: str = "", tls_private_key: str = "",
                 tls_mutual: bool = True, session: Any = None, **kwargs: Any) -> None:
        """``session``: an open zenoh session to carry the frames (in-process users such as
        the live harness share theirs); it stays open at shutdown. Otherwise one of its own
        from ``mode``, ``connect`` and ``listen`` (each one endpoint, a comma-separated
        string of them, or a list) over ``config_file`` (a zenoh json5 file: access control,
        credentials), with ``tls_*`` for tls/ endpoints (onboard.runtime.zenoh_config).
        Other keyword arguments (python-can's tools pass their command line) are not the
        bus's: it ignores them, and says which at debug level."""
        import zenoh

        if kwargs:
            log.debug("zenoh CAN bus %s: not options of this bus, ignored: %s", channel,
                      ", ".join(sorted(kwargs)))

        self.channel_info = f"zenoh can/{channel}"
        self._channel_name = channel  # a logger writes it in its channel field: one token
        self._token = os.urandom(8)
        self._own = bool(receive_own_messages)
        self.malformed_frames = 0  # payloads on the key that were no frame, dropped
        self._said_malformed_s = -math.inf
        self._owns_session = session is None
        if session is None:
            try:
                cfg = ZenohConfig(mode=str(mode), connect=endpoints(connect),
                                  listen=endpoints(listen), config_file=str(config_file),
                                  multicast_scouting=_flag(multicast_scouting),
                                  wait_for_connect=_flag(wait_for_connect),
                                  listen_on_every_interface=_flag(listen_on_every_interface),
                                  tls_root_ca=str(tls_root_ca),
                                  tls_certificate=str(tls_certificate),
                                  tls_private_key=str(tls_private_key),
                                  tls_mutual=_flag(tls_mutual))
            except ValueError as err:  # ConfigError: one line naming the option
                raise can.CanInitializationError(f"zenoh CAN bus {channel!r}: {err}") from None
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
        dropped = 0
        while True:
            sample = self._subscriber.try_recv()
            if sample is not None:
                try:
                    token, msg = decode_frame(sample.payload.to_bytes(), self._channel_name)
                except MalformedFrame as err:
                    self.malformed_frames += 1
                    now = time.monotonic()
                    if now - self._said_malformed_s >= 1.0:
                        self._said_malformed_s = now
                        log.warning("zenoh CAN bus %s: dropped a payload that is no frame "
                                    "(%s); %d so far", self._channel_name, err,
                                    self.malformed_frames)
                    dropped += 1
                    if dropped >= MAX_DROPPED_PER_RECV:  # a flood: hand back, bounded
                        return None, False
                    continue
                if token == self._token and not self._own:
                    continue
                return msg, False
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
