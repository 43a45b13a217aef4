"""The package's python-can interface ``zenoh`` between two real buses on loopback."""

from __future__ import annotations

import time

import can

from onboard.runtime.zenoh_config import free_loopback_port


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


def test_a_payload_that_is_no_frame_is_dropped_counted_and_never_raises() -> None:
    """Anyone on the network can put anything on a bus's key: a 1-byte payload used to
    raise struct.error out of recv (and stop the daemon reading it). Each kind of
    malformed payload is dropped and counted; the frames around them arrive; the daemon's
    CAN edge counts each as a CAN_MALFORMED reject."""
    import math
    import struct

    import zenoh

    from onboard.core.messages import Reject
    from onboard.runtime.can_codec import CanCodec
    from onboard.runtime.can_edge import CanConfig, CanEdge
    from onboard.runtime.can_zenoh import _HEADER

    port = free_loopback_port()
    bus = can.Bus(interface="zenoh", channel="t2", listen=[f"tcp/127.0.0.1:{port}"])
    raw = zenoh.open(zenoh.Config.from_json5(
        f'{{mode: "peer", connect: {{endpoints: ["tcp/127.0.0.1:{port}"]}},'
        ' scouting: {multicast: {enabled: false}}}'))
    try:
        time.sleep(0.5)
        pub = raw.declare_publisher("can/t2")
        token = b"attacker"
        good = _HEADER.pack(token, 0x120, 2, 0, 1.0) + b"\x01\x02"
        bad = [b"", b"\x01", good[:21],
               _HEADER.pack(token, 0x120, 2, 0x40, 1.0) + b"\x01\x02",  # unknown flag
               _HEADER.pack(token, 0x120, 2, 0, math.nan) + b"\x01\x02",
               _HEADER.pack(token, 0x800, 2, 0, 1.0) + b"\x01\x02",  # past 11 bits
               _HEADER.pack(token, 0x120, 9, 0, 1.0) + bytes(9),  # no classic DLC
               _HEADER.pack(token, 0x120, 4, 0, 1.0) + b"\x01\x02",  # DLC against data
               struct.pack("<8sIBBd", token, 0x120, 10, 8, 1.0) + bytes(10)]  # no FD length
        for payload in [good, *bad, good]:
            pub.put(payload)
        got = []
        deadline = time.monotonic() + 3
        while len(got) < 2 and time.monotonic() < deadline:
            m = bus.recv(timeout=0.1)
            if m is not None:
                got.append(m)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x120, b"\x01\x02")] * 2
        assert bus.malformed_frames == len(bad)
        edge = CanEdge(bus, CanCodec(), CanConfig())
        for payload in bad[:3]:
            pub.put(payload)
        time.sleep(0.3)
        assert edge.drain(0.0)[2] == [Reject.CAN_MALFORMED] * 3
    finally:
        raw.close()
        bus.shutdown()


def test_a_bus_takes_a_zenoh_config_file(tmp_path) -> None:
    """The CAN-over-zenoh bus opens its session over a json5 file (access control,
    credentials, TLS live there), as the V2V session does; the explicit options win."""
    conf = tmp_path / "bus.json5"
    conf.write_text('{ mode: "client", scouting: { multicast: { enabled: true } } }\n')
    port = free_loopback_port()
    a = can.Bus(interface="zenoh", channel="t3", listen=f"tcp/127.0.0.1:{port}",
                config_file=str(conf), mode="peer", multicast_scouting="false")
    b = can.Bus(interface="zenoh", channel="t3", connect=f"tcp/127.0.0.1:{port}")
    try:
        time.sleep(0.5)
        b.send(can.Message(arbitration_id=0x42, data=b"\x07", is_extended_id=False))
        got = a.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x42
    finally:
        a.shutdown()
        b.shutdown()
