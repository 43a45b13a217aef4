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


def test_with_keys_only_a_signed_token_is_believed(
        daemon_toml: Callable[..., Path], loopback_endpoint: Callable[[], str],
        tmp_path: Path) -> None:
    """One message used to stop a daemon: any peer declaring ``0-x-1`` under its vehicle's
    prefix (the start times compared as strings, and anyone may declare a token). With
    beacon keys the daemon signs its own token and ignores, counts and says every token
    that is unsigned, badly signed or unparseable; one signed with the vehicle's key that
    started earlier still stops it."""
    from onboard.runtime.beacon_wire import write_keys
    from onboard.runtime.daemon_config import AuthScheme
    from onboard.runtime.exclusive import Claim, claim_name, claim_tag

    keys = {v: bytes([v]) * 16 for v in (1, 2, 3)}
    key_file = tmp_path / "keys.toml"
    write_keys(str(key_file), keys)
    endpoint = loopback_endpoint()
    session = open_session(ZenohConfig(listen=(endpoint,)))
    prefix = "platoon/1/daemon/3"
    older = Claim(time.time_ns() - 10**9, "elsewhere", 4242)
    forged = [session.liveliness().declare_token(f"{prefix}/{name}") for name in (
        "0-x-1", claim_name(older), claim_name(older._replace(tag="0" * 32)), "not-a-claim",
        claim_name(older._replace(tag=claim_tag(keys[2], 1, 3, older))))]  # 2's key
    path = daemon_toml(zenoh={"connect": (endpoint,)},
                       can={"options": (("connect", loopback_endpoint()),)},
                       auth={"scheme": AuthScheme.HMAC, "beacon_keys": str(key_file)})
    first = _start(path)
    try:
        time.sleep(2.5)
        assert first.poll() is None, first.stderr.read() if first.stderr else ""
        signed = session.liveliness().declare_token(
            f"{prefix}/{claim_name(older._replace(tag=claim_tag(keys[3], 1, 3, older)))}")
        try:
            first.wait(timeout=10)
        finally:
            signed.undeclare()
        said = first.stderr.read() if first.stderr else ""
    finally:
        if first.poll() is None:
            first.send_signal(signal.SIGTERM)
            first.wait(timeout=10)
        for token in forged:
            token.undeclare()
        session.close()
    assert first.returncode == 2, said
    assert "runs on the zenoh network (host elsewhere, pid 4242" in said.strip().splitlines()[-1]
    for reason in ("unsigned: '0-x-1'", "unsigned: '", "bad tag", "unparseable"):
        assert f"ignored ({reason}" in said, reason
