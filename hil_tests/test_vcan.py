"""The daemon on a real SocketCAN vcan0 (python-can ``socketcan``), V2V over a real zenoh
session on loopback, the real DBC and ONNX detector, and can-utils on the same bus.

One daemon serves the module (start-up in the emulated guest takes a minute). The tests
assert function — frames, decisions, rejections, fail-safes — never timing."""

from __future__ import annotations

import random
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import can
import cantools
import pytest

from hil_tests.conftest import SLOW
from onboard.core.config import ValidityConfig
from onboard.core.messages import Beacon, Reason
from onboard.runtime.beacon_wire import encode_beacon
from onboard.runtime.can_codec import (
    EGO,
    MODE,
    POSITION,
    RADAR,
    CanCodec,
    FrameError,
)
from onboard.runtime.daemon_config import AuthConfig, AuthScheme, DaemonConfig
from onboard.runtime.pki import auth_files, load_signers, make_platoon
from onboard.runtime.resources import dbc_path
from onboard.runtime.secoc import SecOc, write_secoc_keys
from onboard.runtime.v2v_edge import open_publisher
from onboard.runtime.zenoh_config import ZenohConfig, free_loopback_port, open_session
from tests.support.configs import config_with, write_config

ROOT = Path(__file__).resolve().parents[1]
SPEED = 20.0


class VcanRig:
    """Vehicle 3's world: beacons of 1 and 2 on zenoh, radar and ego frames on vcan0 from a
    feeder thread at 100 Hz, and every mode and status frame the daemon writes, read back."""

    def __init__(self, channel: str, tmp: Path) -> None:
        port = free_loopback_port()
        self.session = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)))
        self.publishers = {s: open_publisher(self.session, 1, s) for s in (1, 2)}
        self.bus = can.Bus(interface="socketcan", channel=channel)
        self.codec = CanCodec()
        self.db = cantools.database.load_file(str(dbc_path()), strict=True)
        # signed beacons, as shipped: a throwaway platoon, vehicles 1 and 2 sign theirs
        make_platoon(tmp / "pki", (1, 2, 3))
        self.signers = load_signers(tmp / "pki", (1, 2))
        # and authenticated CAN frames: each sensor frame and mode command with its MAC frame
        can_keys = write_secoc_keys(str(tmp / "can-keys.toml"))
        self.secoc = SecOc(can_keys, self.codec, max_age_s=min(0.05 * SLOW, 2.0))
        # the input time-outs stretched for the emulated guest (function, not timing)
        cfg = config_with(
            auth=AuthConfig(scheme=AuthScheme.ECDSA, **auth_files(tmp / "pki", 3)),
            zenoh={"connect": (f"tcp/127.0.0.1:{port}",)},
            can={"interface": "socketcan", "channel": channel,
                 "secoc_keys": str(tmp / "can-keys.toml"),
                 "secoc_max_age_s": min(0.05 * SLOW, 2.0)},
            cycle=replace(DaemonConfig().cycle, validity=ValidityConfig(
                beacon_timeout_intervals=min(10.0 * SLOW, 200.0),
                radar_timeout_s=min(0.05 * SLOW, 2.0),
                ego_timeout_s=min(0.05 * SLOW, 2.0), fault_recovery_s=0.2)))
        config = write_config(tmp / "vehicle3-vcan.toml", cfg)
        self.log = (tmp / "daemon.log").open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config",
                                      str(config)], stdout=self.log, stderr=subprocess.STDOUT)
        self.lock = threading.Lock()
        self.modes: list[tuple[int, int]] = []  # (mode, reason)
        self.statuses: list[dict[str, float]] = []
        self.bad_frames = 0
        self.beacons_on = True
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._feed, daemon=True),
                        threading.Thread(target=self._read, daemon=True)]
        for t in self.threads:
            t.start()

    def _feed(self) -> None:
        rng = random.Random(3)
        k = 0
        start = time.monotonic()
        while not self.stop.is_set():
            k += 1
            now = time.time()
            if self.beacons_on:
                for sender in (1, 2):
                    self.publishers[sender].put(encode_beacon(Beacon(
                        sender, k, now, 1000.0 + 0.2 * k + 6.0 * (2 - sender), SPEED, 0.0),
                        self.signers[sender]))
            radar = self.codec.encode(RADAR, {"gap": 2.0 + rng.gauss(0, 0.1),
                                              "rel_speed": rng.gauss(0, 0.1), "status": 0}, k)
            ego = self.codec.encode(EGO, {"speed": SPEED, "accel": 0.0}, k)
            # the predecessor's front at 1000 + 0.2 k, 4 m long, 2 m ahead of us
            here = self.codec.encode(POSITION, {"position": 1000.0 + 0.2 * k - 6.0}, k)
            ids = self.codec.ids
            for frame_id, data in ((ids.radar, radar), (ids.position, here), (ids.ego, ego)):
                auth_id, auth = self.secoc.protect(frame_id, data)
                self.bus.send(can.Message(arbitration_id=frame_id, data=data,
                                          is_extended_id=False))
                self.bus.send(can.Message(arbitration_id=auth_id, data=auth,
                                          is_extended_id=False))
            time.sleep(max(0.0, start + k * 0.01 - time.monotonic()))

    def _read(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.1)
            if msg is None:
                continue
            if msg.arbitration_id in self.secoc.data_of:  # a mode command's MAC frame
                taken = self.secoc.check(msg.arbitration_id, bytes(msg.data))
                if not isinstance(taken, tuple):
                    with self.lock:
                        self.bad_frames += 1
                    continue
                msg = can.Message(arbitration_id=taken[0], data=taken[1],
                                  is_extended_id=False)
            elif msg.arbitration_id == self.codec.ids.mode:
                self.secoc.hold(msg.arbitration_id, bytes(msg.data))  # obeyed with its MAC
                continue
            elif msg.arbitration_id != self.codec.ids.status:
                continue
            try:
                decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data))
                strict = self.db.decode_message(msg.arbitration_id, bytes(msg.data),
                                                decode_choices=False)
            except (FrameError, cantools.database.DecodeError):
                with self.lock:
                    self.bad_frames += 1
                continue
            with self.lock:
                if strict["counter"] != decoded.counter:  # our codec and cantools disagree
                    self.bad_frames += 1
                elif decoded.name == MODE:
                    self.modes.append((int(decoded.values["mode"]),
                                       int(decoded.values["reason"])))
                else:
                    self.statuses.append(decoded.values)

    def wait_for(self, what: str, ok: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if ok():
                    return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        self.log.flush()
        raise AssertionError(f"{what} did not happen within {timeout_s:.0f} s; daemon log:\n"
                             + Path(self.log.name).read_text()[-3000:])

    def last_modes(self, n: int) -> list[tuple[int, int]]:
        return self.modes[-n:]

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=5)
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10 * SLOW)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()
        self.bus.shutdown()
        for pub in self.publishers.values():
            pub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def rig(vcan0: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[VcanRig]:
    r = VcanRig(vcan0, tmp_path_factory.mktemp("vcan"))
    try:
        r.wait_for("the first mode frame on vcan0", lambda: bool(r.modes), 30 * SLOW)
        yield r
    finally:
        r.close()


def test_mode_frames_on_vcan0_reach_cacc(rig: VcanRig) -> None:
    rig.wait_for("CACC on honest inputs",
                 lambda: len(rig.modes) > 20 and all(m == 0 for m, _ in rig.last_modes(10)),
                 10 * SLOW)
    assert rig.bad_frames == 0
    assert rig.statuses and rig.statuses[-1]["model_loaded"] == 1
    assert rig.statuses[-1]["beacon_auth"] == 2  # ECDSA: the beacons it took were signed
    assert rig.statuses[-1]["can_auth"] == 1  # and its CAN frames authenticated (SecOC)


def test_malformed_frame_rejected_and_counted(rig: VcanRig) -> None:
    rig.wait_for("a status frame", lambda: bool(rig.statuses), 5 * SLOW)
    before = rig.statuses[-1]["rejects"]
    good = rig.codec.encode(RADAR, {"gap": 2.0, "rel_speed": 0.0, "status": 0}, 0)
    radar_id = rig.codec.ids.radar
    rig.bus.send(can.Message(arbitration_id=radar_id, data=good[:7] + bytes([good[7] ^ 0xFF]),
                             is_extended_id=False))
    rig.bus.send(can.Message(arbitration_id=radar_id, data=good[:3], is_extended_id=False))
    n = len(rig.modes)
    rig.wait_for("the rejects counted in the status frame",
                 lambda: rig.statuses[-1]["rejects"] >= before + 2, 5 * SLOW)
    rig.wait_for("mode frames going on", lambda: len(rig.modes) > n + 10, 5 * SLOW)


def test_beacon_loss_fail_safe_and_recovery(rig: VcanRig) -> None:
    rig.beacons_on = False
    try:
        rig.wait_for("ACC for beacon loss", lambda: any(
            m == 1 and r & Reason.BEACON_LOSS for m, r in rig.last_modes(3)), 10 * SLOW)
    finally:
        rig.beacons_on = True
    rig.wait_for("CACC again", lambda: all(m == 0 for m, _ in rig.last_modes(10)), 15 * SLOW)


def _can_utils() -> tuple[str, str]:
    cansend, candump = shutil.which("cansend"), shutil.which("candump")
    if not (cansend and candump):
        pytest.skip("can-utils not on PATH (the QEMU script puts its own there)")
    return cansend, candump


def test_can_utils_interop(rig: VcanRig, vcan0: str, tmp_path: Path) -> None:
    """cansend injects a sensor frame and a malformed one; candump records the daemon's mode
    frames; cantools decodes that candump log."""
    cansend, candump = _can_utils()
    log_path = tmp_path / "candump.log"
    with log_path.open("w") as out:
        dump = subprocess.Popen([candump, "-L", f"{vcan0},200:7FF"], stdout=out)
        try:
            time.sleep(1.0 * min(SLOW, 5))
            before = rig.statuses[-1]["rejects"]
            frame = rig.codec.encode(RADAR, {"gap": 2.0, "rel_speed": 0.0, "status": 0}, 5)
            for data in (frame.hex().upper(), "0102"):  # a well-formed one, then a short one
                subprocess.run([cansend, vcan0, f"{rig.codec.ids.radar:03X}#{data}"], check=True,
                               timeout=10 * SLOW)
            rig.wait_for("the malformed frame counted",
                         lambda: rig.statuses[-1]["rejects"] >= before + 1, 5 * SLOW)
            n = len(rig.modes)
            rig.wait_for("more mode frames", lambda: len(rig.modes) > n + 20, 5 * SLOW)
        finally:
            dump.terminate()
            dump.wait(timeout=10 * SLOW)
    text = log_path.read_text()
    assert re.search(r"^\(\d+\.\d+\) vcan0 200#[0-9A-F]{16}$", text, re.M), text[:500]
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                              str(dbc_path())], input=text, capture_output=True, text=True,
                             timeout=60 * SLOW, check=True).stdout
    modes = [line for line in decoded.splitlines() if "GUARD_MODE(" in line]
    assert len(modes) > 20, decoded[:1000]
    assert all("mode:" in line and "checksum:" in line for line in modes)
