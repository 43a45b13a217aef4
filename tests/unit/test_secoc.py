"""SecOC-style authenticated CAN frames: the MAC frame beside each secured frame, the
time-based freshness value, forged, replayed and stale frames refused, at both ends (the
daemon's CAN edge and the vehicle's), on a python-can virtual bus through the real DBC."""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import pytest

from onboard.core.guard import guard
from onboard.core.messages import Mode, Reason, Reject
from onboard.runtime.beacon_wire import KeyFileError
from onboard.runtime.can_codec import EGO, POSITION, RADAR, CanCodec, FrameError
from onboard.runtime.can_edge import CanConfig, CanEdge
from onboard.runtime.secoc import SecOc, load_secoc_keys, write_secoc_keys


class Clock:
    def __init__(self, t: float = 1_800_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def keys(tmp_path: Path) -> dict[str, bytes]:
    return write_secoc_keys(str(tmp_path / "can-keys.toml"))


def _pair(keys: dict[str, bytes], clock: Clock) -> tuple[SecOc, SecOc, CanCodec]:
    codec = CanCodec()
    return SecOc(keys, codec, clock=clock), SecOc(keys, codec, clock=clock), codec


def _radar(codec: CanCodec, k: int, gap: float = 2.0) -> bytes:
    return codec.encode(RADAR, {"gap": gap, "rel_speed": 0.0, "status": 0}, k)


def test_a_secured_frame_is_taken_with_its_mac_frame_only(keys: dict[str, bytes]) -> None:
    clock = Clock()
    tx, rx, codec = _pair(keys, clock)
    rid = codec.ids.radar
    data = _radar(codec, 1)
    auth_id, auth = tx.protect(rid, data)
    assert auth_id == codec.frame_id("RADAR_TRACK_AUTH") and len(auth) == 8
    assert rx.hold(rid, data) is None
    assert rx.check(auth_id, auth) == (rid, data)
    # a forged frame with the genuine frame's MAC, a MAC frame of bytes, a bit flipped
    for forged_data, forged_auth in ((_radar(codec, 2, 33.3), auth), (data, bytes(8)),
                                     (data, auth[:5] + bytes([auth[5] ^ 1]) + auth[6:])):
        rx.hold(rid, forged_data)
        assert rx.check(auth_id, forged_auth) is Reject.CAN_UNAUTHENTICATED
    assert rx.check(auth_id, auth) is Reject.CAN_REPLAYED  # the genuine pair, again
    _, fresh, _ = _pair(keys, clock)
    assert fresh.check(auth_id, auth) is Reject.CAN_UNAUTHENTICATED  # no frame held for it


def test_replayed_and_stale_frames_are_refused(keys: dict[str, bytes]) -> None:
    clock = Clock()
    tx, rx, codec = _pair(keys, clock)
    rid = codec.ids.radar
    data = _radar(codec, 1)
    auth_id, auth = tx.protect(rid, data)
    rx.hold(rid, data)
    assert rx.check(auth_id, auth) == (rid, data)
    rx.hold(rid, data)  # the same pair again: its freshness is not newer
    assert rx.check(auth_id, auth) is Reject.CAN_REPLAYED
    old_id, old = tx.protect(rid, data)  # recorded, and played back later
    clock.t += 0.5
    rx.hold(rid, data)
    assert rx.check(old_id, old) is Reject.CAN_STALE
    early = SecOc(keys, codec, clock=Clock(clock.t + 1.0))  # a sender's clock 1 s ahead
    rx.hold(rid, data)
    assert rx.check(*early.protect(rid, data)) is Reject.CAN_STALE


def test_a_sender_that_restarts_is_not_locked_out(keys: dict[str, bytes]) -> None:
    """The freshness value is the sender's clock: a new sender (no state) goes on."""
    clock = Clock()
    tx, rx, codec = _pair(keys, clock)
    rid = codec.ids.radar
    for k in range(3):
        clock.t += 0.01
        rx.hold(rid, _radar(codec, k))
        assert isinstance(rx.check(*tx.protect(rid, _radar(codec, k))), tuple)
    restarted = SecOc(keys, codec, clock=clock)
    clock.t += 0.01
    rx.hold(rid, _radar(codec, 3))
    assert rx.check(*restarted.protect(rid, _radar(codec, 3))) == (rid, _radar(codec, 3))


def test_the_freshness_value_wraps_its_24_bits(keys: dict[str, bytes]) -> None:
    clock = Clock(float((1 << 24) * 100 - 5) / 1e3)  # 5 ms before the low bits wrap
    tx, rx, codec = _pair(keys, clock)
    rid = codec.ids.radar
    for k in range(10):
        clock.t += 0.001
        rx.hold(rid, _radar(codec, k))
        assert isinstance(rx.check(*tx.protect(rid, _radar(codec, k))), tuple), k


def test_a_forged_frame_between_a_frame_and_its_mac_does_not_push_it_out(
        keys: dict[str, bytes]) -> None:
    clock = Clock()
    tx, rx, codec = _pair(keys, clock)
    rid = codec.ids.radar
    data = _radar(codec, 1)
    auth = tx.protect(rid, data)
    rx.hold(rid, data)
    rx.hold(rid, _radar(codec, 2, 33.3))  # the attacker's, no MAC of its own
    assert rx.check(*auth) == (rid, data)
    clock.t += 0.2
    assert rx.expire() == [Reject.CAN_UNAUTHENTICATED]  # the forged one, counted once


def test_key_files_are_strict(tmp_path: Path) -> None:
    path = tmp_path / "k.toml"
    write_secoc_keys(str(path))
    assert path.stat().st_mode & 0o777 == 0o600 and len(load_secoc_keys(str(path))) == 3
    for text, message in (('[keys]\nRADAR = "00"\n', "has 1 bytes"),
                          ('[keys]\nRADAR = "zz"\n', "not hex"),
                          ('[keys]\nBRAKES = "' + "00" * 16 + '"\n', "not one of the nodes"),
                          ('[keys]\nRADAR = "' + "00" * 16 + '"\n', "no key for EGO, GUARD"),
                          ("keys = 1\n", r"one \[keys\] table")):
        path.write_text(text)
        path.chmod(0o600)
        with pytest.raises(KeyFileError, match=message):
            load_secoc_keys(str(path))
    path.chmod(0o644)
    with pytest.raises(KeyFileError, match="chmod 600"):
        load_secoc_keys(str(path))


def test_authenticators_are_not_decoded_as_data_frames() -> None:
    codec = CanCodec()
    with pytest.raises(FrameError, match="an authenticator"):
        codec.decode(codec.frame_id("GUARD_MODE_AUTH"), bytes(8))


# --------------------------------------------------------------- the daemon's edge, on a bus


def _edge(keys: dict[str, bytes] | None, channel: str) -> tuple[CanEdge, can.BusABC, CanCodec]:
    codec = CanCodec()
    bus = can.Bus(interface="virtual", channel=channel)
    secoc = None if keys is None else SecOc(keys, codec)
    return CanEdge(bus, codec, CanConfig(interface="virtual"), secoc=secoc), \
        can.Bus(interface="virtual", channel=channel), codec


_channels = itertools.count()


def test_the_edge_takes_authenticated_inputs_only(keys: dict[str, bytes]) -> None:
    edge, vehicle, codec = _edge(keys, f"secoc{next(_channels)}")
    sensors = SecOc(keys, codec)
    try:
        def send(frame: str, values: dict[str, float], k: int, mac: bool = True) -> None:
            fid = codec.frame_id(frame)
            data = codec.encode(frame, values, k)
            vehicle.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            if mac:
                aid, auth = sensors.protect(fid, data)
                vehicle.send(can.Message(arbitration_id=aid, data=auth, is_extended_id=False))

        import time

        for k in range(3):
            send(RADAR, {"gap": 2.0, "rel_speed": 0.0, "status": 0}, k)
            send(EGO, {"speed": 25.0, "accel": 0.0}, k)
            send(POSITION, {"position": 1000.0}, k)
        radar, ego, rejects = edge.drain(time.time())
        assert radar is not None and radar.gap_m == pytest.approx(2.0)
        assert ego is not None and ego.position_m == pytest.approx(1000.0) and rejects == []
        send(RADAR, {"gap": 33.3, "rel_speed": 0.0, "status": 0}, 3, mac=False)  # forged
        radar, _, rejects = edge.drain(time.time())
        assert radar is None and rejects == []  # held for its MAC frame...
        time.sleep(0.15)
        radar, _, rejects = edge.drain(time.time())
        assert radar is None and rejects == [Reject.CAN_UNAUTHENTICATED]  # ...which never came
        # its own mode command goes out with a MAC frame that the vehicle verifies
        edge.send_mode(guard(Mode.ACC, Reason.POLICY, 0.9, 0.5, 0.2))
        edge.send_status({"state": 1, "deadline_miss": 0, "model_loaded": 1,
                          "beacons_fresh": 1, "radar_valid": 1, "deadline_misses": 0,
                          "rejects": 0, "cycle_max": 10, "beacon_auth": 2})
        got = [vehicle.recv(timeout=1.0) for _ in range(3)]
        assert [m.arbitration_id for m in got] == [codec.ids.mode,
                                                   codec.frame_id("GUARD_MODE_AUTH"),
                                                   codec.ids.status]
        car = SecOc(keys, codec)
        car.hold(got[0].arbitration_id, bytes(got[0].data))
        assert isinstance(car.check(got[1].arbitration_id, bytes(got[1].data)), tuple)
        status = codec.decode(codec.ids.status, bytes(got[2].data)).values
        assert status["can_auth"] == 1
    finally:
        edge.bus.shutdown()
        vehicle.shutdown()


def test_counter_only_reads_past_authenticators_and_says_so() -> None:
    edge, vehicle, codec = _edge(None, f"secoc{next(_channels)}")
    try:
        import time

        for k in range(3):
            data = codec.encode(RADAR, {"gap": 2.0, "rel_speed": 0.0, "status": 0}, k)
            vehicle.send(can.Message(arbitration_id=codec.ids.radar, data=data,
                                     is_extended_id=False))
            vehicle.send(can.Message(arbitration_id=codec.frame_id("RADAR_TRACK_AUTH"),
                                     data=bytes(8), is_extended_id=False))
        radar, _, rejects = edge.drain(time.time())
        assert radar is not None and rejects == []
        edge.send_status({"state": 1, "deadline_miss": 0, "model_loaded": 1,
                          "beacons_fresh": 1, "radar_valid": 1, "deadline_misses": 0,
                          "rejects": 0, "cycle_max": 10, "beacon_auth": 0})
        msg = vehicle.recv(timeout=1.0)
        assert msg is not None
        assert codec.decode(codec.ids.status, bytes(msg.data)).values["can_auth"] == 0
    finally:
        edge.bus.shutdown()
        vehicle.shutdown()
