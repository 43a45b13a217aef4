"""The commands as a user runs them: a bad flag or a run that is not there is one line that
names it, exit status 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable

import pytest

ATTACK = [sys.executable, "-m", "sim_harness.live.injector"]


def _one_line_error(argv: list[str]) -> str:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, (done.returncode, done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


@pytest.mark.parametrize(("args", "message"), [
    (["boiling-frog", "--vmax-kmh", "nan"], "argument --vmax-kmh: must be a finite number"),
    (["offset", "--speed-mps", "nan"], "argument --speed-mps: must be a finite number"),
    (["drop", "--p", "1.5"], "argument --p: must be a probability in [0, 1]"),
    (["boiling-frog", "--gamma", "0"], "argument --gamma: must be > 0"),
])
def test_platoon_attack_refuses_bad_numbers(args: list[str], message: str) -> None:
    line = _one_line_error([*ATTACK, "--connect", "tcp/127.0.0.1:1", "--link", "2:3", *args])
    assert message in line


def test_platoon_attack_says_when_no_run_answers(loopback_endpoint: Callable[[], str]) -> None:
    """It used to print 'attached' to an endpoint nothing listens on."""
    endpoint = loopback_endpoint()
    line = _one_line_error([*ATTACK, "--connect", endpoint, "--connect-timeout-s", "1",
                            "--link", "2:3", "boiling-frog"])
    assert f"cannot join the run at {endpoint}" in line and "Timeout" in line


@pytest.mark.parametrize(("args", "message"), [
    (["profile", "--cycles", "0"], "argument --cycles: must be >= 1, got 0"),
    (["profile", "--warm-us", "inf"], "argument --warm-us: must be a finite number"),
    (["run", "--config", "/nonexistent.toml"], "/nonexistent.toml"),
    (["profile", "--model", "nothing"], "no shipped detector 'nothing'"),
])
def test_onboard_refuses_bad_flags(args: list[str], message: str) -> None:
    assert message in _one_line_error([sys.executable, "-m", "onboard", *args])


def test_platoon_attack_is_attached_only_once_beacons_come(
        loopback_endpoint: Callable[[], str]) -> None:
    """A run that answers but sends nothing on the link: it says so every few seconds, and
    says attached when the link's first beacon comes through it."""
    import time

    from onboard.core.messages import Beacon
    from onboard.runtime.beacon_wire import encode_beacon
    from onboard.runtime.zenoh_config import ZenohConfig, open_session
    from sim_harness.live.radio import tap_key

    endpoint = loopback_endpoint()
    session = open_session(ZenohConfig(listen=(endpoint,)))
    proc = subprocess.Popen([*ATTACK, "--connect", endpoint, "--link", "2:3", "offset"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        publisher = session.declare_publisher(tap_key(1, 2, 3))
        lines: list[str] = []
        assert proc.stdout is not None
        lines.append(proc.stdout.readline())  # within SILENCE_REPORT_S of joining
        assert "no beacons heard on 2->3 yet" in lines[0], lines
        for k in range(1, 200):
            publisher.put(encode_beacon(Beacon(2, k, time.time(), 10.0, 20.0, 0.0)))
            time.sleep(0.01)
        proc.terminate()
        rest = proc.communicate(timeout=20)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
        session.close()
    assert "platoon-attack: attached to 2->3 (offset)" in rest, rest
    assert rest.index("attached") < rest.index("detached")
