"""What an MCAP recording of ours holds (``platoon-sim view``), read with the ``mcap``
library as any reader would: its topics, schemas, counts and time span, its metadata, and
the series a figure draws (:mod:`sim_harness.reporting.mcap_figure`)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

NS = 1e9


class LookError(ValueError):
    """Not an MCAP file this reader can open, or not one of ours."""


def _reader(f: Any) -> Any:
    try:
        from mcap.reader import make_reader
    except ImportError as err:
        from onboard.viz.sink import INSTALL_HINT

        raise LookError(f"reading MCAP needs the mcap library: {INSTALL_HINT}") from err
    try:
        return make_reader(f)
    except Exception as err:  # the library's own errors for a file that is not MCAP
        raise LookError(f"{getattr(f, 'name', f)}: not an MCAP file ({err})") from err


def describe(path: Path) -> dict[str, Any]:
    """Each topic's schema, encodings, message count and first and last log time (s), and
    the file's metadata records (their JSON values decoded)."""
    try:
        f = path.open("rb")
    except OSError as err:
        raise LookError(f"{path}: {err}") from err
    with f:
        reader = _reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise LookError(f"{path}: no summary section (the writer did not finish it)")
        stats = summary.statistics
        topics = {}
        for cid, channel in sorted(summary.channels.items(), key=lambda c: c[1].topic):
            schema = summary.schemas.get(channel.schema_id)
            topics[channel.topic] = {
                "schema": None if schema is None else schema.name,
                "encoding": channel.message_encoding,
                "messages": stats.channel_message_counts.get(cid, 0)}
        spans: dict[str, list[float]] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            span = spans.setdefault(channel.topic, [message.log_time, message.log_time])
            span[0] = min(span[0], message.log_time)
            span[1] = max(span[1], message.log_time)
        for topic, (first, last) in spans.items():
            topics[topic].update(first_s=first / NS, last_s=last / NS)
        metadata = {record.name: {k: _value(v) for k, v in record.metadata.items()}
                    for record in reader.iter_metadata()}
    return {"path": str(path), "messages": stats.message_count,
            "start_s": stats.message_start_time / NS, "end_s": stats.message_end_time / NS,
            "topics": topics, "metadata": metadata}


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text  # a plain string


def series(path: Path, topics: Iterable[str]) -> dict[str, list[tuple[float, dict[str, Any]]]]:
    """The JSON messages of ``topics``, each with its log time (s), in log-time order."""
    wanted = sorted(set(topics))
    out: dict[str, list[tuple[float, dict[str, Any]]]] = {t: [] for t in wanted}
    with path.open("rb") as f:
        reader = _reader(f)
        for _, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
            if channel.message_encoding == "json":
                out[channel.topic].append((message.log_time / NS, json.loads(message.data)))
    return out
