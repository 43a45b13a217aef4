"""CAN logs in the ecosystem's formats: the daemon records its bus through python-can's own
``can.Logger``; python-can reads every format back, cantools decodes the candump log, and
``python -m can.player`` plays a log into a second daemon, which then sends the same mode
frames as the first (a real daemon subprocess each time, over the zenoh CAN bus)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest

from onboard.core.messages import Mode, Reason
from onboard.runtime.can_codec import EGO, RADAR, CanCodec
from onboard.runtime.can_edge import CanConfig, CanEdge, CanEdgeError, open_can_log
from onboard.runtime.daemon_config import DaemonConfig
from onboard.runtime.resources import dbc_path, model_path
from onboard.runtime.zenoh_config import free_loopback_port
from tests.support.configs import config_with, write_config

CODEC = CanCodec()


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".trc"])
def test_the_edge_logs_what_it_reads_and_sends_in_each_format(tmp_path: Path,
                                                               suffix: str) -> None:
    path = tmp_path / f"bus{suffix}"
    sensors = can.Bus(interface="virtual", channel=f"log-{suffix}")
    daemon_side = can.Bus(interface="virtual", channel=f"log-{suffix}")
    logger = open_can_log(str(path))
    edge = CanEdge(daemon_side, CODEC, CanConfig(interface="virtual"), logger)
    ids = CODEC.ids
    for k in range(5):
        sensors.send(can.Message(arbitration_id=ids.radar, is_extended_id=False, data=CODEC.encode(
            RADAR, {"gap": 2.0, "rel_speed": 0.0, "status": 0}, k)))
        sensors.send(can.Message(arbitration_id=ids.ego, is_extended_id=False,
                                 data=CODEC.encode(EGO, {"speed": 25.0, "accel": 0.0}, k)))
        edge.drain(float(k))
        edge.send_status({"state": 1, "deadline_miss": 0, "model_loaded": 1,
                          "beacons_fresh": 1, "radar_valid": 1, "deadline_misses": 0,
                          "rejects": 0, "cycle_max": 100, "beacon_auth": 2})
    logger.stop()
    sensors.shutdown()
    daemon_side.shutdown()
    frames = list(can.LogReader(str(path)))
    assert [f.arbitration_id for f in frames] == [ids.radar, ids.ego, ids.status] * 5
    if suffix in (".log", ".asc", ".blf"):  # the formats that keep the direction
        assert [f.is_rx for f in frames] == [True, True, False] * 5


def test_a_log_file_of_no_known_format_is_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(CanEdgeError, match=r"can_log .*bus\.txt.*one of \.log, \.asc"):
        open_can_log(str(tmp_path / "bus.txt"))


def _daemon(tmp: Path, name: str, can_port: int, log: Path) -> tuple[subprocess.Popen, Path]:
    cfg = config_with(model=str(model_path()),
                      zenoh={"connect": (f"tcp/127.0.0.1:{free_loopback_port()}",)},
                      can={"interface": "zenoh", "channel": "vehicle3",
                           "options": (("listen", (f"tcp/127.0.0.1:{can_port}",)),)},
                      cycle=replace(DaemonConfig().cycle),
                      recorder={"can_log": str(log)})
    config = write_config(tmp / f"{name}.toml", cfg)
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config", str(config)],
                            stderr=(tmp / f"{name}.err").open("w"))
    return proc, config


def _wait_for_status(port: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> can.BusABC:
    bus = can.Bus(interface="zenoh", channel="vehicle3", connect=[f"tcp/127.0.0.1:{port}"],
                  wait_for_connect=False)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the daemon exited"
        msg = bus.recv(timeout=0.1)
        if msg is not None and msg.arbitration_id == CODEC.ids.status:
            return bus
    raise AssertionError("the daemon never sent a status frame")


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0


def _modes(path: Path) -> list[tuple[int, int]]:
    """The daemon's own mode frames in a log, runs collapsed: (mode, reason)."""
    out: list[tuple[int, int]] = []
    for msg in can.LogReader(str(path)):
        if msg.arbitration_id != CODEC.ids.mode or msg.is_rx:
            continue
        v = CODEC.decode(msg.arbitration_id, bytes(msg.data)).values
        pair = (int(v["mode"]), int(v["reason"]))
        if not out or out[-1] != pair:
            out.append(pair)
    return out


def test_a_log_played_back_into_a_daemon_gives_the_same_mode_frames(tmp_path: Path) -> None:
    first_log, second_log = tmp_path / "first.log", tmp_path / "second.log"
    port = free_loopback_port()
    proc, _ = _daemon(tmp_path, "first", port, first_log)
    try:
        bus = _wait_for_status(port, proc)
        ids, k = CODEC.ids, 0
        # good sensors, a radar fault, good again, the radar silent (stale), good again;
        # no beacons at all: the daemon's answer is all fail-safes
        for phase_s, status, radar_on in ((0.6, 0, True), (0.4, 2, True), (0.6, 0, True),
                                          (0.3, 0, False), (0.6, 0, True)):
            end = time.monotonic() + phase_s
            while time.monotonic() < end:
                k += 1
                if radar_on:
                    bus.send(can.Message(arbitration_id=ids.radar, is_extended_id=False,
                                         data=CODEC.encode(RADAR, {"gap": 2.0, "rel_speed": 0.0,
                                                                   "status": status}, k)))
                bus.send(can.Message(arbitration_id=ids.ego, is_extended_id=False,
                                     data=CODEC.encode(EGO, {"speed": 25.0, "accel": 0.0}, k)))
                time.sleep(0.01)
        bus.shutdown()
    finally:
        _stop(proc)
    first = _modes(first_log)
    assert first[0][0] == Mode.FAULT  # starting: no valid radar and ego yet
    assert (int(Mode.FAULT), int(Reason.RADAR_INVALID)) in first[1:]
    assert (int(Mode.ACC), int(Reason.BEACON_LOSS)) in first
    assert sum(m == int(Mode.FAULT) for m, _ in first) >= 3  # start, the fault, the silence
    # cantools reads the candump log as written
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(dbc_path())],
                             input=first_log.read_text(), capture_output=True, text=True,
                             timeout=60, check=True).stdout
    assert "RADAR_TRACK(" in decoded and "GUARD_MODE(" in decoded

    port = free_loopback_port()
    proc, _ = _daemon(tmp_path, "second", port, second_log)
    try:
        _wait_for_status(port, proc).shutdown()
        subprocess.run([sys.executable, "-m", "can.player", "-i", "zenoh", "-c", "vehicle3",
                        "--bus-kwargs", f"connect=tcp/127.0.0.1:{port}", "--", str(first_log)],
                       capture_output=True, timeout=60, check=True)
        time.sleep(0.5)
    finally:
        _stop(proc)
    second = _modes(second_log)
    # the same sequence of commands after start-up; then the log ended and so did the radar
    assert second[1:len(first)] == first[1:]
    assert second[len(first):] in ([], [(int(Mode.FAULT), int(Reason.RADAR_INVALID))])
