"""The injector's pure part, the radio medium's key scheme, and the daemon settings a rig
uses (beacon key, validity time-outs)."""

from __future__ import annotations

import pytest

from onboard.core.config import ConfigError
from onboard.core.messages import Beacon
from onboard.runtime import daemon_config
from onboard.runtime.v2v_edge import BeaconKeyError, beacon_key, check_beacon_key
from sim_harness.attack.strategy import KMH, AttackKind
from sim_harness.live.daemons import DaemonSpec, Transport, config_text
from sim_harness.live.falsify import Falsification, Falsifier, FalsifierConfig
from sim_harness.live.radio import RX_TEMPLATE, listens_to, parse_link, rx_key


def genuine(k: int, position_m: float = 100.0) -> Beacon:
    return Beacon(2, k, 10.0 + 0.01 * k, position_m + 0.25 * k, 25.0, 0.0)


def test_boiling_frog_grows_by_gamma_vmax_per_beacon_and_caps() -> None:
    f = Falsifier(FalsifierConfig(), attached_s=0.0)
    offsets = [f.falsify(genuine(k), 10.0).speed_mps - 25.0 for k in range(1, 1201)]
    step = 0.001 * 10.0 * KMH
    assert offsets[0] == pytest.approx(step)
    assert offsets[499] == pytest.approx(500 * step)
    assert max(offsets) == pytest.approx(10.0 * KMH) and offsets[-1] == offsets[999]
    assert f.status.falsified == 1200


def test_boiling_frog_keeps_the_papers_ramp_in_time_on_a_10_hz_link() -> None:
    """Beacons numbered by the 10 ms step they are sent in, one every 10 steps, one lost:
    each falsified beacon grows by ten steps' worth, so Vmax comes after 10 s as at 100 Hz."""
    f = Falsifier(FalsifierConfig(), attached_s=0.0)
    steps = [10 * n for n in range(1, 121) if n != 7]  # beacon 7 lost on the way
    offsets = [f.falsify(genuine(k), 10.0).speed_mps - 25.0 for k in steps]
    step = 0.001 * 10.0 * KMH
    assert f.interval_steps == 10
    assert offsets[0] == pytest.approx(step)  # before a spacing is known: one step's worth
    assert offsets[1] == pytest.approx(2 * 10 * step)  # then ten steps' worth a beacon
    assert offsets[10] == pytest.approx(11 * 10 * step)
    assert offsets[99] == pytest.approx(10.0 * KMH)  # 100 beacons, 10 s: Vmax


def test_onset_by_receiver_position_and_by_time() -> None:
    f = Falsifier(FalsifierConfig(kind=Falsification.OFFSET, onset_m=486.0), attached_s=0.0)
    f.hear(Beacon(3, 1, 0.0, 485.9, 25.0, 0.0))
    assert f.falsify(genuine(1), 1.0) == genuine(1)  # not yet: passed through unchanged
    f.hear(Beacon(3, 2, 0.0, 486.0, 25.0, 0.0))
    assert f.falsify(genuine(2), 1.0).speed_mps == pytest.approx(27.0)
    assert f.status.onset_receiver_m == 486.0
    t = Falsifier(FalsifierConfig(kind=Falsification.ACCEL, onset_s=2.0), attached_s=100.0)
    assert t.falsify(genuine(1), 101.9).accel_mps2 == 0.0
    assert t.falsify(genuine(2), 102.0).accel_mps2 == pytest.approx(1.0)


def test_replay_delivers_the_beacon_of_delay_ago_and_suppress_nothing() -> None:
    f = Falsifier(FalsifierConfig(kind=Falsification.REPLAY, replay_delay_s=0.5), 0.0)
    out = [f.falsify(genuine(k), genuine(k).sent_s) for k in range(1, 200)]
    assert out[10] is None  # not half a second of history yet
    assert out[150] == genuine(101)  # exactly the one sent 0.5 s before, unchanged
    s = Falsifier(FalsifierConfig(kind=Falsification.SUPPRESS), 0.0)
    assert s.falsify(genuine(1), 10.0) is None and s.status.suppressed == 1


def test_random_and_burst_loss() -> None:
    d = Falsifier(FalsifierConfig(kind=Falsification.DROP, loss_p=0.3, seed=4), 0.0)
    kept = [d.falsify(genuine(k), 10.0) for k in range(1, 2001)]
    assert 0.25 < kept.count(None) / 2000 < 0.35
    assert all(b == genuine(k) for k, b in enumerate(kept, start=1) if b is not None)
    f = Falsifier(FalsifierConfig(kind=Falsification.BURST, burst_s=0.5, period_s=2.0), 0.0)
    out = [f.falsify(genuine(k), 0.01 * k) for k in range(400)]  # 4 s
    lost = [k for k, b in enumerate(out) if b is None]
    assert len(lost) == 100 and lost[:3] == [0, 1, 2] and 200 in lost and 150 not in lost


def test_intelligent_attacker_eases_off_once_the_gap_error_is_large() -> None:
    cfg = FalsifierConfig(strategy=AttackKind.INTELLIGENT)
    f = Falsifier(cfg, 0.0)
    for k in range(1, 400):  # gap of 2 m exactly: no spacing error, the game says attack
        b = genuine(k)
        f.hear(Beacon(3, k, b.sent_s, b.position_m - 4.0 - 2.0, 25.0, 0.0))
        f.falsify(b, b.sent_s)
    p_small = f.status.p_attack
    for k in range(400, 800):  # 1 m too close: eps = 1 m >> eps_max
        b = genuine(k)
        f.hear(Beacon(3, k, b.sent_s, b.position_m - 4.0 - 1.0, 25.0, 0.0))
        f.falsify(b, b.sent_s)
    assert p_small == 1.0 and f.status.p_attack < p_small


def test_falsifier_config_refuses_nonsense() -> None:
    with pytest.raises(ValueError, match="strategy"):
        FalsifierConfig(strategy=AttackKind.NONE)
    with pytest.raises(ValueError, match="replay delay"):
        FalsifierConfig(replay_delay_s=0.0)


def test_links_and_keys() -> None:
    assert parse_link("2->3") == parse_link("2:3") == (2, 3)
    for bad in ("2-3", "3:3", "0:1", "a:b", "3->3", "2->"):
        with pytest.raises(ValueError, match="link"):
            parse_link(bad)
    assert listens_to(2) == (1,) and listens_to(4) == (1, 3)
    assert rx_key(1, 3, 2) == beacon_key(1, 2, 3, RX_TEMPLATE) == "platoon/1/rx/3/v2v/2"
    assert beacon_key(1, 2) == "platoon/1/v2v/2"
    for bad in ("platoon/{platoon}/v2v", "platoon/*/v2v/{sender}", "x/{sender}/{who}",
                "x/{sender"):
        with pytest.raises(BeaconKeyError):
            check_beacon_key(bad)


def test_rig_daemon_config_parses_with_its_key_and_timeouts(tmp_path) -> None:
    text = config_text(DaemonSpec(4, defender="rule"),
                       Transport("peer", ("tcp/127.0.0.1:7447",)), tmp_path)
    cfg = daemon_config.parse(text)
    assert cfg.zenoh.beacon_key == RX_TEMPLATE
    assert cfg.cycle.vehicle_id == 4 and cfg.cycle.predecessor_id == 3
    assert cfg.cycle.validity.radar_timeout_s == 0.3
    assert cfg.zenoh.listen and cfg.zenoh.listen[0].startswith("tcp/127.0.0.1:")
    vehicle = daemon_config.parse(config_text(DaemonSpec(3, validity=()),
                                              Transport("client", ("tcp/127.0.0.1:1",)),
                                              tmp_path))
    assert vehicle.cycle.validity.radar_timeout_s == 0.05 and vehicle.zenoh.listen == ()
    bare = config_text(DaemonSpec(3, validity=()), Transport("peer", ("tcp/127.0.0.1:1",)),
                       tmp_path)
    with pytest.raises(ConfigError, match=r"\[validity\] unknown key 'radar_timeout'"):
        daemon_config.parse(bare.replace("[validity]\n", "[validity]\nradar_timeout = 1.0\n"))
    with pytest.raises(ConfigError, match="beacon key"):
        daemon_config.parse(text.replace(RX_TEMPLATE, "platoon/v2v"))


def test_the_catalog_through_the_live_falsifier() -> None:
    """platoon-attack's catalog path: the same Threat as the virtual link, beacon by beacon
    at the link's observed rate, several beacons out for a flood, ghosts beside the genuine."""

    def beacon(k: int) -> Beacon:
        return Beacon(2, k + 1, 100.0 + k * 0.01, 50.0 + 0.25 * k, 25.0, 0.0)

    dos = Falsifier(FalsifierConfig(kind=Falsification.CATALOG, threat="dos"), 100.0)
    out = [dos.transform(beacon(k), 100.0 + k * 0.01) for k in range(5)]
    assert dos.cfg.threat == "DoS" and [len(o) for o in out] == [4] * 5
    assert [b.seq for b in out[1]] == [8, 9, 10, 11]
    accel = Falsifier(FalsifierConfig(kind=Falsification.CATALOG, threat="AccelOffset",
                                      threat_params=(("offset_mps2", -3.0),), onset_s=0.05),
                      100.0)
    got = [accel.transform(beacon(k), 100.0 + k * 0.01)[0].accel_mps2 for k in range(10)]
    assert got[:5] == [0.0] * 5 and got[6:] == [-3.0] * 4
    sybil = Falsifier(FalsifierConfig(kind=Falsification.CATALOG, threat="GridSybil"), 100.0)
    assert sybil.cfg.needs_the_air and sybil.cfg.needs_receiver_position
    sybil.hear(Beacon(3, 1, 100.0, 30.0, 25.0, 0.0))
    sent = sybil.transform(beacon(0), 100.0)
    assert sent[0] == beacon(0) and len(sent) == 6 and all(b.sender_id >= 1000
                                                          for b in sent[1:])
    with pytest.raises(ValueError, match="unknown attack 'Teleport'"):
        FalsifierConfig(kind=Falsification.CATALOG, threat="Teleport")
    with pytest.raises(ValueError, match="DoS takes no parameter 'rate'"):
        FalsifierConfig(kind=Falsification.CATALOG, threat="DoS", threat_params=(("rate", 2),))
