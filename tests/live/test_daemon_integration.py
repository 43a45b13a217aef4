"""The daemon as a real subprocess: a real zenoh session on loopback for V2V, a python-can bus
it shares with the test (the zenoh interface: this kernel has no SocketCAN), the real DBC
and the real ONNX detector. The test plays the vehicle: beacons, radar and ego frames at
100 Hz, and reads the mode and status frames that come back."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import can
import pytest

from onboard.core.messages import Beacon, Reason
from onboard.core.payoffs import PayoffConfig
from onboard.runtime.beacon_wire import encode_beacon
from onboard.runtime.can_codec import EGO, MODE, RADAR, STATUS, CanCodec, FrameError
from onboard.runtime.daemon_config import DaemonConfig
from onboard.runtime.resources import model_path
from onboard.runtime.v2v_edge import open_publisher
from onboard.runtime.zenoh_config import ZenohConfig, free_loopback_port, open_session
from tests.support.configs import config_with, write_config

ROOT = Path(__file__).resolve().parents[2]
MODEL = model_path()
SPEED = 25.0



class Rig:
    """The world around one daemon (vehicle 3)."""

    def __init__(self, tmp: Path, realtime: DaemonConfig | None = None) -> None:
        v2v, can_port = free_loopback_port(), free_loopback_port()
        self.session = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{v2v}",)))
        self.publishers = {s: open_publisher(self.session, 1, s) for s in (1, 2)}
        self.bus = can.Bus(interface="zenoh", channel="vehicle3",
                           listen=[f"tcp/127.0.0.1:{can_port}"])
        self.codec = CanCodec()
        self.recording = tmp / "run.jsonl"
        cfg = config_with(
            realtime, model=str(MODEL),
            zenoh={"connect": (f"tcp/127.0.0.1:{v2v}",)},
            can={"interface": "zenoh", "channel": "vehicle3",
                 "options": (("connect", (f"tcp/127.0.0.1:{can_port}",)),)},
            cycle=replace(DaemonConfig().cycle, payoffs=PayoffConfig(alpha_m=30.0)),
            recorder={"path": str(self.recording)})
        config = write_config(tmp / "daemon.toml", cfg)
        self.proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config",
                                      str(config)], stderr=subprocess.PIPE, text=True)
        self.k = 0
        self.rng = random.Random(1)
        self.modes: list[tuple[float, int, int]] = []  # (time, mode, reason)
        self.statuses: list[dict[str, float]] = []
        self.bad_frames = 0

    def tick(self, offset_mps: float = 0.0, beacons: bool = True, bad_frame: bool = False,
             bad_beacon: bool = False) -> None:
        now = time.time()
        self.k += 1
        if beacons:
            for sender in (1, 2):
                speed = SPEED + (offset_mps if sender == 2 else 0.0)
                self.publishers[sender].put(encode_beacon(Beacon(sender, self.k, now,
                                                                 1000.0 + 0.25 * self.k,
                                                                 speed, 0.0)))
        if bad_beacon:
            self.publishers[2].put(b"\x01short")
        radar = self.codec.encode(RADAR, {"gap": 2.0 + self.rng.gauss(0, 0.3),
                                             "rel_speed": self.rng.gauss(0, 0.3),
                                             "status": 0}, self.k)
        ego = self.codec.encode(EGO, {"speed": SPEED, "accel": 0.0}, self.k)
        if bad_frame:
            radar = radar[:7] + bytes([radar[7] ^ 0x5A])  # a wrong checksum
        ids = self.codec.ids
        self.bus.send(can.Message(arbitration_id=ids.radar, data=radar, is_extended_id=False))
        self.bus.send(can.Message(arbitration_id=ids.ego, data=ego, is_extended_id=False))
        self._read()

    def _read(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            try:
                decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data))
            except FrameError:
                self.bad_frames += 1
                continue
            if decoded.name == MODE:
                self.modes.append((time.monotonic(), int(decoded.values["mode"]),
                                   int(decoded.values["reason"])))
            elif decoded.name == STATUS:
                self.statuses.append(decoded.values)

    def run(self, seconds: float, **kwargs: bool | float) -> list[tuple[float, int, int]]:
        start = time.monotonic()
        first = len(self.modes)
        k = 0
        while time.monotonic() - start < seconds:
            k += 1
            self.tick(**kwargs)  # type: ignore[arg-type]
            time.sleep(max(0.0, start + k * 0.01 - time.monotonic()))
        return self.modes[first:]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.bus.shutdown()
        for pub in self.publishers.values():
            pub.undeclare()
        self.session.close()


# as configured by default, and with the loop pinned (zenoh threads on the other CPUs) and
# warmed before each deadline: the same behaviour, frame for frame
REALTIME = {"default": None, "pinned_warm": config_with(realtime={
    "cpu": max(os.sched_getaffinity(0)), "warm_us": 500.0})}


@pytest.fixture(params=sorted(REALTIME))
def rig(tmp_path: Path, request: pytest.FixtureRequest):
    r = Rig(tmp_path, REALTIME[request.param])
    yield r
    r.close()


def _mostly_cacc(frames: list[tuple[float, int, int]]) -> None:
    """Honest inputs: CACC, and never a detector- or game-driven ACC. This machine's virtual
    CPU stalls for up to ~85 ms at times (bench/bench_daemon.py measures it), which can age
    a beacon past its 0.1 s timeout or the radar past its 50 ms: a few fail-safe frames
    (ACC for beacon loss, FAULT for stale radar) are the right answer then."""
    decided = [f for f in frames if f[1] != 0 and f[2] & (Reason.POLICY | Reason.DWELL)]
    assert not decided, f"ACC on honest inputs: {decided}"
    fail_safe = Reason.BEACON_LOSS | Reason.RADAR_INVALID
    assert all(m == 0 or r & fail_safe for _, m, r in frames)
    assert _longest_run(frames, lambda m, r: m == 0) >= 10, frames  # CACC, really


def _held(frames: list[tuple[float, int, int]], reason: Reason) -> None:
    """Out of CACC throughout, in ACC for ``reason`` in most frames; a stall of this machine
    may put a few in FAULT for stale radar (see _mostly_cacc), never in CACC."""
    assert all(m != 0 for _, m, _ in frames), frames
    assert _longest_run(frames, lambda m, r: m == 1 and bool(r & reason)) >= 5, frames


def _longest_run(frames: list[tuple[float, int, int]], ok: Callable[[int, int], bool]) -> int:
    best = run = 0
    for _, m, r in frames:
        run = run + 1 if ok(m, r) else 0
        best = max(best, run)
    return best


def test_daemon_end_to_end(rig: Rig) -> None:
    # start-up: wait for the first mode frames (imports, sessions, model: ~1 s)
    deadline = time.monotonic() + 20
    while not rig.modes and time.monotonic() < deadline:
        rig.run(0.2)
    assert rig.modes, f"no mode frame from the daemon: {rig.proc.stderr.read()}"

    honest = rig.run(1.5)
    assert len(honest) > 100  # one mode frame every 10 ms
    _mostly_cacc(honest[-100:])

    lost = rig.run(0.6, beacons=False)
    gone_at = lost[0][0]
    first_acc = next(t for t, m, r in lost if m == 1 and r & Reason.BEACON_LOSS)
    assert first_acc - gone_at < 0.3  # timeout 0.1 s (+ the daemon's and our lag)
    # ACC, fail-safe, from then on (judged from the first ACC, not over the last frames
    # alone: a host stall late in the window puts 200 ms of them in FAULT for stale radar)
    _held([f for f in lost if f[0] >= first_acc], Reason.BEACON_LOSS)

    back = rig.run(1.0)
    _mostly_cacc(back[-50:])  # CACC again once beacons are fresh

    # malformed frames and beacons (one tick in ten): refused, counted; the cycle goes on
    before = len(rig.modes)
    for _ in range(5):
        rig.run(0.09)
        rig.run(0.01, bad_frame=True, bad_beacon=True)
    rig.run(0.5)
    assert len(rig.modes) - before > 80
    _mostly_cacc(rig.modes[before:])
    assert rig.statuses[-1]["rejects"] >= 8

    # a falsified predecessor beacon: the detector reports, the game switches to ACC
    lie = rig.run(1.0, offset_mps=1.5)
    _held(lie[-20:], Reason.POLICY)
    onset = lie[0][0]
    detected = next(t for t, m, _ in lie if m == 1)
    assert detected - onset < 0.5

    # SIGTERM: clean exit within 1 s, the recording flushed
    rig.proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    rig.proc.wait(timeout=5)
    assert time.monotonic() - t0 < 1.0
    assert rig.proc.returncode == 0, rig.proc.stderr.read()
    assert rig.statuses and rig.bad_frames == 0
    said = rig.proc.stderr.read()  # what it did, in its log: each mode change and why
    assert "-> CACC (no reason: all inputs fine)" in said, said  # from start or FAULT
    assert "-> ACC (BEACON_LOSS)" in said, said
    assert "-> ACC (POLICY)" in said and "V2V: zenoh peer" in said

    # and the recording replays through the same core, bit for bit
    done = subprocess.run([sys.executable, "-m", "onboard", "replay", str(rig.recording)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "bit for bit" in done.stdout

    # the recording's inputs also drive the profiler, core only
    done = subprocess.run([sys.executable, "-m", "onboard", "profile", "--recording",
                           str(rig.recording), "--json"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    import json

    prof = json.loads(done.stdout)
    assert prof["cycles"] > 300 and set(prof["stages"]) == {"features", "detect", "solve",
                                                            "decide"}

    # a recording whose outputs were tampered with does not replay
    lines = rig.recording.read_text().splitlines()
    assert json.loads(lines[-1]).get("end")  # a clean shutdown writes the trailer
    row = json.loads(lines[-2])
    row["out"][2] = 0.123456
    rig.recording.write_text("\n".join([*lines[:-2], json.dumps(row), lines[-1]]) + "\n")
    done = subprocess.run([sys.executable, "-m", "onboard", "replay", str(rig.recording)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "outputs differ" in done.stderr


def test_a_daemon_alone_says_what_it_does_and_what_it_misses(tmp_path: Path) -> None:
    """Nothing answers at its endpoints: it still starts, says what it runs with, and says
    that no beacon and no sensor frame has come (it used to print nothing for minutes)."""
    nobody = f"tcp/127.0.0.1:{free_loopback_port()}"
    path = write_config(tmp_path / "alone.toml", config_with(
        zenoh={"connect": (nobody,)}, can={"options": (("connect", nobody),)}))
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config", str(path),
                             "--stats-json", str(tmp_path / "s.json")],
                            stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    proc.send_signal(signal.SIGTERM)
    _, said = proc.communicate(timeout=10)
    assert proc.returncode == 0, said
    for line in ("vehicle 3 (predecessor 2, leader 1, platoon 1)", "model ",
                 f"V2V: zenoh peer, connect ['{nobody}']", "CAN: zenoh channel vehicle3",
                 "realtime: normal scheduler", "mode start -> FAULT (RADAR_INVALID)",
                 "no beacon (on platoon/1/v2v/1, platoon/1/v2v/2) for 1 s since start",
                 "no radar frame (RADAR_TRACK on vehicle3) for 1 s since start",
                 # unauthenticated, as its config says: said at start, and once a minute
                 'auth: beacons NOT authenticated ([auth] scheme = "none")',
                 'beacons are NOT authenticated ([auth] scheme = "none")'):
        assert line in said, (line, said)


def test_bad_config_is_refused_with_its_name(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text('model = "nowhere.onnx"\n[zenoh]\nlisten = ["tcp/0.0.0.0:7447"]\n')
    done = subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(config)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "every interface" in done.stderr
    config.write_text('model = "nowhere.onnx"\nvehicle_idd = 3\n')
    done = subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(config)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "vehicle_idd" in done.stderr


def test_profile_brings_up_its_own_loopback_inputs() -> None:
    done = subprocess.run([sys.executable, "-m", "onboard", "profile", "--cycles", "300",
                           "--json"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    import json

    out = json.loads(done.stdout)
    assert set(out["stages"]) == {"drain_v2v", "drain_can", "features", "detect", "solve",
                                  "decide", "encode_send"}
    for row in (*out["stages"].values(), out["total"]):
        assert {"p50_us", "p99_us", "p9999_us", "max_us"} <= set(row)
        assert 0 < row["p50_us"] <= row["p99_us"] <= row["max_us"]
    assert out["cycles"] == 300
    assert out["rss_mb"] > 0 and 0 < out["first_cycle_s"] < 30 and out["inputs_wait_s"] >= 0
    assert out["realtime"] == {"sched_fifo": False, "loop_cpu": None, "helper_cpus": [],
                               "memory_locked": False, "notes": []}
    assert 0 < out["cpu_percent"] < 200
    # honest, well-formed loopback inputs: nothing refused but what a machine stall made
    # stale (see _mostly_cacc): beacons, and authenticated frames older than their 0.1 s
    # (the frame after one refused then jumps its counter)
    assert set(out["rejects_by_reason"]) <= {"BEACON_STALE", "CAN_STALE",
                                             "CAN_COUNTER_JUMP"}, out["rejects_by_reason"]
    assert out["can_auth"] == "secoc"
    assert isinstance(out["deadline_misses"], int)
    assert out["auth"] == "ecdsa"  # as shipped: the feeder signs, every beacon verified


PLACEMENT = """
import json, os, sys, threading
from onboard.runtime.realtime import apply_realtime
from onboard.runtime.zenoh_config import ZenohConfig, free_loopback_port, open_session
session = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{free_loopback_port()}",)))
done = apply_realtime(0, int(sys.argv[1]), lock=True)
me = threading.get_native_id()
threads = {int(t): sorted(os.sched_getaffinity(int(t))) for t in os.listdir("/proc/self/task")}
locked_kb = next(int(line.split()[1]) for line in open("/proc/self/status")
                 if line.startswith("VmLck:"))
print(json.dumps({"realtime": done.to_dict(), "loop": threads.pop(me),
                  "helpers": list(threads.values()), "locked_kb": locked_kb}))
session.close()
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to separate")
def test_pinning_moves_the_zenoh_threads_off_the_loops_cpu() -> None:
    import json

    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1]
    done = subprocess.run([sys.executable, "-c", PLACEMENT, str(cpu)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["loop"] == [cpu]
    assert out["realtime"]["loop_cpu"] == cpu
    assert out["realtime"]["helper_cpus"] == [c for c in allowed if c != cpu]
    assert out["helpers"], "a zenoh session runs threads of its own"
    assert all(cpu not in mask for mask in out["helpers"]), out["helpers"]
    if os.geteuid() == 0:  # root may lock; elsewhere the note says why not
        assert out["realtime"]["memory_locked"] and out["locked_kb"] > 0
    else:
        assert out["realtime"]["memory_locked"] or out["realtime"]["notes"]


def test_pinning_to_a_cpu_it_may_not_use_says_so() -> None:
    from onboard.runtime.realtime import apply_realtime

    before = os.sched_getaffinity(0)
    done = apply_realtime(0, max(before) + 64)
    assert os.sched_getaffinity(0) == before
    assert done.loop_cpu is None and "cannot pin to CPU" in done.notes[0]
