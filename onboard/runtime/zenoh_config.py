"""Zenoh sessions from a json5 file plus explicit flags; loopback-safe defaults."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.core.schema import ConfigError, require, spec, validate


class ZenohConfigError(ConfigError):
    """A zenoh configuration that cannot work, or a session that cannot be opened with it."""


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """Explicit endpoints only: nothing listens on all interfaces unless told to."""

    mode: str = spec("peer", choices=("peer", "client", "router"))
    connect: tuple[str, ...] = spec((), doc="endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: tuple[str, ...] = spec((), doc="endpoints to listen on (nothing unless named)")
    config_file: str = spec("", doc="a json5 session config (access control, credentials); "
                            "the keys above override it")
    multicast_scouting: bool = spec(False, doc="find peers by multicast (off: endpoints only)")
    connect_timeout_s: float = spec(0.0, ge=0, le=600, doc="> 0: opening fails unless an "
                                    "endpoint of connect answers within this long (0: keep "
                                    "trying in the background)")
    wait_for_connect: bool = spec(True, doc="opening waits (up to 0.5 s, zenoh's scouting "
                                  "delay) for the connect endpoints; false: it returns at "
                                  "once and they connect in the background")

    def __post_init__(self) -> None:
        validate(self)
        for endpoint in (*self.connect, *self.listen):
            require("/" in endpoint, f"zenoh endpoint {endpoint!r} is not proto/address")
            require(not endpoint.split("/", 1)[1].startswith(("0.0.0.0", "[::]")),
                    f"{endpoint!r} listens on every interface; name one")


def build(cfg: ZenohConfig) -> Any:
    import zenoh

    if cfg.config_file:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise ZenohConfigError(f"zenoh config file {path} does not exist")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as err:  # zenoh raises ZError
            raise ZenohConfigError(f"{path}: {err}") from err
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if not cfg.wait_for_connect and not cfg.connect_timeout_s:
        conf.insert_json5("scouting/delay", "0")
    if cfg.connect_timeout_s > 0 and cfg.connect:
        conf.insert_json5("connect/timeout_ms", json.dumps(int(cfg.connect_timeout_s * 1000)))
        conf.insert_json5("connect/exit_on_failure", "true")
    return conf


def open_session(cfg: ZenohConfig) -> Any:
    import zenoh

    try:
        return zenoh.open(build(cfg))
    except ZenohConfigError:
        raise
    except Exception as err:  # zenoh raises ZError, its message ends with a source location
        reason = re.sub(r" at \S+\.rs:\d+\.?$", "", str(err).strip())
        where = ", ".join(f"{name} {list(getattr(cfg, name))}" for name in ("connect", "listen")
                          if getattr(cfg, name))
        raise ZenohConfigError(f"cannot open a zenoh {cfg.mode} session"
                               f"{f' ({where})' if where else ''}: {reason}") from err


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (for loopback endpoints)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
