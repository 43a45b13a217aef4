"""vcan0 for the software-in-the-loop suite: used where present, created where this process
may (root, a kernel with the vcan module), else every test skips and says why."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

# Inside the QEMU guest (hil_tests/qemu_vcan.py) code runs 25-45x slower than on the host:
# waits stretch by this much there; nothing here asserts timing.
SLOW = 40.0 if os.environ.get("PLATOON_HIL_GUEST") else 1.0


def _vcan0_or_reason() -> str | None:
    if Path("/sys/class/net/vcan0").exists():
        return None
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as err:
        return (f"this kernel has no SocketCAN ({err}); run the suite in a QEMU guest: "
                "python3 hil_tests/qemu_vcan.py -- python3 -m pytest -q hil_tests")
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "no vcan0, and creating one needs root and iproute2 (ip link add vcan0 type vcan)"
    for cmd in (["ip", "link", "add", "dev", "vcan0", "type", "vcan"],
                ["ip", "link", "set", "vcan0", "up"]):
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            return f"cannot create vcan0: {' '.join(cmd)}: {done.stderr.strip()}"
    return None


@pytest.fixture(scope="session")
def vcan0() -> str:
    reason = _vcan0_or_reason()
    if reason is not None:
        pytest.skip(reason)
    return "vcan0"
