"""The slow, obviously correct closed loop, in plain Python, for the tests.

It uses the public objects (``Controller.step``, :class:`~hamlab.sim.sensor.Sensor`) and
either the plant's own RK4 step or SciPy's ``solve_ivp`` over each hold interval, so it
checks the compiled loop's sampling, hold, saturation and bookkeeping independently.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from hamlab._jit import python_version
from hamlab.control.base import Controller, Measurement, ReferenceSample
from hamlab.params.models import SensorParams
from hamlab.plant import thesis
from hamlab.plant import twin_model as tm
from hamlab.plant.model import ThesisPlant
from hamlab.plant.twin import TwinPlant
from hamlab.sim import kernel, kernel_twin
from hamlab.sim.references import Reference
from hamlab.sim.result import SimulationResult
from hamlab.sim.sensor import Sensor, noise_sequence
from hamlab.sim.simulator import _start_controller, make_result, prepare

FloatArray = npt.NDArray[np.float64]


def simulate_python(
    plant: ThesisPlant | TwinPlant,
    controller: Controller,
    reference: Reference,
    *,
    duration_s: float,
    sensor: SensorParams | None = None,
    seed: int | None = 0,
    initial_state: npt.ArrayLike | None = None,
    transient_s: float | None = None,
    hold_start: bool = True,
    integrator: Literal["rk4", "solve_ivp"] = "rk4",
    rtol: float = 1e-10,
) -> SimulationResult:
    """Same contract as :func:`hamlab.sim.simulate`, one Python statement at a time."""
    from scipy.integrate import solve_ivp

    setup = prepare(
        plant,
        controller,
        reference,
        duration_s=duration_s,
        sensor=sensor,
        initial_state=initial_state,
        transient_s=transient_s,
    )
    _start_controller(controller, plant, setup, hold_start, seed)
    sens = Sensor(setup.sensor, setup.sample_period_s)
    sens.reset(seed=seed)
    noise = noise_sequence(setup.sensor, setup.n + 1, seed)
    lo, hi = plant.input_limits
    if isinstance(plant, TwinPlant):
        return _twin_loop(plant, controller, reference, setup, sens, noise, lo, hi, integrator, rtol, seed)
    p = plant.packed
    out = np.full((setup.n + 1, kernel.N_COLS), np.nan)
    x = setup.x0.copy()
    ts = setup.sample_period_s
    h = ts / setup.n_sub
    accel = python_version(thesis.acceleration)
    for k in range(setup.n + 1):
        t = setup.time_s[k]
        ym, vm = sens.read(float(x[0]), float(x[1]), float(noise[k]))
        u = controller.step(t, Measurement(ym, vm), ReferenceSample(*setup.ref[k]))
        ua = min(max(u, lo), hi)
        contact = x[0] > p[thesis.I_TMAX] or x[0] < p[thesis.I_TMIN]
        out[k] = [x[0], x[1], ym, vm, u, ua, float(contact)]
        if k == setup.n:
            break
        if integrator == "rk4":
            for _ in range(setup.n_sub):
                x = _rk4(lambda y, _u=ua: np.array([y[1], accel(y[0], y[1], _u, p)]), x, h)  # type: ignore[misc]
        else:
            sol = solve_ivp(
                lambda _t, s, _u=ua: [s[1], accel(s[0], s[1], _u, p)],
                (t, t + ts),
                x,
                method="DOP853",
                rtol=rtol,
                atol=rtol * 1e-2,
            )
            x = sol.y[:, -1]
    return make_result(out, np.zeros(kernel.N_STATS), setup, plant, controller, reference, seed)


def _rk4(f: Callable[[FloatArray], FloatArray], x: FloatArray, h: float) -> FloatArray:
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return np.asarray(x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))


def _twin_loop(
    plant: TwinPlant,
    controller: Controller,
    reference: Reference,
    setup: Any,
    sens: Sensor,
    noise: FloatArray,
    lo: float,
    hi: float,
    integrator: str,
    rtol: float,
    seed: int | None,
) -> SimulationResult:
    """The twin's loop in Python: the same signals as the compiled one, fewer monitors."""
    from scipy.integrate import solve_ivp

    out = np.full((setup.n + 1, kernel_twin.N_COLS), np.nan)
    y = setup.x0.copy()
    ts = setup.sample_period_s
    h = ts / setup.n_sub
    p = plant.packed
    for k in range(setup.n + 1):
        t = setup.time_s[k]
        ym, vm = sens.read(float(y[0]), float(y[1]), float(noise[k]))
        u = controller.step(t, Measurement(ym, vm, float(y[2])), ReferenceSample(*setup.ref[k]))
        ua = min(max(u, lo), hi)
        fcb, fct = tm.contractile_forces_n(y[0], y[4], y[5], p)
        out[k, : kernel_twin.C_U_FORCE + 1] = [
            y[0],
            y[1],
            ym,
            vm,
            u,
            ua,
            float(y[0] > p[tm.I_TMAX] or y[0] < p[tm.I_TMIN]),
            y[2],
            y[3],
            y[4],
            y[5],
            tm.actuator_force_n(y[4], y[5], y[3], p),
            fct - fcb,
        ]
        if k == setup.n:
            break
        if integrator == "rk4":
            for _ in range(setup.n_sub):
                y = _rk4(lambda z, _u=ua: plant.dynamics(0.0, z, _u), y, h)  # type: ignore[misc]
        else:
            sol = solve_ivp(
                lambda _t, z, _u=ua: plant.dynamics(_t, z, _u),
                (t, t + ts),
                y,
                method="DOP853",
                rtol=rtol,
                atol=rtol * 1e-2,
            )
            y = sol.y[:, -1]
    return make_result(out, np.zeros(kernel_twin.N_STATS), setup, plant, controller, reference, seed)
