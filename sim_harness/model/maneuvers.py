"""What the leader drives: the paper's start from rest to a cruise speed (with traffic merges),
or one of the field's test manoeuvres (Plexe's scenarios), as a reference speed and
acceleration that the leader's speed loop tracks.

- ``sinusoidal``: at a cruise speed, from ``start_s`` the reference oscillates by
  ``amplitude_mps`` at ``frequency_hz`` (Plexe's SinusoidalScenario: 100 km/h, +-10 km/h,
  0.2 Hz, from 5 s);
- ``braking``: at a cruise speed, from ``start_s`` it brakes at ``decel_mps2`` to a stop
  (Plexe's BrakingScenario, started at 5 s; 8 m/s^2 as the issue of this model asks);
- ``accel_brake``: from rest, from ``start_s`` it accelerates at ``accel_mps2`` to the
  cruise speed, and from ``brake_s`` brakes at ``decel_mps2`` to a stop (Plexe's
  AccelerateAndBrakeScenario: 4 m/s^2 both ways, from 5 s and 30 s; the cars here are
  limited to 2.5 m/s^2, which ``accel_mps2`` defaults to).

How the leader follows the reference is Plexe's too: on the sinusoid its cruise control,
``u = K (v_ref - v)`` with K = 1/s (SUMO's CC model's cruise-control gain, no feed-forward);
in ``braking`` and ``accel_brake`` a fixed commanded acceleration (Plexe's
``setFixedAcceleration``) while the reference accelerates or brakes, the cruise control
where it holds a speed. The paper's start from rest keeps its speed loop with feed-forward.

The manoeuvres start in steady state (the platoon at the cruise speed, at its CACC gaps) or
at rest, and run for a fixed time rather than a distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

KMH = 1.0 / 3.6


class Maneuver(StrEnum):
    FROM_REST = "from_rest"  # the paper's: accelerate to cruise, traffic merges
    SINUSOIDAL = "sinusoidal"
    BRAKING = "braking"
    ACCEL_BRAKE = "accel_brake"


@dataclass(frozen=True, slots=True)
class LeaderManeuver:
    kind: Maneuver = Maneuver.FROM_REST
    start_s: float = 5.0
    frequency_hz: float = 0.2
    amplitude_mps: float = 10.0 * KMH
    accel_mps2: float = 2.5
    decel_mps2: float = 8.0
    brake_s: float = 30.0  # accel_brake: when the braking starts

    def __post_init__(self) -> None:
        if not isinstance(self.kind, Maneuver):
            raise ValueError(f"unknown manoeuvre {self.kind!r}; known: "
                             f"{', '.join(m.value for m in Maneuver)}")
        for name in ("start_s", "frequency_hz", "amplitude_mps", "accel_mps2", "decel_mps2",
                     "brake_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"leader.{name} = {value!r}: a finite number >= 0")
        for name in ("accel_mps2", "decel_mps2"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"leader.{name} must be > 0")

    @property
    def starts_moving(self) -> bool:
        """True: the platoon starts at cruise speed in steady state; False: at rest."""
        return self.kind in (Maneuver.SINUSOIDAL, Maneuver.BRAKING)


def maneuver_reference(m: LeaderManeuver, t_s: np.ndarray, cruise_mps: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The leader's reference speed and acceleration on a time grid (not FROM_REST)."""
    dt = t_s - m.start_s
    on = dt >= 0.0
    if m.kind is Maneuver.SINUSOIDAL:
        w = 2.0 * math.pi * m.frequency_hz
        v = cruise_mps + np.where(on, m.amplitude_mps * np.sin(w * dt), 0.0)
        a = np.where(on, m.amplitude_mps * w * np.cos(w * dt), 0.0)
        return v, a
    if m.kind is Maneuver.BRAKING:
        v = np.where(on, np.maximum(0.0, cruise_mps - m.decel_mps2 * dt), cruise_mps)
        a = np.where(on & (v > 0.0), -m.decel_mps2, 0.0)
        return v, a
    if m.kind is Maneuver.ACCEL_BRAKE:
        up = np.where(on, np.minimum(cruise_mps, m.accel_mps2 * dt), 0.0)
        braking = t_s >= m.brake_s
        down = np.maximum(0.0, up - m.decel_mps2 * (t_s - m.brake_s))
        v = np.where(braking, np.minimum(up, down), up)
        a = np.where(braking, np.where(v > 0.0, -m.decel_mps2, 0.0),
                     np.where(on & (up < cruise_mps), m.accel_mps2, 0.0))
        return v, a
    raise ValueError(f"{m.kind} has no manoeuvre reference")


CRUISE_GAIN_PER_S = 1.0  # SUMO CC's cruise control, u = K (v_des - v)


def leader_command(kind: Maneuver, v_mps: float, v_ref_mps: float, a_ref_mps2: float
                   ) -> float:
    """What the leader's controller commands for the manoeuvre (FROM_REST: the speed loop
    with feed-forward of ``sim_harness.model.controllers.speed_tracking_accel``)."""
    if kind is Maneuver.FROM_REST:
        return a_ref_mps2 + CRUISE_GAIN_PER_S * (v_ref_mps - v_mps)
    if kind is Maneuver.SINUSOIDAL or a_ref_mps2 == 0.0:
        return CRUISE_GAIN_PER_S * (v_ref_mps - v_mps)
    return a_ref_mps2  # a fixed acceleration, as commanded
