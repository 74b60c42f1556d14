"""Backstepping on the rig twin: the thesis law, the chain's inverse, a rod position loop.

The thesis law (4.21) computes U = F_ct − F_cb, a force difference, but the rig is
driven by actuator displacement. The cascade, per sample:

1. U_d from :func:`~hamlab.control.backstepping.backstepping_law` on the thesis model,
   limited to the model's input range;
2. the rod position x_d that delivers U_d at the measured angle, from the chain's static
   inverse (:func:`~hamlab.plant.twin_model.allocate_rod_position_m`: the lines' oil
   masses, the braid volumes and the static law; warm-started at the last x_d);
3. the actuator command: in voltage mode a proportional rod loop with the target's rate
   fed forward, V = k (x_d − x_a) + (V_s / v0) ẋ_d, plus the voltage the modelled load
   takes (the motor stalls below V_s F/F_dyn), saturated at the supply (without the
   feed-forward the rod lags its target by ẋ_d / (k v0 / V_s), which on this stiff
   hydraulic chain is tens of newtons of force error that the thesis law, whose
   effective gain is only N I / r ≈ 43 N/rad, would leave as degrees of tracking
   error); in position mode x_d itself.

The inverse is quasi-static: it ignores the rod's lag and the lines' compliance in
motion, which the outer law's feedback absorbs.
"""

from __future__ import annotations

import math

import numpy as np

from hamlab._jit import jit
from hamlab.control.adaptive import adaptive_step
from hamlab.control.backstepping import backstepping_law
from hamlab.control.base import (
    KIND_CASCADE,
    Controller,
    FloatArray,
    KernelSpec,
    Measurement,
    ReferenceSample,
)
from hamlab.errors import ConfigError
from hamlab.params.models import RigParams
from hamlab.plant import thesis
from hamlab.plant import twin_model as tm

# Packed controller parameters and state.
K_GAIN, K_UMIN, K_UMAX, K_KPOS, K_MODE, K_VSUP, K_V0, K_TS, K_LAW = range(9)
K_ADAPTIVE = 9  # the adaptive law's 4 parameters start here
S_XD, S_UD, S_INIT, S_PB, S_PT, S_SLOPE, S_THETA = range(7)


@jit
def cascade_step(
    cp: FloatArray,
    cst: FloatArray,
    model: FloatArray,
    twin: FloatArray,
    theta: float,
    omega: float,
    rod_m: float,
    r: float,
    rd: float,
    rdd: float,
) -> float:
    """One cascade sample; stores U_d and x_d in ``cst``; returns the actuator command."""
    if cp[K_LAW] == 0.0:
        u_d = backstepping_law(theta, omega, r, rd, rdd, cp[K_GAIN], model)
    else:
        u_d = adaptive_step(cp[K_ADAPTIVE:], cst[S_THETA:], theta, omega, r, rd, rdd, model, cp[K_TS])
    u_d = min(max(u_d, cp[K_UMIN]), cp[K_UMAX])
    x_d, pb, pt, slope = tm.allocate_rod_position_m(
        theta, u_d, cst[S_XD], cst[S_PB], cst[S_PT], twin, cst[S_SLOPE]
    )
    cst[S_SLOPE] = slope
    cst[S_PB] = pb
    cst[S_PT] = pt
    rate = (x_d - cst[S_XD]) / cp[K_TS] if cst[S_INIT] == 1.0 else 0.0
    cst[S_XD] = x_d
    cst[S_UD] = u_d
    cst[S_INIT] = 1.0
    if cp[K_MODE] == 0.0:
        v = cp[K_KPOS] * (x_d - rod_m) + cp[K_VSUP] / cp[K_V0] * rate
        # The motor stalls until its voltage overcomes the load (v = v0 (V/Vs − F/F_dyn)):
        # add the voltage the modelled load takes in the direction the rod must go.
        f_load = tm.actuator_force_n(pb, pt, 0.0, twin)
        if v > 0.0:
            v += cp[K_VSUP] * max(f_load, 0.0) / twin[tm.I_FDYN]
        elif v < 0.0:
            v -= cp[K_VSUP] * max(-f_load, 0.0) / twin[tm.I_FDYN]
        return float(min(max(v, -cp[K_VSUP]), cp[K_VSUP]))
    return float(x_d)


class TwinBackstepping(Controller):
    """A backstepping law driving the twin through the chain's inverse.

    ``law="thesis"`` is (4.21) with gain N; ``law="adaptive"`` the generalised law with its
    load-torque adaptation (:mod:`hamlab.control.adaptive`), settings from
    ``[controller.adaptive]``.
    """

    name = "backstepping"

    def __init__(self, params: RigParams, model: RigParams | None = None, *, law: str = "thesis") -> None:
        if law not in ("thesis", "adaptive"):
            raise ConfigError(f"cascade law {law!r}: expected 'thesis' or 'adaptive'")
        self.name = "backstepping" if law == "thesis" else "adaptive"
        b = params.controller.backstepping
        super().__init__(b.sample_period_s)
        if not b.gain > 1.0:
            raise ConfigError(f"backstepping gain N = {b.gain!r} is invalid: eq. (4.18) needs N > 1")
        self.params = params
        self.model = model if model is not None else params
        act = params.twin.actuator
        self._cp = np.array(
            [
                b.gain,
                self.model.input.input_min_n,
                self.model.input.input_max_n,
                params.twin.cascade.position_gain_v_per_m,
                0.0 if act.input_mode == "voltage" else 1.0,
                act.supply_voltage_v,
                act.no_load_speed_m_per_s,
                b.sample_period_s,
                0.0 if law == "thesis" else 1.0,
                params.controller.adaptive.k1_per_s,
                params.controller.adaptive.k2_per_s,
                params.controller.adaptive.adaptation_gain,
                params.controller.adaptive.load_torque_bound_n_m,
            ],
        )
        self._model = thesis.pack(self.model)
        self._twin = tm.pack_twin(self.model)
        self._state = np.zeros(7)
        self.reset()

    @property
    def gain(self) -> float:
        return float(self._cp[K_GAIN])

    @property
    def last_force_n(self) -> float:
        """The force difference U_d the outer law asked for at the last sample."""
        return float(self._state[S_UD])

    @property
    def last_rod_target_m(self) -> float:
        return float(self._state[S_XD])

    def reset(self, *, seed: int | None = None) -> None:
        self._state[S_XD] = self.params.twin.actuator.stroke_m / 2
        self._state[S_UD] = 0.0
        self._state[S_INIT] = 0.0
        self._state[S_THETA] = 0.0
        self._state[S_SLOPE] = 0.0
        self._state[S_PB], self._state[S_PT] = tm.precharge_pa(self.model)

    def step(self, t_s: float, measurement: Measurement, reference: ReferenceSample) -> float:
        if math.isnan(measurement.rod_position_m) and self._cp[K_MODE] == 0.0:
            raise ConfigError("the twin cascade needs the rod position (Measurement.rod_position_m)")
        return float(
            cascade_step(
                self._cp,
                self._state,
                self._model,
                self._twin,
                measurement.theta_rad,
                measurement.omega_rad_per_s,
                measurement.rod_position_m,
                reference.angle_rad,
                reference.rate_rad_per_s,
                reference.accel_rad_per_s2,
            )
        )

    def kernel_spec(self) -> KernelSpec:
        # The compiled loop gets the thesis model and the twin model stacked in ``model``.
        return KernelSpec(
            KIND_CASCADE,
            self._cp.copy(),
            self._state.copy(),
            np.concatenate([self._model, self._twin]),
        )
