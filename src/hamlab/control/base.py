"""The controller interface shared by simulation and the real rig.

A controller is two things:

* a **functional core**, ``law_function(params, state, measurement, reference, t_s, dt_s)
  -> command``: a numba function of float64 vectors that updates ``state`` in place
  (:meth:`Controller.law` wraps it as the pure ``(command, new_state)`` form). The
  compiled fast path and the plain loop call this same function.
* the **object** users hold, which owns its validated settings (a frozen pydantic model)
  and its state. :meth:`Controller.update` validates changes and they take effect at the
  next sample, in every loop; setting a settings field as an attribute (``pid.kp = 5``)
  is the same as ``update(kp=5)``. After any run the object's state is what that run
  left.

A controller never reads a clock: each sample gets its time and the actual interval
since the last sample (so a jittered clock on hardware is handled). It declares the unit
of its output (checked against the plant's input before a run) and the signals it reads.
A controller written in plain Python (no ``law_function``) overrides :meth:`step`; the
plain loop runs it with every monitor and interlock.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError

from hamlab.control.signals import (
    FloatArray,
    Measurement,
    ReferenceSample,
    as_measurement_vector,
    as_reference_vector,
)
from hamlab.errors import ConfigError
from hamlab.params.base import _Params, config_error

__all__ = ["Controller", "ControllerSettings", "FloatArray", "Measurement", "ReferenceSample"]


class ControllerSettings(_Params):
    """Base of every controller's settings: at least its nominal sample period."""

    sample_period_s: float


def _check_period(value: object) -> float:
    if not (isinstance(value, float | int) and not isinstance(value, bool) and 0 < value <= 1.0):
        raise ConfigError(f"sample_period_s = {value!r} is invalid: expected a number in (0, 1] s")
    return float(value)


class Controller:
    """Base class of every controller (see the module docstring for the contract)."""

    #: Short name used by the CLI and in results.
    name: str = "controller"
    #: Unit of the command ("N", "V", "m"), or None if set per instance.
    output_unit: str | None = None
    #: Signals the law reads (names of :data:`hamlab.control.signals.SIGNAL_NAMES`).
    requires: tuple[str, ...] = ("theta_rad",)
    #: Internal signals worth recording, and where they live in the state vector.
    diagnostic_names: tuple[str, ...] = ()
    diagnostic_index: tuple[int, ...] = ()
    #: The numba core, or None for a controller in plain Python.
    law_function: ClassVar[Any] = None
    #: Whether the law integrates over the sample interval (a stateless law does not,
    #: and may be called twice at one time).
    uses_interval: ClassVar[bool] = True

    _settings: Any
    _params: FloatArray
    _state: FloatArray
    _t_prev: float | None

    def __init__(self, settings: ControllerSettings | float) -> None:
        if not isinstance(settings, ControllerSettings):  # a plain-Python controller's period
            object.__setattr__(self, "_plain_period_s", _check_period(settings))
            settings = ControllerSettings(sample_period_s=_check_period(settings))
        else:
            _check_period(settings.sample_period_s)
        object.__setattr__(self, "_settings", settings)
        object.__setattr__(self, "_params", np.ascontiguousarray(self.pack(settings), dtype=np.float64))
        object.__setattr__(self, "_state", np.ascontiguousarray(self.initial_state(), dtype=np.float64))
        object.__setattr__(self, "_t_prev", None)
        object.__setattr__(self, "last_dt_s", float(settings.sample_period_s))

    # -- settings -----------------------------------------------------------------
    @property
    def settings(self) -> Any:
        """The validated, frozen settings (change them with :meth:`update`)."""
        return self._settings

    @property
    def sample_period_s(self) -> float:
        return float(self._settings.sample_period_s)

    def pack(self, settings: Any) -> FloatArray:
        """The settings as the float64 vector ``law_function`` takes."""
        del settings
        return np.zeros(1)

    def initial_state(self) -> FloatArray:
        """The state vector after :meth:`reset`."""
        return np.zeros(1)

    def update(self, **changes: Any) -> None:
        """Validate ``changes`` to the settings; they apply from the next sample on.

        Raises :class:`~hamlab.errors.ConfigError` naming the field, the value and the
        rule, and then changes nothing.
        """
        fields = type(self._settings).model_fields
        unknown = [k for k in changes if k not in fields]
        if unknown:
            raise ConfigError(
                f"{self.name} has no parameter {unknown[0]!r} (parameters: {', '.join(fields)})"
            )
        try:
            new = self._settings.replace(**changes)
        except ValidationError as exc:
            raise config_error(exc, f"{self.name}.update") from None
        packed = np.asarray(self.pack(new), dtype=np.float64)
        if packed.shape != self._params.shape:
            raise ConfigError(f"{self.name}.update: {sorted(changes)} would change the law's structure")
        object.__setattr__(self, "_settings", new)
        self._params[:] = packed  # in place: a loop holding the vector sees the change

    def __getattr__(self, name: str) -> Any:
        settings = self.__dict__.get("_settings")
        if settings is not None and name in type(settings).model_fields:
            return getattr(settings, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        settings = self.__dict__.get("_settings")
        if settings is not None and name in type(settings).model_fields:
            self.update(**{name: value})
            return
        object.__setattr__(self, name, value)

    # -- state --------------------------------------------------------------------
    @property
    def params_vector(self) -> FloatArray:
        """A copy of the packed settings."""
        return self._params.copy()

    @property
    def state_vector(self) -> FloatArray:
        """A copy of the current state."""
        return self._state.copy()

    def load_state(self, state: npt.ArrayLike, t_prev_s: float | None) -> None:
        """Set the state (and the last sample's time) a run left, e.g. the compiled loop."""
        self._state[:] = np.asarray(state, dtype=np.float64)
        object.__setattr__(self, "_t_prev", t_prev_s)

    def reset(self, *, seed: int | None = None) -> None:
        """Restore the initial state and forget the last sample's time."""
        del seed
        self._state[:] = self.initial_state()
        object.__setattr__(self, "_t_prev", None)

    def bumpless_start(self, output: float, measurement: Measurement, reference: ReferenceSample) -> None:
        """Start so that the first output equals ``output`` (no bump). Default: nothing.

        Stateless controllers have nothing to initialise; PID sets its integrator.
        """
        del output, measurement, reference

    def diagnostics(self) -> FloatArray:
        """The current values of :attr:`diagnostic_names`."""
        return np.asarray([self._state[i] for i in self.diagnostic_index], dtype=np.float64)

    # -- the law ------------------------------------------------------------------
    def warm_up(self) -> None:
        """Compile the law (or load it from numba's on-disk cache) now, on scratch copies,
        so that a rig's first sample is not late by the compile time. Changes nothing."""
        if self.compiled:
            from hamlab.control.signals import N_REFERENCE, N_SIGNALS

            m = np.zeros(N_SIGNALS)
            self.law(self._params, self._state, m, np.zeros(N_REFERENCE), self.sample_period_s)

    @property
    def compiled(self) -> bool:
        """Whether the law is a numba core (else the controller runs in plain Python)."""
        return type(self).law_function is not None

    def law(
        self,
        params: FloatArray,
        state: FloatArray,
        measurement: Measurement | npt.ArrayLike,
        reference: ReferenceSample | npt.ArrayLike,
        dt_s: float,
        t_s: float = 0.0,
    ) -> tuple[float, FloatArray]:
        """The functional core: ``(command, new_state)``; touches neither input."""
        if not self.compiled:
            raise NotImplementedError(f"{type(self).__name__} has no functional core (a plain-Python law)")
        new = np.array(state, dtype=np.float64)
        u = type(self).law_function(
            np.asarray(params, dtype=np.float64),
            new,
            as_measurement_vector(measurement),
            as_reference_vector(reference),
            float(t_s),
            float(dt_s),
        )
        return float(u), new

    def _interval(self, t_s: float, dt_s: float | None) -> float:
        if dt_s is not None:
            dt = float(dt_s)
        elif self._t_prev is None:
            dt = self.sample_period_s
        else:
            dt = t_s - self._t_prev
        if not (dt > 0 and math.isfinite(dt)):
            if not self.uses_interval:
                return self.sample_period_s
            raise ConfigError(
                f"{self.name} step at t_s = {t_s!r}: time must increase: the sample interval must be > 0 "
                f"(last sample at {self._t_prev!r}, dt_s = {dt_s!r})"
            )
        return dt

    def step_vector(self, t_s: float, measurement: FloatArray, reference: FloatArray, dt_s: float) -> float:
        """One sample from signal vectors, with the actual interval ``dt_s`` (what loops call)."""
        object.__setattr__(self, "last_dt_s", dt_s)
        object.__setattr__(self, "_t_prev", t_s)
        if self.compiled:
            return float(
                type(self).law_function(self._params, self._state, measurement, reference, t_s, dt_s)
            )
        return float(self.step(t_s, Measurement.from_vector(measurement), ReferenceSample(*reference)))

    def step(
        self,
        t_s: float,
        measurement: Measurement | npt.ArrayLike,
        reference: ReferenceSample | npt.ArrayLike,
        dt_s: float | None = None,
    ) -> float:
        """One sample at time ``t_s``: the command to hold until the next sample.

        ``dt_s`` is the interval since the last sample; by default the time since the
        last call (the nominal period on the first). Plain-Python controllers override
        this method (``self.last_dt_s`` holds the interval the loop measured).
        """
        if not self.compiled:
            raise NotImplementedError(f"{type(self).__name__} must implement step() or a law_function")
        dt = self._interval(t_s, dt_s)
        return self.step_vector(t_s, as_measurement_vector(measurement), as_reference_vector(reference), dt)
