"""The slow, obviously correct closed loop, in plain Python, for the tests.

It uses the public objects (``Controller.step``, :class:`~hamlab.sim.sensor.Sensor`) and
either the plant's own RK4 step or SciPy's ``solve_ivp`` over each hold interval, so it
checks the compiled loop's sampling, hold, saturation and bookkeeping independently.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from hamlab._jit import python_version
from hamlab.control.base import Controller, Measurement, ReferenceSample
from hamlab.params.models import SensorParams
from hamlab.plant import thesis
from hamlab.plant.model import ThesisPlant
from hamlab.sim import kernel
from hamlab.sim.references import Reference
from hamlab.sim.result import SimulationResult
from hamlab.sim.sensor import Sensor, noise_sequence
from hamlab.sim.simulator import _start_controller, make_result, prepare


def simulate_python(
    plant: ThesisPlant,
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
    lo, hi = plant.input_limits_n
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
                th, w = x
                k1 = np.array([w, accel(th, w, ua, p)])
                y2 = x + 0.5 * h * k1
                k2 = np.array([y2[1], accel(y2[0], y2[1], ua, p)])
                y3 = x + 0.5 * h * k2
                k3 = np.array([y3[1], accel(y3[0], y3[1], ua, p)])
                y4 = x + h * k3
                k4 = np.array([y4[1], accel(y4[0], y4[1], ua, p)])
                x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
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
    return make_result(out, setup, plant, controller, reference, seed)
