"""A real daemon (vehicle 3, signed beacons as shipped) under random bytes on every key
expression and CAN id it listens to, for 30 s, beside the genuine inputs of a vehicle
driving: the daemon keeps its deadline, keeps driving CACC on the genuine inputs, and
counts every reject (none is lost: each random payload it must refuse is counted once).

What it listens to: the predecessor's and the leader's beacon keys, its CAN bus (the
zenoh bus's key: raw payloads that are no frame, and frames on every id of the DBC, its own
included, standard and not, with random data), and the liveliness prefix of its claim.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from onboard.core.messages import Beacon
from onboard.runtime.beacon_wire import encode_beacon
from onboard.runtime.can_codec import EGO, POSITION, RADAR, CanCodec
from onboard.runtime.can_zenoh import MalformedFrame, decode_frame
from onboard.runtime.daemon_config import AuthConfig, AuthScheme
from onboard.runtime.pki import auth_files, load_signers, make_platoon
from onboard.runtime.v2v_edge import open_publisher
from onboard.runtime.zenoh_config import ZenohConfig, free_loopback_port, open_session
from tests.support.configs import config_with, write_config

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.soak]

SECONDS = 30.0
TAIL_S = 0.5  # genuine inputs alone after the random bytes, before the daemon is stopped
SPEED, GAP = 25.0, 2.0
BEACON_REASONS = {"BEACON_MALFORMED", "BEACON_UNAUTHENTICATED", "BEACON_WRONG_KEY",
                  "BEACON_UNKNOWN_SENDER", "BEACON_NOT_FINITE", "BEACON_OUT_OF_RANGE",
                  "BEACON_REPLAYED", "BEACON_SEQ_JUMP", "BEACON_FROM_FUTURE", "BEACON_STALE"}


def test_random_bytes_on_every_input_for_30_s(tmp_path: Path) -> None:
    rng = random.Random(28)
    make_platoon(tmp_path / "pki", (1, 2, 3))
    signers = load_signers(tmp_path / "pki", (1, 2))
    v2v, can_port = free_loopback_port(), free_loopback_port()
    session = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{v2v}",)))
    publishers = {s: open_publisher(session, 1, s) for s in (1, 2)}
    can_session = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{can_port}",)))
    bus = can.Bus(interface="zenoh", channel="vehicle3", session=can_session)
    raw = can_session.declare_publisher("can/vehicle3")  # under the bus: what no frame is
    codec = CanCodec()
    cfg = config_with(
        auth=AuthConfig(scheme=AuthScheme.ECDSA, **auth_files(tmp_path / "pki", 3)),
        zenoh={"connect": (f"tcp/127.0.0.1:{v2v}",)},
        can={"interface": "zenoh", "channel": "vehicle3",
             "options": (("connect", (f"tcp/127.0.0.1:{can_port}",)),)})
    stats_path = tmp_path / "stats.json"
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--config",
                             str(write_config(tmp_path / "d.toml", cfg)), "--stats-json",
                             str(stats_path)], stderr=subprocess.PIPE, text=True)
    ids = codec.ids
    our_ids = (ids.radar, ids.ego, ids.position, ids.mode, ids.status)
    sent = {"beacons": 0, "raw_no_frame": 0, "raw_frames": 0, "frames": 0, "tokens": 0}
    tokens = []
    modes: list[int] = []
    try:
        deadline = time.monotonic() + 30.0  # its start: CACC on the genuine inputs
        k = 0
        start = time.monotonic()
        while True:
            k += 1
            now, t_mono = time.time(), time.monotonic()
            x = 1000.0 + SPEED * k * 0.01
            for sender in (1, 2):  # the genuine world, signed
                publishers[sender].put(encode_beacon(
                    Beacon(sender, k, now, x + 6.0 * (2 - sender) + 6.0, SPEED, 0.0),
                    signers[sender]))
            for frame, values in ((RADAR, {"gap": GAP + rng.gauss(0, 0.05), "rel_speed": 0.0,
                                           "status": 0}),
                                  (EGO, {"speed": SPEED, "accel": 0.0}),
                                  (POSITION, {"position": x + 6.0 - 4.0 - GAP})):
                bus.send(can.Message(arbitration_id=codec.frame_id(frame), is_extended_id=False,
                                     data=codec.encode(frame, values, k)))
            warm = modes and all(m == 0 for m in modes[-20:])
            if (warm or t_mono > deadline) and "hostile_from" not in sent:
                if t_mono > deadline and not warm:
                    raise AssertionError(f"no CACC within 30 s of start: {modes[-20:]}")
                sent["hostile_from"] = k
            # SECONDS of random bytes, then TAIL_S of the genuine inputs alone, so that
            # none is still in flight when the daemon stops (it counts what it received)
            if "hostile_from" in sent and (k - sent["hostile_from"]) * 0.01 < SECONDS:
                for sender in (1, 2):  # random bytes on both beacon keys
                    for _ in range(2):
                        publishers[sender].put(os.urandom(rng.choice((0, 1, 72, 128,
                                                                      rng.randrange(200)))))
                        sent["beacons"] += 1
                for _ in range(2):  # random payloads on the bus's key
                    payload = os.urandom(rng.choice((0, 1, 21, 22, 30, 86, rng.randrange(90))))
                    try:
                        decode_frame(payload, "vehicle3")
                        sent["raw_frames"] += 1  # a frame by chance: judged as a frame
                    except MalformedFrame:
                        sent["raw_no_frame"] += 1
                    raw.put(payload)
                for _ in range(2):  # random frames on every id it knows, and others
                    frame_id = rng.choice((*our_ids, rng.randrange(0x800)))
                    kind = rng.random()
                    bus.send(can.Message(arbitration_id=frame_id, is_extended_id=kind < 0.1,
                                         is_remote_frame=0.1 <= kind < 0.15,
                                         data=os.urandom(rng.randrange(9))))
                    sent["frames"] += 1
                if k % 20 == 0:  # random claim tokens under its prefix
                    name = "".join(rng.choice("0123456789abcdef-x") for _ in range(40))
                    tokens.append(session.liveliness().declare_token(
                        f"platoon/1/daemon/3/{name.strip('-') or 'x'}"))
                    sent["tokens"] += 1
            while (msg := bus.recv(timeout=0.0)) is not None:
                if msg.arbitration_id == ids.mode and not msg.is_extended_id:
                    modes.append(int(codec.decode(ids.mode, bytes(msg.data)).values["mode"]))
            if "hostile_from" in sent and (k - sent["hostile_from"]) * 0.01 >= SECONDS + TAIL_S:
                break
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(max(0.0, start + k * 0.01 - time.monotonic()))
        hostile_modes = len(modes)
        proc.send_signal(signal.SIGTERM)
        _, said = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
        for token in tokens:
            token.undeclare()
        bus.shutdown()
        raw.undeclare()
        can_session.close()
        session.close()
    assert proc.returncode == 0, said[-3000:]
    assert "Traceback" not in said
    stats = json.loads(stats_path.read_text())
    by = stats["rejects_by_reason"]
    # every random beacon payload refused and counted (signed beacons: none verifies)
    beacon_rejects = sum(n for r, n in by.items() if r in BEACON_REASONS)
    assert beacon_rejects >= sent["beacons"], (by, sent)
    assert beacon_rejects <= sent["beacons"] + 50, (by, sent)  # and the genuine not refused
    # every payload on the bus's key that is no frame: CAN_MALFORMED, once each
    assert by.get("CAN_MALFORMED", 0) == sent["raw_no_frame"], (by, sent)
    can_rejects = sum(n for r, n in by.items() if r.startswith("CAN_")) - by["CAN_MALFORMED"]
    assert can_rejects >= 0.9 * (sent["frames"] + sent["raw_frames"]), (by, sent)
    assert sum(stats["claims_ignored"].values()) >= sent["tokens"] // 2, stats
    # it kept its deadline and its mode frames coming, and drove CACC on the genuine inputs
    cycles = stats["cycles"]
    assert stats["deadline_misses"] <= 0.01 * cycles, stats
    assert stats["total"]["p99_us"] < 10_000, stats["total"]
    assert hostile_modes >= 0.9 * SECONDS * 100
    assert sum(m == 0 for m in modes[-int(SECONDS * 100):]) >= 0.9 * SECONDS * 100
