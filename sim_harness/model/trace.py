"""The per-step record of a run, virtual or live, as numpy arrays for metrics and plots."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.core.cycle import CycleOutputs
from onboard.core.features import FEATURE_NAMES
from onboard.core.messages import Mode

NAN = float("nan")
NO_FEATURES = (NAN,) * len(FEATURE_NAMES)


@dataclass(frozen=True, slots=True)
class Trace:
    t_s: np.ndarray
    position_m: np.ndarray  # (steps, vehicles)
    speed_mps: np.ndarray  # (steps, vehicles)
    gap_m: np.ndarray  # (steps, followers): true gap of vehicle i+2 to i+1
    modes: np.ndarray  # (steps, followers): the Mode each follower drove
    target_mode: np.ndarray  # Mode of the attacked vehicle
    offset_mps: np.ndarray  # falsification of the received beacon (0: genuine)
    attacker_p_attack: np.ndarray  # the attacker's P(a) that step (0 before onset)
    p_acc: np.ndarray  # the probability of ACC the decision came from
    p_acc_given_r: np.ndarray  # NaN where no game was solved
    p_acc_given_nr: np.ndarray
    p_attack: np.ndarray  # the defender's equilibrium P(a)
    beta_s: np.ndarray
    eps_filt_m: np.ndarray
    score: np.ndarray
    report: np.ndarray  # bool
    features: np.ndarray  # (steps, len(FEATURE_NAMES)); NaN rows where nothing was scored
    reason: np.ndarray  # int: the Reason bits of the target's mode command
    onset_time_s: float | None


class TraceRecorder:
    """Adds one row a step; ``out`` is the target's cycle outputs where its core runs
    in-process (virtual time), None where a daemon decides (its ``reason`` from the frame)."""

    def __init__(self, n_vehicles: int) -> None:
        self._n = n_vehicles
        self._rows: list[tuple] = []

    def add(self, t_s: float, x: list[float], v: list[float], gaps: list[float],
            modes: list[Mode], mode: Mode, offset_mps: float, attacker_p: float,
            out: CycleOutputs | None, reason: int = 0) -> None:
        if out is None:
            core = (NAN, NAN, NAN, NAN, NAN, NAN, NAN, False, NO_FEATURES)
        else:
            prof = out.profile
            core = (out.p_acc,
                    NAN if prof is None else float(prof.p_acc_given_r),
                    NAN if prof is None else float(prof.p_acc_given_nr),
                    NAN if prof is None else float(prof.p_attack),
                    NAN if out.beta_s is None else out.beta_s,
                    NAN if out.eps_filt_m is None else out.eps_filt_m,
                    out.detection.score, out.detection.report,
                    NO_FEATURES if out.features is None else out.features)
        self._rows.append((t_s, tuple(x), tuple(v), tuple(gaps), int(mode), offset_mps,
                           attacker_p, *core, tuple(int(m) for m in modes[1:]),
                           int(out.reason) if out is not None else reason))

    def finish(self, onset_time_s: float | None) -> Trace:
        rows = self._rows
        cols = list(zip(*rows, strict=True)) if rows else [[] for _ in range(18)]

        def arr(i: int, dtype: type = float) -> np.ndarray:
            return np.asarray(cols[i], dtype=dtype)

        return Trace(arr(0), np.asarray(cols[1], float).reshape(-1, self._n),
                     np.asarray(cols[2], float).reshape(-1, self._n),
                     np.asarray(cols[3], float).reshape(-1, self._n - 1),
                     np.asarray(cols[16], int).reshape(-1, self._n - 1), arr(4, int), arr(5),
                     arr(6), arr(7), arr(8), arr(9), arr(10), arr(11), arr(12), arr(13),
                     arr(14, bool),
                     np.asarray(cols[15], float).reshape(-1, len(FEATURE_NAMES)),
                     arr(17, int), onset_time_s)
