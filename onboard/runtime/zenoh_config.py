"""Zenoh sessions from a json5 file plus explicit flags; loopback-safe defaults."""

from __future__ import annotations

import ipaddress
import json
import re
import socket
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
    listen_on_every_interface: bool = spec(False, doc="let a listen endpoint name every "
                                           "interface (0.0.0.0, [::] and their other "
                                           "spellings); off: each must name one")
    tls_root_ca: str = spec("", doc="tls/ endpoints: the PEM certificate of the authority "
                            "that signs every node's certificate")
    tls_certificate: str = spec("", doc="tls/ endpoints: this node's PEM certificate")
    tls_private_key: str = spec("", doc="tls/ endpoints: this node's PEM private key (owner "
                                "only, as ssh wants a key)")
    tls_mutual: bool = spec(True, doc="tls/ endpoints: each side proves itself with its "
                            "certificate (mutual TLS); off: only the listener does")

    def __post_init__(self) -> None:
        validate(self)
        for endpoint in (*self.connect, *self.listen):
            require("/" in endpoint, f"zenoh endpoint {endpoint!r} is not proto/address")
        if not self.listen_on_every_interface:
            for endpoint in self.listen:
                require(not listens_everywhere(endpoint),
                        f"{endpoint!r} listens on every interface; name one (or set "
                        "listen_on_every_interface)")
        tls = (self.tls_root_ca, self.tls_certificate, self.tls_private_key)
        require(all(tls) or not any(tls), "tls_root_ca, tls_certificate and tls_private_key "
                "go together: name all three or none")
        for endpoint in (*self.connect, *self.listen):
            require(not endpoint.startswith(("tls/", "quic/")) or all(tls),
                    f"{endpoint!r} needs tls_root_ca, tls_certificate and tls_private_key")

    @property
    def tls(self) -> bool:
        return bool(self.tls_root_ca)


# the endpoints whose address is a host and a port
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def listens_everywhere(endpoint: str) -> bool:
    """Whether a listen endpoint names every interface: an empty host, or an unspecified
    address in any spelling the resolver takes (``0.0.0.0``, ``0``, ``0x0``, ``[::]``,
    ``[::0]``, ``[::ffff:0.0.0.0]``)."""
    proto, _, rest = endpoint.partition("/")
    if proto not in _IP_PROTOCOLS:
        return False
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if address.startswith("["):
        host = address[1:address.find("]")] if "]" in address else address[1:]
    else:
        host = address.rpartition(":")[0] if ":" in address else address
    host = host.split("%", 1)[0]
    if not host:
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        try:  # the legacy IPv4 spellings the resolver also takes (0, 0x0, 0.0)
            ip = ipaddress.IPv4Address(socket.inet_aton(host))
        except OSError:
            return False  # a name: resolved to one interface's address
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_unspecified or (mapped is not None and mapped.is_unspecified)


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
    if cfg.tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls_settings(cfg)))
    if not cfg.wait_for_connect and not cfg.connect_timeout_s:
        conf.insert_json5("scouting/delay", "0")
    if cfg.connect_timeout_s > 0 and cfg.connect:
        conf.insert_json5("connect/timeout_ms", json.dumps(int(cfg.connect_timeout_s * 1000)))
        conf.insert_json5("connect/exit_on_failure", "true")
    return conf


def tls_settings(cfg: ZenohConfig) -> dict[str, Any]:
    """zenoh's ``transport/link/tls`` for the node's certificate and key (for both its
    listeners and its connections), the files checked first: each must be there, and the
    private key readable by its owner only."""
    for name, path in (("tls_root_ca", cfg.tls_root_ca), ("tls_certificate",
                                                         cfg.tls_certificate),
                       ("tls_private_key", cfg.tls_private_key)):
        try:
            mode = Path(path).stat().st_mode
        except OSError as err:
            raise ZenohConfigError(f"{name} {path}: {err.strerror or err}") from None
        if name == "tls_private_key" and mode & 0o077:
            raise ZenohConfigError(f"tls_private_key {path}: permissions {mode & 0o777:04o} "
                                   f"let others read it; chmod 600 {path}")
    return {"root_ca_certificate": cfg.tls_root_ca, "enable_mtls": cfg.tls_mutual,
            "listen_certificate": cfg.tls_certificate, "listen_private_key": cfg.tls_private_key,
            "connect_certificate": cfg.tls_certificate,
            "connect_private_key": cfg.tls_private_key}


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
