"""The daemon's edges, one at a time: DBC codec, beacon wire format, the zenoh CAN bus,
latency histograms, output guard and configuration."""

from __future__ import annotations

import math
import random
import struct
import time

import can
import pytest

from onboard.core.config import ConfigError
from onboard.core.cycle import CycleOutputs
from onboard.core.detector import DetectorOutput
from onboard.core.messages import Beacon, Mode, Reason, Reject
from onboard.runtime.beacon_wire import (
    BEACON_SIZE,
    BeaconFormatError,
    decode_beacon,
    encode_beacon,
)
from onboard.runtime.can_codec import (
    EGO_ID,
    MODE_ID,
    NEW_STREAM,
    RADAR_ID,
    STATUS_ID,
    CanCodec,
    CanCodecError,
    FrameError,
    crc8_j1850,
    stream_update,
)
from onboard.runtime.daemon import mode_frame_values
from onboard.runtime.daemon_config import parse
from onboard.runtime.timing import LatencyHistogram
from onboard.runtime.zenoh_config import free_loopback_port


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec()


SAMPLES = {
    RADAR_ID: {"gap": 2.37, "rel_speed": -1.25, "status": 0},
    EGO_ID: {"speed": 24.99, "accel": -3.142},
    MODE_ID: {"mode": 1, "reason": 5, "p_acc": 0.64, "score": 0.996, "p_attack": 0.52},
    STATUS_ID: {"state": 1, "deadline_miss": 0, "model_loaded": 1, "beacons_fresh": 1,
                "radar_valid": 1, "deadline_misses": 3, "rejects": 70, "cycle_max": 450},
}


def test_crc8_j1850_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B  # the catalogue's check value


@pytest.mark.parametrize("frame_id", sorted(SAMPLES))
def test_every_message_round_trips(codec: CanCodec, frame_id: int) -> None:
    for counter in (0, 7, 15, 16):
        data = codec.encode(frame_id, SAMPLES[frame_id], counter)
        decoded = codec.decode(frame_id, data)
        assert decoded.counter == counter % 16
        for name, value in SAMPLES[frame_id].items():
            assert decoded.values[name] == pytest.approx(value, abs=0.0021)


def test_dbc_documents_cycle_times_and_senders(codec: CanCodec) -> None:
    by_id = {m.frame_id: m for m in codec.db.messages}
    assert by_id[RADAR_ID].cycle_time == 10 and by_id[RADAR_ID].senders == ["RADAR"]
    assert by_id[MODE_ID].cycle_time == 10 and by_id[MODE_ID].senders == ["GUARD"]
    assert by_id[STATUS_ID].cycle_time == 100
    assert by_id[MODE_ID].comment and "CACC" in by_id[MODE_ID].comment


@pytest.mark.parametrize(("mutate", "reason"), [
    (lambda fid, d: (0x7FF, d), Reject.CAN_UNKNOWN_ID),
    (lambda fid, d: (fid, d[:6]), Reject.CAN_BAD_LENGTH),
    (lambda fid, d: (fid, d[:7] + bytes([d[7] ^ 1])), Reject.CAN_BAD_CHECKSUM),
    (lambda fid, d: (fid, bytes([d[0] ^ 0x10]) + d[1:]), Reject.CAN_BAD_CHECKSUM),
])
def test_malformed_frames_are_refused_by_reason(codec: CanCodec, mutate, reason: Reject
                                                ) -> None:
    frame_id, data = mutate(RADAR_ID, codec.encode(RADAR_ID, SAMPLES[RADAR_ID], 3))
    with pytest.raises(FrameError) as err:
        codec.decode(frame_id, data)
    assert err.value.reason is reason


def test_out_of_range_values(codec: CanCodec) -> None:
    with pytest.raises(CanCodecError, match="GUARD_MODE"):
        codec.encode(MODE_ID, {**SAMPLES[MODE_ID], "p_acc": 1.5}, 0)
    # a frame with a valid checksum but mode 3 (undefined): refused on decode
    import cantools

    message = codec.db.get_message_by_frame_id(MODE_ID)
    raw = bytearray(message.encode({**SAMPLES[MODE_ID], "counter": 0, "checksum": 0},
                                   strict=False))
    raw[0] = (raw[0] & ~0x3) | 3
    from onboard.runtime.can_codec import frame_checksum

    raw[7] = frame_checksum(MODE_ID, raw)
    with pytest.raises(FrameError) as err:
        codec.decode(MODE_ID, bytes(raw))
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
    beacon = Beacon(2, 123456, 1765550000.123456, 4901.25, 25.5, -0.75)
    payload = encode_beacon(beacon)
    assert len(payload) == BEACON_SIZE == 56
    assert decode_beacon(payload) == beacon
    with pytest.raises(BeaconFormatError, match="bytes"):
        decode_beacon(payload[:-1])
    with pytest.raises(BeaconFormatError, match="version 9"):
        decode_beacon(bytes([9]) + payload[1:])
    with pytest.raises(BeaconFormatError, match="does not fit"):
        encode_beacon(beacon._replace(sender_id=70_000))
    nan = decode_beacon(struct.pack("<BBHIdddd16s", 1, 0, 2, 1, 0.0, math.nan, 1, 1,
                                    bytes(16)))
    assert math.isnan(nan.position_m)  # decoded; the cycle core's validity refuses it


def test_output_guard_never_lets_nan_reach_the_bus() -> None:
    out = CycleOutputs(Mode.CACC, Reason.NONE, float("nan"), None, None, None,
                       DetectorOutput(float("inf"), False), (), None)
    values = mode_frame_values(out)
    assert values["mode"] == int(Mode.FAULT)
    assert values["reason"] & Reason.OUTPUT_GUARD
    assert values["p_acc"] == 1.0 and values["score"] == 1.0
    CanCodec().encode(MODE_ID, values, 0)  # and it encodes strictly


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



def test_zenoh_can_bus_carries_frames_between_buses() -> None:
    port = free_loopback_port()
    a = can.Bus(interface="zenoh", channel="t1", listen=[f"tcp/127.0.0.1:{port}"])
    b = can.Bus(interface="zenoh", channel="t1", connect=[f"tcp/127.0.0.1:{port}"])
    try:
        time.sleep(0.5)
        sent = [can.Message(arbitration_id=0x120 + i, data=bytes([i] * 8),
                            is_extended_id=False) for i in range(5)]
        for m in sent:
            a.send(m)
        got = []
        deadline = time.monotonic() + 3
        while len(got) < 5 and time.monotonic() < deadline:
            m = b.recv(timeout=0.1)
            if m is not None:
                got.append(m)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
            (m.arbitration_id, bytes(m.data)) for m in sent]
        assert a.recv(timeout=0.2) is None  # a bus does not hear itself
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize(("text", "message"), [
    ('model = "m.onnx"\nwarp = 1\n', "unknown keys"),
    ('vehicle_id = 3\n', "model: the path"),
    ('model = "m.onnx"\n[game]\nalpha_z = 1\n', r"\[game\]: unknown keys \['alpha_z'\]"),
    ('model = "m.onnx"\n[policy]\ndefender = "magic"\n', "magic"),
    ('model = "m.onnx"\n[zenoh]\nmode = "hub"\n', "peer, client or router"),
    ('model = "m.onnx"\n[realtime]\nsched_fifo_priority = 120\n', "0-99"),
    ('model = "m.onnx"\n[realtime]\nlock_memory = "yes"\n', "lock_memory must be true or"),
    ('model = "m.onnx"\n[realtime]\nwarm_us = 20000\n', r"warm_us must be >= 0 and shorter"),
    ('model = "m.onnx"\nvehicle_id = 2\n', "vehicle_id must differ"),
    ("model = \n", "not valid TOML"),
])
def test_config_errors_name_what_is_wrong(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse(text)


def test_config_defaults_are_loopback_safe() -> None:
    cfg = parse('model = "models/residual_cusum.onnx"\n')
    assert cfg.zenoh.listen == () and cfg.zenoh.multicast_scouting is False
    assert cfg.can.interface == "zenoh" and cfg.can.channel == "vehicle3"
    assert cfg.cycle.vehicle_id == 3 and cfg.cycle.period_s == 0.01


def test_shipped_configs_parse() -> None:
    from pathlib import Path

    from onboard.runtime.daemon_config import load

    root = Path(__file__).resolve().parents[2] / "configs"
    zen = load(root / "vehicle3.toml")
    assert Path(zen.model).is_file()
    assert zen.can.interface == "zenoh" and zen.cycle.policy.acc_dwell_s == 1.0
    vcan = load(root / "vehicle3-vcan.toml")
    assert vcan.can.interface == "socketcan" and vcan.can.channel == "vcan0"


@pytest.mark.parametrize("frame_id", sorted(SAMPLES))
def test_compiled_codec_equals_cantools_strict(codec: CanCodec, frame_id: int) -> None:
    """The per-cycle codec is derived from the DBC; cantools' strict codec is the reference."""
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
