"""The commands as a user runs them: a bad flag or a run that is not there is one line that
names it, exit status 2, no traceback."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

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


def test_ctrl_c_on_the_demo_ends_cleanly(tmp_path: Path) -> None:
    """SIGINT while the demo runs: no traceback, exit status 130, no daemon left behind."""
    import time

    proc = subprocess.Popen([sys.executable, "-m", "sim_harness.cli.main", "demo", "--plot",
                             "", "--workdir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    started = ""
    while "daemon of vehicle 3 started" not in started:
        started = proc.stdout.readline()
        assert started, proc.stderr.read() if proc.stderr else ""
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "platoon-sim demo: interrupted"
    left = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert left.stdout.strip() == "", left.stdout  # its daemons (configs in tmp_path) are gone


@pytest.mark.parametrize(("argv", "message"), [
    (["demo", "--distance-m", "200"], "the attack could never start"),
    (["detector", "build", "--out-dir", "models"], "would overwrite"),
])
def test_platoon_sim_refuses_what_cannot_work(argv: list[str], message: str) -> None:
    line = _one_line_error([sys.executable, "-m", "sim_harness.cli.main", *argv])
    assert message in line


def test_every_option_says_what_it_is() -> None:
    """--help of every command: each option has a help text; defaults show (in words where
    there is no value, e.g. 'the scenario's')."""
    import argparse

    from onboard.runtime.cli import build_parser as onboard_parser
    from sim_harness.cli.main import build_parser as sim_parser
    from sim_harness.live.injector import build_parser as attack_parser

    def walk(parser: argparse.ArgumentParser, path: str) -> Iterator[tuple[str, Any]]:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, f"{path} {name}")
            elif not isinstance(action, argparse._HelpAction):
                yield path, action

    missing = [f"{path} {'/'.join(a.option_strings) or a.dest}"
               for build in (onboard_parser, sim_parser, attack_parser)
               for path, a in walk(build(), build().prog) if not a.help]
    assert missing == []
    text = sim_parser()._subparsers._group_actions[0].choices["demo"].format_help()  # type: ignore[union-attr]
    assert "residual_cusum" in text and "(default: 0)" in text  # --seed
    assert "stochastic (the" not in text  # the live demo cannot run the stand-in
