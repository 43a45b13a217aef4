"""One daemon per vehicle: a second one for the same vehicle refuses to start, naming the
first, on one machine (a claim the kernel holds) and across the zenoh network (a liveliness
token per daemon: the younger stops)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from onboard.runtime.zenoh_config import ZenohConfig, open_session


def _start(path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_a_second_daemon_with_the_same_config_refuses_to_start(
        daemon_toml: Callable[..., Path], loopback_endpoint: Callable[[], str]) -> None:
    path = daemon_toml(zenoh={"connect": (loopback_endpoint(),)},
                       can={"options": (("connect", loopback_endpoint()),)})
    first = _start(path)
    try:
        time.sleep(1.5)
        second = subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(path)],
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        line = second.stderr.strip().splitlines()[-1]
        assert "another daemon of vehicle 3 (platoon 1) runs on this machine" in line
        assert f"pid {first.pid}" in line and str(path) in line
        assert first.poll() is None  # the first one runs on
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(timeout=10)


def test_an_older_daemon_on_the_network_stops_the_younger(
        daemon_toml: Callable[..., Path], loopback_endpoint: Callable[[], str]) -> None:
    """Another machine's daemon of vehicle 3, as its liveliness token: the one started here
    after it stops with exit status 2 and names it; a younger one makes it only say so."""
    endpoint = loopback_endpoint()
    session = open_session(ZenohConfig(listen=(endpoint,)))
    older = session.liveliness().declare_token(
        f"platoon/1/daemon/3/{time.time_ns() - 10**9}-elsewhere-4242")
    try:
        path = daemon_toml(zenoh={"connect": (endpoint,)},
                           can={"options": (("connect", loopback_endpoint()),)})
        done = subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(path)],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done.stderr
        line = done.stderr.strip().splitlines()[-1]
        assert "another daemon of vehicle 3 runs on the zenoh network (host elsewhere, pid 4242" \
            in line
    finally:
        older.undeclare()
    path = daemon_toml(zenoh={"connect": (endpoint,)},
                       can={"options": (("connect", loopback_endpoint()),)})
    first = _start(path)
    try:
        time.sleep(1.5)
        younger = session.liveliness().declare_token(
            f"platoon/1/daemon/3/{time.time_ns()}-elsewhere-4343")
        time.sleep(1.0)
        assert first.poll() is None  # the older one runs on, and says it saw the newcomer
        younger.undeclare()
    finally:
        first.send_signal(signal.SIGTERM)
        _, said = first.communicate(timeout=10)
        session.close()
    assert "another daemon of vehicle 3 appeared on the network (host elsewhere, pid 4343" \
        in said
