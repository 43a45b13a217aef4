"""Traffic as a seeded disturbance process: vehicles merging in front of the leader.

Each merge is a speed dip of the leader's reference: brake at ``decel`` down by
``speed_drop``, hold, then accelerate back at ``recover``. Merges arrive as a Poisson
process; overlapping dips take the deeper one.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np


class TrafficLevel(StrEnum):
    NONE = "none"
    LIGHT = "light"
    HEAVY = "heavy"


@dataclass(frozen=True, slots=True)
class TrafficConfig:
    merges_per_minute: float
    speed_drop_mps: tuple[float, float]  # uniform range
    decel_mps2: tuple[float, float]
    hold_s: tuple[float, float]
    recover_mps2: float = 1.0
    start_s: float = 20.0  # merges begin once the platoon is under way


TRAFFIC = {
    TrafficLevel.NONE: None,
    TrafficLevel.LIGHT: TrafficConfig(1.0, (1.5, 4.0), (0.5, 1.5), (2.0, 5.0)),
    TrafficLevel.HEAVY: TrafficConfig(3.0, (3.0, 8.0), (1.0, 4.0), (2.0, 8.0)),
}


class Merge(NamedTuple):
    start_s: float
    speed_drop_mps: float
    decel_mps2: float
    hold_s: float
    recover_mps2: float


def sample_merges(level: TrafficLevel, duration_s: float, rng: np.random.Generator
                  ) -> list[Merge]:
    cfg = TRAFFIC[level]
    if cfg is None:
        return []
    merges = []
    t = cfg.start_s
    rate_per_s = cfg.merges_per_minute / 60.0
    while True:
        t += float(rng.exponential(1.0 / rate_per_s))
        if t >= duration_s:
            return merges
        merges.append(Merge(t, float(rng.uniform(*cfg.speed_drop_mps)),
                            float(rng.uniform(*cfg.decel_mps2)), float(rng.uniform(*cfg.hold_s)),
                            cfg.recover_mps2))


def dip_mps(merge: Merge, t_s: np.ndarray) -> np.ndarray:
    """How far this merge pulls the leader's reference speed down at times ``t_s``."""
    dt = t_s - merge.start_s
    down_s = merge.speed_drop_mps / merge.decel_mps2
    recovering = np.maximum(0.0, merge.speed_drop_mps
                            - merge.recover_mps2 * (dt - down_s - merge.hold_s))
    return np.where(dt <= 0.0, 0.0,
                    np.where(dt < down_s, merge.decel_mps2 * dt,
                             np.where(dt < down_s + merge.hold_s, merge.speed_drop_mps,
                                      recovering)))


def leader_reference(t_s: np.ndarray, cruise_mps: float, accel_mps2: float,
                     merges: list[Merge], from_rest: bool = True
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Reference speed and acceleration of the leader on a time grid: from rest at
    ``accel_mps2`` to the cruise speed, or (``from_rest`` False) at it from the start."""
    v = np.minimum(cruise_mps, accel_mps2 * t_s) if from_rest \
        else np.full_like(t_s, cruise_mps, dtype=float)
    dips = np.zeros_like(t_s)
    for merge in merges:
        dips = np.maximum(dips, dip_mps(merge, t_s))
    v = np.maximum(0.0, v - dips)
    a = np.gradient(v, t_s) if len(t_s) > 1 else np.zeros_like(v)
    return v, a
