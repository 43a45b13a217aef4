"""Counter-based random numbers: a pure function of (seed, counter, stream).

The cycle core must stay pure and replayable, so it never holds a generator object: the
draw for cycle k is ``uniform(seed, k, stream)``, the same on every replay.
"""

from __future__ import annotations

_MASK = (1 << 64) - 1
_TWO_POW_53 = float(1 << 53)

STREAM_DECISION = 1
STREAM_DETECTOR = 2
STREAM_ATTACKER = 3


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def uniform(seed: int, counter: int, stream: int) -> float:
    """A uniform draw in [0, 1), 53 bits, from splitmix64 of the three integers."""
    h = _splitmix64((seed & _MASK) ^ _splitmix64((counter & _MASK) ^ (stream << 56)))
    return (h >> 11) / _TWO_POW_53
