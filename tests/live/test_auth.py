"""V2V authenticity: the beacon's HMAC tag, verified at the V2V edge with a real zenoh
session, and zenoh's own access control (the shipped router ACL) in front of it."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from onboard.core.messages import Beacon, Reject
from onboard.runtime.beacon_wire import (
    BEACON_SIZE,
    BeaconAuthError,
    BeaconFormatError,
    KeyFileError,
    decode_beacon,
    encode_beacon,
    load_keys,
    write_keys,
)
from onboard.runtime.v2v_edge import V2VEdge, open_publisher
from onboard.runtime.zenoh_config import (
    ZenohConfig,
    ZenohConfigError,
    free_loopback_port,
    open_session,
)

ROOT = Path(__file__).resolve().parents[2]
KEYS = {1: bytes(range(32)), 2: bytes(range(32, 64))}


def beacon(sender: int = 2, seq: int = 1) -> Beacon:
    return Beacon(sender, seq, time.time(), 500.0, 25.0, 0.1)


def _drain(edge: V2VEdge, outcomes: int, timeout_s: float = 5.0
           ) -> tuple[list[Beacon], list[Reject]]:
    """What the edge takes in until ``outcomes`` beacons and rejects have come, or the
    time-out."""
    deadline = time.monotonic() + timeout_s
    got: list[Beacon] = []
    rejects: list[Reject] = []
    while time.monotonic() < deadline and len(got) + len(rejects) < outcomes:
        b, r = edge.drain()
        got += b
        rejects += r
        time.sleep(0.01)
    return got, rejects


def test_tag_verifies_and_any_change_breaks_it() -> None:
    wire = encode_beacon(beacon(), KEYS[2])
    assert len(wire) == BEACON_SIZE
    assert decode_beacon(wire, KEYS) == decode_beacon(wire)  # same values, verified
    for i in range(BEACON_SIZE):  # every byte is covered: header, fields and the tag
        if i == 1:
            continue  # the flags byte: clearing it is "unauthenticated", checked below
        tampered = bytearray(wire)
        tampered[i] ^= 0x01
        with pytest.raises(BeaconFormatError):  # the version byte: malformed; else auth
            decode_beacon(bytes(tampered), KEYS)
    with pytest.raises(BeaconAuthError, match="unauthenticated"):
        decode_beacon(encode_beacon(beacon()), KEYS)
    with pytest.raises(BeaconAuthError, match="does not verify"):
        decode_beacon(encode_beacon(beacon(), KEYS[1]), KEYS)  # 1's key, claiming 2
    with pytest.raises(BeaconAuthError, match="no key"):
        decode_beacon(encode_beacon(beacon(sender=7), os.urandom(32)), KEYS)


def test_key_files(tmp_path: Path) -> None:
    path = tmp_path / "keys.toml"
    write_keys(str(path), KEYS)
    assert load_keys(str(path)) == KEYS
    assert path.stat().st_mode & 0o777 == 0o600  # secrets: owner only
    two = "a" * 32
    for data, message in (
            (b"[keys]\n2 = 'abcd'\n", "fewer than 16"),
            (b"[keys]\ntwo = '00'\n", 'not id = "hex key"'),
            (b"[keys]\n2 = 1234\n", 'not id = "hex key"'),
            (f"[keys]\n2 = '{two}'\n'02' = '{two}'\n".encode(), "sender 2 has two keys"),
            (f"[keys]\n0 = '{two}'\n".encode(), "sender id 0 is not one of the wire's"),
            (f"[keys]\n65536 = '{two}'\n".encode(), "sender id 65536 is not"),
            (f"[keys]\n-1 = '{two}'\n".encode(), "not id"),
            (f"[keys]\n2 = 'zz{two}'\n".encode(), "is not hex"),
            (f"x = 1\n[keys]\n2 = '{two}'\n".encode(), "nothing else"),
            (b"x = 1\n", r"\[keys\] table"), (b"[keys\n", "keys.toml"),
            (b"[keys]\n2 = '\xff\xfe'\n", "not UTF-8")):
        path.write_bytes(data)
        path.chmod(0o600)
        with pytest.raises(KeyFileError, match=message) as caught:
            load_keys(str(path))
        assert "\n" not in str(caught.value) and str(path) in str(caught.value)
    # others may not read it: refused as ssh refuses such a key, whatever it holds
    write_keys(str(path), KEYS)
    for mode in (0o640, 0o604, 0o644):
        path.chmod(mode)
        with pytest.raises(KeyFileError, match=f"permissions {mode:04o}.*chmod 600"):
            load_keys(str(path))
    # writing it again makes it owner-only, whatever it was, and leaves nothing beside it
    write_keys(str(path), KEYS)
    assert path.stat().st_mode & 0o777 == 0o600 and load_keys(str(path)) == KEYS
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keys.toml"]
    with pytest.raises(KeyFileError, match=r"(?i)no such file"):
        load_keys(str(tmp_path / "missing.toml"))


def test_edge_accepts_only_beacons_whose_tag_verifies() -> None:
    """A real zenoh session: the genuine sender signs; an outsider sends the same beacon
    unsigned, and one with a key of its own. Only the genuine ones reach the core."""
    port = free_loopback_port()
    edge = V2VEdge.over_zenoh(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), 1, (1, 2),
                              receiver_id=3, beacon_keys=KEYS)
    session = open_session(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    pub = open_publisher(session, 1, 2)
    try:
        time.sleep(0.5)
        for k in range(1, 11):
            pub.put(encode_beacon(beacon(seq=k), KEYS[2]))
            pub.put(encode_beacon(beacon(seq=1000 + k)))  # outsider, no key
            pub.put(encode_beacon(beacon(seq=2000 + k), os.urandom(32)))  # outsider's key
        got, rejects = _drain(edge, 30)
    finally:
        pub.undeclare()
        session.close()
        edge.close()
    assert [b.seq for b in got] == list(range(1, 11))
    assert rejects == [Reject.BEACON_UNAUTHENTICATED] * 20


def test_edge_needs_a_key_for_every_sender_it_hears() -> None:
    with pytest.raises(KeyFileError, match=r"senders \[1\]"):
        V2VEdge.over_zenoh(ZenohConfig(), 1, (1, 2), beacon_keys={2: KEYS[2]})


def _client(tmp: Path, endpoint: str, user: str, password: str) -> ZenohConfig:
    conf = tmp / f"{user}.json5"
    conf.write_text(json.dumps({"transport": {"auth": {"usrpwd": {"user": user,
                                                                  "password": password}}}}))
    return ZenohConfig(mode="client", connect=(endpoint,), config_file=str(conf))


def test_router_acl_drops_a_publisher_that_is_not_the_sender(tmp_path: Path) -> None:
    """configs/zenoh/router-acl.json5 through the Python bindings' router: vehicle 4 is a
    member with a password, but may publish only its own beacons; its forgeries of vehicle
    2's never reach vehicle 3's edge, not even as a reject."""
    import zenoh

    users = tmp_path / "users.txt"
    users.write_text("vehicle2:pw-two\nvehicle3:pw-three\nvehicle4:pw-four\n")
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    conf = zenoh.Config.from_file(str(ROOT / "configs" / "zenoh" / "router-acl.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
    router = zenoh.open(conf)
    edge = V2VEdge.over_zenoh(_client(tmp_path, endpoint, "vehicle3", "pw-three"), 1, (1, 2),
                   receiver_id=3)
    genuine = open_session(_client(tmp_path, endpoint, "vehicle2", "pw-two"))
    intruder = open_session(_client(tmp_path, endpoint, "vehicle4", "pw-four"))
    pubs = [open_publisher(genuine, 1, 2), open_publisher(intruder, 1, 2)]
    try:
        time.sleep(0.5)
        for k in range(1, 11):
            pubs[0].put(encode_beacon(beacon(seq=k)))
            pubs[1].put(encode_beacon(beacon(seq=5000 + k)))
        time.sleep(0.5)
        got, rejects = edge.drain()
        with pytest.raises(ZenohConfigError, match="cannot open"):
            open_session(_client(tmp_path, endpoint, "vehicle2", "wrong"))
    finally:
        for p in pubs:
            p.undeclare()
        for s in (genuine, intruder):
            s.close()
        edge.close()
        router.close()
    assert [b.seq for b in got] == list(range(1, 11)) and rejects == []


def test_an_insider_cannot_speak_for_the_leader_on_its_own_key() -> None:
    """Vehicle 2 holds a valid key (its own) and may publish on its own key expression: a
    beacon on it that claims the leader, signed with the leader's key it somehow has or not,
    is refused at the edge (BEACON_WRONG_KEY), on a real session."""
    port = free_loopback_port()
    edge = V2VEdge.over_zenoh(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), 1, (1, 2),
                              receiver_id=3, beacon_keys=KEYS)
    session = open_session(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)))
    pub = open_publisher(session, 1, 2)
    try:
        time.sleep(0.5)
        for k in range(1, 6):
            pub.put(encode_beacon(beacon(seq=k)._replace(sender_id=1), KEYS[1]))
            pub.put(encode_beacon(beacon(seq=100 + k), KEYS[2]))  # its own, genuine
        got, rejects = _drain(edge, 10)
    finally:
        pub.undeclare()
        session.close()
        edge.close()
    assert [(b.sender_id, b.seq) for b in got] == [(2, 100 + k) for k in range(1, 6)]
    assert rejects == [Reject.BEACON_WRONG_KEY] * 5
