"""Clocks: what decides when the loop's samples happen.

A clock is an iterator of sample times (s), or of (time, interval) pairs.
:class:`VirtualClock` is simulation's: the plant advances (``advance(dt)`` on the
simulated I/O) exactly between two samples, so time passing is the plant moving. It
can jitter the intervals (uniform in [1 − jitter, 1 + jitter] T, seeded) to test what a
rig's clock does to a controller.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from hamlab.errors import ConfigError


class VirtualClock:
    """``n + 1`` sample times 0, t_1, ..., advancing ``advance(dt)`` between them."""

    def __init__(
        self,
        sample_period_s: float,
        n_intervals: int,
        advance: Callable[[float], bool],
        *,
        jitter: float = 0.0,
        seed: int | None = 0,
    ) -> None:
        if not 0 <= jitter < 1:
            raise ConfigError(f"clock jitter = {jitter!r} must lie in [0, 1)")
        self.sample_period_s = float(sample_period_s)
        self.n_intervals = int(n_intervals)
        self._advance = advance
        if jitter == 0.0:
            self.times = np.arange(self.n_intervals + 1, dtype=np.float64) * self.sample_period_s
        else:
            rng = np.random.default_rng(seed)
            dts = self.sample_period_s * rng.uniform(1 - jitter, 1 + jitter, self.n_intervals)
            self.times = np.concatenate([[0.0], np.cumsum(dts)])

        self.intervals = (
            np.full(self.n_intervals + 1, self.sample_period_s)
            if jitter == 0.0
            else np.concatenate([[self.sample_period_s], np.diff(self.times)])
        )

    def __iter__(self) -> Iterator[tuple[float, float]]:
        """(t_k, dt_k): the sample time and the interval since the last sample."""
        t, dts = self.times, self.intervals
        for k in range(t.size):
            if k > 0 and not self._advance(float(dts[k])):
                return  # the plant failed (diverged): no more samples
            yield float(t[k]), float(dts[k])
