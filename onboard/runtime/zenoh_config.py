"""Zenoh sessions from a json5 file plus explicit flags; loopback-safe defaults."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ZenohConfigError(ValueError):
    pass


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """Explicit endpoints only: nothing listens on all interfaces unless told to."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None  # json5; the fields above override it where set
    multicast_scouting: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ZenohConfigError(f"zenoh mode must be peer, client or router, not {self.mode!r}")
        for endpoint in (*self.connect, *self.listen):
            if "/" not in endpoint:
                raise ZenohConfigError(f"zenoh endpoint {endpoint!r} is not proto/address")
            if endpoint.split("/", 1)[1].startswith(("0.0.0.0", "[::]")):
                raise ZenohConfigError(f"{endpoint!r} listens on every interface; name one")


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
    return conf


def open_session(cfg: ZenohConfig) -> Any:
    import zenoh

    try:
        return zenoh.open(build(cfg))
    except ZenohConfigError:
        raise
    except Exception as err:
        raise ZenohConfigError(f"cannot open a zenoh session ({cfg}): {err}") from err


def config_from_dict(raw: dict[str, Any]) -> ZenohConfig:
    return ZenohConfig(mode=raw.get("mode", "peer"), connect=tuple(raw.get("connect", ())),
                       listen=tuple(raw.get("listen", ())), config_file=raw.get("config_file"),
                       multicast_scouting=bool(raw.get("multicast_scouting", False)))


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (for loopback endpoints)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
