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
