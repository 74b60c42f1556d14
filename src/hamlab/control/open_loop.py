"""Open loop: the commanded input is passed through, held over each sample."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from hamlab.control.base import (
    KIND_OPEN_LOOP,
    Controller,
    FloatArray,
    KernelSpec,
    Measurement,
    ReferenceSample,
)
from hamlab.errors import ConfigError

Command = float | Callable[[FloatArray], FloatArray] | tuple[npt.ArrayLike, npt.ArrayLike]


class OpenLoop(Controller):
    """Pass a commanded input through, ignoring the measurement.

    ``command`` is a constant, a vectorised function of time, or a recorded signal
    ``(time_s, values)`` read with a zero-order hold (the value of the latest sample at
    or before t; before the first sample, the first value).

    Examples
    --------
    >>> ol = OpenLoop(([0.0, 1.0], [5.0, -5.0]), sample_period_s=0.1)
    >>> ol.command_at(np.array([0.0, 0.5, 1.0, 2.0])).tolist()
    [5.0, 5.0, -5.0, -5.0]
    """

    name = "open-loop"

    def __init__(self, command: Command, sample_period_s: float) -> None:
        super().__init__(sample_period_s)
        if isinstance(command, tuple):
            t = np.asarray(command[0], dtype=float)
            v = np.asarray(command[1], dtype=float)
            if t.ndim != 1 or t.shape != v.shape or t.size == 0:
                raise ConfigError("open-loop command: time and values must be 1-D of equal length")
            if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
                raise ConfigError("open-loop command: time and values must be finite")
            if np.any(np.diff(t) <= 0):
                raise ConfigError("open-loop command: time must be strictly increasing")
            self._table: tuple[FloatArray, FloatArray] | None = (t, v)
            self._func: Callable[[FloatArray], FloatArray] | None = None
            self._const = 0.0
        elif callable(command):
            self._table, self._func, self._const = None, command, 0.0
        else:
            value = float(command)
            if not np.isfinite(value):
                raise ConfigError(f"open-loop command = {command!r} must be finite")
            self._table, self._func, self._const = None, None, value

    def command_at(self, t_s: FloatArray) -> FloatArray:
        """The commanded input at the given times (vectorised)."""
        t = np.asarray(t_s, dtype=float)
        if self._table is not None:
            times, values = self._table
            idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 1)
            return np.asarray(values[idx], dtype=float)
        if self._func is not None:
            out = np.asarray(self._func(t), dtype=float)
            return np.broadcast_to(out, t.shape).astype(float)
        return np.full(t.shape, self._const)

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def step(self, t_s: float, measurement: Measurement, reference: ReferenceSample) -> float:
        return float(self.command_at(np.array([t_s]))[0])

    def kernel_spec(self) -> KernelSpec:
        # The compiled loop reads the command from an array the simulator fills in.
        return KernelSpec(KIND_OPEN_LOOP, np.zeros(1), np.zeros(1), np.zeros(1))
