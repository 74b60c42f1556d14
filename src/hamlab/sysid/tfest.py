"""Continuous-time transfer-function estimation, the counterpart of MATLAB's ``tfest``.

Model: y = G(s) u(t − τ), G(s) = B(s)/A(s), with ``n_poles`` poles, ``n_zeros`` zeros, a
given input delay τ, zero initial conditions and a zero-order-hold input between
samples (MATLAB's default ``InterSample = 'zoh'``).

Method, in the order MATLAB's own ``tfest`` works:

1. **Initialisation** from a discrete-time ARX fit (least squares) or, with
   ``init="iv"``, a refined instrumental-variable step that uses the ARX model's simulated
   output as instruments (unbiased under output noise). The discrete poles are mapped to
   continuous ones by s = ln(z)/T, reflected into the left half plane if needed.
2. **Output-error refinement**: minimise ‖y − ŷ‖₂ with ŷ the simulated (not predicted)
   output. The denominator is parameterised as a product of factors s² + e^α s + e^β
   (and s + e^γ for an odd order), which keeps every candidate strictly stable; for a
   given denominator the numerator enters linearly and is solved by least squares
   (variable projection), so the search runs over the poles only.

The fitted model reports MATLAB's fit %, NRMSE and R² on the estimation data.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from scipy import signal
from scipy.linalg import expm
from scipy.optimize import least_squares

from hamlab._jit import jit
from hamlab.errors import ConfigError, DataError
from hamlab.sysid.fit import fit_percent, nrmse, r2

FloatArray = npt.NDArray[np.float64]


def _check_io(
    u: npt.ArrayLike, y: npt.ArrayLike, sample_period_s: float, min_samples: int
) -> tuple[FloatArray, FloatArray]:
    ua = np.asarray(u, dtype=float).reshape(-1)
    ya = np.asarray(y, dtype=float).reshape(-1)
    if ua.shape != ya.shape:
        raise DataError(f"input and output differ in length ({ua.size} vs {ya.size})")
    if ua.size < min_samples:
        raise DataError(f"{ua.size} samples; this model needs at least {min_samples}")
    if not (np.all(np.isfinite(ua)) and np.all(np.isfinite(ya))):
        raise DataError("input and output must be finite (no NaN or inf)")
    if not (math.isfinite(sample_period_s) and sample_period_s > 0):
        raise ConfigError(f"sample_period_s = {sample_period_s!r} must be > 0")
    if np.ptp(ua) == 0:
        raise DataError("the input is constant: it excites nothing")
    return ua, ya


def delay_input(u: FloatArray, delay_s: float, sample_period_s: float) -> FloatArray:
    """u(t − τ) on the sample grid: whole samples shifted exactly, a fraction linearly."""
    if delay_s == 0:
        return u
    d = delay_s / sample_period_s
    k = math.floor(d)
    frac = d - k
    shifted = np.concatenate([np.zeros(k), u[: u.size - k]]) if k > 0 else u.copy()
    if frac > 1e-12:
        prev = np.concatenate([[0.0], shifted[:-1]])
        shifted = (1 - frac) * shifted + frac * prev
    return shifted


@jit
def _dss_response(ad: FloatArray, bd: FloatArray, c: FloatArray, d: float, u: FloatArray) -> FloatArray:
    n = ad.shape[0]
    x = np.zeros(n)
    xn = np.zeros(n)
    y = np.empty(u.size)
    for k in range(u.size):
        acc = d * u[k]
        for i in range(n):
            acc += c[i] * x[i]
        y[k] = acc
        for i in range(n):
            s = bd[i] * u[k]
            for j in range(n):
                s += ad[i, j] * x[j]
            xn[i] = s
        x, xn = xn, x
    return y


def simulate_tf(num: npt.ArrayLike, den: npt.ArrayLike, u: FloatArray, sample_period_s: float) -> FloatArray:
    """Zero-state response of B(s)/A(s) to a zero-order-held input sampled at T.

    Controllable canonical state space, discretised exactly (matrix exponential of the
    augmented system), stepped by a compiled loop.
    """
    a = np.atleast_1d(np.asarray(den, dtype=float))
    b = np.atleast_1d(np.asarray(num, dtype=float))
    if a[0] == 0:
        raise ConfigError("the denominator's leading coefficient must be non-zero")
    b, a = b / a[0], a / a[0]
    n = a.size - 1
    if b.size > a.size:
        raise ConfigError("an improper transfer function (more zeros than poles) cannot be simulated")
    b = np.concatenate([np.zeros(n + 1 - b.size), b])
    if n == 0:
        return np.asarray(b[0] * np.asarray(u, dtype=float), dtype=float)
    A = np.zeros((n, n))
    A[0, :] = -a[1:]
    A[1:, :-1] = np.eye(n - 1)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * sample_period_s
    M[0, n] = sample_period_s
    E = expm(M)
    c = b[1:] - b[0] * a[1:]
    return np.asarray(
        _dss_response(
            np.ascontiguousarray(E[:n, :n]),
            np.ascontiguousarray(E[:n, n]),
            c,
            float(b[0]),
            np.ascontiguousarray(u, dtype=float),
        ),
        dtype=float,
    )


def _den_from_params(theta: FloatArray, n_poles: int) -> FloatArray:
    den = np.array([1.0])
    for i in range(n_poles // 2):
        den = np.convolve(den, [1.0, math.exp(theta[2 * i]), math.exp(theta[2 * i + 1])])
    if n_poles % 2:
        den = np.convolve(den, [1.0, math.exp(theta[-1])])
    return den


def _params_from_poles(poles: npt.ArrayLike, n_poles: int) -> FloatArray:
    """Group stable poles into the quadratic/linear factors and return their log-params."""
    p = np.asarray(poles, dtype=complex)
    complex_pos = sorted([z for z in p if z.imag > 1e-12], key=lambda z: -abs(z))
    reals = sorted([z.real for z in p if abs(z.imag) <= 1e-12], reverse=False)
    quads: list[tuple[float, float]] = [(-2 * z.real, abs(z) ** 2) for z in complex_pos]
    while len(reals) >= 2 and len(quads) < n_poles // 2:
        a, b = reals.pop(0), reals.pop(0)
        quads.append((-(a + b), a * b))
    theta = [v for q in quads for v in (math.log(max(q[0], 1e-9)), math.log(max(q[1], 1e-12)))]
    if n_poles % 2:
        theta.append(math.log(max(-reals[0], 1e-9)) if reals else 0.0)
    return np.array(theta, dtype=float)


def _stable_continuous_poles(z_poles: npt.ArrayLike, sample_period_s: float) -> np.ndarray:
    out = []
    for z in np.asarray(z_poles, dtype=complex):
        if abs(z) < 1e-9:
            z = 1e-9
        if abs(z.imag) < 1e-12 and z.real < 0:  # a pole at Nyquist has no continuous image
            z = abs(z.real)
        s = np.log(z) / sample_period_s
        if s.real > -1e-9:
            s = complex(-max(abs(s.real), 1e-3), s.imag)  # reflect into the stable half plane
        out.append(s)
    return np.asarray(out)


def _arx(u: FloatArray, y: FloatArray, na: int, nb: int, nk: int) -> tuple[FloatArray, FloatArray]:
    """Least-squares ARX: A(q) y = B(q) q^-nk u. Returns (a, b) with a[0] = 1."""
    n0 = max(na, nb + nk - 1)
    rows = []
    for k in range(n0, y.size):
        rows.append(np.concatenate([-y[k - na : k][::-1], u[k - nk - nb + 1 : k - nk + 1][::-1]]))
    Phi = np.asarray(rows)
    theta, *_ = np.linalg.lstsq(Phi, y[n0:], rcond=None)
    return np.concatenate([[1.0], theta[:na]]), np.concatenate([np.zeros(nk), theta[na:]])


def _iv(u: FloatArray, y: FloatArray, na: int, nb: int, nk: int) -> tuple[FloatArray, FloatArray]:
    """One instrumental-variable refinement of ARX, instruments from the ARX simulation."""
    a, b = _arx(u, y, na, nb, nk)
    x = np.asarray(signal.lfilter(b, a, u), dtype=float)
    n0 = max(na, nb + nk - 1)
    rows, inst = [], []
    for k in range(n0, y.size):
        rows.append(np.concatenate([-y[k - na : k][::-1], u[k - nk - nb + 1 : k - nk + 1][::-1]]))
        inst.append(np.concatenate([-x[k - na : k][::-1], u[k - nk - nb + 1 : k - nk + 1][::-1]]))
    Phi, Z = np.asarray(rows), np.asarray(inst)
    theta = np.linalg.lstsq(Z.T @ Phi, Z.T @ y[n0:], rcond=None)[0]
    return np.concatenate([[1.0], theta[:na]]), np.concatenate([np.zeros(nk), theta[na:]])


class TransferFunctionEstimator:
    """Estimate G(s) = B(s)/A(s) from sampled input/output data (``tfest(data, np, nz)``).

    Parameters
    ----------
    n_poles, n_zeros
        Orders of A and B (``n_zeros < n_poles``: a proper model).
    input_delay_s
        A known input delay τ (MATLAB's ``'InputDelay'``); not estimated.
    init
        ``"arx"`` or ``"iv"``: how the poles are initialised.
    max_iter
        Function evaluations of the output-error search.

    Attributes (after ``fit``)
    --------------------------
    num_, den_ : coefficients in descending powers of s, ``den_`` monic.
    fit_percent_, nrmse_, r2_ : goodness of fit on the estimation data.
    y_hat_ : the simulated output on the estimation data.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 20, 0.01); u = (t >= 1).astype(float)
    >>> y = simulate_tf([2.8828], [1, 0.9634, 3.3839], u, 0.01)
    >>> est = TransferFunctionEstimator(n_poles=2, n_zeros=0).fit(u, y, sample_period_s=0.01)
    >>> np.round(est.den_, 4).tolist(), np.round(est.num_, 4).tolist()
    ([1.0, 0.9634, 3.3839], [2.8828])
    """

    def __init__(
        self,
        *,
        n_poles: int = 2,
        n_zeros: int = 0,
        input_delay_s: float = 0.0,
        init: Literal["arx", "iv"] = "arx",
        max_iter: int = 400,
    ) -> None:
        self.n_poles = n_poles
        self.n_zeros = n_zeros
        self.input_delay_s = input_delay_s
        self.init = init
        self.max_iter = max_iter

    def _validate(self) -> None:
        if not (isinstance(self.n_poles, int) and self.n_poles >= 1):
            raise ConfigError(f"n_poles = {self.n_poles!r} must be an integer >= 1")
        if not (isinstance(self.n_zeros, int) and 0 <= self.n_zeros < self.n_poles):
            raise ConfigError(f"n_zeros = {self.n_zeros!r} must be an integer in [0, n_poles)")
        if not (math.isfinite(self.input_delay_s) and self.input_delay_s >= 0):
            raise ConfigError(f"input_delay_s = {self.input_delay_s!r} must be >= 0")
        if self.init not in ("arx", "iv"):
            raise ConfigError(f"init = {self.init!r}: expected 'arx' or 'iv'")

    def _numerator_ls(
        self, den: FloatArray, ud: FloatArray, y: FloatArray, ts: float
    ) -> tuple[FloatArray, FloatArray]:
        basis = np.column_stack(
            [simulate_tf(np.eye(self.n_zeros + 1)[i], den, ud, ts) for i in range(self.n_zeros + 1)]
        )
        coef = np.asarray(np.linalg.lstsq(basis, y, rcond=None)[0], dtype=float)
        return coef, np.asarray(basis @ coef, dtype=float)  # coef in descending powers of s

    def fit(self, u: npt.ArrayLike, y: npt.ArrayLike, *, sample_period_s: float) -> TransferFunctionEstimator:
        self._validate()
        ts = float(sample_period_s)
        ua, ya = _check_io(u, y, ts, min_samples=4 * (self.n_poles + self.n_zeros + 2))
        ud = delay_input(ua, self.input_delay_s, ts)
        na = self.n_poles
        a, _ = (_iv if self.init == "iv" else _arx)(ud, ya, na, na, 1)
        poles = _stable_continuous_poles(np.roots(a), ts)
        theta0 = _params_from_poles(poles, self.n_poles)

        def residual(theta: FloatArray) -> FloatArray:
            den = _den_from_params(theta, self.n_poles)
            _, yh = self._numerator_ls(den, ud, ya, ts)
            return yh - ya

        sol = least_squares(
            residual,
            theta0,
            method="trf",
            x_scale="jac",
            max_nfev=self.max_iter,
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
        )
        self.den_ = _den_from_params(sol.x, self.n_poles)
        self.num_, self.y_hat_ = self._numerator_ls(self.den_, ud, ya, ts)
        self.sample_period_s_ = ts
        self.fit_percent_ = fit_percent(ya, self.y_hat_)
        self.nrmse_ = nrmse(ya, self.y_hat_)
        self.r2_ = r2(ya, self.y_hat_)
        self.n_iter_ = int(sol.nfev)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "den_"):
            raise ConfigError("this estimator is not fitted yet: call fit() first")

    def predict(self, u: npt.ArrayLike, *, sample_period_s: float) -> FloatArray:
        """Simulated output for a new input (zero initial state)."""
        self._check_fitted()
        ua = np.asarray(u, dtype=float).reshape(-1)
        return simulate_tf(
            self.num_,
            self.den_,
            delay_input(ua, self.input_delay_s, sample_period_s),
            sample_period_s,
        )

    @property
    def poles_(self) -> np.ndarray:
        self._check_fitted()
        return np.roots(self.den_)

    def to_control(self) -> Any:
        """The model as a python-control ``TransferFunction`` (with the delay as ``dt``-free
        metadata: python-control has no pure delay, so it is returned separately)."""
        import control as ct

        self._check_fitted()
        return ct.tf(self.num_, self.den_)

    def summary(self) -> dict[str, Any]:
        self._check_fitted()
        return {
            "num": [float(v) for v in self.num_],
            "den": [float(v) for v in self.den_],
            "input_delay_s": self.input_delay_s,
            "fit_percent": self.fit_percent_,
            "nrmse": self.nrmse_,
            "r2": self.r2_,
            "poles": [[float(p.real), float(p.imag)] for p in self.poles_],
            "n_poles": self.n_poles,
            "n_zeros": self.n_zeros,
            "sample_period_s": self.sample_period_s_,
        }


def tfest(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    sample_period_s: float,
    n_poles: int,
    n_zeros: int = 0,
    *,
    input_delay_s: float = 0.0,
    init: Literal["arx", "iv"] = "arx",
) -> TransferFunctionEstimator:
    """Shorthand: ``TransferFunctionEstimator(...).fit(u, y, sample_period_s=...)``."""
    return TransferFunctionEstimator(
        n_poles=n_poles, n_zeros=n_zeros, input_delay_s=input_delay_s, init=init
    ).fit(u, y, sample_period_s=sample_period_s)
