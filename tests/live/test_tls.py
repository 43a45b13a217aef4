"""zenoh over mutual TLS, as the daemon's sessions open it: beacons and CAN frames pass
between nodes whose certificates the platoon's authority signed, and nothing from a node
without one; the files are checked before a session opens."""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest

from onboard.core.messages import Beacon
from onboard.core.schema import ConfigError
from onboard.runtime.beacon_wire import encode_beacon
from onboard.runtime.v2v_edge import V2VEdge, open_publisher
from onboard.runtime.zenoh_config import (
    ZenohConfig,
    ZenohConfigError,
    free_loopback_port,
    open_session,
)
from tests.support.tls import make_pki


def _tls(pki: dict[str, tuple[Path, Path]], node: str, ca: str = "ca", **kw: object
         ) -> ZenohConfig:
    return ZenohConfig(tls_root_ca=str(pki[ca][0]), tls_certificate=str(pki[node][0]),
                       tls_private_key=str(pki[node][1]), **kw)  # type: ignore[arg-type]


def _drain(edge: V2VEdge, want: int, timeout_s: float = 4.0) -> list[Beacon]:
    got: list[Beacon] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(got) < want:
        got += edge.drain()[0]
        time.sleep(0.02)
    return got


def test_beacons_pass_between_certified_nodes_only(tmp_path: Path) -> None:
    pki = make_pki(tmp_path / "pki", ("vehicle2", "vehicle3"))
    stranger = make_pki(tmp_path / "other", ("vehicle2",), authority="someone else")
    endpoint = f"tls/localhost:{free_loopback_port()}"
    edge = V2VEdge.over_zenoh(_tls(pki, "vehicle3", listen=(endpoint,)), 1, (1, 2),
                              receiver_id=3)
    try:
        genuine = open_session(_tls(pki, "vehicle2", connect=(endpoint,)))
        outsider = open_session(_tls(stranger, "vehicle2", connect=(endpoint,)))
        plain = open_session(ZenohConfig(connect=(endpoint.replace("tls/", "tcp/"),)))
        pubs = [open_publisher(s, 1, 2) for s in (genuine, outsider, plain)]
        time.sleep(1.0)
        for k in range(1, 6):
            for n, pub in enumerate(pubs):
                pub.put(encode_beacon(Beacon(2, 100 * n + k, time.time(), 50.0, 25.0, 0.0)))
        got = _drain(edge, 5)
        time.sleep(0.5)
        got += edge.drain()[0]
        for s in (genuine, outsider, plain):
            s.close()
    finally:
        edge.close()
    assert [b.seq for b in got] == [1, 2, 3, 4, 5]  # the certified sender's only


def test_the_can_bus_runs_over_tls(tmp_path: Path) -> None:
    pki = make_pki(tmp_path, ("vehicle3", "harness"))
    endpoint = f"tls/localhost:{free_loopback_port()}"
    files = {"tls_root_ca": str(pki["ca"][0])}
    a = can.Bus(interface="zenoh", channel="tls1", listen=endpoint, **files,
                tls_certificate=str(pki["harness"][0]), tls_private_key=str(pki["harness"][1]))
    b = can.Bus(interface="zenoh", channel="tls1", connect=endpoint, **files,
                tls_certificate=str(pki["vehicle3"][0]), tls_private_key=str(pki["vehicle3"][1]))
    try:
        time.sleep(1.0)
        b.send(can.Message(arbitration_id=0x321, data=b"\x01\x02", is_extended_id=False))
        got = a.recv(timeout=3.0)
        assert got is not None and got.arbitration_id == 0x321
    finally:
        a.shutdown()
        b.shutdown()


def test_tls_files_are_checked_before_a_session_opens(tmp_path: Path) -> None:
    pki = make_pki(tmp_path, ("vehicle3",))
    with pytest.raises(ConfigError, match="go together"):
        ZenohConfig(tls_root_ca=str(pki["ca"][0]))
    with pytest.raises(ConfigError, match="needs tls_root_ca"):
        ZenohConfig(connect=("tls/localhost:7447",))
    pki["vehicle3"][1].chmod(0o644)
    with pytest.raises(ZenohConfigError, match=r"permissions 0644.*chmod 600"):
        open_session(_tls(pki, "vehicle3", listen=(f"tls/localhost:{free_loopback_port()}",)))
    with pytest.raises(ZenohConfigError, match=r"tls_root_ca .*missing"):
        open_session(ZenohConfig(tls_root_ca=str(tmp_path / "missing.pem"),
                                 tls_certificate=str(pki["vehicle3"][0]),
                                 tls_private_key=str(pki["vehicle3"][1])))
