"""``platoon-sim live --mcap --foxglove``: a WebSocket client of Foxglove's protocol gets the
guard's topic within a second of the run's start; the recording holds the same topics and
schemas as a virtual run of the same plan, each guard message one cycle its daemon ran;
``onboard run`` with ``[recorder] mcap`` writes its cycles' topics as it runs."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from sim_harness.experiments.pool import job
from sim_harness.viz.virtual import recorded_run

pytest.importorskip("foxglove")
from websockets.sync.client import connect

from tests.support.mcap_read import read

LIVE = [sys.executable, "-m", "sim_harness.cli.main", "live"]
MESSAGE_DATA = 0x01  # the protocol's binary opcode of a subscribed message


class Client(threading.Thread):
    """Subscribes to every channel the server advertises; the monotonic time each topic's
    first message came."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.first: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.error: BaseException | None = None
        self.subprotocol: str | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as err:  # the connection closes when the run ends
            if not self.first:
                self.error = err

    def _run(self) -> None:
        topics: dict[int, str] = {}
        with connect(f"ws://127.0.0.1:{self.port}", open_timeout=10,
                     subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            self.subprotocol = ws.subprotocol
            while True:
                message = ws.recv(timeout=60)
                if isinstance(message, str):
                    body = json.loads(message)
                    if body.get("op") == "advertise":
                        subs = []
                        for channel in body["channels"]:
                            sub = len(topics) + 1
                            topics[sub] = channel["topic"]
                            subs.append({"id": sub, "channelId": channel["id"]})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                if message[0] != MESSAGE_DATA:
                    continue
                (sub,) = struct.unpack_from("<I", message, 1)
                topic = topics[sub]
                self.first.setdefault(topic, time.monotonic())
                self.counts[topic] = self.counts.get(topic, 0) + 1


def test_live_view_and_recording(tmp_path: Path) -> None:
    out = tmp_path / "live.mcap"
    workdir = tmp_path / "work"
    proc = subprocess.Popen([*LIVE, "S1", "--distance-m", "300", "--seed", "5", "--json",
                             "--plot", "", "--workdir", str(workdir), "--mcap", str(out),
                             "--foxglove", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    client: Client | None = None
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("foxglove: open ws://127.0.0.1:"):
                port = int(line.split("ws://127.0.0.1:", 1)[1].split()[0])
                client = Client(port)
                client.start()
                break
        assert client is not None, "".join(lines)
        reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
        reader.start()
        stdout, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines[-30:])
    client.join(timeout=10)
    assert client.error is None, client.error
    assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    start = client.first["/vehicle/1/state"]  # the run's first step
    assert client.first["/vehicle/3/guard"] - start < 1.0
    assert client.counts["/vehicle/3/guard"] > 100

    report = json.loads(stdout)
    rec = read(out, keep=("/vehicle/3/guard", "/vehicle/3/beacons"))
    assert rec.invalid == []
    # the same topics and schemas as the virtual run of the same plan
    planned = job("S1", "game_am30", 5, {"world.distance_m": 300.0, "attack.kind": "none"})
    virtual = read(_virtual(planned, tmp_path / "virtual.mcap"))
    assert rec.topics == virtual.topics
    # each guard message one cycle the daemon ran, from the run's start to its end
    meta = rec.metadata["result"]
    start_wall = float(meta["start_wall_s"])
    cycles = [json.loads(line) for line in (workdir / "vehicle3.jsonl").read_text()
              .splitlines()[1:]]
    run_cycles = [c for c in cycles if "k" in c and c["in"][0] >= start_wall]
    assert rec.counts["/vehicle/3/guard"] == len(run_cycles)
    assert [g["cycle"] for g in rec.messages["/vehicle/3/guard"]] == [
        c["k"] for c in run_cycles]
    # no attacker: every beacon the daemon took in was its sender's (the radio's truth)
    flags = [b["falsified"] for b in rec.messages["/vehicle/3/beacons"]]
    assert flags and flags.count(False) >= 0.99 * len(flags) and True not in flags
    # the mode frames the rig read off the bus, one a cycle but the last few in flight
    assert rec.counts["/vehicle/3/can/GUARD_MODE"] >= 0.95 * len(run_cycles)
    steps = rec.counts["/vehicle/1/state"]
    assert steps == pytest.approx(report["end_time_s"] / 0.01, abs=2)


def _virtual(planned: Any, path: Path) -> Path:
    recorded_run(planned.plan, path)
    return path


def test_a_daemon_records_its_cycles_as_mcap(tmp_path: Path) -> None:
    """``[recorder] mcap`` on a daemon alone (nothing at its endpoints): every cycle it ran,
    as its stats say, each guard message valid."""
    from onboard.runtime.zenoh_config import free_loopback_port
    from tests.support.configs import config_with, write_config

    nobody = f"tcp/127.0.0.1:{free_loopback_port()}"
    out = tmp_path / "daemon.mcap"
    path = write_config(tmp_path / "alone.toml", config_with(
        zenoh={"connect": (nobody,)}, can={"options": (("connect", nobody),)},
        recorder={"mcap": str(out)}))
    done = subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(path),
                           "--cycles", "200", "--stats-json", str(tmp_path / "s.json")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["mcap"] == {"path": str(out), "cycles": 200, "dropped": 0}
    rec = read(out, keep=("/vehicle/3/guard",))
    assert rec.invalid == []
    assert rec.counts["/vehicle/3/guard"] == 200
    assert {g["mode"] for g in rec.messages["/vehicle/3/guard"]} == {"FAULT"}  # no radar
    assert "RADAR_INVALID" in rec.messages["/vehicle/3/guard"][-1]["reasons"]
