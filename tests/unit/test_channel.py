"""The V2V channel model: profiles, refusals, seeded draws, loss rates, timing, the physical
layer and the jammer."""

from __future__ import annotations

import itertools
import math

import pytest

from sim_harness.model.channel import (
    PROFILES,
    SIFS_S,
    SLOT_S,
    Channel,
    ChannelConfig,
    ChannelError,
    LossModel,
    channel_config,
    packet_error,
    received_dbm,
    sinr_db,
    stationary_loss,
    uniform,
)


def _losses(channel: Channel, n: int, distance_m: float = 10.0) -> list[bool]:
    return [not channel.transmit(2, 3, k, k * channel.cfg.beacon_interval_s, distance_m).delivered
            for k in range(n)]


def test_the_ideal_radio_delivers_every_beacon_of_every_step_at_once() -> None:
    channel = Channel(PROFILES["ideal"], seed=1)
    for step in range(500):
        t = step * 0.01
        assert channel.beacons_in(2, t, t + 0.01) == [(step, pytest.approx(t))]
    got = {channel.transmit(2, 3, k, k * 0.01, 5000.0) for k in range(2000)}
    assert got == {channel.transmit(2, 3, 0, 0.0, 10.0)}
    assert channel.transmit(2, 3, 0, 0.0, 10.0).delivered
    assert channel.transmit(2, 3, 0, 0.0, 10.0).delay_s == 0.0


def test_plexe_beacons_at_10_hz_desynchronised_and_numbered_in_order() -> None:
    channel = Channel(PROFILES["plexe"], seed=4)
    got = [b for step in range(1000) for b in channel.beacons_in(3, step * 0.01,
                                                                  (step + 1) * 0.01)]
    assert [n for n, _ in got] == list(range(100))
    assert all(t == pytest.approx(got[0][1] + n * 0.1) for n, t in got)
    offsets = {round(Channel(PROFILES["plexe"], seed=4).offset_s(v), 6) for v in range(1, 9)}
    assert len(offsets) == 8 and all(0 <= o < 0.1 for o in offsets)


def test_the_delay_is_access_and_airtime() -> None:
    cfg = PROFILES["plexe"]
    assert cfg.airtime_s == pytest.approx(352e-6)  # 40 us + 39 symbols of 8 us
    channel = Channel(cfg, seed=2)
    delays = [channel.transmit(1, 2, k, 0.0, 10.0).delay_s for k in range(2000)]
    low = SIFS_S + 6 * SLOT_S + cfg.airtime_s
    assert min(delays) == pytest.approx(low) and max(delays) == pytest.approx(low + 15 * SLOT_S)
    assert len({round(d, 9) for d in delays}) == 16  # every backoff of 0..15 slots drawn


def test_bernoulli_loses_its_share() -> None:
    losses = _losses(Channel(PROFILES["lossy"], seed=7), 20_000)
    share = sum(losses) / len(losses)
    assert abs(share - 0.1) < 4 * math.sqrt(0.1 * 0.9 / 20_000)


def test_gilbert_elliott_loses_its_share_in_bursts() -> None:
    cfg = PROFILES["bursty"]
    assert stationary_loss(cfg) == pytest.approx(0.1, abs=0.002)
    losses = _losses(Channel(cfg, seed=11), 20_000)
    assert sum(losses) / len(losses) == pytest.approx(stationary_loss(cfg), abs=0.01)
    runs, current = [], 0
    for lost in losses:
        if lost:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    # a Bernoulli 0.1 loss has runs of 1 / 0.9 = 1.11 on average; these come in spells
    assert sum(runs) / len(runs) > 1.8
    bernoulli = _losses(Channel(PROFILES["lossy"], seed=11), 20_000)
    pairs = sum(a and b for a, b in itertools.pairwise(losses))
    assert pairs > 3 * sum(a and b for a, b in itertools.pairwise(bernoulli))


def test_the_draws_depend_on_seed_sender_receiver_and_number_only() -> None:
    assert uniform(1, 2, 3, 4, 0) == uniform(1, 2, 3, 4, 0)
    assert len({uniform(1, 2, 3, 4, s) for s in range(5)}) == 5
    for name in ("lossy", "bursty"):
        a, b = Channel(PROFILES[name], seed=5), Channel(PROFILES[name], seed=5)
        forward = [a.transmit(2, 3, k, 0.0, 10.0) for k in range(300)]
        # asked link by link in another order, and one link's beacons again: the same fate
        for k in range(300):
            b.transmit(3, 4, k, 0.0, 10.0)
        assert [b.transmit(2, 3, k, 0.0, 10.0) for k in range(300)] == forward
        assert [b.transmit(2, 3, k, 0.0, 10.0) for k in range(300)] == forward
        other = [Channel(PROFILES[name], seed=6).transmit(2, 3, k, 0.0, 10.0)
                 for k in range(300)]
        assert other != forward


def test_the_packet_error_curve_of_6_mbps() -> None:
    pers = [packet_error(s / 2, 200) for s in range(0, 31)]
    assert all(a >= b for a, b in itertools.pairwise(pers))
    assert packet_error(3.0, 200) > 0.99 and packet_error(8.0, 200) < 1e-3
    assert 4.5 < next(s / 2 for s in range(31) if packet_error(s / 2, 200) < 0.5) <= 6.0
    assert packet_error(6.0, 2000) > packet_error(6.0, 200)  # a longer frame fails more


def test_free_space_gives_plexe_a_kilometre_of_range() -> None:
    cfg = PROFILES["plexe"]
    assert received_dbm(cfg, 10.0, 20.0) == pytest.approx(-47.85, abs=0.01)  # Friis, 5.89 GHz
    assert received_dbm(cfg, 100.0, 20.0) == pytest.approx(-67.85, abs=0.01)
    channel = Channel(cfg, seed=3)
    assert not any(_losses(channel, 2000, distance_m=30.0))
    assert sum(_losses(channel, 2000, distance_m=2000.0)) == 2000
    assert all(channel.transmit(2, 3, k, 0.0, 2000.0).cause == "sinr" for k in range(10))


def test_the_jammer_blocks_what_passes_it_while_it_is_on() -> None:
    cfg = PROFILES["jammed"]
    channel = Channel(cfg, seed=9)
    near, far = cfg.jammer_position_m + 5.0, cfg.jammer_position_m - 300.0
    on, off = (cfg.jammer_on_s + cfg.jammer_off_s) / 2, cfg.jammer_off_s + 1.0
    assert sinr_db(cfg, 10.0, on, near) < 0.0 < sinr_db(cfg, 10.0, off, near)
    lost = [channel.transmit(2, 3, k, on, 10.0, near) for k in range(200)]
    assert all(not d.delivered and d.cause == "jammed" for d in lost)
    assert all(channel.transmit(2, 3, k, off, 10.0, near).delivered for k in range(200))
    assert all(channel.transmit(2, 3, k, on, 10.0, far).delivered for k in range(200))


def test_a_table_overrides_a_profile_by_field() -> None:
    cfg = channel_config({"profile": "plexe", "beacon_interval_s": 0.05, "loss": "bernoulli",
                          "p_loss": 0.2, "cw_slots": 3})
    assert (cfg.beacon_interval_s, cfg.loss, cfg.p_loss, cfg.cw_slots) == (
        0.05, LossModel.BERNOULLI, 0.2, 3)
    assert cfg.path_loss and cfg.carrier_hz == PROFILES["plexe"].carrier_hz
    assert channel_config("ideal") == ChannelConfig()
    assert channel_config({"p_loss": 1}).p_loss == 1.0  # an integer where a number goes


@pytest.mark.parametrize(("spec", "says"), [
    ("radio", "unknown channel profile 'radio'"),
    ({"p_loss": -0.1}, "channel.p_loss = -0.1"),
    ({"p_loss": 1.5}, "channel.p_loss = 1.5"),
    ({"loss_bad": math.nan}, "channel.loss_bad = nan"),
    ({"beacon_interval_s": 0.0}, "channel.beacon_interval_s"),
    ({"beacon_interval_s": math.inf}, "channel.beacon_interval_s"),
    ({"tx_power_dbm": math.nan}, "channel.tx_power_dbm"),
    ({"cw_slots": -1}, "channel.cw_slots"),
    ({"cw_slots": 1.5}, "channel.cw_slots"),
    ({"payload_bytes": True}, "channel.payload_bytes"),
    ({"path_loss": 1}, "channel.path_loss"),
    ({"loss": "burst"}, "channel.loss = 'burst'"),
    ({"p_los": 0.1}, "unknown channel parameter 'p_los'"),
    ({"p_loss": "0.1"}, "channel.p_loss = '0.1'"),
    ({"desynchronised": "yes"}, "channel.desynchronised"),
    ({"jammer_on_s": 10.0, "jammer_off_s": 5.0}, "channel.jammer_off_s"),
    ({"loss": "gilbert_elliott", "p_good_to_bad": 0.1, "p_bad_to_good": 0.0},
     "never end"),
])
def test_a_bad_parameter_is_refused_by_name(spec: object, says: str) -> None:
    with pytest.raises(ChannelError) as err:
        channel_config(spec)  # type: ignore[arg-type]
    assert says in str(err.value)


def test_an_interval_shorter_than_the_step_is_refused() -> None:
    PROFILES["ideal"].check_period(0.01)
    PROFILES["plexe"].check_period(0.01)
    with pytest.raises(ChannelError, match=r"shorter than the step of 0\.01 s"):
        channel_config({"beacon_interval_s": 0.005}).check_period(0.01)


# -- the air of a run -------------------------------------------------------------------

def test_air_on_the_ideal_radio_sends_every_beacon_every_step_at_once() -> None:
    from sim_harness.model.channel import Air

    air = Air(PROFILES["ideal"], 3, {1: (2, 3), 2: (3,)}, 0.01)
    assert air.every_step
    assert [air.beacon_number(1, k) for k in range(5)] == [0, 1, 2, 3, 4]
    fates = air.fates(1, 7, 7, [0.0, -6.0, -12.0])
    assert [(f.receiver, f.delivered, f.arrive_s) for f in fates] == [(2, True, 0.07),
                                                                        (3, True, 0.07)]


def test_air_at_10_hz_sends_one_beacon_an_interval_each_sender_at_its_offset() -> None:
    from sim_harness.model.channel import Air

    air = Air(PROFILES["plexe"], 11, {1: (2, 3, 4), 2: (3,), 3: (4,)}, 0.01)
    assert not air.every_step
    for sender in (1, 2, 3):
        sent = [(k, n) for k in range(1000) if (n := air.beacon_number(sender, k)) is not None]
        assert [n for _, n in sent] == list(range(100))  # 10 s: 100 beacons, numbered
        steps = [k for k, _ in sent]
        assert {b - a for a, b in itertools.pairwise(steps)} == {10}
        # the first in the step its seeded offset within the interval falls in
        assert steps[0] == math.floor(air.channel.offset_s(sender) / 0.01)
    firsts = {min(k for k in range(10) if air.beacon_number(s, k) is not None)
              for s in (1, 2, 3)}
    assert len(firsts) > 1  # desynchronised: not all in the same step


def test_air_delays_a_beacon_to_the_next_step_and_loses_what_the_channel_loses() -> None:
    from sim_harness.model.channel import Air

    air = Air(PROFILES["lossy"], 5, {1: (2,)}, 0.01)
    fates = [air.fates(1, n, 10 * n, [0.0, -6.0])[0] for n in range(2000)]
    for f in fates:
        assert f.arrive_s - f.sent_s == pytest.approx(Channel(PROFILES["lossy"], 5).transmit(
            1, 2, f.number, f.sent_s, 6.0).delay_s)
        assert air.due_step(f.arrive_s) == 10 * f.number + 1  # well under a step: the next
    assert 0.08 < sum(not f.delivered for f in fates) / 2000 < 0.12
    assert {f.cause for f in fates if not f.delivered} == {"loss"}


def test_in_flight_releases_in_the_step_due_in_the_order_sent() -> None:
    from sim_harness.model.channel import InFlight

    q = InFlight()
    q.push(5, 1, 2, "a")
    q.push(3, 2, 3, "b")
    q.push(5, 1, 3, "c")
    assert q.due(2) == []
    assert q.due(4) == [(2, 3, "b")]
    assert q.due(5) == [(1, 2, "a"), (1, 3, "c")]
    assert len(q) == 0


def test_a_world_refuses_a_beacon_interval_shorter_than_its_step() -> None:
    from sim_harness.model.platoon import WorldConfig

    with pytest.raises(ChannelError, match=r"beacon_interval_s = 0\.005: shorter than the step"):
        WorldConfig(channel=ChannelConfig(beacon_interval_s=0.005))


@pytest.mark.parametrize("interval_s", [0.01, 0.013, 0.03, 0.1])
def test_air_keeps_each_senders_schedule_the_same_asked_in_order_or_with_skips(
        interval_s: float) -> None:
    from dataclasses import replace

    from sim_harness.model.channel import Air

    cfg = replace(PROFILES["plexe"], beacon_interval_s=interval_s)
    for seed in range(5):
        reference = Air(cfg, seed, {1: (2,), 2: (3,)}, 0.01)
        in_order = Air(cfg, seed, {1: (2,), 2: (3,)}, 0.01)
        skipping = Air(cfg, seed, {1: (2,), 2: (3,)}, 0.01)
        for k in range(2000):
            for s in (1, 2):
                assert in_order.sending(s, k) == reference.beacon_number(s, k)
                if k % 7 in (0, 3):
                    assert skipping.sending(s, k) == reference.beacon_number(s, k)
