"""The field's own CAN tools on our zenoh CAN interface, as a user runs them against a live
daemon: python-can's logger (options as the strings its --bus-kwargs passes), cantools'
decoder on what it logged, and cantools monitor in a terminal."""

from __future__ import annotations

import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from onboard.runtime.can_zenoh import endpoints
from onboard.runtime.resources import dbc_path
from onboard.runtime.zenoh_config import free_loopback_port


@pytest.fixture
def daemon(daemon_toml: Callable[..., Path]) -> Iterator[str]:
    """vehicle 3's daemon alone, its CAN bus listening on a loopback port given as one
    string in its config (as a user would write it): the endpoint to watch."""
    can_ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    path = daemon_toml(can={"options": (("listen", can_ep),)},
                       zenoh={"listen": (f"tcp/127.0.0.1:{free_loopback_port()}",)})
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    yield can_ep
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)


def test_endpoint_options_take_strings_and_lists() -> None:
    assert endpoints("tcp/127.0.0.1:1") == ("tcp/127.0.0.1:1",)
    assert endpoints("tcp/127.0.0.1:1, tcp/127.0.0.1:2") == ("tcp/127.0.0.1:1",
                                                              "tcp/127.0.0.1:2")
    assert endpoints(["tcp/127.0.0.1:1"]) == ("tcp/127.0.0.1:1",)
    assert endpoints(None) == () and endpoints("") == ()


def test_a_bus_with_nothing_to_reach_says_so() -> None:
    done = subprocess.run([sys.executable, "-m", "can.logger", "-i", "zenoh", "-c", "vehicle3"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "no endpoint, and scouting is off" in done.stderr


def test_can_logger_and_cantools_decode_on_the_zenoh_bus(daemon: str, tmp_path: Path) -> None:
    log = tmp_path / "bus.log"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "zenoh", "-c",
                               "vehicle3", "--bus-kwargs", f"connect={daemon}", "-f", str(log)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    logger.send_signal(signal.SIGINT)
    logger.wait(timeout=10)
    lines = log.read_text().splitlines()
    assert len(lines) > 100, logger.stderr.read() if logger.stderr else ""
    assert all(re.match(r"^\(\d+\.\d+\) vehicle3 20[01]#[0-9A-F]{16}", line) for line in lines)
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                              str(dbc_path())], input=log.read_text(), capture_output=True,
                             text=True, timeout=60)
    assert decoded.returncode == 0, decoded.stderr
    assert "GUARD_MODE(mode: FAULT" in decoded.stdout  # nothing feeds it: FAULT, honestly
    assert "GUARD_STATUS(state: STARTING" in decoded.stdout
    assert "beacons_fresh: 0" in decoded.stdout


def test_cantools_monitor_shows_the_daemons_frames(daemon: str) -> None:
    pid, fd = pty.fork()
    if pid == 0:  # the child: cantools monitor in a terminal of its own
        os.environ.update(TERM="xterm", LINES="40", COLUMNS="160")
        os.execv(sys.executable, [sys.executable, "-m", "cantools", "monitor", str(dbc_path()),
                                  "-i", "zenoh", "-c", "vehicle3", "--bus-kwargs",
                                  f"connect={daemon}"])
    screen = b""
    end = time.monotonic() + 6.0
    while time.monotonic() < end and b"GUARD_STATUS" not in screen:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                screen += os.read(fd, 65536)
            except OSError:
                break
    os.write(fd, b"q")
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    text = screen.decode(errors="replace")
    assert "GUARD_MODE" in text and "GUARD_STATUS" in text, text[-2000:]
