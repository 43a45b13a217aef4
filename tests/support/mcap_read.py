"""Reading a recording back as a user's tools would: the `mcap` library's reader (not the
SDK that wrote it), JSON messages checked against the schema the file itself carries,
Foxglove's protobuf scene decoded from the file's own descriptors."""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


@dataclass
class Recording:
    topics: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    encodings: dict[str, tuple[str, str]] = field(default_factory=dict)  # message, schema
    counts: Counter[str] = field(default_factory=Counter)
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    log_times: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    scenes: list[tuple[int, Any]] = field(default_factory=list)  # (log time, decoded)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    invalid: list[str] = field(default_factory=list)
    summary_counts: dict[str, int] = field(default_factory=dict)


def read(path: Path, keep: tuple[str, ...] = ()) -> Recording:
    """Every message, validated; ``keep``: the topics whose messages are kept (prefix match;
    every topic's are counted and validated)."""
    out = Recording()
    validators: dict[int, Any] = {}
    protobuf = DecoderFactory()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, f"{path}: no summary section (not closed?)"
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            out.topics[channel.topic] = schema.name
            out.encodings[channel.topic] = (channel.message_encoding, schema.encoding)
        assert summary.statistics is not None
        out.summary_counts = {summary.channels[cid].topic: n for cid, n in
                              summary.statistics.channel_message_counts.items()}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            topic = channel.topic
            out.counts[topic] += 1
            if channel.message_encoding == "json":
                validator = validators.get(schema.id)
                if validator is None:
                    validator = validators[schema.id] = jsonschema.Draft202012Validator(
                        json.loads(schema.data))
                body = json.loads(message.data)
                errors = list(validator.iter_errors(body))
                if errors:
                    out.invalid.append(f"{topic}: {errors[0].message}")
                if any(topic.startswith(k) for k in keep):
                    out.messages[topic].append(body)
                    out.log_times[topic].append(message.log_time)
            else:
                decode = protobuf.decoder_for(channel.message_encoding, schema)
                assert decode is not None, f"{topic}: no decoder for {schema.name}"
                decoded = decode(message.data)
                if any(topic.startswith(k) for k in keep):
                    out.scenes.append((message.log_time, decoded))
        for record in reader.iter_metadata():
            out.metadata[record.name] = dict(record.metadata)
    return out
