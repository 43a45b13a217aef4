"""The sensor models themselves (sim_harness.model.sensors): each process against its
definition, on long seeded draws, and what a world measures with them."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from onboard.core.messages import Mode
from sim_harness.model.controllers import CaccGains
from sim_harness.model.platoon import Platoon, WorldConfig, drive
from sim_harness.model.sensors import (
    PROFILES,
    GnssModel,
    Sensing,
    SensorConfig,
    SensorError,
    sensor_config,
    stream_rng,
)


def _autocorrelation(e: np.ndarray, lag: int) -> float:
    e = e - e.mean()
    return float(np.dot(e[:-lag], e[lag:]) / np.dot(e, e))


def _sensing(cfg: SensorConfig, n_steps: int = 20_000, n: int = 4, seed: int = 0,
             scales: tuple[float, ...] | None = None) -> Sensing:
    z = stream_rng(seed, 0, 99).standard_normal((n_steps, n)).tolist()
    z2 = stream_rng(seed, 0, 98).standard_normal((n_steps, n)).tolist()
    return Sensing(cfg, seed, n, 0.01, (z, z2), 250.0, scales)


def test_gauss_markov_recovers_its_sigma_and_correlation_time() -> None:
    sigma, tau, period = 1.5, 30.0, 0.1
    s = _sensing(SensorConfig(gnss_sigma_m=sigma, gnss_tau_s=tau, gnss_period_s=period), 10)
    e = np.asarray([s._next_fix_error(1) for _ in range(1_000_000)])
    assert np.std(e) == pytest.approx(sigma, rel=0.06)
    lag = round(tau / period)  # at one correlation time the autocorrelation is 1/e
    assert _autocorrelation(e, lag) == pytest.approx(math.exp(-1.0), abs=0.04)
    phi = _autocorrelation(e, 1)
    assert -period / math.log(phi) == pytest.approx(tau, rel=0.1)


def test_radar_errors_have_the_spectrum_of_an_ar1() -> None:
    """Welch's estimate of the power spectrum of the radar's gap error against the
    AR(1)'s, sigma^2 (1 - phi^2) / |1 - phi e^(-i w)|^2, band by band."""
    tau, sd, dt = 0.1, 0.3, 0.01
    phi = math.exp(-dt / tau)
    segment, n_segments = 1024, 128
    n_steps = segment * n_segments
    s = _sensing(SensorConfig(radar_gap_sd_m=sd, radar_tau_s=tau), n_steps)
    e = np.empty(n_steps)
    x, v, a, gaps = [0.0] * 4, [20.0] * 4, [0.0] * 4, [10.0] * 3
    for k in range(n_steps):
        s.measure(k, x, v, a, gaps)
        e[k] = s.radar_gap_m[2] - 10.0
    window = np.hanning(segment)
    psd = np.zeros(segment // 2 + 1)
    for j in range(n_segments):
        chunk = e[j * segment:(j + 1) * segment]
        psd += np.abs(np.fft.rfft((chunk - chunk.mean()) * window)) ** 2
    psd /= n_segments * np.sum(window ** 2)
    w = 2.0 * math.pi * np.fft.rfftfreq(segment)
    theory = sd ** 2 * (1.0 - phi ** 2) / np.abs(1.0 - phi * np.exp(-1j * w)) ** 2
    for lo, hi in ((2, 8), (8, 32), (32, 128), (128, 512)):
        assert psd[lo:hi].mean() == pytest.approx(theory[lo:hi].mean(), rel=0.15), (lo, hi)
    assert np.std(e) == pytest.approx(sd, rel=0.05)


def test_a_white_radar_is_the_worlds_normals_themselves() -> None:
    """The paper's radar: the world's draws scaled, as before the sensor model."""
    s = _sensing(SensorConfig(), 100)
    for k in range(100):
        s.measure(k, [0.0] * 4, [20.0] * 4, [0.0] * 4, [10.0] * 3)
        assert s.radar_gap_m[2] == 10.0 + s._zg[k][2] * 0.3


def test_bounded_walk_stays_inside_its_radius() -> None:
    cfg = SensorConfig(gnss_model=GnssModel.BOUNDED_WALK, gnss_conf_min_m=3.0,
                       gnss_conf_max_m=5.0, gnss_walk_sd_m=0.3)
    s = _sensing(cfg, 10)
    r = s.position_conf_m[1]
    assert 3.0 <= r <= 5.0
    e = np.asarray([s._next_fix_error(1) for _ in range(50_000)])
    assert np.max(np.abs(e)) <= r
    assert np.std(e) > 0.3 * r  # it wanders over the disc, not stuck at the centre


def test_draws_do_not_depend_on_how_far_the_run_goes() -> None:
    """Normals are drawn a block at a time as the run reaches them: the numbers of a
    step are the same whether the run stops there or goes on."""
    cfg = PROFILES["production"]
    a, b = _sensing(cfg, 3000), _sensing(cfg, 3000)
    x, v, acc, gaps = [0.0] * 4, [20.0] * 4, [0.0] * 4, [30.0] * 3
    seen_a = []
    for k in range(2500):
        a.measure(k, x, v, acc, gaps)
        seen_a.append((list(a.speed_mps), list(a.accel_mps2), list(a.radar_gap_m)))
    for k in range(1200):
        b.measure(k, x, v, acc, gaps)
        assert (b.speed_mps, b.accel_mps2, b.radar_gap_m) == seen_a[k]


def test_odometry_scale_and_noise() -> None:
    cfg = SensorConfig(odometry_speed_sd_mps=0.05)
    s = _sensing(cfg, scales=(0.0, 0.01, -0.005, 0.0))
    v = [20.0, 20.0, 20.0, 0.0]
    samples = []
    for k in range(5000):
        s.measure(k, [0.0] * 4, v, [0.0] * 4, [10.0] * 3)
        samples.append(list(s.speed_mps))
    m = np.asarray(samples)
    assert m[:, 1].mean() == pytest.approx(20.2, abs=0.005)
    assert m[:, 2].mean() == pytest.approx(19.9, abs=0.005)
    assert m[:, 0].std() == pytest.approx(0.05, rel=0.06)
    assert np.all(m[:, 3] == 0.0)  # at rest, wheel sensors read no speed


def test_accelerometer_bias_and_noise() -> None:
    cfg = SensorConfig(accel_bias_sd_mps2=0.05, accel_noise_sd_mps2=0.02)
    s = _sensing(cfg)
    samples = []
    for k in range(5000):
        s.measure(k, [0.0] * 4, [10.0] * 4, [0.5] * 4, [10.0] * 3)
        samples.append(list(s.accel_mps2))
    m = np.asarray(samples)
    assert m.mean(axis=0) == pytest.approx([0.5 + b for b in s.accel_bias], abs=0.002)
    assert m.std(axis=0) == pytest.approx([0.02] * 4, rel=0.06)


def test_gnss_fixes_at_its_rate_and_dead_reckons_between() -> None:
    cfg = SensorConfig(gnss_sigma_m=2.0, gnss_period_s=0.1)
    s = _sensing(cfg)
    v, ages, errors = 20.0, [], []
    for k in range(2000):
        x = [1000.0 + v * k * 0.01] * 4
        s.measure(k, x, [v] * 4, [0.0] * 4, [10.0] * 3)
        ages.append(s.fix_age_s[1])
        errors.append(s.position_m[1] - x[1])
    assert max(ages) == pytest.approx(0.09, abs=1e-9)  # ten steps per fix, 0..90 ms old
    err = np.asarray(errors)
    # between fixes the error holds (dead-reckoned at the true speed): it moves at fixes only
    jumps = np.count_nonzero(np.abs(np.diff(err)) > 1e-9)
    assert 195 <= jumps <= 200
    assert s.position_conf_m[1] == pytest.approx(1.96 * 2.0, rel=1e-3)


def test_radar_tracker_period_latency_and_dropouts() -> None:
    cfg = SensorConfig(radar_gap_sd_m=0.0, radar_rel_speed_sd_mps=0.0, radar_period_s=0.072,
                       radar_latency_s=0.05, radar_dropout_p=0.1)
    s = _sensing(cfg)
    fresh, lag_ok = 0, True
    n = 10_000
    for k in range(n):
        gaps = [10.0 + 0.001 * k] * 3
        s.measure(k, [0.0] * 4, [20.0] * 4, [0.0] * 4, gaps)
        if s.radar_fresh[2] and k > 0:
            fresh += 1
            lag_ok &= s.radar_gap_m[2] == pytest.approx(10.0 + 0.001 * max(k - 5, 0))
    assert lag_ok  # the state 50 ms (5 steps) before
    assert fresh / n == pytest.approx(0.01 / 0.072 * 0.9, rel=0.05)


def test_radar_range_dependent_accuracy() -> None:
    cfg = replace(PROFILES["production"], radar_tau_s=0.0, radar_period_s=None,
                  radar_latency_s=0.0, radar_dropout_p=0.0)
    s = _sensing(cfg)
    near, far = [], []
    for k in range(10_000):
        gaps = [20.0, 120.0, 20.0]
        s.measure(k, [0.0] * 4, [20.0] * 4, [0.0] * 4, gaps)
        near.append(s.radar_gap_m[1] - 20.0)
        far.append(s.radar_gap_m[2] - 120.0)
    assert np.std(near) == pytest.approx(0.1, rel=0.05)
    assert np.std(far) == pytest.approx(0.4, rel=0.05)


def test_clocks_stamp_what_their_vehicle_sends() -> None:
    s = _sensing(SensorConfig(clock_offset_sd_s=0.005, clock_drift_sd_ppm=20.0))
    stamps = s.stamps(100.0, 100.0)
    for i, stamp in enumerate(stamps):
        assert stamp == pytest.approx(100.0 + s.clock_offset_s[i] + s.clock_drift[i] * 100.0)
        assert s.clock(i + 1, 100.0) == pytest.approx(stamp)
    assert len(set(stamps)) == 4


def test_streams_are_independent_of_each_other() -> None:
    """Switching an error on leaves every other draw of the run as it was."""
    a = _sensing(SensorConfig(odometry_scale_sd=0.01, clock_offset_sd_s=0.005))
    b = _sensing(SensorConfig(odometry_scale_sd=0.01, clock_offset_sd_s=0.005,
                              accel_bias_sd_mps2=0.1, gnss_sigma_m=2.0))
    assert a.scale == b.scale and a.clock_offset_s == b.clock_offset_s


def test_profiles_and_refusals() -> None:
    assert sensor_config("paper") == SensorConfig() == WorldConfig().sensors
    ideal = sensor_config("ideal")
    assert all(ideal.exact(0.01).values()) and ideal.radar_gap_sd_m == 0.0
    assert all(sensor_config("paper").exact(0.01).values())
    assert not any(sensor_config("production").exact(0.01).values())
    assert sensor_config("veremi").gnss_model is GnssModel.BOUNDED_WALK
    table = sensor_config({"profile": "production", "gnss_sigma_m": 1, "radar_range_m": 150})
    assert table.gnss_sigma_m == 1.0 and table.radar_range_m == 150.0
    with pytest.raises(SensorError, match="unknown sensor profile 'lab'"):
        sensor_config("lab")
    with pytest.raises(SensorError, match="unknown sensor parameter 'gnss_sd'"):
        sensor_config({"gnss_sd": 1.0})
    with pytest.raises(SensorError, match=r"sensors\.radar_dropout_p"):
        SensorConfig(radar_dropout_p=1.0)
    with pytest.raises(SensorError, match=r"sensors\.gnss_sigma_m = -1"):
        SensorConfig(gnss_sigma_m=-1.0)
    with pytest.raises(SensorError, match=r"sensors\.radar_tau_s = nan"):
        SensorConfig(radar_tau_s=math.nan)
    with pytest.raises(SensorError, match=r"sensors\.gnss_model"):
        sensor_config({"gnss_model": "kalman"})
    with pytest.raises(ValueError, match=r"sensors\.radar_period_s = 0.005: shorter than"):
        WorldConfig(sensors=SensorConfig(radar_period_s=0.005))


class _AllCacc:
    """A mode source that keeps every follower in CACC."""

    def modes(self, platoon: Platoon, link: object) -> list[Mode]:
        return [Mode.CACC] * platoon.n

    def reported(self) -> bool:
        return False

    def reason(self, vehicle_id: int) -> int:
        return 0

    def outputs_of(self, vehicle_id: int) -> None:
        return None


class _Perfect:
    """The ideal radio: every follower holds this step's beacons of its predecessor and
    the leader."""

    def __init__(self) -> None:
        self.sent: list = []

    def transmit(self, beacons: list, platoon: Platoon) -> None:
        self.sent = beacons

    def received(self, vid: int) -> tuple:
        return self.sent[vid - 2], self.sent[0]

    def onset_s(self) -> None:
        return None


class _NoClock:
    def wait(self, k: int) -> None:
        pass

    def stamp(self, t_s: float) -> float:
        return t_s


def test_path_cacc_spacing_error_under_a_speed_bias_is_the_analytic_one() -> None:
    """A follower that reads its speed ``s`` high and its predecessor and leader, whose
    beacons carry their own odometers, settle where eq. (a3 dv_pred + a4 dv_lead) / a5
    of the CACC law is zero: the gap off the desired one by -(a3 dv_pred + a4 dv_lead)/a5,
    dv the follower's measured speed minus the other's."""
    world = WorldConfig(distance_m=2500.0, sensors=sensor_config("ideal"))
    platoon = Platoon(world, 0, 3)
    scales = (0.0, 0.005, 0.0, -0.002)  # vehicle 2 +0.5 %, vehicle 4 -0.2 %
    old = platoon.sensing
    platoon.sensing = Sensing(world.sensors, 0, 4, world.dt_s, (old._zg, old._zr),
                              world.radar_range, scales)
    gaps = []

    def record(p: Platoon, link: object, modes: object) -> None:
        gaps.append(list(p.gaps))

    outcome = drive(platoon, _Perfect(), _AllCacc(), _NoClock(), record)  # type: ignore[arg-type]
    assert outcome == "arrived"
    _, _, a3, a4, a5 = CaccGains().coefficients
    v = world.cruise_mps
    for j, vid in ((0, 2), (1, 3), (2, 4)):  # the pairs ahead of vehicles 2, 3 and 4
        ego, pred, lead = scales[vid - 1], scales[vid - 2], scales[0]
        dv_pred, dv_lead = v * (ego - pred), v * (ego - lead)
        eps = -(a3 * dv_pred + a4 * dv_lead) / a5  # desired minus actual gap
        settled = np.mean([g[j] for g in gaps[-1000:]])
        assert settled == pytest.approx(2.0 - eps, abs=0.01), vid


def test_the_live_rig_sends_what_the_virtual_cores_take() -> None:
    """Both worlds read one platoon's measurements: what the live harness puts on a
    vehicle's CAN bus (a real in-process python-can bus, decoded through the DBC) is what
    the in-process core of the same seeded run takes, to the frames' resolution; a radar
    frame goes out only when the tracker puts out a track."""
    import can

    from onboard.runtime.can_codec import EGO, POSITION, RADAR, CanCodec
    from sim_harness.live.harness import DaemonModes

    world = WorldConfig(sensors=PROFILES["production"])
    platoon = Platoon(world, 7, 3)
    codec = CanCodec()
    with can.Bus(interface="virtual", channel="sensors-test") as tx, \
            can.Bus(interface="virtual", channel="sensors-test") as rx:
        modes = DaemonModes({3: tx}, 4, 0.5)
        tracks = 0
        for k in range(300):
            sent = platoon.beacons(k * 0.01)
            modes.send_sensors(platoon, None)
            got = {}
            while (msg := rx.recv(timeout=0.0)) is not None:
                got[codec.decode(msg.arbitration_id, bytes(msg.data)).name] = \
                    codec.decode(msg.arbitration_id, bytes(msg.data)).values
            speed, accel, x = platoon.ego(3)
            assert got[EGO]["speed"] == pytest.approx(speed, abs=0.006)
            assert got[EGO]["accel"] == pytest.approx(accel, abs=0.0006)
            assert got[POSITION]["position"] == pytest.approx(x, abs=0.006)
            assert (RADAR in got) == platoon.radar_fresh(3)
            if RADAR in got:
                tracks += 1
                gap, rel = platoon.radar(3)
                assert got[RADAR]["gap"] == pytest.approx(max(gap, 0.0), abs=0.006)
                assert got[RADAR]["rel_speed"] == pytest.approx(rel, abs=0.006)
            platoon.advance(platoon.control([Mode.CACC] * 4,
                                            lambda vid, sent=sent: (sent[vid - 2], sent[0])))
        assert 35 <= tracks <= 45  # a track every 72 ms, 1 % dropped: ~41 in 3 s


def test_a_rigs_daemons_read_the_clocks_the_virtual_cores_read() -> None:
    """Each daemon of a live run is told its vehicle's clock error as the world draws it
    (``[clock]``), and its cycle reads the host's clock so shifted."""
    import time
    from types import SimpleNamespace

    from onboard.runtime.daemon import Daemon
    from onboard.runtime.daemon_config import ClockConfig, DaemonConfig
    from sim_harness.live.daemons import vehicle_clocks

    world = WorldConfig(sensors=PROFILES["production"])
    platoon = Platoon(world, 3, 3)
    clocks = vehicle_clocks(world, 3)
    for vid, (offset_s, drift_ppm) in clocks.items():
        assert offset_s == platoon.sensing.clock_offset_s[vid - 1]
        assert drift_ppm == pytest.approx(platoon.sensing.clock_drift[vid - 1] * 1e6)
    assert vehicle_clocks(WorldConfig(), 3)[2] == (0.0, 0.0)
    shifted = SimpleNamespace(cfg=DaemonConfig(clock=ClockConfig(offset_s=0.25, drift_ppm=0)))
    ecu = Daemon.wall_clock(shifted)  # type: ignore[arg-type]
    assert ecu() - time.time() == pytest.approx(0.25, abs=0.01)
    host = SimpleNamespace(cfg=DaemonConfig())
    assert Daemon.wall_clock(host) is time.time  # type: ignore[arg-type]
