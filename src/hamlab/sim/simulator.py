"""Closed-loop simulation of a plant under a sampled controller: one run, or a batch.

:func:`simulate` runs the compiled loop of :mod:`hamlab.sim.kernel` and returns a
:class:`~hamlab.sim.result.SimulationResult`. :func:`simulate_batch` runs thousands of
plant variants on all cores and returns their metrics. :mod:`hamlab.sim.reference_loop`
holds the slow, plain-Python loop the tests compare both with.
"""

from __future__ import annotations

import math
import sys
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from hamlab.control.base import KIND_OPEN_LOOP, Controller, Measurement, ReferenceSample
from hamlab.control.open_loop import OpenLoop
from hamlab.errors import ConfigError
from hamlab.params.models import RigParams, SensorParams
from hamlab.plant import thesis
from hamlab.plant import twin_model as tm
from hamlab.plant.model import ThesisPlant
from hamlab.plant.twin import TwinPlant
from hamlab.sim import kernel, kernel_twin
from hamlab.sim.references import Reference
from hamlab.sim.result import SimulationResult
from hamlab.sim.sensor import noise_sequence, pack_sensor

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LoopSetup:
    """Everything a run needs, resolved and checked once (shared by all loops)."""

    n: int
    n_sub: int
    sample_period_s: float
    time_s: FloatArray
    ref: FloatArray
    u_open: FloatArray
    x0: FloatArray
    sensor: SensorParams
    transient_s: float
    i_start: int


Plant = ThesisPlant | TwinPlant


def prepare(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    *,
    duration_s: float,
    sensor: SensorParams | None = None,
    initial_state: npt.ArrayLike | None = None,
    transient_s: float | None = None,
) -> LoopSetup:
    """Resolve the time grid, reference samples and initial state of a run."""
    ts = controller.sample_period_s
    if not (isinstance(duration_s, float | int) and math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration_s = {duration_s!r} is invalid: expected a number > 0")
    n = round(duration_s / ts)
    if n < 2:
        raise ConfigError(f"duration_s = {duration_s!r} is shorter than two controller samples of {ts:g} s")
    if abs(n * ts - duration_s) > 1e-6 * max(duration_s, 1.0):
        raise ConfigError(
            f"duration_s = {duration_s!r} is not a whole number of controller samples "
            f"(sample_period_s = {ts:g} s)"
        )
    max_step = plant.params.simulation.max_plant_step_s
    n_sub = max(1, math.ceil(ts / max_step - 1e-9))
    t = np.arange(n + 1, dtype=np.float64) * ts
    ref = reference.sample(t)
    if initial_state is None:
        x0 = plant.initial_state(float(ref[0, 0]))
    else:
        x0 = np.asarray(initial_state, dtype=float).reshape(-1)
        if x0.shape != (len(plant.state_names),) or not np.all(np.isfinite(x0)):
            raise ConfigError(
                f"initial_state = {initial_state!r} is invalid: expected "
                f"{len(plant.state_names)} finite numbers {plant.state_names}"
            )
    u_open = controller.command_at(t) if isinstance(controller, OpenLoop) else np.zeros(0)
    tr = plant.params.simulation.transient_s if transient_s is None else float(transient_s)
    if not 0 <= tr < n * ts:
        raise ConfigError(f"transient_s = {tr!r} must lie in [0, {n * ts:g}) s, inside the run's duration")
    return LoopSetup(
        n=n,
        n_sub=n_sub,
        sample_period_s=ts,
        time_s=t,
        ref=ref,
        u_open=u_open,
        x0=x0,
        sensor=sensor if sensor is not None else plant.params.sensor,
        transient_s=tr,
        i_start=int(np.searchsorted(t, tr - 1e-12)),
    )


def _start_controller(
    controller: Controller, plant: Plant, setup: LoopSetup, hold_start: bool, seed: int | None
) -> None:
    controller.reset(seed=seed)
    if hold_start:
        th0 = float(setup.x0[0])
        controller.bumpless_start(
            plant.hold_input(setup.x0),
            Measurement(th0, float(setup.x0[1])),
            ReferenceSample(*setup.ref[0]),
        )


def simulate(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    *,
    duration_s: float,
    sensor: SensorParams | None = None,
    seed: int | None = 0,
    initial_state: npt.ArrayLike | None = None,
    transient_s: float | None = None,
    hold_start: bool = True,
) -> SimulationResult:
    """Simulate the closed loop for ``duration_s`` (a whole number of controller samples).

    Parameters
    ----------
    plant, controller, reference
        What to run. The controller's ``sample_period_s`` sets the sampling; the plant
        integrates with fixed RK4 steps of at most ``simulation.max_plant_step_s``.
    sensor
        Sensor settings; default the plant preset's ``[sensor]``.
    seed
        Seeds the sensor noise (if any): the same seed gives the same run.
    initial_state
        (θ, θ̇) at t = 0; default at rest at the reference's initial angle.
    transient_s
        Start of the metrics window; default the preset's ``simulation.transient_s``.
    hold_start
        Start the controller bumplessly at the input that holds the initial angle, as
        the rig's valves pre-set the muscles before the loop is closed (this matters
        only for controllers with state, i.e. PID's integrator).

    Examples
    --------
    >>> from hamlab import load_preset
    >>> from hamlab.control import Backstepping
    >>> from hamlab.plant import ThesisPlant
    >>> from hamlab.sim import Sine, simulate
    >>> rig = load_preset("thesis")
    >>> res = simulate(ThesisPlant(rig), Backstepping.from_params(rig),
    ...                Sine(0.1, np.deg2rad(20.0)), duration_s=20.0)
    >>> bool(res.metrics.max_error_deg < 0.5)
    True
    """
    try:
        controller.kernel_spec()
    except NotImplementedError:  # a controller in plain Python: the plain-Python loop runs it
        from hamlab.sim.reference_loop import simulate_python

        return simulate_python(
            plant,
            controller,
            reference,
            duration_s=duration_s,
            sensor=sensor,
            seed=seed,
            initial_state=initial_state,
            transient_s=transient_s,
            hold_start=hold_start,
        )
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
    spec = controller.kernel_spec()
    sp = setup.sensor
    noise = noise_sequence(sp, setup.n + 1, seed)
    q = pack_sensor(sp, setup.sample_period_s)
    lo, hi = plant.input_limits
    if isinstance(plant, TwinPlant):
        act = plant.params.twin.actuator
        out = np.empty((setup.n + 1, kernel_twin.N_COLS))
        stats = kernel_twin.run_twin_core(
            setup.x0,
            setup.n,
            setup.n_sub,
            setup.sample_period_s,
            plant.packed,
            spec.kind,
            spec.params,
            spec.state.copy(),
            spec.model,
            setup.ref,
            setup.u_open,
            noise,
            0.0,
            q,
            np.zeros(3),
            lo,
            hi,
            setup.i_start,
            act.duty_cycle,
            act.duty_budget_s,
            True,
            out,
        )
    else:
        out = np.empty((setup.n + 1, kernel.N_COLS))
        stats = kernel.run_core(
            float(setup.x0[0]),
            float(setup.x0[1]),
            setup.n,
            setup.n_sub,
            setup.sample_period_s,
            plant.packed,
            spec.kind,
            spec.params,
            spec.state.copy(),
            spec.model,
            setup.ref,
            setup.u_open,
            noise,
            0.0,
            q,
            np.zeros(3),
            lo,
            hi,
            setup.i_start,
            True,
            out,
        )
    return make_result(out, stats, setup, plant, controller, reference, seed)


def _twin_extra_and_limits(
    out: FloatArray, stats: FloatArray, setup: LoopSetup, plant: TwinPlant
) -> tuple[dict[str, FloatArray], dict[str, Any]]:
    K = kernel_twin
    extra = {
        "rod_position_m": out[:, K.C_ROD].copy(),
        "rod_speed_m_per_s": out[:, K.C_ROD_SPEED].copy(),
        "biceps_pressure_pa": out[:, K.C_PB].copy(),
        "triceps_pressure_pa": out[:, K.C_PT].copy(),
        "actuator_force_n": out[:, K.C_F_ACT].copy(),
        "u_force_n": out[:, K.C_U_FORCE].copy(),
        "u_desired_n": out[:, K.C_U_DESIRED].copy(),
        "rod_target_m": out[:, K.C_ROD_TARGET].copy(),
        "duty_budget_s": out[:, K.C_DUTY].copy(),
    }
    tw = plant.params.twin
    ts = setup.sample_period_s
    limits: dict[str, Any] = {
        "pressure_rating_pa": tw.max_pressure_pa,
        "max_biceps_pressure_pa": float(stats[K.S_MAX_PB]),
        "max_triceps_pressure_pa": float(stats[K.S_MAX_PT]),
        "min_line_pressure_pa": float(stats[K.S_MIN_P]),
        "over_pressure_s": float(stats[K.S_OVER_PRESSURE_SAMPLES]) * ts,
        "rod_at_end_of_stroke_s": float(stats[K.S_ROD_LIMIT_SAMPLES]) * ts,
        "max_actuator_force_n": float(stats[K.S_MAX_F_ACT]),
        "holding_force_exceeded_s": float(stats[K.S_OVER_HOLDING_SAMPLES]) * ts,
        "duty_budget_min_s": float(stats[K.S_DUTY_MIN]),
        "duty_budget_capacity_s": tw.actuator.duty_budget_s,
    }
    tripped = []
    if limits["over_pressure_s"] > 0:
        peak = max(limits["max_biceps_pressure_pa"], limits["max_triceps_pressure_pa"])
        tripped.append(
            f"line pressure above the {tw.max_pressure_pa / 1e6:g} MPa rating for "
            f"{limits['over_pressure_s']:.3g} s (peak {peak / 1e6:.3g} MPa)"
        )
    if limits["rod_at_end_of_stroke_s"] > 0:
        tripped.append(f"actuator rod at an end of its stroke for {limits['rod_at_end_of_stroke_s']:.3g} s")
    if limits["holding_force_exceeded_s"] > 0:
        tripped.append(
            f"actuator force above its {tw.actuator.static_force_n:g} N holding force for "
            f"{limits['holding_force_exceeded_s']:.3g} s"
        )
    if limits["duty_budget_min_s"] < 0:
        tripped.append(
            f"actuator duty cycle exceeded: ran {-limits['duty_budget_min_s']:.3g} s past its "
            f"{tw.actuator.duty_cycle:.0%} thermal budget"
        )
    if limits["min_line_pressure_pa"] < 0:
        tripped.append(
            f"a line fell below atmospheric pressure ({limits['min_line_pressure_pa'] / 1e3:.3g} kPa gauge)"
        )
    limits["tripped"] = tripped
    return extra, limits


def make_result(
    out: FloatArray,
    stats: FloatArray,
    setup: LoopSetup,
    plant: Plant,
    controller: Controller,
    reference: Reference,
    seed: int | None,
) -> SimulationResult:
    """Wrap a recorded trajectory (columns of the plant's kernel) as a result."""
    info: dict[str, Any] = {
        "plant": plant.kind,
        "preset": plant.params.name,
        "controller": controller.name,
        "reference": reference.describe(),
        "sample_period_s": setup.sample_period_s,
        "plant_step_s": setup.sample_period_s / setup.n_sub,
        "duration_s": setup.n * setup.sample_period_s,
        "seed": seed,
    }
    extra: dict[str, FloatArray] = {}
    limits: dict[str, Any] = {}
    if isinstance(plant, TwinPlant):
        extra, limits = _twin_extra_and_limits(out, stats, setup, plant)
        for message in limits["tripped"]:
            warnings.warn(f"twin: {message}", LimitWarning, stacklevel=3)
    return SimulationResult(
        time_s=setup.time_s,
        reference_rad=setup.ref[:, 0].copy(),
        reference_rate_rad_per_s=setup.ref[:, 1].copy(),
        reference_accel_rad_per_s2=setup.ref[:, 2].copy(),
        theta_rad=out[:, kernel.C_THETA].copy(),
        omega_rad_per_s=out[:, kernel.C_OMEGA].copy(),
        theta_measured_rad=out[:, kernel.C_THETA_MEAS].copy(),
        omega_measured_rad_per_s=out[:, kernel.C_OMEGA_MEAS].copy(),
        input_command=out[:, kernel.C_U_CMD].copy(),
        input_applied=out[:, kernel.C_U_APP].copy(),
        stop_contact=out[:, kernel.C_CONTACT] > 0.5,
        transient_s=setup.transient_s,
        input_unit=plant.input_unit,
        extra=extra,
        limits=limits,
        info=info,
    )


class LimitWarning(UserWarning):
    """A rig limit (pressure rating, stroke, holding force, duty cycle) was exceeded."""


# --------------------------------------------------------------------------------------
# Batches of plant variants
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BatchResult:
    """Metrics of one closed-loop run per plant variant (errors in degrees)."""

    max_error_deg: FloatArray
    rms_error_deg: FloatArray
    max_abs_input: FloatArray
    stop_contact_s: FloatArray
    diverged: npt.NDArray[np.bool_]
    variants: dict[str, FloatArray]
    peak_pressure_pa: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.max_error_deg.size)

    def to_pandas(self) -> Any:
        import pandas as pd

        return pd.DataFrame(
            {
                **self.variants,
                "max_error_deg": self.max_error_deg,
                "rms_error_deg": self.rms_error_deg,
                "max_abs_input": self.max_abs_input,
                "stop_contact_s": self.stop_contact_s,
                "diverged": self.diverged,
                **({"peak_pressure_pa": self.peak_pressure_pa} if self.peak_pressure_pa is not None else {}),
            }
        )


def thesis_variants(
    params: RigParams, n: int, *, spread: float = 0.3, seed: int = 0
) -> tuple[FloatArray, dict[str, FloatArray]]:
    """``n`` packed thesis plants with the load mass and each K coefficient of K = K_i + K_d
    scaled by independent factors uniform in [1 − spread, 1 + spread] (seeded).

    Returns the (n, 13) packed array and the scale factors by name.
    """
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"number of variants n = {n!r} must be an integer >= 1")
    if not 0 <= spread < 1:
        raise ConfigError(f"spread = {spread!r} must lie in [0, 1)")
    rng = np.random.default_rng(seed)
    scales = {
        name: rng.uniform(1 - spread, 1 + spread, n)
        for name in ("load_mass_scale", "k0_scale", "k1_scale", "k2_scale")
    }
    j = params.joint
    out = np.tile(thesis.pack(params), (n, 1))
    out[:, thesis.I_INERTIA], out[:, thesis.I_W] = j.inertia_and_gravity_torque(
        j.load_mass_kg * scales["load_mass_scale"]
    )
    out[:, thesis.I_K0] *= scales["k0_scale"]
    out[:, thesis.I_K1] *= scales["k1_scale"]
    out[:, thesis.I_K2] *= scales["k2_scale"]
    return np.ascontiguousarray(out), scales


def simulate_batch(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    variants: FloatArray,
    *,
    duration_s: float,
    initial_states: FloatArray | None = None,
    noise_std_rad: FloatArray | None = None,
    sensor: SensorParams | None = None,
    seed: int = 0,
    transient_s: float | None = None,
    hold_start: bool = True,
    variant_info: dict[str, FloatArray] | None = None,
    progress: bool | None = None,
    chunk_size: int = 500,
) -> BatchResult:
    """Run ``controller`` against every packed plant in ``variants`` (rows), on all cores.

    ``variants`` are packed parameter vectors of ``plant``'s kind (see
    :func:`thesis_variants`, :func:`hamlab.experiments.robustness.twin_variants`);
    ``initial_states`` (one row per variant) default to the plant's initial state, and
    ``noise_std_rad`` (one per variant) to the sensor's noise. ``plant`` supplies the
    input limits, the integration step and the defaults; the controller keeps its own
    model (by default the nominal preset), so this measures robustness to the variants.
    Noise is seeded per variant from ``seed``. A progress bar (stderr) shows chunks as
    they finish; by default it is on when stderr is a terminal.
    """
    from tqdm import tqdm

    twin = isinstance(plant, TwinPlant)
    width = tm.N_TWIN_PACKED if twin else thesis.N_PACKED
    P = np.ascontiguousarray(np.asarray(variants, dtype=np.float64))
    if P.ndim != 2 or P.shape[1] != width:
        raise ConfigError(f"variants must have shape (n, {width}) for the {plant.kind} plant, got {P.shape}")
    n_var = P.shape[0]
    setup = prepare(
        plant, controller, reference, duration_s=duration_s, sensor=sensor, transient_s=transient_s
    )
    _start_controller(controller, plant, setup, hold_start, seed)
    spec = controller.kernel_spec()
    if spec.kind == KIND_OPEN_LOOP and setup.u_open.size == 0:
        raise ConfigError("open-loop batch runs need an OpenLoop controller")
    sp = setup.sensor
    y0s = (
        np.tile(setup.x0, (n_var, 1))
        if initial_states is None
        else np.ascontiguousarray(initial_states, dtype=float)
    )
    if y0s.shape != (n_var, setup.x0.size):
        raise ConfigError(f"initial_states must have shape ({n_var}, {setup.x0.size}), got {y0s.shape}")
    stds = (
        np.full(n_var, sp.noise_std_rad) if noise_std_rad is None else np.asarray(noise_std_rad, dtype=float)
    )
    if stds.shape != (n_var,) or np.any(stds < 0) or not np.all(np.isfinite(stds)):
        raise ConfigError(f"noise_std_rad must be {n_var} finite values >= 0")
    q = pack_sensor(sp, setup.sample_period_s)
    seeds = np.random.SeedSequence(seed).generate_state(n_var, dtype=np.uint32).astype(np.int64)
    lo, hi = plant.input_limits
    K = kernel_twin if twin else kernel
    stats = np.empty((n_var, K.N_STATS))
    show = sys.stderr.isatty() if progress is None else progress
    with tqdm(total=n_var, desc="simulating variants", unit="run", disable=not show, file=sys.stderr) as bar:
        for start in range(0, n_var, chunk_size):
            stop = min(start + chunk_size, n_var)
            common = (setup.n, setup.n_sub, setup.sample_period_s, spec.kind, spec.params, spec.state,
                      spec.model, setup.ref, setup.u_open, stds[start:stop], seeds[start:stop], q, lo, hi,
                      setup.i_start)  # fmt: skip
            if twin:
                act = plant.params.twin.actuator
                stats[start:stop] = kernel_twin.run_twin_batch(
                    P[start:stop], y0s[start:stop], *common, act.duty_cycle, act.duty_budget_s
                )
            else:
                stats[start:stop] = kernel.run_batch_states(P[start:stop], y0s[start:stop], *common)
            bar.update(stop - start)
    count = np.maximum(stats[:, kernel.S_COUNT], 1.0)
    diverged = stats[:, kernel.S_DIVERGED] > 0
    max_err = np.where(diverged, np.inf, np.degrees(stats[:, kernel.S_MAX_ERR]))
    rms = np.where(diverged, np.inf, np.degrees(np.sqrt(stats[:, kernel.S_SUM_SQ] / count)))
    peak = np.maximum(stats[:, K.S_MAX_PB], stats[:, K.S_MAX_PT]) if twin else np.full(n_var, np.nan)
    return BatchResult(
        max_error_deg=max_err,
        rms_error_deg=rms,
        max_abs_input=stats[:, kernel.S_MAX_ABS_U],
        stop_contact_s=stats[:, kernel.S_CONTACT_SAMPLES] * setup.sample_period_s,
        diverged=diverged,
        variants=variant_info or {},
        peak_pressure_pa=peak,
    )
