"""Open loop: the commanded input is passed through, held over each sample."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from hamlab._jit import inline_jit
from hamlab.control.base import Controller, ControllerSettings, FloatArray, Measurement, ReferenceSample
from hamlab.errors import ConfigError

Command = float | Callable[[FloatArray], FloatArray] | tuple[npt.ArrayLike, npt.ArrayLike]


@inline_jit
def open_loop_core(
    p: FloatArray, s: FloatArray, m: FloatArray, ref: FloatArray, t: float, dt: float
) -> float:
    """``p`` = (n, times[n], values[n]): the value of the latest sample at or before t
    (before the first, the first value); n = 1 is a constant."""
    n = int(p[0])
    i = int(np.searchsorted(p[1 : 1 + n], t, side="right")) - 1
    i = min(max(i, 0), n - 1)
    return float(p[1 + n + i])


class OpenLoop(Controller):
    """Pass a commanded input through, ignoring the measurement.

    ``command`` is a constant, a recorded signal ``(time_s, values)`` read with a
    zero-order hold (the value of the latest sample at or before t; before the first
    sample, the first value), or a vectorised function of time (which runs in the plain
    loop only: a Python callable cannot be compiled).

    Examples
    --------
    >>> ol = OpenLoop(([0.0, 1.0], [5.0, -5.0]), sample_period_s=0.1)
    >>> ol.command_at(np.array([0.0, 0.5, 1.0, 2.0])).tolist()
    [5.0, 5.0, -5.0, -5.0]
    """

    name = "open-loop"
    requires = ()
    uses_interval = False
    law_function = open_loop_core

    def __init__(self, command: Command, sample_period_s: float, *, output_unit: str | None = None) -> None:
        func: Callable[[FloatArray], FloatArray] | None = None
        if isinstance(command, tuple):
            t = np.asarray(command[0], dtype=float)
            v = np.asarray(command[1], dtype=float)
            if t.ndim != 1 or t.shape != v.shape or t.size == 0:
                raise ConfigError("open-loop command: time and values must be 1-D of equal length")
            if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
                raise ConfigError("open-loop command: time and values must be finite")
            if np.any(np.diff(t) <= 0):
                raise ConfigError("open-loop command: time must be strictly increasing")
            table = np.concatenate([[t.size], t, v])
        elif callable(command):
            func, table = command, np.array([1.0, 0.0, 0.0])
        else:
            try:
                value = float(command)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"open-loop command = {command!r}: expected a number, (time_s, values) or a function"
                ) from None
            if not np.isfinite(value):
                raise ConfigError(f"open-loop command = {command!r} must be finite")
            table = np.array([1.0, 0.0, value])
        object.__setattr__(self, "_table", table)
        object.__setattr__(self, "_func", func)
        object.__setattr__(self, "output_unit", output_unit)
        super().__init__(ControllerSettings(sample_period_s=float(sample_period_s)))

    @property
    def compiled(self) -> bool:
        return self._func is None

    def pack(self, settings: ControllerSettings) -> FloatArray:
        return np.asarray(self._table, dtype=np.float64)

    def command_at(self, t_s: FloatArray) -> FloatArray:
        """The commanded input at the given times (vectorised)."""
        t = np.asarray(t_s, dtype=float)
        if self._func is not None:
            out = np.asarray(self._func(t), dtype=float)
            return np.broadcast_to(out, t.shape).astype(float)
        n = int(self._table[0])
        times, values = self._table[1 : 1 + n], self._table[1 + n :]
        idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, n - 1)
        return np.asarray(values[idx], dtype=float)

    def step_vector(self, t_s: float, measurement: FloatArray, reference: FloatArray, dt_s: float) -> float:
        if self._func is None:
            return super().step_vector(t_s, measurement, reference, dt_s)
        object.__setattr__(self, "_t_prev", t_s)
        return float(self.command_at(np.array([t_s]))[0])

    def step(
        self,
        t_s: float,
        measurement: Measurement | npt.ArrayLike,
        reference: ReferenceSample | npt.ArrayLike,
        dt_s: float | None = None,
    ) -> float:
        if self._func is None:
            return super().step(t_s, measurement, reference, dt_s)
        return float(self.command_at(np.array([t_s]))[0])
