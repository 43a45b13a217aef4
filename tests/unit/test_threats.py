"""The threat catalog: each attack does what its card says to a genuine beacon stream,
deterministically, and bad names and parameters are refused by name."""

from __future__ import annotations

import pytest

from onboard.core.messages import Beacon
from sim_harness.attack.catalog import (
    CATALOG,
    DOS_ATTACKS,
    GHOST_ID_BASE,
    SYBIL_ATTACKS,
    Threat,
    ThreatError,
    make_threat,
    parse_params,
    threat_spec,
)
from sim_harness.attack.strategy import AttackConfig

DT = 0.01


def genuine(sender: int, k: int, v: float = 25.0, x0: float = 100.0) -> Beacon:
    """A sender cruising at ``v``: its beacon of step ``k`` (sequence k + 1)."""
    return Beacon(sender, k + 1, k * DT, x0 + v * k * DT, v, 0.0)


def drive(threat: Threat, steps: int, sender: int = 2) -> list[list[Beacon]]:
    """Every step: the attacker hears the leader (ahead) and the receiver (behind), then
    transforms its own beacon."""
    out = []
    for k in range(steps):
        threat.hear(genuine(1, k, x0=106.0))
        threat.hear(genuine(3, k, x0=80.0))
        own = genuine(sender, k)
        threat.observe(own)
        out.append(threat.emit(own, k, receiver_m=80.0 + 25.0 * k * DT))
    return out


def run(name: str, steps: int = 200, **params: object) -> tuple[Threat, list[list[Beacon]]]:
    threat = make_threat(name, params, seed=3, interval_s=DT)
    return threat, drive(threat, steps)


def test_the_catalog_has_f2mds_types_and_the_platoon_attacks() -> None:
    f2md = {"ConstPos", "ConstPosOffset", "RandomPos", "RandomPosOffset", "ConstSpeed",
            "ConstSpeedOffset", "RandomSpeed", "RandomSpeedOffset", "EventualStop",
            "Disruptive", "DataReplay", "StaleMessages", "DoS", "DoSRandom", "DoSDisruptive",
            "GridSybil", "DataReplaySybil", "DoSRandomSybil", "DoSDisruptiveSybil"}
    platoon = {"AccelOffset", "AccelMultiply", "FeignedBraking", "BoilingFrog"}
    assert set(CATALOG) == f2md | platoon
    # F2MD's defaults
    assert threat_spec("RandomPosOffset").resolve({})["offset_m"] == 70.0
    assert threat_spec("RandomSpeedOffset").resolve({})["offset_mps"] == 7.0
    assert threat_spec("EventualStop").resolve({})["stop_probability"] == 0.05
    assert threat_spec("StaleMessages").resolve({})["buffer"] == 60.0
    assert threat_spec("DoS").resolve({})["factor"] == 4.0
    assert threat_spec("DataReplaySybil").resolve({})["replay_sequence"] == 6.0
    assert threat_spec("GridSybil").resolve({})["sybils"] == 5.0
    assert {"GridSybil", "DataReplaySybil", "DoSRandomSybil",
                             "DoSDisruptiveSybil"} == SYBIL_ATTACKS


@pytest.mark.parametrize("name", sorted(CATALOG))
def test_every_attack_is_deterministic_and_keeps_the_senders_stream_valid(name: str) -> None:
    _, a = run(name)
    _, b = run(name)
    assert a == b
    for beacons in a:
        own = [x for x in beacons if x.sender_id == 2]
        seqs = [x.seq for x in own]
        assert seqs == sorted(set(seqs))  # the sender's own identity never repeats a number
        for x in beacons:
            assert x.sent_s <= beacons[-1].sent_s + 1e-12  # nothing from the future


def fields(beacons: list[list[Beacon]], attr: str) -> list[float]:
    return [getattr(bs[-1], attr) for bs in beacons]


def test_position_attacks() -> None:
    _, out = run("ConstPos")
    assert len({b[0].position_m for b in out}) == 1 and 0 <= out[0][0].position_m <= 5000
    _, out = run("ConstPosOffset")
    offsets = {round(b[0].position_m - genuine(2, k).position_m, 9) for k, b in enumerate(out)}
    assert len(offsets) == 1 and 70 / 5 <= offsets.pop() <= 70
    _, out = run("RandomPosOffset")
    offs = [b[0].position_m - genuine(2, k).position_m for k, b in enumerate(out)]
    assert max(offs) <= 35 and min(offs) >= -35 and len(set(offs)) == len(offs)
    _, out = run("RandomPos")
    assert all(0 <= b[0].position_m <= 5000 for b in out)


def test_speed_attacks() -> None:
    _, out = run("ConstSpeed")
    assert len({b[0].speed_mps for b in out}) == 1 and 0 <= out[0][0].speed_mps <= 40
    _, out = run("ConstSpeedOffset", offset_mps=5.0)
    assert 1.0 <= out[0][0].speed_mps - 25.0 <= 5.0
    _, out = run("RandomSpeed")
    assert all(0 <= b[0].speed_mps <= 40 for b in out)
    _, out = run("RandomSpeedOffset")
    assert all(abs(b[0].speed_mps - 25.0) <= 3.5 for b in out)


def test_eventual_stop_freezes_where_it_stopped() -> None:
    _, out = run("EventualStop", stop_probability=0.05, steps=400)
    stopped = [k for k, b in enumerate(out) if b[0].speed_mps == 0.0]
    assert stopped and stopped == list(range(stopped[0], 400))
    assert len({out[k][0].position_m for k in stopped}) == 1
    _, out = run("EventualStop", stop_probability=0.0)
    assert all(b[0].speed_mps == 25.0 for b in out)


def test_replays_carry_another_vehicles_data_under_a_fresh_header() -> None:
    _, out = run("DataReplay")
    for k, b in enumerate(out):
        assert b[0].sender_id == 2 and b[0].seq == k + 1 and b[0].sent_s == k * DT
        assert b[0].position_m == genuine(1, k, x0=106.0).position_m  # the one ahead
    _, out = run("Disruptive")
    ahead = behind = 0
    for k, b in enumerate(out):
        ahead += b[0].position_m == genuine(1, k, x0=106.0).position_m
        behind += b[0].position_m == genuine(3, k, x0=80.0).position_m
    assert ahead + behind == len(out) and ahead > 50 and behind > 50


def test_stale_messages_send_the_data_of_buffer_beacons_ago() -> None:
    _, out = run("StaleMessages", buffer=60)
    assert out[10][0].position_m == genuine(2, 10).position_m  # not 60 beacons yet: current
    assert out[100][0].position_m == genuine(2, 40).position_m
    assert out[100][0].seq == 101 and out[100][0].sent_s == 100 * DT


@pytest.mark.parametrize("name", sorted(DOS_ATTACKS))
def test_dos_sends_factor_beacons_an_interval(name: str) -> None:
    threat, out = run(name, factor=4)
    sybil = name.endswith("Sybil")
    assert all(len(b) == (5 if sybil else 4) for b in out)
    flood = out[50][1:] if sybil else out[50]
    times = [b.sent_s for b in flood]
    assert times == sorted(times) and times[-1] == pytest.approx(50 * DT)
    assert times[0] > 49 * DT
    if sybil:
        assert out[50][0] == genuine(2, 50)
        assert all(b.sender_id >= GHOST_ID_BASE for b in flood)
    else:
        assert all(b.sender_id == 2 for b in flood)
    assert threat.injected == len(out) * (4 if sybil else 3)


def test_grid_sybil_puts_a_ghost_between_the_sender_and_the_receiver() -> None:
    _, out = run("GridSybil")
    k = 100
    beacons = out[k]
    assert beacons[0] == genuine(2, k) and len(beacons) == 6
    ghost = beacons[1]
    sender_rear = genuine(2, k).position_m - 4.0
    receiver_front = 80.0 + 25.0 * k * DT
    assert ghost.sender_id >= GHOST_ID_BASE
    assert receiver_front < ghost.position_m - 4.0 and ghost.position_m < sender_rear
    centre = ghost.position_m - 2.0
    assert centre == pytest.approx((sender_rear + receiver_front) / 2, abs=0.5)
    assert len({b.sender_id for b in beacons}) == 6


def test_data_replay_sybil_changes_pseudonym_every_replay_sequence() -> None:
    _, out = run("DataReplaySybil", replay_sequence=6)
    ids = [b[1].sender_id for b in out]
    assert ids[:6] == [ids[0]] * 6 and ids[6] != ids[0]
    assert all(b[0] == genuine(2, k) for k, b in enumerate(out))


def test_the_platoon_attacks() -> None:
    _, out = run("AccelOffset", offset_mps2=-3.0)
    assert all(b[0].accel_mps2 == -3.0 for b in out)
    threat = make_threat("AccelMultiply", {"factor": 3.0}, 0, DT)
    assert threat.emit(genuine(2, 0)._replace(accel_mps2=0.5), 0)[0].accel_mps2 == 1.5
    _, out = run("FeignedBraking", decel_mps2=8.0, duration_s=1.0, steps=300)
    assert out[50][0].accel_mps2 == -8.0 and out[50][0].speed_mps == pytest.approx(21.0)
    assert out[150][0] == genuine(2, 150)  # once, for duration_s
    _, out = run("FeignedBraking", duration_s=0.5, period_s=1.0, steps=300)
    assert out[120][0].accel_mps2 == -8.0 and out[170][0] == genuine(2, 170)


@pytest.mark.parametrize("field,attr", [("speed", "speed_mps"), ("position", "position_m"),
                                        ("accel", "accel_mps2")])
def test_boiling_frog_ramps_any_field(field: str, attr: str) -> None:
    _, out = run("BoilingFrog", field=field, gamma=0.01, vmax=2.0, steps=150)
    deltas = [getattr(b[0], attr) - getattr(genuine(2, k), attr) for k, b in enumerate(out)]
    assert deltas[9] == pytest.approx(0.2) and deltas[99] == pytest.approx(2.0)
    assert max(deltas) == pytest.approx(2.0)


@pytest.mark.parametrize("args,message", [
    (("Fooo", {}), "unknown attack 'Fooo'; the catalog (platoon-sim attacks): ConstPos"),
    (("DoS", {"factr": 3}), "DoS takes no parameter 'factr'; its parameters: factor"),
    (("DoS", {"factor": 1}), "DoS: factor must be in [2.0, 50.0], not 1"),
    (("DoS", {"factor": "many"}), "DoS: factor must be a number, not 'many'"),
    (("EventualStop", {"stop_probability": float("nan")}), "must be a finite number"),
    (("BoilingFrog", {"field": "heading"}), "field must be one of speed, position, accel"),
    (("Disruptive", {"x": 1}), "Disruptive takes no parameter 'x'; its parameters: none"),
])
def test_bad_names_and_parameters_are_refused_by_name(args: tuple, message: str) -> None:
    with pytest.raises(ThreatError) as err:
        make_threat(args[0], args[1], 0, DT)
    assert message in str(err.value)


def test_names_are_found_case_and_dash_insensitively_and_params_parse() -> None:
    assert threat_spec("feigned-braking").name == "FeignedBraking"
    assert threat_spec("dos_random_sybil").name == "DoSRandomSybil"
    assert parse_params(["factor=3", " gamma = 0.1 "]) == {"factor": "3", "gamma": "0.1"}
    with pytest.raises(ThreatError, match="'factor' is not KEY=VALUE"):
        parse_params(["factor"])


def test_attack_config_carries_the_threat_and_the_paper_fields() -> None:
    a = AttackConfig()
    assert a.threat == "BoilingFrog" and a.resolved()["gamma"] == 0.001
    b = AttackConfig(threat="accel-offset").with_params({"offset_mps2": "-2.5"})
    assert b.threat == "AccelOffset" and b.resolved() == {"offset_mps2": -2.5}
    c = AttackConfig().with_params({"gamma": "0.002", "field": "accel"})
    assert c.resolved()["gamma"] == 0.002 and c.resolved()["field"] == "accel"
    with pytest.raises(ValueError, match="unknown attack 'loud'"):
        AttackConfig(threat="loud")
    with pytest.raises(ValueError, match="onset must be a time"):
        AttackConfig(onset_s=-1.0)
