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

ROOT = Path(__file__).resolve().parents[2]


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


@pytest.mark.parametrize("protocol", ["tls", "quic"])
def test_beacons_pass_between_certified_nodes_only(tmp_path: Path, protocol: str) -> None:
    """On tls/ and quic/ endpoints alike (QUIC takes the same certificates)."""
    pki = make_pki(tmp_path / "pki", ("vehicle2", "vehicle3"))
    stranger = make_pki(tmp_path / "other", ("vehicle2",), authority="someone else")
    endpoint = f"{protocol}/localhost:{free_loopback_port()}"
    edge = V2VEdge.over_zenoh(_tls(pki, "vehicle3", listen=(endpoint,)), 1, (1, 2),
                              receiver_id=3)
    try:
        genuine = open_session(_tls(pki, "vehicle2", connect=(endpoint,)))
        outsider = open_session(_tls(stranger, "vehicle2", connect=(endpoint,)))
        plain = open_session(ZenohConfig(connect=(endpoint.replace(f"{protocol}/", "tcp/"),)))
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


def test_the_routers_acl_goes_by_certificate_name(tmp_path: Path) -> None:
    """configs/zenoh/router-tls-acl.json5 through the Python bindings' router, with the
    platoon's own certificates (onboard keys): every member in by mutual TLS, vehicle N may
    put only its own beacons and declare only its own daemon's token; a node of another
    authority opens no session."""
    import json

    import zenoh

    from onboard.runtime.pki import (
        AUTHORITY_FILE,
        TrustStore,
        issue_node,
        load_signers,
        make_platoon,
    )

    folder = tmp_path / "pki"
    make_platoon(folder, (1, 2, 3, 4))
    issue_node(folder, "router")
    make_platoon(tmp_path / "rogue", (2,))
    endpoint = f"tls/localhost:{free_loopback_port()}"
    conf = zenoh.Config.from_file(str(ROOT / "configs" / "zenoh" / "router-tls-acl.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    for key, name in (("root_ca_certificate", AUTHORITY_FILE), ("listen_certificate",
                      "router.pem"), ("listen_private_key", "router.key")):
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(folder / name)))
    router = zenoh.open(conf)

    def member(v: int, where: Path = folder) -> ZenohConfig:
        return ZenohConfig(mode="client", connect=(endpoint,),
                           tls_root_ca=str(folder / AUTHORITY_FILE),
                           tls_certificate=str(where / f"vehicle-{v}.pem"),
                           tls_private_key=str(where / f"vehicle-{v}.key"))

    trust = TrustStore.load(folder / AUTHORITY_FILE, [folder])
    signers = load_signers(folder, (2, 4))
    edge = V2VEdge.over_zenoh(member(3), 1, (1, 2), receiver_id=3, beacon_keys=trust)
    watcher = open_session(member(3))
    tokens: list[str] = []
    watch = watcher.liveliness().declare_subscriber(
        "platoon/1/daemon/3/*", lambda s: tokens.append(str(s.key_expr)))
    two, four = open_session(member(2)), open_session(member(4))
    pubs = [open_publisher(two, 1, 2), open_publisher(four, 1, 2)]
    decls = []
    try:
        time.sleep(1.0)
        for k in range(1, 6):
            pubs[0].put(encode_beacon(Beacon(2, k, time.time(), 50.0, 25.0, 0.0), signers[2]))
            pubs[1].put(encode_beacon(Beacon(2, 100 + k, time.time(), 50.0, 25.0, 0.0),
                                      signers[4]))  # vehicle 4 on vehicle 2's key
        decls.append(four.liveliness().declare_token("platoon/1/daemon/3/0-x-1"))
        time.sleep(1.0)
        got, rejects = edge.drain()
        with pytest.raises(ZenohConfigError):  # another authority's vehicle 2
            open_session(member(2, tmp_path / "rogue"))
    finally:
        for d in decls:
            d.undeclare()
        watch.undeclare()
        for p in pubs:
            p.undeclare()
        for s in (two, four, watcher):
            s.close()
        edge.close()
        router.close()
    assert [b.seq for b in got] == [1, 2, 3, 4, 5] and rejects == []  # 4's never came
    assert tokens == []  # vehicle 4 may not declare vehicle 3's daemon's token
