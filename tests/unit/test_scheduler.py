"""The daemon's scheduling on a fake clock: deadlines, lateness, misses, skipped deadlines,
the warm lead, and the status frame's miss flag through the real tick (CAN edge on a
python-can ``virtual`` bus, V2V edge fed by hand). No wall clock is read."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from onboard.core.config import CycleConfig
from onboard.core.detector import NO_REPORT
from onboard.core.messages import Beacon
from onboard.runtime.beacon_wire import encode_beacon
from onboard.runtime.can_codec import EGO, RADAR, STATUS, CanCodec
from onboard.runtime.can_edge import CanConfig, CanEdge
from onboard.runtime.daemon import run_loop
from onboard.runtime.scheduler import FakeClock, RateKeeper
from onboard.runtime.tick import BusEdges, Cycle
from onboard.runtime.v2v_edge import QueuedPayloads, V2VEdge

P = 10_000_000  # ns: the 10 ms period


def test_cycles_on_time_run_on_the_grid() -> None:
    clock = FakeClock(5)
    keeper = RateKeeper(P, clock)
    for k in range(5):
        assert keeper.wait() == 0
        assert clock.now_ns() == 5 + k * P
        clock.advance(P // 4)  # the cycle's work
        assert keeper.done() is False
    assert keeper.misses == 0 and keeper.skipped == 0


def test_a_late_wake_is_lateness_not_a_miss() -> None:
    clock = FakeClock()
    keeper = RateKeeper(P, clock)
    keeper.wait()
    clock.advance(P // 2)
    keeper.done()
    clock.advance(P)  # the host woke us 0.5 periods late for deadline 1
    assert keeper.wait() == P // 2
    clock.advance(P // 4)  # ends before deadline 2: not a miss
    assert keeper.done() is False and keeper.misses == 0


def test_a_cycle_that_overruns_its_period_is_a_miss_and_skips_a_deadline() -> None:
    clock = FakeClock()
    keeper = RateKeeper(P, clock)
    keeper.wait()
    clock.advance(P + P // 2)
    assert keeper.done() is True
    assert keeper.misses == 1 and keeper.skipped == 1
    keeper.wait()
    assert clock.now_ns() == 2 * P  # resumes on the grid, no burst of catch-up cycles


def test_a_stall_of_three_periods_skips_two_deadlines() -> None:
    clock = FakeClock()
    keeper = RateKeeper(P, clock)
    keeper.wait()
    clock.advance(3 * P - 1)
    assert keeper.done() is True
    assert (keeper.misses, keeper.skipped) == (1, 2)
    assert keeper.wait() == 0 and clock.now_ns() == 3 * P
    clock.advance(10)
    assert keeper.done() is False


def test_ending_exactly_on_the_next_deadline_is_on_time() -> None:
    clock = FakeClock()
    keeper = RateKeeper(P, clock)
    keeper.wait()
    clock.advance(P)
    assert keeper.done() is False and keeper.skipped == 0


def test_the_lead_wakes_early_warms_and_spins_to_the_deadline() -> None:
    clock = FakeClock()
    woke_at: list[int] = []
    keeper = RateKeeper(P, clock, lead_ns=P // 20, warm=lambda: woke_at.append(clock.now_ns()))
    keeper.wait()
    clock.advance(1000)
    keeper.done()
    assert keeper.wait() == 0
    assert woke_at == [0, P - P // 20]  # the warm pass half a millisecond early
    assert clock.now_ns() == P


@pytest.mark.parametrize(("period", "lead"), [(0, 0), (P, P), (P, -1)])
def test_impossible_schedules_are_refused(period: int, lead: int) -> None:
    with pytest.raises(ValueError, match="lead"):
        RateKeeper(period, FakeClock(), lead_ns=lead)


class Vehicle:
    """Vehicle 3's inputs, honest, one cycle's worth per call; the daemon's frames read back."""

    def __init__(self) -> None:
        self.codec = CanCodec()
        channel = f"sched-{id(self)}"
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.daemon_bus = can.Bus(interface="virtual", channel=channel)
        self.payloads = QueuedPayloads()
        self.k = 0
        self.statuses: list[dict[str, float]] = []

    def edges(self) -> BusEdges:
        return BusEdges(V2VEdge(self.payloads), CanEdge(self.daemon_bus, self.codec,
                                                         CanConfig(interface="virtual")))

    def feed(self, now_s: float) -> None:
        self.k += 1
        for sender in (1, 2):
            self.payloads.put(encode_beacon(Beacon(sender, self.k, now_s, 100.0 * sender,
                                                   25.0, 0.0)))
        ids = self.codec.ids
        for frame_id, name, values in ((ids.radar, RADAR, {"gap": 2.0, "rel_speed": 0.0,
                                                            "status": 0}),
                                       (ids.ego, EGO, {"speed": 25.0, "accel": 0.0})):
            self.bus.send(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                      data=self.codec.encode(name, values, self.k)))

    def read(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data))
            if decoded.name == STATUS:
                self.statuses.append(decoded.values)

    def close(self) -> None:
        self.bus.shutdown()
        self.daemon_bus.shutdown()


class Silent:
    def score(self, features: object, cycle: int) -> object:
        return NO_REPORT


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    v = Vehicle()
    yield v
    v.close()


def test_the_status_frame_carries_a_miss_until_it_has_said_so(vehicle: Vehicle) -> None:
    """The loop as the daemon runs it, on a fake clock: cycle 12 stalls for 3 periods. The
    next status frame (every 10 cycles) says deadline_miss 1 with the total, the one after
    says 0 again; the stall cost 2 deadlines, not a burst of catch-up cycles."""
    clock = FakeClock()
    t0 = 1_800_000_000.0

    def wall() -> float:
        return t0 + clock.now_ns() / 1e9

    cycle = Cycle(CycleConfig(), Silent(), vehicle.edges(), t0, status_every=10,
                  clock_ns=clock.now_ns)
    keeper = RateKeeper(P, clock)

    def work() -> None:  # the cycle's own cost, and the stall
        clock.advance(3 * P - 1 if cycle.stats.cycles == 12 else P // 10)
        vehicle.feed(wall())

    cycle.inject = work
    vehicle.feed(wall())
    run_loop(cycle, keeper, wall, max_cycles=40)
    vehicle.read()
    stats = cycle.stats
    assert stats.cycles == 40 and stats.deadline_misses == 1 and stats.skipped_deadlines == 2
    assert keeper.k == 42  # 40 cycles on 42 deadlines
    flags = [int(s["deadline_miss"]) for s in vehicle.statuses]
    assert flags == [0, 0, 1, 0]  # cycles 0, 10, 20 (after the stall), 30
    assert [int(s["deadline_misses"]) for s in vehicle.statuses] == [0, 0, 1, 1]
    # the longest cycle since the last status frame: the stall, in 10 us steps (saturated)
    assert vehicle.statuses[2]["cycle_max"] == 2550.0
    assert stats.lateness.max_ns == 0  # the fake clock never wakes late
