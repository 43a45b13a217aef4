"""The CAN edge: a python-can Bus from explicit config, drained without blocking."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

from onboard.core.messages import EgoSample, RadarSample, Reject
from onboard.runtime.can_codec import (
    EGO_ID,
    MODE_ID,
    NEW_STREAM,
    RADAR_ID,
    RADAR_STATUS_OK,
    STATUS_ID,
    CanCodec,
    FrameError,
    StreamState,
    stream_update,
)

log = logging.getLogger(__name__)


class CanEdgeError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class CanConfig:
    """As python-can's -i/-c/-b; ``options`` go to the interface (zenoh: connect/listen)."""

    interface: str = "zenoh"
    channel: str = "vehicle3"
    bitrate: int | None = 500_000
    dbc: str | None = None  # default: dbc/platoon_vehicle.dbc
    max_frames_per_cycle: int = 64
    options: tuple[tuple[str, Any], ...] = ()


class RateLimitedLog:
    """One line per reason per ``interval_s``, with how many were suppressed."""

    def __init__(self, interval_s: float = 5.0) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, key: str, message: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.interval_s:
            n = self._suppressed.pop(key, 0)
            log.warning(message + (" (%d more since the last report)" if n else ""),
                        *args, *((n,) if n else ()))
            self._last[key] = now
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1


def open_bus(cfg: CanConfig) -> Any:
    import can

    kwargs = dict(cfg.options)
    if cfg.bitrate is not None and cfg.interface not in ("zenoh", "virtual", "udp_multicast"):
        kwargs["bitrate"] = cfg.bitrate
    try:
        return can.Bus(interface=cfg.interface, channel=cfg.channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise CanEdgeError(f"cannot open CAN bus {cfg.interface}:{cfg.channel}: {err}") from err


class CanEdge:
    """Decodes the radar and ego frames; builds and sends the daemon's frames."""

    def __init__(self, bus: Any, codec: CanCodec, cfg: CanConfig) -> None:
        self.bus = bus
        self.codec = codec
        self.cfg = cfg
        self.radar_stream: StreamState = NEW_STREAM
        self.ego_stream: StreamState = NEW_STREAM
        self._mode_counter = 0
        self._status_counter = 0
        self._log = RateLimitedLog()
        self.last_frames: dict[int, bytes] = {}  # the newest radar and ego frame that decoded

    def warm(self) -> None:
        """Decode the newest radar and ego frames again, results dropped (pure), to bring
        the decoder back into the caches before a deadline."""
        for frame_id, data in self.last_frames.items():
            self.codec.decode(frame_id, data)

    def drain(self, now_s: float) -> tuple[RadarSample | None, EgoSample | None, list[Reject]]:
        """Every frame waiting, without blocking; the newest valid radar and ego samples."""
        radar: RadarSample | None = None
        ego: EgoSample | None = None
        rejects: list[Reject] = []
        for _ in range(self.cfg.max_frames_per_cycle):
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            if msg.arbitration_id in (MODE_ID, STATUS_ID):
                # no interface we open loops our own frames back (socketcan, virtual and
                # zenoh all leave them out): another node is sending with our ids
                rejects.append(Reject.CAN_FOREIGN_OWN_ID)
                self._log.warning("own-id", "CAN frame 0x%X with this daemon's own id from "
                                  "another node", msg.arbitration_id)
                continue
            data = bytes(msg.data)
            try:
                decoded = self.codec.decode(msg.arbitration_id, data)
            except FrameError as err:
                rejects.append(err.reason)
                self._log.warning(err.reason.name, "CAN frame rejected: %s", err)
                continue
            if decoded.frame_id == RADAR_ID:
                self.last_frames[RADAR_ID] = data
                self.radar_stream, reason = stream_update(self.radar_stream, decoded.counter)
                if reason is None and self.radar_stream.valid:
                    v = decoded.values
                    radar = RadarSample(v["gap"], v["rel_speed"], v["status"] == RADAR_STATUS_OK,
                                        now_s)
            elif decoded.frame_id == EGO_ID:
                self.last_frames[EGO_ID] = data
                self.ego_stream, reason = stream_update(self.ego_stream, decoded.counter)
                if reason is None and self.ego_stream.valid:
                    ego = EgoSample(decoded.values["speed"], decoded.values["accel"], now_s)
            else:
                continue
            if reason is not None:
                rejects.append(reason)
                self._log.warning(reason.name, "CAN stream 0x%X: %s", decoded.frame_id,
                                  reason.name)
        return radar, ego, rejects

    def send_mode(self, values: dict[str, float]) -> None:
        self._send(MODE_ID, values, self._mode_counter)
        self._mode_counter = (self._mode_counter + 1) % 16

    def send_status(self, values: dict[str, float]) -> None:
        self._send(STATUS_ID, values, self._status_counter)
        self._status_counter = (self._status_counter + 1) % 16

    def _send(self, frame_id: int, values: dict[str, float], counter: int) -> None:
        import can

        data = self.codec.encode(frame_id, values, counter)
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        except can.CanError as err:
            self._log.warning(f"send{frame_id}", "CAN send 0x%X failed: %s", frame_id, err)
