"""Nonlinear black-box models: Hammerstein–Wiener and polynomial NARX.

Both report MATLAB's fit % of the *simulated* output (``compare``'s default, infinite
prediction horizon), so the number compares directly with :mod:`hamlab.sysid.tfest`'s.

* :class:`HammersteinWiener`: ŷ = g(G(s) f(u)), with f and g polynomials whose linear
  coefficient is fixed to 1 (the linear block carries the gain), on inputs and outputs
  scaled to unit peak; G(s) as in ``tfest``. Initialised by the linear fit, refined
  jointly by nonlinear least squares on the simulated output.
* :class:`NARX`: y[k] = Σ θ_i φ_i(y[k−1..k−n_y], u[k−d..k−d−n_u+1]), with φ every
  monomial of the lagged signals up to ``degree``; θ by least squares on one-step
  prediction, then scored by free-run simulation.
"""

from __future__ import annotations

import itertools
import math
import warnings
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from hamlab.errors import ConfigError, DataError
from hamlab.sysid._checks import IdentificationWarning, as_positive, as_vector
from hamlab.sysid.fit import fit_percent, nrmse, r2
from hamlab.sysid.tfest import (
    TransferFunctionEstimator,
    _check_io,
    _den_from_params,
    _params_from_poles,
    simulate_tf,
)

FloatArray = npt.NDArray[np.float64]


def _poly(x: FloatArray, coefs: FloatArray) -> FloatArray:
    """x + c2 x² + c3 x³ + ... (coefs = [c2, c3, ...])."""
    out = x.copy()
    xp = x.copy()
    for c in coefs:
        xp = xp * x
        out = out + c * xp
    return out


class HammersteinWiener:
    """ŷ = g(G(s) f(u)): static polynomial nonlinearities around a linear block.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 40, 0.01)
    >>> u = np.repeat(np.random.default_rng(0).uniform(-1, 1, 80), 50)
    >>> y = simulate_tf([2.0], [1, 1.0, 4.0], u + 0.8 * u**3, 0.01)
    >>> hw = HammersteinWiener(n_poles=2, input_degree=3, output_degree=1).fit(u, y, sample_period_s=0.01)
    >>> bool(hw.fit_percent_ > 99.0)
    True
    """

    def __init__(
        self,
        *,
        n_poles: int = 2,
        n_zeros: int = 0,
        input_degree: int = 3,
        output_degree: int = 3,
        input_delay_s: float = 0.0,
        max_iter: int = 2000,
    ) -> None:
        self.n_poles = n_poles
        self.n_zeros = n_zeros
        self.input_degree = input_degree
        self.output_degree = output_degree
        self.input_delay_s = input_delay_s
        self.max_iter = max_iter

    def _unpack(self, theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        ni, no = self.input_degree - 1, self.output_degree - 1
        nd = self.n_poles
        cin, cout = theta[:ni], theta[ni : ni + no]
        den = _den_from_params(theta[ni + no : ni + no + nd], self.n_poles)
        num = theta[ni + no + nd :]
        return cin, cout, den, num

    def _simulate_scaled(self, theta: FloatArray, us: FloatArray, ts: float) -> FloatArray:
        cin, cout, den, num = self._unpack(theta)
        x = simulate_tf(num, den, _poly(us, cin), ts, input_delay_s=self.input_delay_s)
        return _poly(x, cout)

    def fit(self, u: npt.ArrayLike, y: npt.ArrayLike, *, sample_period_s: float) -> HammersteinWiener:
        if not (isinstance(self.input_degree, int) and self.input_degree >= 1):
            raise ConfigError(f"input_degree = {self.input_degree!r} must be an integer >= 1")
        if not (isinstance(self.output_degree, int) and self.output_degree >= 1):
            raise ConfigError(f"output_degree = {self.output_degree!r} must be an integer >= 1")
        ts = as_positive(sample_period_s, "sample_period_s")
        d = self.input_delay_s
        if isinstance(d, bool) or not isinstance(d, int | float) or not (math.isfinite(d) and d >= 0):
            raise ConfigError(f"input_delay_s = {d!r}: expected a number of seconds >= 0")
        need = 8 * (self.n_poles + self.input_degree + self.output_degree)
        ua, ya = _check_io(u, y, ts, min_samples=need)
        if d > (ua.size - need) * ts:
            raise ConfigError(
                f"input_delay_s = {d!r} s is too long for this record: at most {(ua.size - need) * ts:g} s"
            )
        ud = ua
        # Scaled, not centred: the model maps zero input to zero output, as the data must.
        self.u_center_, self.u_scale_ = 0.0, float(np.max(np.abs(ud))) or 1.0
        self.y_center_, self.y_scale_ = 0.0, float(np.max(np.abs(ya))) or 1.0
        us = (ud - self.u_center_) / self.u_scale_
        ys = (ya - self.y_center_) / self.y_scale_
        lin = TransferFunctionEstimator(
            n_poles=self.n_poles, n_zeros=self.n_zeros, input_delay_s=self.input_delay_s
        ).fit(us, ys, sample_period_s=ts)
        self.linear_ = lin
        theta0 = np.concatenate(
            [
                np.zeros(self.input_degree - 1),
                np.zeros(self.output_degree - 1),
                _params_from_poles(lin.poles_, self.n_poles),
                lin.num_,
            ]
        )

        def residual(theta: FloatArray) -> FloatArray:
            return self._simulate_scaled(theta, us, ts) - ys

        sol = least_squares(residual, theta0, method="trf", x_scale="jac", max_nfev=self.max_iter)
        self.theta_ = sol.x
        self.sample_period_s_ = ts
        self.y_hat_ = self.y_center_ + self.y_scale_ * self._simulate_scaled(sol.x, us, ts)
        self.fit_percent_ = fit_percent(ya, self.y_hat_)
        self.nrmse_ = nrmse(ya, self.y_hat_)
        self.r2_ = r2(ya, self.y_hat_)
        self.linear_fit_percent_ = fit_percent(ya, self.y_center_ + self.y_scale_ * lin.y_hat_)
        return self

    def predict(self, u: npt.ArrayLike, *, sample_period_s: float) -> FloatArray:
        if not hasattr(self, "theta_"):
            raise ConfigError("this estimator is not fitted yet: call fit() first")
        ud = as_vector(u, "u")
        us = (ud - self.u_center_) / self.u_scale_
        return self.y_center_ + self.y_scale_ * self._simulate_scaled(self.theta_, us, sample_period_s)

    def summary(self) -> dict[str, Any]:
        cin, cout, den, num = self._unpack(self.theta_)
        return {
            "model": "hammerstein-wiener",
            "fit_percent": self.fit_percent_,
            "nrmse": self.nrmse_,
            "r2": self.r2_,
            "linear_fit_percent": self.linear_fit_percent_,
            "input_polynomial_scaled": [1.0, *map(float, cin)],
            "output_polynomial_scaled": [1.0, *map(float, cout)],
            "num_scaled": [float(v) for v in num],
            "den": [float(v) for v in den],
        }


class NARX:
    """Polynomial NARX, fitted on one-step prediction, scored by simulation."""

    def __init__(self, *, n_y: int = 2, n_u: int = 2, delay: int = 1, degree: int = 2) -> None:
        self.n_y = n_y
        self.n_u = n_u
        self.delay = delay
        self.degree = degree

    def _terms(self) -> list[tuple[int, ...]]:
        n = self.n_y + self.n_u
        terms: list[tuple[int, ...]] = [()]
        for d in range(1, self.degree + 1):
            terms.extend(itertools.combinations_with_replacement(range(n), d))
        return terms

    def _regressors(self, lags: FloatArray) -> FloatArray:
        """Monomials of the lag vector(s) ``lags`` (rows)."""
        cols = [np.prod(lags[:, list(t)], axis=1) if t else np.ones(lags.shape[0]) for t in self._terms()]
        return np.column_stack(cols)

    def _lag_matrix(self, u: FloatArray, y: FloatArray) -> tuple[FloatArray, int]:
        k0 = max(self.n_y, self.delay + self.n_u - 1)
        rows = [
            np.concatenate(
                [
                    y[k - self.n_y : k][::-1],
                    u[k - self.delay - self.n_u + 1 : k - self.delay + 1][::-1],
                ]
            )
            for k in range(k0, y.size)
        ]
        return np.asarray(rows), k0

    def fit(self, u: npt.ArrayLike, y: npt.ArrayLike, *, sample_period_s: float) -> NARX:
        for name in ("n_y", "n_u", "degree"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"NARX {name} = {v!r} must be an integer >= 1")
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise ConfigError(f"NARX delay = {self.delay!r} must be an integer >= 0")
        need = 10 * len(self._terms())
        ua, ya = _check_io(u, y, sample_period_s, min_samples=need)
        if self.delay + self.n_u - 1 > ua.size - need:
            raise ConfigError(
                f"NARX delay = {self.delay!r} samples is too long for this record of {ua.size} samples: "
                f"at most {max(ua.size - need - self.n_u + 1, 0)}"
            )
        self.u_center_, self.u_scale_ = float(np.mean(ua)), float(np.std(ua)) or 1.0
        self.y_center_, self.y_scale_ = float(np.mean(ya)), float(np.std(ya)) or 1.0
        us = (ua - self.u_center_) / self.u_scale_
        ys = (ya - self.y_center_) / self.y_scale_
        lags, k0 = self._lag_matrix(us, ys)
        self.coef_, *_ = np.linalg.lstsq(self._regressors(lags), ys[k0:], rcond=None)
        self.y_hat_, diverged = self._free_run(ua, ya)
        if diverged is None:
            self.fit_percent_ = fit_percent(ya, self.y_hat_)
            self.nrmse_ = nrmse(ya, self.y_hat_)
            self.r2_ = r2(ya, self.y_hat_)
        else:  # the one-step model is unstable in free run: report it, do not fail
            self.fit_percent_, self.nrmse_, self.r2_ = -np.inf, np.inf, -np.inf
            warnings.warn(
                f"the NARX model's free run diverges on the estimation data at sample {diverged} "
                f"of {ua.size}: its fit is reported as -inf; try a lower degree or fewer lags",
                IdentificationWarning,
                stacklevel=2,
            )
        return self

    def predict(
        self, u: npt.ArrayLike, *, sample_period_s: float, y0: npt.ArrayLike | None = None
    ) -> FloatArray:
        """Free-run simulation; the first lags come from ``y0`` (or the output's centre).

        Raises :class:`~hamlab.errors.DataError` if the free run diverges (|ŷ| beyond 10⁶
        standard deviations of the estimation output): a NaN tail would only hide it.
        """
        if not hasattr(self, "coef_"):
            raise ConfigError("this estimator is not fitted yet: call fit() first")
        y_hat, diverged = self._free_run(as_vector(u, "u"), None if y0 is None else as_vector(y0, "y0"))
        if diverged is not None:
            raise DataError(
                f"the NARX model's free run diverges on this input at sample {diverged} of {y_hat.size}: "
                "the model is unstable here (try a lower degree or fewer lags)"
            )
        return y_hat

    def _free_run(self, u: FloatArray, y0: FloatArray | None) -> tuple[FloatArray, int | None]:
        us = (u - self.u_center_) / self.u_scale_
        k0 = max(self.n_y, self.delay + self.n_u - 1)
        ys = np.zeros(us.size)
        if y0 is not None:
            ys[:k0] = (y0[:k0] - self.y_center_) / self.y_scale_
        terms = self._terms()
        diverged: int | None = None
        for k in range(k0, us.size):
            lag = np.concatenate(
                [
                    ys[k - self.n_y : k][::-1],
                    us[k - self.delay - self.n_u + 1 : k - self.delay + 1][::-1],
                ]
            )
            with np.errstate(over="ignore", invalid="ignore"):
                phi = np.array([np.prod(lag[list(t)]) if t else 1.0 for t in terms])
                ys[k] = float(phi @ self.coef_)
            if not np.isfinite(ys[k]) or abs(ys[k]) > 1e6:
                ys[k:] = np.nan  # the free run diverged
                diverged = k
                break
        return self.y_center_ + self.y_scale_ * ys, diverged

    def summary(self) -> dict[str, Any]:
        return {
            "model": "narx",
            "fit_percent": self.fit_percent_,
            "nrmse": self.nrmse_,
            "r2": self.r2_,
            "n_y": self.n_y,
            "n_u": self.n_u,
            "delay": self.delay,
            "degree": self.degree,
            "n_terms": len(self._terms()),
        }
