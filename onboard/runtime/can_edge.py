"""The CAN edge: a python-can Bus from explicit config, drained without blocking."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.core.guard import ModeCommand
from onboard.core.messages import EgoSample, RadarSample, Reject
from onboard.core.schema import Table, spec, validate
from onboard.runtime.can_codec import (
    COUNTER_MODULO,
    NEW_STREAM,
    CanCodec,
    FrameError,
    StreamState,
    stream_update,
)
from onboard.runtime.ratelog import RateLimitedLog
from onboard.runtime.secoc import SecOc

log = logging.getLogger(__name__)


# An ego sample carries the newest EGO_POSITION this long (a GNSS fix at 10 Hz or faster);
# after that the position is unknown and the checks that need it do not judge.
POSITION_HOLD_S = 0.1


class CanEdgeError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class CanConfig:
    """As python-can's -i/-c/-b; ``options`` go to the interface (zenoh: connect/listen)."""

    interface: str = spec("zenoh", doc="a python-can interface: zenoh (this package's), "
                          "socketcan, virtual, ...")
    channel: str = spec("", doc="e.g. vcan0; empty: vehicle<vehicle_id> (the zenoh bus)")
    bitrate: int = spec(500_000, ge=1, le=10_000_000, doc="bit/s, for interfaces that take one")
    dbc: str = spec("", doc="a DBC file; empty: the shipped dbc/platoon_vehicle.dbc")
    max_frames_per_cycle: int = spec(64, ge=1, le=100_000, doc="frames drained a cycle at most")
    secoc_keys: str = spec("", doc="a TOML file of [keys] RADAR/EGO/GUARD = hex AES-128 key "
                           "(0600): RADAR_TRACK, EGO_STATE, EGO_POSITION and GUARD_MODE each "
                           "followed by its _AUTH frame, verified (onboard.runtime.secoc); "
                           "empty: CRC and counter only, said on GUARD_STATUS")
    secoc_max_age_s: float = spec(0.1, gt=0, le=10, doc="an authenticated frame's freshness "
                                  "value may be this old when it is read")
    secoc_skew_s: float = spec(0.05, ge=0, le=10, doc="and this far ahead of the reader's "
                               "clock (the vehicle's time base)")
    options: Table = spec((), doc="keyword arguments of the interface, e.g. "
                          '{ connect = ["tcp/127.0.0.1:7448"] }')

    def __post_init__(self) -> None:
        validate(self)


# interfaces without a bitrate of their own (python-can would refuse or ignore one)
_NO_BITRATE = ("zenoh", "virtual", "udp_multicast")


def open_bus(cfg: CanConfig) -> Any:
    import can

    kwargs = dict(cfg.options)
    if cfg.interface == "zenoh":
        from onboard.runtime.can_zenoh import ZENOH_BUS_OPTIONS

        unknown = sorted(set(kwargs) - ZENOH_BUS_OPTIONS)
        if unknown:  # a typo'd option would leave a bus that hears nothing, silently
            raise CanEdgeError(f"[can] options: {', '.join(unknown)} not an option of the "
                               f"zenoh bus (it takes {', '.join(sorted(ZENOH_BUS_OPTIONS))})")
        kwargs.setdefault("wait_for_connect", False)  # the daemon does not wait: see V2VConfig
    if cfg.interface not in _NO_BITRATE:
        kwargs["bitrate"] = cfg.bitrate
    try:
        return can.Bus(interface=cfg.interface, channel=cfg.channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise CanEdgeError(f"cannot open CAN bus {cfg.interface}:{cfg.channel}: {err}") from err


# what can.Logger writes by extension (python-can's own writers), as the recorder takes them
CAN_LOG_FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")


def open_can_log(path: str) -> Any:
    """A python-can ``can.Logger`` on ``path``, its format from the extension: candump's
    ``.log`` (frames marked R/T), Vector's ``.asc`` and ``.blf``, ``.csv``, PEAK's ``.trc``."""
    import can

    target = Path(path)
    if target.suffix.lower() not in CAN_LOG_FORMATS:
        raise CanEdgeError(f"[recorder] can_log {path!r}: the format comes from the "
                           f"extension, one of {', '.join(CAN_LOG_FORMATS)}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        return can.Logger(str(target))
    except (OSError, ValueError) as err:
        raise CanEdgeError(f"[recorder] can_log {path!r}: cannot write it: {err}") from err


def mode_values(command: ModeCommand) -> dict[str, float]:
    """GUARD_MODE's signals from the guarded command (one builder per outgoing frame)."""
    return {"mode": int(command.mode), "reason": int(command.reason) & 0xFF,
            "p_acc": command.p_acc, "score": command.score, "p_attack": command.p_attack,
            "checks": command.checks & 0xFF, "checks_ext": (command.checks >> 8) & 0x3F}


class CanEdge:
    """Decodes the radar and ego frames; builds and sends the daemon's frames."""

    def __init__(self, bus: Any, codec: CanCodec, cfg: CanConfig, logger: Any = None,
                 secoc: SecOc | None = None) -> None:
        """``logger``: a python-can listener (``can.Logger``) that gets every frame read
        (rx) and every frame sent (tx, ``is_rx`` False), or None. ``secoc``: the secured
        frames' keys (the inputs are taken only with a MAC frame that verifies, the mode
        frame is sent with one), or None: counter-only."""
        self.bus = bus
        self.logger = logger
        self.codec = codec
        self.cfg = cfg
        self.ids = codec.ids
        self.secoc = secoc
        auth_ids = {m.frame_id for m in codec.db.messages if m.name.endswith("_AUTH")}
        self._auth_ids = frozenset(auth_ids)
        self._secured = frozenset(() if secoc is None else secoc.auth_of)
        own_auth = set() if secoc is None else {secoc.auth_of[codec.ids.mode]}
        self._own = frozenset((codec.ids.mode, codec.ids.status, *own_auth))
        self._radar_ok = codec.radar_ok
        self.radar_stream: StreamState = NEW_STREAM
        self.ego_stream: StreamState = NEW_STREAM
        self.position_stream: StreamState = NEW_STREAM
        # the newest valid EGO_POSITION (m, when read): each ego sample carries it while it
        # is at most POSITION_HOLD_S old
        self._position: tuple[float, float] | None = None
        self._said_no_position = False
        self._mode_counter = 0
        self._status_counter = 0
        self._log = RateLimitedLog(log)
        self.last_frames: dict[int, bytes] = {}  # the newest radar and ego frame that decoded
        # of the bus's own count of payloads that were no frame, those already counted
        self._malformed_seen = getattr(bus, "malformed_frames", 0)
        import can

        self._recv_errors = (can.CanError, OSError, ValueError)  # what a bus's recv raises

    def warm(self, command: ModeCommand | None = None) -> None:
        """Decode the newest radar and ego frames again and encode a mode frame, results
        dropped (pure), to bring the codec back into the caches before a deadline."""
        for frame_id, data in self.last_frames.items():
            self.codec.decode(frame_id, data)
        if command is not None:
            self.codec.encode(self.ids.mode, mode_values(command), 0)

    def drain(self, now_s: float) -> tuple[RadarSample | None, EgoSample | None, list[Reject]]:
        """Every frame waiting, without blocking; the newest valid radar and ego samples.
        Nothing a bus hands up stops it: a receive error (SocketCAN's, python-can's) is a
        CAN_RECEIVE_ERROR reject and ends this cycle's drain; a payload the bus dropped as
        no frame (the zenoh bus's ``malformed_frames``) a CAN_MALFORMED one; an extended-id,
        remote or error frame a CAN_NOT_DATA_FRAME one, whatever its id."""
        radar: RadarSample | None = None
        ego: EgoSample | None = None
        secoc = self.secoc
        rejects: list[Reject] = [] if secoc is None else secoc.expire()
        radar_id, ego_id, position_id = self.ids.radar, self.ids.ego, self.ids.position
        auth_ids, secured = self._auth_ids, self._secured
        for _ in range(self.cfg.max_frames_per_cycle):
            try:
                msg = self.bus.recv(timeout=0.0)
            except self._recv_errors as err:
                rejects.append(Reject.CAN_RECEIVE_ERROR)
                self._log.warning("recv", "CAN receive error: %s", err)
                break
            if msg is None:
                break
            if self.logger is not None:
                self.logger(msg)
            if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
                rejects.append(Reject.CAN_NOT_DATA_FRAME)
                self._log.warning("not-data", "CAN %s frame 0x%X: not one of the DBC's "
                                  "standard data frames", "error" if msg.is_error_frame
                                  else "remote" if msg.is_remote_frame else "extended-id",
                                  msg.arbitration_id)
                continue
            if msg.arbitration_id in self._own:
                # no interface we open loops our own frames back (socketcan, virtual and
                # zenoh all leave them out): another node is sending with our ids
                rejects.append(Reject.CAN_FOREIGN_OWN_ID)
                self._log.warning("own-id", "CAN frame 0x%X with this daemon's own id from "
                                  "another node", msg.arbitration_id)
                continue
            frame_id, data = msg.arbitration_id, bytes(msg.data)
            if frame_id in auth_ids:
                if secoc is None:
                    continue  # a secured sender's authenticators: counter-only reads past
                taken = secoc.check(frame_id, data)
                if isinstance(taken, Reject):
                    rejects.append(taken)
                    self._log.warning(taken.name, "CAN frame 0x%X refused: %s (SecOC)",
                                      secoc.data_of[frame_id], taken.name)
                    continue
                frame_id, data = taken  # the secured frame it authenticates, verified
            elif frame_id in secured:
                held = secoc.hold(frame_id, data)  # type: ignore[union-attr]
                if held is not None:
                    rejects.append(held)
                    self._log.warning(held.name, "CAN frame 0x%X without its MAC frame",
                                      frame_id)
                continue
            try:
                decoded = self.codec.decode(frame_id, data)
            except FrameError as err:
                rejects.append(err.reason)
                self._log.warning(err.reason.name, "CAN frame rejected: %s", err)
                continue
            if decoded.frame_id == radar_id:
                self.last_frames[radar_id] = data
                self.radar_stream, reason = stream_update(self.radar_stream, decoded.counter)
                if reason is None and self.radar_stream.valid:
                    v = decoded.values
                    radar = RadarSample(v["gap"], v["rel_speed"], v["status"] == self._radar_ok,
                                        now_s)
            elif decoded.frame_id == ego_id:
                self.last_frames[ego_id] = data
                self.ego_stream, reason = stream_update(self.ego_stream, decoded.counter)
                if reason is None and self.ego_stream.valid:
                    ego = EgoSample(decoded.values["speed"], decoded.values["accel"], now_s,
                                    self._held_position(now_s))
                    if ego.position_m is None and not self._said_no_position:
                        self._said_no_position = True  # once, until a position comes back
                        log.warning("no EGO_POSITION (0x%X) within %.1f s of EGO_STATE: the "
                                    "checks of the gap the beacons claim do not judge",
                                    position_id, POSITION_HOLD_S)
            elif decoded.frame_id == position_id:
                self.last_frames[position_id] = data
                self.position_stream, reason = stream_update(self.position_stream,
                                                             decoded.counter)
                if reason is None and self.position_stream.valid:
                    self._position = (decoded.values["position"], now_s)
                    self._said_no_position = False
                    if ego is not None:  # the ego frame came first this cycle
                        ego = ego._replace(position_m=self._position[0])
            else:
                continue
            if reason is not None:
                rejects.append(reason)
                self._log.warning(reason.name, "CAN stream %s: %s", decoded.name, reason.name)
        malformed = getattr(self.bus, "malformed_frames", 0)
        if malformed != self._malformed_seen:  # the bus logs what each was
            rejects.extend([Reject.CAN_MALFORMED] * (malformed - self._malformed_seen))
            self._malformed_seen = malformed
        return radar, ego, rejects

    def _held_position(self, now_s: float) -> float | None:
        if self._position is None or now_s - self._position[1] > POSITION_HOLD_S:
            return None
        return self._position[0]

    def send_mode(self, command: ModeCommand) -> None:
        data = self._send(self.ids.mode, self.codec.encode(self.ids.mode, mode_values(command),
                                                           self._mode_counter))
        self._mode_counter = (self._mode_counter + 1) % COUNTER_MODULO
        if self.secoc is not None and data is not None:
            self._send(*self.secoc.protect(self.ids.mode, data))

    def send_status(self, values: dict[str, float]) -> None:
        values = {**values, "can_auth": 0 if self.secoc is None else 1}
        self._send(self.ids.status, self.codec.encode(self.ids.status, values,
                                                      self._status_counter))
        self._status_counter = (self._status_counter + 1) % COUNTER_MODULO

    def _send(self, frame_id: int, data: bytes) -> bytes | None:
        """The frame on the bus (and the log); None where the bus refused it."""
        import can

        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
            if self.logger is not None:
                msg.timestamp, msg.is_rx = time.time(), False
                msg.channel = self.cfg.channel or None
                self.logger(msg)
        except can.CanError as err:
            self._log.warning(f"send{frame_id}", "CAN send 0x%X failed: %s", frame_id, err)
            return None
        return data
