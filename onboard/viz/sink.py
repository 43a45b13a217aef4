"""Where a run's messages go: an MCAP file, Foxglove's live WebSocket protocol, or both.

Through foxglove-sdk (MIT, Foxglove's own; the ``viz`` extra): one context per sink, so a
``platoon-sim compare`` writes one file a run and a live rig can record and serve the same
channels at once. Each JSON topic is a channel with its schema (:mod:`onboard.viz.schemas`)
made at its first message; messages are serialised here, by orjson (a third of the time of
the standard library's encoder: it is most of a recording's cost). The builders give null
for what is not finite; a NaN that slipped through would be written null too, which the
schemas refuse wherever a number is required (the tests validate every message).
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any

from onboard.viz.schemas import schema_of

log = logging.getLogger(__name__)

NS = 1_000_000_000
INSTALL_HINT = "pip install 'platoon-guard[viz]'"


class VizError(RuntimeError):
    """The sink cannot be opened: no foxglove-sdk, a path it cannot write, a port in use."""


def require_sdk() -> Any:
    """foxglove-sdk, or a VizError saying how to install it (a CLI asks before it runs)."""
    return _sdk()


def _sdk() -> Any:
    try:
        import foxglove
    except ImportError as err:
        raise VizError(f"recording MCAP and serving Foxglove need foxglove-sdk: "
                       f"{INSTALL_HINT}") from err
    return foxglove


def log_time_ns(t_s: float) -> int:
    """A run's time as MCAP's log time (ns; a run's time starts at 0, clipped there)."""
    return max(0, round(t_s * NS))


class Sink:
    """JSON topics (and Foxglove's SceneUpdate) to an MCAP file and/or a WebSocket server."""

    def __init__(self, mcap: Path | str | None = None, port: int | None = None,
                 host: str = "127.0.0.1", metadata: dict[str, dict[str, str]] | None = None,
                 name: str = "platoon-guard") -> None:
        """``mcap``: the file to write (replaced if it exists); ``port``: serve Foxglove's
        WebSocket protocol there (0: any free port, :attr:`port` says which);
        ``metadata``: MCAP metadata records, name -> string pairs."""
        foxglove = _sdk()
        self._sdk = foxglove
        try:
            import orjson
        except ImportError as err:
            raise VizError(f"recording MCAP needs orjson: {INSTALL_HINT}") from err
        self._dumps = orjson.dumps
        self.context = foxglove.Context()
        self.path = None if mcap is None else Path(mcap)
        self.counts: Counter[str] = Counter()
        self._channels: dict[str, Any] = {}
        self._scene: dict[str, Any] = {}
        self._writer = None
        self._server = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._writer = foxglove.open_mcap(self.path, allow_overwrite=True,
                                                  context=self.context)
            except Exception as err:  # the SDK raises its own errors for I/O
                raise VizError(f"cannot write MCAP to {self.path}: {err}") from err
            for record, pairs in (metadata or {}).items():
                self.metadata(record, pairs)
        if port is not None:
            try:
                self._server = foxglove.start_server(name=name, host=host, port=port,
                                                     context=self.context)
            except Exception as err:
                raise VizError(f"cannot serve Foxglove on {host}:{port}: {err}") from err
            log.info("Foxglove WebSocket server on ws://%s:%d", host, self._server.port)

    @property
    def port(self) -> int | None:
        return None if self._server is None else int(self._server.port)

    def _channel(self, topic: str) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            name, schema = schema_of(topic)
            sdk = self._sdk
            channel = self._channels[topic] = sdk.Channel(
                topic, schema=sdk.Schema(name=name, encoding="jsonschema",
                                         data=json.dumps(schema).encode()),
                message_encoding="json", context=self.context)
        return channel

    def log(self, t_s: float, topic: str, message: dict[str, Any]) -> None:
        self._channel(topic).log(self._dumps(message), log_time=log_time_ns(t_s))
        self.counts[topic] += 1

    def log_all(self, messages: list[tuple[float, str, dict[str, Any]]]) -> None:
        for t_s, topic, message in messages:
            self.log(t_s, topic, message)

    def log_scene(self, t_s: float, topic: str, scene: Any) -> None:
        """A ``foxglove.messages.SceneUpdate``."""
        channel = self._scene.get(topic)
        if channel is None:
            from foxglove.channels import SceneUpdateChannel

            channel = self._scene[topic] = SceneUpdateChannel(topic, context=self.context)
        channel.log(scene, log_time=log_time_ns(t_s))
        self.counts[topic] += 1

    def metadata(self, record: str, pairs: dict[str, Any]) -> None:
        """An MCAP metadata record (values as strings: JSON for anything but a string)."""
        if self._writer is not None:
            self._writer.write_metadata(record, {
                key: value if isinstance(value, str) else json.dumps(value)
                for key, value in pairs.items()})

    def close(self) -> None:
        """The file finished (its summary and index written) and the server stopped;
        idempotent."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def __enter__(self) -> Sink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Fanout:
    """Several sinks as one (a demo's file per run beside its one live server); its own
    counts, of what it was given."""

    def __init__(self, *sinks: Sink | None) -> None:
        self.sinks = [s for s in sinks if s is not None]
        self.counts: Counter[str] = Counter()

    def log(self, t_s: float, topic: str, message: dict[str, Any]) -> None:
        for sink in self.sinks:
            sink.log(t_s, topic, message)
        self.counts[topic] += 1

    def log_all(self, messages: list[tuple[float, str, dict[str, Any]]]) -> None:
        for t_s, topic, message in messages:
            self.log(t_s, topic, message)

    def log_scene(self, t_s: float, topic: str, scene: Any) -> None:
        for sink in self.sinks:
            sink.log_scene(t_s, topic, scene)
        self.counts[topic] += 1

    def metadata(self, record: str, pairs: dict[str, Any]) -> None:
        for sink in self.sinks:
            sink.metadata(record, pairs)
