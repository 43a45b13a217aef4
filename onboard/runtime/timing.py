"""HDR-style latency histograms: log-linear buckets, constant memory, cheap to record."""

from __future__ import annotations

_SUB_BUCKET_BITS = 5  # 32 linear sub-buckets per power of two: <= 3.2% relative error


class LatencyHistogram:
    """Records durations in nanoseconds; reports quantiles in microseconds."""

    def __init__(self, max_ns: int = 10**10) -> None:
        self._counts = [0] * ((max_ns.bit_length() + 1) << _SUB_BUCKET_BITS)
        self.count = 0
        self.max_ns = 0
        self.total_ns = 0

    @staticmethod
    def _index(ns: int) -> int:
        linear = 2 << _SUB_BUCKET_BITS  # below this every value has its own bucket
        if ns < linear:
            return ns
        shift = ns.bit_length() - 1 - _SUB_BUCKET_BITS
        return ((shift + 1) << _SUB_BUCKET_BITS) + (ns >> shift) - (1 << _SUB_BUCKET_BITS)

    @staticmethod
    def _upper(index: int) -> int:
        if index < (2 << _SUB_BUCKET_BITS):
            return index
        shift = (index >> _SUB_BUCKET_BITS) - 1
        mantissa = (index & ((1 << _SUB_BUCKET_BITS) - 1)) + (1 << _SUB_BUCKET_BITS)
        return ((mantissa + 1) << shift) - 1

    def record(self, ns: int) -> None:
        ns = max(0, ns)
        index = self._index(ns)
        if index >= len(self._counts):
            index = len(self._counts) - 1
        self._counts[index] += 1
        self.count += 1
        self.total_ns += ns
        if ns > self.max_ns:
            self.max_ns = ns

    def quantile_us(self, q: float) -> float:
        if self.count == 0:
            return 0.0
        rank = max(1, int(q * self.count + 0.999999))
        seen = 0
        for index, c in enumerate(self._counts):
            seen += c
            if seen >= rank:
                return min(self._upper(index), self.max_ns) / 1e3
        return self.max_ns / 1e3

    def summary(self) -> dict[str, float]:
        return {"p50_us": self.quantile_us(0.5), "p99_us": self.quantile_us(0.99),
                "p999_us": self.quantile_us(0.999), "p9999_us": self.quantile_us(0.9999),
                "max_us": self.max_ns / 1e3, "mean_us": (self.total_ns / self.count / 1e3
                                                         if self.count else 0.0),
                "count": self.count}

    def buckets(self) -> list[tuple[float, int]]:
        """(upper edge in us, count) of the non-empty buckets, for plots."""
        return [(self._upper(i) / 1e3, c) for i, c in enumerate(self._counts) if c]
