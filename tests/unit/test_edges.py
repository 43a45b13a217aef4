"""The daemon's edges, one at a time: DBC codec, beacon wire format, latency histograms and
the output guard."""

from __future__ import annotations

import math
import random
import struct
import time
from pathlib import Path

import can
import pytest

from onboard.core.guard import guard
from onboard.core.messages import Beacon, Mode, Reason, Reject
from onboard.runtime.beacon_wire import (
    BEACON_SIZE,
    BeaconFormatError,
    decode_beacon,
    encode_beacon,
)
from onboard.runtime.can_codec import (
    EGO,
    MODE,
    NEW_STREAM,
    POSITION,
    RADAR,
    STATUS,
    CanCodec,
    CanCodecError,
    FrameError,
    crc8_j1850,
    stream_update,
)
from onboard.runtime.can_edge import mode_values
from onboard.runtime.timing import LatencyHistogram


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec()


SAMPLES = {
    RADAR: {"gap": 2.37, "rel_speed": -1.25, "status": 0},
    EGO: {"speed": 24.99, "accel": -3.142},
    POSITION: {"position": -1234567.89},
    MODE: {"mode": 1, "reason": 5, "p_acc": 0.64, "score": 0.996, "p_attack": 0.52, "checks": 5,
           "checks_ext": 1},
    STATUS: {"state": 1, "deadline_miss": 0, "model_loaded": 1, "beacons_fresh": 1,
                "radar_valid": 1, "deadline_misses": 3, "rejects": 70, "cycle_max": 450,
                "beacon_auth": 2, "can_auth": 1},
}


def test_crc8_j1850_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B  # the catalogue's check value


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_every_message_round_trips(codec: CanCodec, name: str) -> None:
    frame_id = codec.frame_id(name)
    for counter in (0, 7, 15, 16):
        data = codec.encode(name, SAMPLES[name], counter)
        decoded = codec.decode(frame_id, data)
        assert decoded.counter == counter % 16 and decoded.name == name
        for signal, value in SAMPLES[name].items():
            assert decoded.values[signal] == pytest.approx(value, abs=0.0021)


def test_dbc_documents_cycle_times_and_senders(codec: CanCodec) -> None:
    by_name = {m.name: m for m in codec.db.messages}
    assert by_name[RADAR].cycle_time == 10 and by_name[RADAR].senders == ["RADAR"]
    assert by_name[MODE].cycle_time == 10 and by_name[MODE].senders == ["GUARD"]
    assert by_name[STATUS].cycle_time == 100
    assert by_name[MODE].comment and "CACC" in by_name[MODE].comment


def test_ids_and_enum_values_come_from_the_dbc(codec: CanCodec, tmp_path) -> None:
    """Frame ids and value tables are read from the DBC; the modes must be the core's."""
    assert codec.ids == (0x120, 0x121, 0x200, 0x201, 0x122)
    assert codec.radar_ok == 0
    assert codec.states == {"STARTING": 0, "RUNNING": 1, "DEGRADED": 2, "STOPPING": 3}
    assert codec.choices(MODE, "mode") == {m.name: int(m) for m in Mode}
    from onboard.runtime.resources import dbc_path

    text = dbc_path().read_text()
    moved = tmp_path / "moved.dbc"  # the same bus with the radar on another id
    moved.write_text(text.replace("BO_ 288 RADAR_TRACK", "BO_ 300 RADAR_TRACK")
                     .replace(" 288 ", " 300 ").replace("BO_ 288", "BO_ 300"))
    assert CanCodec(moved).ids.radar == 300
    swapped = tmp_path / "swapped.dbc"  # a mode table that is not the core's
    swapped.write_text(text.replace('VAL_ 512 mode 0 "CACC" 1 "ACC"',
                                    'VAL_ 512 mode 0 "ACC" 1 "CACC"'))
    with pytest.raises(CanCodecError, match="not the core's modes"):
        CanCodec(swapped)


@pytest.mark.parametrize(("mutate", "reason"), [
    (lambda fid, d: (0x7FF, d), Reject.CAN_UNKNOWN_ID),
    (lambda fid, d: (fid, d[:6]), Reject.CAN_BAD_LENGTH),
    (lambda fid, d: (fid, d[:7] + bytes([d[7] ^ 1])), Reject.CAN_BAD_CHECKSUM),
    (lambda fid, d: (fid, bytes([d[0] ^ 0x10]) + d[1:]), Reject.CAN_BAD_CHECKSUM),
])
def test_malformed_frames_are_refused_by_reason(codec: CanCodec, mutate, reason: Reject
                                                ) -> None:
    radar_id = codec.ids.radar
    frame_id, data = mutate(radar_id, codec.encode(RADAR, SAMPLES[RADAR], 3))
    with pytest.raises(FrameError) as err:
        codec.decode(frame_id, data)
    assert err.value.reason is reason


def test_out_of_range_values(codec: CanCodec) -> None:
    with pytest.raises(CanCodecError, match="GUARD_MODE"):
        codec.encode(MODE, {**SAMPLES[MODE], "p_acc": 1.5}, 0)
    # a frame with a valid checksum but p_acc raw 255 (1.02, above its [0|1]): refused on
    # decode (every value of the 2-bit mode is defined since DCACC)
    import cantools

    mode_id = codec.ids.mode
    message = codec.db.get_message_by_frame_id(mode_id)
    raw = bytearray(message.encode({**SAMPLES[MODE], "counter": 0, "checksum": 0},
                                   strict=False))
    raw[2] = 255  # p_acc: bits 16-23
    from onboard.runtime.can_codec import frame_checksum

    raw[7] = frame_checksum(mode_id, raw)
    with pytest.raises(FrameError) as err:
        codec.decode(mode_id, bytes(raw))
    assert err.value.reason is Reject.CAN_OUT_OF_RANGE
    assert cantools  # the real library, not a stand-in


def test_counter_discipline_and_hysteresis() -> None:
    state, reason = stream_update(NEW_STREAM, 5)
    assert reason is None and not state.valid  # one good frame is not yet enough
    state, reason = stream_update(state, 6)
    assert reason is None and state.valid
    state, reason = stream_update(state, 8)  # a frame was lost
    assert reason is Reject.CAN_COUNTER_JUMP and not state.valid
    state, _ = stream_update(state, 9)
    assert not state.valid
    state, _ = stream_update(state, 10)
    assert state.valid
    for c in (11, 12, 13, 14, 15, 0, 1):  # wraps at 16
        state, reason = stream_update(state, c)
        assert reason is None and state.valid


def test_beacon_wire_format() -> None:
    beacon = Beacon(2, 123456, 1765550000.123456, 4901.25, 25.5, -0.75, 4.25, 0.125, 0.5,
                    12.0)  # confidences as f32 carry them
    payload = encode_beacon(beacon)
    assert len(payload) == BEACON_SIZE == 72
    assert decode_beacon(payload) == beacon
    with pytest.raises(BeaconFormatError, match="version 1, expected 2"):  # without them
        decode_beacon(bytes([1]) + payload[1:])
    with pytest.raises(BeaconFormatError, match="sender 2"):  # no f32 holds it
        encode_beacon(beacon._replace(position_conf_m=1e39))
    with pytest.raises(BeaconFormatError, match="bytes"):
        decode_beacon(payload[:-1])
    with pytest.raises(BeaconFormatError, match="version 9"):
        decode_beacon(bytes([9]) + payload[1:])
    with pytest.raises(BeaconFormatError, match="does not fit"):
        encode_beacon(beacon._replace(sender_id=70_000))
    nan = decode_beacon(struct.pack("<BBHIddddffff16s", 2, 0, 2, 1, 0.0, math.nan, 1, 1,
                                    math.nan, 0, 0, 0, bytes(16)))
    assert math.isnan(nan.position_m)  # decoded; the cycle core's validity refuses it
    assert math.isnan(nan.position_conf_m)


def test_a_beacon_says_what_its_sender_drives_and_whether_it_is_detached() -> None:
    """Flags bits 1-2 the sender's mode, bit 3 detached; a beacon of the flags' first
    version (bits 1-7 zero) is a member in CACC behind the leader; reserved bits refused."""
    beacon = Beacon(3, 9, 12.5, 900.0, 24.0, -1.0)
    assert beacon.mode is Mode.CACC and not beacon.detached
    for mode in Mode:
        for detached in (False, True):
            sent = beacon._replace(mode=mode, detached=detached)
            payload = encode_beacon(sent)
            assert payload[1] == int(mode) << 1 | (8 if detached else 0)
            got = decode_beacon(payload)
            assert got == sent and got.mode is mode and got.detached is detached
            key = bytes(range(16))  # the tag covers the flags
            signed = encode_beacon(sent, key)
            assert decode_beacon(signed, {3: key}) == sent
            forged = bytearray(signed)
            forged[1] ^= 0x08
            with pytest.raises(BeaconFormatError, match="does not verify"):
                decode_beacon(bytes(forged), {3: key})
    for bit in range(4, 8):
        payload = bytearray(encode_beacon(beacon))
        payload[1] |= 1 << bit
        with pytest.raises(BeaconFormatError, match="reserved bits"):
            decode_beacon(bytes(payload))
    for mode in (4, -1, 1.5, "ACC"):
        with pytest.raises(BeaconFormatError, match="mode"):
            encode_beacon(beacon._replace(mode=mode))


def test_output_guard_never_lets_nan_reach_the_bus() -> None:
    command = guard(Mode.CACC, Reason.NONE, float("nan"), float("inf"), 0.3)
    values = mode_values(command)
    assert values["mode"] == int(Mode.FAULT)
    assert values["reason"] & Reason.OUTPUT_GUARD
    assert values["p_acc"] == 1.0 and values["score"] == 1.0 and values["p_attack"] == 0.3
    CanCodec().strict_encode(MODE, values, 0)  # and it encodes strictly
    fine = guard(Mode.ACC, Reason.POLICY, 0.25, 1.2, -0.0)
    assert fine == (Mode.ACC, Reason.POLICY, 0.25, 1.0, 0.0, 0)  # clamped, not a fault


def test_latency_histogram_quantiles() -> None:
    rng = random.Random(3)
    values = sorted(int(rng.lognormvariate(11, 0.6)) for _ in range(50_000))
    h = LatencyHistogram()
    for v in values:
        h.record(v)
    for q in (0.5, 0.99, 0.999):
        exact = values[int(q * len(values)) - 1] / 1e3
        assert exact <= h.quantile_us(q) <= exact * 1.035
    assert h.summary()["max_us"] == values[-1] / 1e3
    assert h.count == len(values)



@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_compiled_codec_equals_cantools_strict(codec: CanCodec, name: str) -> None:
    """The per-cycle codec is derived from the DBC; cantools' strict codec is the reference."""
    frame_id = codec.frame_id(name)
    rng = random.Random(frame_id)
    message = codec.db.get_message_by_frame_id(frame_id)
    signals = [s for s in message.signals if s.name not in ("counter", "checksum")]
    for i in range(2000):
        values = {}
        for sig in signals:
            if sig.scale == 1 and sig.offset == 0:
                values[sig.name] = rng.randint(int(sig.minimum), int(sig.maximum))
            else:
                values[sig.name] = rng.uniform(sig.minimum, sig.maximum)
        ours = codec.encode(frame_id, values, i)
        assert ours == codec.strict_encode(frame_id, values, i), values
        assert codec.decode(frame_id, ours).values == codec.strict_decode(frame_id, ours)
    with pytest.raises(CanCodecError):
        codec.strict_encode(frame_id, {**values, signals[0].name: signals[0].maximum + 1}, 0)
    with pytest.raises(CanCodecError):
        codec.encode(frame_id, {**values, signals[0].name: signals[0].maximum + 1}, 0)


def test_v2v_edge_decodes_a_fake_source_and_counts_each_reject() -> None:
    """The V2V edge over a payload queue (the zenoh rings' stand-in): every payload becomes a
    beacon or exactly one reject; the warm pass decodes again and counts nothing."""
    from onboard.runtime.v2v_edge import QueuedPayloads, V2VEdge

    keys = {1: bytes([1]) * 32, 2: bytes([2]) * 32}
    source = QueuedPayloads()
    edge = V2VEdge(source, keys)
    genuine = Beacon(2, 7, 100.0, 50.0, 20.0, 0.0)
    source.put(encode_beacon(genuine, keys[2]))
    source.put(encode_beacon(genuine))  # unsigned
    source.put(encode_beacon(genuine, bytes(32)))  # a stranger's key
    source.put(b"\x01short")
    beacons, rejects = edge.drain()
    assert beacons == (genuine,)
    assert sorted(rejects) == [Reject.BEACON_MALFORMED] + [Reject.BEACON_UNAUTHENTICATED] * 2
    edge.warm()
    assert edge.drain() == ((), [])  # taken once; the warm pass added nothing


def test_the_warm_pass_verifies_no_signature_again(tmp_path: Path) -> None:
    """Under ``warm_us`` the last drain is decoded again before the deadline: its ECDSA
    signatures (70-150 us each) were verified once, in the drain, and are not again."""
    from onboard.runtime.pki import AUTHORITY_FILE, TrustStore, load_signers, make_platoon
    from onboard.runtime.v2v_edge import QueuedPayloads, V2VEdge

    make_platoon(tmp_path, (1, 2))
    signers = load_signers(tmp_path, (1, 2))
    trust = TrustStore.load(tmp_path / AUTHORITY_FILE, [tmp_path])
    calls = []
    verify = trust.verify
    trust.verify = lambda *a: calls.append(a) or verify(*a)  # type: ignore[method-assign]
    source = QueuedPayloads()
    edge = V2VEdge(source, trust)
    genuine = Beacon(2, 7, time.time(), 50.0, 20.0, 0.0)
    source.put(encode_beacon(genuine, signers[2]))
    beacons, rejects = edge.drain()
    assert beacons == (genuine,) and rejects == [] and len(calls) == 1
    edge.warm()
    assert len(calls) == 1


def test_a_beacon_claiming_another_sender_than_its_key_is_refused() -> None:
    """Through a router's access control vehicle 2 may publish only on its own key, but the
    edge used to drop the key and take the beacon's claim: vehicle 2's beacons claiming the
    leader were taken as the leader's. Now each beacon must claim its key's sender, signed
    or not (an insider holds a valid key of its own)."""
    from onboard.runtime.v2v_edge import QueuedPayloads, V2VEdge

    keys = {1: bytes([1]) * 32, 2: bytes([2]) * 32}
    source = QueuedPayloads()
    edge = V2VEdge(source, keys)
    leader = Beacon(1, 7, 100.0, 80.0, 20.0, 0.0)
    source.put(encode_beacon(leader, keys[1]), sender=1)
    source.put(encode_beacon(leader, keys[1]), sender=2)  # replayed onto 2's key
    source.put(encode_beacon(leader._replace(seq=8), keys[1]))  # no key known: by claim
    beacons, rejects = edge.drain()
    assert beacons == (leader, leader._replace(seq=8))
    assert rejects == [Reject.BEACON_WRONG_KEY]
    unsigned = V2VEdge(QueuedPayloads())
    unsigned.source.put(encode_beacon(leader), sender=2)  # type: ignore[attr-defined]
    assert unsigned.drain() == ((), [Reject.BEACON_WRONG_KEY])


def test_own_id_from_another_node_is_counted_and_said(caplog: pytest.LogCaptureFixture) -> None:
    """Another node writing this daemon's GUARD_MODE id on its bus (a second daemon of the
    vehicle, say): refused, counted, and said in the log."""
    import logging

    from onboard.runtime.can_edge import CanConfig, CanEdge

    codec = CanCodec()
    other = can.Bus(interface="virtual", channel="own-id-test")
    mine = can.Bus(interface="virtual", channel="own-id-test")
    try:
        edge = CanEdge(mine, codec, CanConfig(interface="virtual"))
        other.send(can.Message(arbitration_id=codec.ids.mode, is_extended_id=False,
                               data=codec.encode(MODE, SAMPLES[MODE], 0)))
        with caplog.at_level(logging.WARNING):
            _, _, rejects = edge.drain(0.0)
        assert rejects == [Reject.CAN_FOREIGN_OWN_ID]
        assert any("own id from another node" in r.getMessage() for r in caplog.records)
    finally:
        other.shutdown()
        mine.shutdown()


def test_the_ego_sample_carries_the_newest_position(caplog: pytest.LogCaptureFixture) -> None:
    """EGO_POSITION rides on the ego samples while it is at most 0.1 s old, in either order
    of the two frames; without it the sample has none, and the log says so once."""
    import logging

    from onboard.runtime.can_edge import CanConfig, CanEdge

    codec = CanCodec()
    rig = can.Bus(interface="virtual", channel="position-test")
    mine = can.Bus(interface="virtual", channel="position-test")

    def send(name: str, values: dict, counter: int) -> None:
        rig.send(can.Message(arbitration_id=codec.frame_id(name), is_extended_id=False,
                             data=codec.encode(name, values, counter)))

    try:
        edge = CanEdge(mine, codec, CanConfig(interface="virtual"))
        with caplog.at_level(logging.WARNING):
            for k in range(3):  # valid from the second frame in sequence (the hysteresis)
                send(EGO, SAMPLES[EGO], k)
                _, ego, _ = edge.drain(0.01 * k)
            assert ego is not None and ego.position_m is None
        said = [r for r in caplog.records if "EGO_POSITION" in r.getMessage()]
        assert len(said) == 1  # once, not every cycle
        for k in range(3, 5):
            send(EGO, SAMPLES[EGO], k)
            send(POSITION, {"position": 812.25}, k)  # the position after the ego frame
            _, ego, rejects = edge.drain(0.01 * k)
        assert rejects == [] and ego.position_m == pytest.approx(812.25)
        send(EGO, SAMPLES[EGO], 5)
        assert edge.drain(0.12)[1].position_m == pytest.approx(812.25)  # held 0.08 s
        send(EGO, SAMPLES[EGO], 6)
        assert edge.drain(0.15)[1].position_m is None  # 0.11 s old: unknown
    finally:
        rig.shutdown()
        mine.shutdown()


def test_frames_that_are_not_the_dbcs_data_frames_are_refused_whatever_their_id() -> None:
    """An extended-id, remote or error frame carrying the radar's id is no RADAR_TRACK: each
    is a CAN_NOT_DATA_FRAME reject (they used to be decoded as radar tracks)."""
    from onboard.runtime.can_edge import CanConfig, CanEdge

    codec = CanCodec()
    other = can.Bus(interface="virtual", channel="not-data-test")
    mine = can.Bus(interface="virtual", channel="not-data-test")
    try:
        edge = CanEdge(mine, codec, CanConfig(interface="virtual"))
        data = codec.encode(codec.ids.radar, SAMPLES[RADAR], 0)
        for kind in ({"is_extended_id": True}, {"is_remote_frame": True, "dlc": 8},
                     {"is_error_frame": True}):
            other.send(can.Message(arbitration_id=codec.ids.radar, data=None if
                                   kind.get("is_remote_frame") else data,
                                   **{"is_extended_id": False, **kind}))
        radar, _, rejects = edge.drain(0.0)
        assert radar is None and rejects == [Reject.CAN_NOT_DATA_FRAME] * 3
    finally:
        other.shutdown()
        mine.shutdown()


class _FailingBus(can.BusABC):
    """A bus whose receive fails as SocketCAN's does on an interface that went down."""

    def __init__(self) -> None:
        super().__init__(channel="failing")
        self.calls = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.calls += 1
        raise can.CanOperationError("Error receiving: [Errno 100] Network is down")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("down")


def test_a_receive_error_is_a_counted_reject_not_an_exit(caplog: pytest.LogCaptureFixture
                                                          ) -> None:
    import logging

    from onboard.runtime.can_edge import CanConfig, CanEdge

    bus = _FailingBus()
    edge = CanEdge(bus, CanCodec(), CanConfig(interface="virtual"))
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            assert edge.drain(0.0) == (None, None, [Reject.CAN_RECEIVE_ERROR])
    assert bus.calls == 3  # one try a cycle, not a spin
    assert any("CAN receive error" in r.getMessage() for r in caplog.records)
    bus.shutdown()
