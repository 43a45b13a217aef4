"""One channel model for both worlds: the live radio medium, on a real zenoh session and
driven in virtual time with the in-process cores, drops and delays exactly the beacons the
virtual world's channel does for the same seed, and the platoon drives the same."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from onboard.runtime.zenoh_config import ZenohConfig, open_session
from sim_harness.live.harness import LiveConfig, LiveWorld, RadioLink, link_counts
from sim_harness.model.channel import PROFILES, channel_config
from sim_harness.model.platoon import VirtualClock
from sim_harness.plan.scenarios import defence_for, scenario, scenario_for_baseline
from sim_harness.virtual.world import CoreModes, InProcessLink, run


@pytest.fixture(scope="module")
def session():  # type: ignore[no-untyped-def]
    s = open_session(ZenohConfig())  # peer, no endpoint: in-process deliveries only
    yield s
    s.close()


# the jammed profile's jammer moved to where and when this short run passes it
JAMMED_HERE = channel_config({"profile": "jammed", "jammer_position_m": 40.0,
                              "jammer_on_s": 5.0, "jammer_off_s": 12.0})


@pytest.mark.parametrize("profile", ["lossy", "bursty", "jammed here"])
def test_live_medium_loses_and_delays_the_beacons_the_model_says(session: object,
                                                                 profile: str) -> None:
    seed = 4
    sc = scenario_for_baseline(scenario("S1"), "ideal")  # no attacker: the radio alone
    radio = JAMMED_HERE if profile == "jammed here" else PROFILES[profile]
    world = replace(sc.world, distance_m=150.0, channel=radio)
    defence = defence_for("game_am30", seed=seed, defended=(2, 3, 4))
    n, target = world.n_vehicles, sc.attack.receiver_id
    virtual_link = InProcessLink(sc.attack, seed, n, world.channel, world.dt_s)
    virtual_link.record_fates = True
    virtual = LiveWorld(LiveConfig(world, seed=seed, defended=(2, 3, 4), target=target),
                        link=virtual_link, clock=VirtualClock(),
                        modes=CoreModes(defence, seed, n, target, 0.1)).run()
    medium = RadioLink(session, 7, n, target, None, world.channel, seed, world.dt_s)
    medium.record_fates = True
    try:
        live = LiveWorld(LiveConfig(world, seed=seed, defended=(2, 3, 4), target=target),
                         link=medium, clock=VirtualClock(),
                         modes=CoreModes(defence, seed, n, target, 0.1)).run()
    finally:
        medium.close()
    assert medium.fates == virtual_link.fates  # every beacon's fate on every link
    lost = sum(not f.delivered for f in medium.fates)
    assert 0 < lost < len(medium.fates) // (2 if radio.jammer else 4)
    if radio.jammer:  # lost while the jammer is on, and only then
        lost_at = [f.sent_s for f in medium.fates if not f.delivered]
        assert {f.cause for f in medium.fates if not f.delivered} == {"jammed"}
        assert radio.jammer_on_s <= min(lost_at) and max(lost_at) < radio.jammer_off_s
    # the medium delivered exactly those: what each link did not deliver is what was lost
    for (s, r), stats in medium.links.items():
        counts = link_counts(stats)
        assert counts["not_delivered"] == sum(
            not f.delivered for f in medium.fates if (f.sender, f.receiver) == (s, r))
        assert counts["falsified"] == counts["stale"] == counts["unauthentic"] == 0
    assert live.trace is not None and virtual.trace is not None
    for key in ("t_s", "position_m", "speed_mps", "gap_m", "modes", "offset_mps"):
        assert np.array_equal(getattr(live.trace, key), getattr(virtual.trace, key)), key
    assert live.min_gap_by_pair_m == virtual.min_gap_by_pair_m
    assert live.mode_switches_by_vehicle == virtual.mode_switches_by_vehicle


def test_the_virtual_world_run_is_the_live_driver_under_a_lossy_radio() -> None:
    seed = 2
    sc = scenario("S1")
    world = replace(sc.world, channel=PROFILES["lossy"])
    defence = defence_for("rule", seed=seed)
    direct = run(world, sc.attack, defence, seed, record=True)
    n, target = world.n_vehicles, sc.attack.receiver_id
    live = LiveWorld(LiveConfig(world, seed=seed, target=target), clock=VirtualClock(),
                     link=InProcessLink(sc.attack, seed, n, world.channel, world.dt_s),
                     modes=CoreModes(defence, seed, n, target, 0.1)).run()
    assert direct.trace is not None
    assert live.trace is not None
    assert np.array_equal(live.trace.gap_m, direct.trace.gap_m)
    assert live.min_gap_m == direct.min_gap_m
    assert live.onset_time_s == direct.onset_time_s


def test_the_road_drives_the_same_over_the_live_medium(session: object) -> None:
    """The road scenario (trucks, production sensors, the road's guard with its manoeuvres
    and holds) on Plexe's radio with bursts, on the live radio medium of a real zenoh
    session, in virtual time: the same run as the virtual world's, step for step, its
    loss fallbacks and returns included."""
    from sim_harness.plan.params import coerce, plan

    seed = 9
    settings = {"world.distance_m": 500.0, "attack.kind": "none", "channel.profile": "bursty"}
    p = plan("road", "game_am30", {k: coerce(k, v) for k, v in settings.items()}, seed)
    world, attack, defence = p.scenario.world, p.scenario.attack, p.defence
    n, target = world.n_vehicles, attack.receiver_id
    direct = run(world, attack, defence, seed, record=True)
    medium = RadioLink(session, 8, n, target, None, world.channel, seed, world.dt_s)
    try:
        live = LiveWorld(LiveConfig(world, seed=seed, target=target), link=medium,
                         clock=VirtualClock(),
                         modes=CoreModes(defence, seed, n, target,
                                         world.channel.beacon_interval_s,
                                         world.spacing_policy,
                                         world.sensors.radar_timeout_s(world.dt_s),
                                         world.lengths_m, world.stated_radar_noise)).run()
    finally:
        medium.close()
    assert direct.trace is not None and live.trace is not None
    assert direct.mode_switches_by_vehicle["3"] > 2  # a loss fallback and a return
    for key in ("gap_m", "modes", "speed_mps", "reason"):
        assert np.array_equal(getattr(live.trace, key), getattr(direct.trace, key)), key
    assert live.mode_switches_by_vehicle == direct.mode_switches_by_vehicle
