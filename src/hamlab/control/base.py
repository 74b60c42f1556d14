"""The controller interface shared by simulation and the real rig.

A controller owns its sample period, never reads a clock (time is passed in), and
``reset()`` restores its initial state. ``step`` maps one sample of the measurement and
the reference to one plant input. Controllers that the compiled simulator can run also
describe themselves as a :class:`KernelSpec`: the same numba functions their ``step``
calls, with their parameters and state packed into arrays.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from hamlab.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

#: Controller kinds understood by the compiled simulation loop.
KIND_OPEN_LOOP, KIND_BACKSTEPPING, KIND_PID, KIND_CASCADE, KIND_ADAPTIVE = 0, 1, 2, 3, 4


class Measurement(NamedTuple):
    """What the controller sees at a sample: the sensed angle and angular velocity, and
    on the rig twin the actuator rod's position (its feedback potentiometer)."""

    theta_rad: float
    omega_rad_per_s: float
    rod_position_m: float = float("nan")


class ReferenceSample(NamedTuple):
    """The reference at a sample, with the derivatives backstepping needs."""

    angle_rad: float
    rate_rad_per_s: float = 0.0
    accel_rad_per_s2: float = 0.0


@dataclass(frozen=True)
class KernelSpec:
    """How the compiled loop runs a controller: its kind, parameters and initial state."""

    kind: int
    params: FloatArray
    state: FloatArray
    model: FloatArray


class Controller(abc.ABC):
    """Base class of every controller."""

    #: Short name used by the CLI and in results.
    name: str = "controller"

    def __init__(self, sample_period_s: float) -> None:
        if not (isinstance(sample_period_s, float | int) and 0 < sample_period_s <= 1.0):
            raise ConfigError(
                f"sample_period_s = {sample_period_s!r} is invalid: expected a number in (0, 1] s"
            )
        self.sample_period_s = float(sample_period_s)

    @abc.abstractmethod
    def reset(self, *, seed: int | None = None) -> None:
        """Restore the initial state."""

    @abc.abstractmethod
    def step(self, t_s: float, measurement: Measurement, reference: ReferenceSample) -> float:
        """One sample: the plant input to hold until the next sample."""

    def kernel_spec(self) -> KernelSpec:
        """The compiled loop's description of this controller, with its current state.

        Controllers written in plain Python need not provide one: the simulator then runs
        them in its plain-Python loop (slower, same results).
        """
        raise NotImplementedError(f"{type(self).__name__} cannot run in the compiled simulator")

    def bumpless_start(self, output: float, measurement: Measurement, reference: ReferenceSample) -> None:
        """Start so that the first output equals ``output`` (no bump). Default: nothing.

        Stateless controllers have nothing to initialise; PID sets its integrator.
        """
        del output, measurement, reference
