"""Grey-box calibration of the rig twin: physical parameters from a recorded response.

The recording holds the actuator's input (voltage, or rod target) and the measured
angle. Chosen preset fields (dotted paths such as ``joint.load_mass_kg`` or
``twin.line.air_fraction``) are fitted so that the twin, driven open loop by the
recorded input from rest at its pre-charge, reproduces the recorded angle: nonlinear
least squares on log-parameters (they are all positive), SciPy ``least_squares``.

Uncertainty: the Gauss–Newton covariance σ² (JᵀJ)⁻¹ at the optimum, σ² the residual
variance, mapped to each parameter's standard error (1σ, assuming white residuals: an
optimistic bound when residuals are coloured, as they usually are).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import ValidationError
from scipy.optimize import least_squares

from hamlab.control.open_loop import OpenLoop
from hamlab.errors import ConfigError, DataError, HamlabError
from hamlab.params.models import RigParams
from hamlab.params.presets import merge_overrides
from hamlab.plant.twin_plant import TwinPlant
from hamlab.sim.references import Step
from hamlab.sim.simulator import LimitWarning, simulate
from hamlab.sysid._checks import as_vector
from hamlab.sysid.fit import fit_percent, nrmse

FloatArray = npt.NDArray[np.float64]


def get_field(params: RigParams, path: str) -> float:
    """The value of a dotted preset field, with a clear error for a bad path."""
    obj: Any = params
    for part in path.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"calibration parameter {path!r}: no field {part!r} here")
        obj = getattr(obj, part)
    if not isinstance(obj, float):
        kind = "an integer" if isinstance(obj, int) and not isinstance(obj, bool) else type(obj).__name__
        raise ConfigError(
            f"calibration parameter {path!r} is {kind}: only real-valued fields can be calibrated"
        )
    if not obj > 0:
        raise ConfigError(f"calibration parameter {path!r} = {obj!r}: only positive fields can be calibrated")
    return float(obj)


def with_fields(params: RigParams, values: dict[str, float]) -> RigParams:
    """A copy of ``params`` with dotted fields replaced (validated)."""
    tree: dict[str, Any] = {}
    for path, v in values.items():
        node = tree
        parts = path.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = float(v)
    try:
        return RigParams.model_validate(merge_overrides(params.model_dump(), tree))
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or ", ".join(values)
        tried = ", ".join(f"{k} = {v:.6g}" for k, v in values.items())
        raise ConfigError(
            f"{tried}: rejected by the preset's rules ({where}: {first.get('msg', exc)})"
        ) from None


@dataclass
class CalibrationResult:
    params: dict[str, float]
    std_errors: dict[str, float]
    initial: dict[str, float]
    fit_percent: float
    nrmse: float
    n_evaluations: int
    theta_hat_rad: FloatArray = field(repr=False)

    def summary(self) -> dict[str, Any]:
        return {
            "params": self.params,
            "std_errors": self.std_errors,
            "initial": self.initial,
            "fit_percent": self.fit_percent,
            "nrmse": self.nrmse,
            "n_evaluations": self.n_evaluations,
        }


def simulate_open_loop(params: RigParams, time_s: FloatArray, command: FloatArray) -> FloatArray:
    """The twin's angle under a recorded command, from rest at its pre-charge."""
    ts = float(time_s[1] - time_s[0])
    plant = TwinPlant(params)
    ctrl = OpenLoop((time_s - time_s[0], command), ts)
    duration = ts * (time_s.size - 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LimitWarning)
        # A recording is reproduced, not protected: the interlocks' limit checks are off.
        res = simulate(
            plant, ctrl, Step(0.0), duration_s=duration, transient_s=0.0, hold_start=False, interlocks=False
        )
    return res.theta_rad


def calibrate_twin(
    params: RigParams,
    time_s: npt.ArrayLike,
    command: npt.ArrayLike,
    theta_rad: npt.ArrayLike,
    fields: list[str],
    *,
    max_evaluations: int = 200,
) -> CalibrationResult:
    """Fit ``fields`` of ``params`` so the twin's open-loop angle matches ``theta_rad``."""
    if not fields:
        raise ConfigError("calibration needs at least one parameter (e.g. joint.load_mass_kg)")
    repeated = sorted({f for f in fields if fields.count(f) > 1})
    if repeated:
        raise ConfigError(f"calibration parameter {repeated[0]!r} is given more than once: name each once")
    t = as_vector(time_s, "time_s")
    u = as_vector(command, "command")
    y = as_vector(theta_rad, "theta_rad")
    if not (t.size == u.size == y.size) or t.size < 3:
        raise DataError(
            f"time_s, command and theta_rad must have one equal length >= 3 ({t.size}, {u.size}, {y.size})"
        )
    start = {f: get_field(params, f) for f in fields}
    x0 = np.log(np.array([start[f] for f in fields]))

    def residual(x: FloatArray) -> FloatArray:
        try:
            candidate = with_fields(params, dict(zip(fields, np.exp(x), strict=True)))
            sim = simulate_open_loop(candidate, t, u)
        except HamlabError:
            return np.full(y.size, 10.0)  # an invalid candidate: far from the data
        r = sim - y
        return np.where(np.isfinite(r), r, 10.0)

    sol = least_squares(residual, x0, method="trf", diff_step=1e-4, max_nfev=max_evaluations, x_scale=1.0)
    best = dict(zip(fields, map(float, np.exp(sol.x)), strict=True))
    dof = max(y.size - len(fields), 1)
    sigma2 = float(sol.fun @ sol.fun) / dof
    try:
        cov_log = sigma2 * np.linalg.inv(sol.jac.T @ sol.jac)
        se = {f: best[f] * math.sqrt(max(cov_log[i, i], 0.0)) for i, f in enumerate(fields)}
    except np.linalg.LinAlgError:
        se = {f: math.inf for f in fields}
    theta_hat = simulate_open_loop(with_fields(params, best), t, u)
    return CalibrationResult(
        params=best,
        std_errors=se,
        initial=start,
        fit_percent=fit_percent(y, theta_hat),
        nrmse=nrmse(y, theta_hat),
        n_evaluations=int(sol.nfev),
        theta_hat_rad=theta_hat,
    )
