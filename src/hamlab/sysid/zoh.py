"""Exact sampling of B(s)/A(s) under a zero-order-held input, with a fractional delay.

The transfer function is realised in controllable canonical form *in normalised time*
s' = s·T: the coefficients a_i T^i of the scaled polynomial are O(1) whenever the poles
are within a few decades of the Nyquist frequency, so the matrix exponential stays well
conditioned even for poles at 10× Nyquist (the companion matrix in seconds would hold
entries up to (π/T)^n).

A delay τ = (k + f)·T, 0 ≤ f < 1, is exact under the hold: over one sample the delayed
input is u[j−1] for the first f·T and u[j] for the rest (j = k_sample − k), so

    x[j+1] = Φ x[j] + Γ₀ u[j] + Γ₁ u[j−1],
    Γ₀ = ∫₀^{(1−f)T} e^{Aσ} dσ B,   Γ₁ = e^{A(1−f)T} ∫₀^{fT} e^{Aσ} dσ B,

which is what MATLAB's ``c2d(..., 'zoh')`` does with a fractional ``InputDelay``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from hamlab._jit import jit
from hamlab.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


@jit
def _states(ad: FloatArray, g0: FloatArray, g1: FloatArray, u: FloatArray, x0: FloatArray) -> FloatArray:
    """Row j is x[j] of x[j+1] = ad x[j] + g0 u[j] + g1 u[j−1] (u[−1] = 0)."""
    n = ad.shape[0]
    out = np.empty((u.size, n))
    x = x0.copy()
    xn = np.zeros(n)
    prev = 0.0
    for k in range(u.size):
        for i in range(n):
            out[k, i] = x[i]
        for i in range(n):
            s = g0[i] * u[k] + g1[i] * prev
            for j in range(n):
                s += ad[i, j] * x[j]
            xn[i] = s
        x, xn = xn, x
        prev = u[k]
    return out


def shift_samples(u: FloatArray, k: int) -> FloatArray:
    """u delayed by ``k`` whole samples, zeros before the record."""
    if k <= 0:
        return u
    if k >= u.size:
        return np.zeros_like(u)
    return np.concatenate([np.zeros(k), u[: u.size - k]])


def split_delay(delay_s: float, sample_period_s: float) -> tuple[int, float]:
    """(whole samples, fraction in [0, 1)) of a delay."""
    d = delay_s / sample_period_s
    k = math.floor(d + 1e-9)
    frac = d - k
    return k, (0.0 if frac < 1e-9 else float(frac))


def _companion(den_scaled: FloatArray) -> FloatArray:
    n = den_scaled.size - 1
    A = np.zeros((n, n))
    A[0, :] = -den_scaled[1:]
    A[1:, :-1] = np.eye(n - 1)
    return A


def _phi_gamma(A: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """e^{Ah} and ∫₀^h e^{Aσ} dσ B for B = e₁ (normalised time)."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * h
    M[0, n] = h
    E = expm(M)
    return E[:n, :n], E[:n, n]


def scaled_den(den: npt.ArrayLike, sample_period_s: float) -> FloatArray:
    """Monic denominator in normalised time: a_i T^i / a_0."""
    a = np.atleast_1d(np.asarray(den, dtype=float))
    if a[0] == 0:
        raise ConfigError("the denominator's leading coefficient must be non-zero")
    a = a / a[0]
    return np.asarray(a * sample_period_s ** np.arange(a.size), dtype=float)


def state_responses(
    den_scaled: FloatArray,
    u: FloatArray,
    frac: float,
    x0: FloatArray | None = None,
) -> FloatArray:
    """States of 1/Ã(s') driven by ``u`` (already shifted by whole samples).

    Column n−1−j is the response of s'^j/Ã(s'), so a numerator's output is a column
    combination. With ``x0`` and a zero input, the columns give free responses.
    """
    n = den_scaled.size - 1
    A = _companion(den_scaled)
    if frac == 0.0:
        ad, g0 = _phi_gamma(A, 1.0)
        g1 = np.zeros(n)
    else:
        phi_a, gam_a = _phi_gamma(A, 1.0 - frac)
        phi_b, gam_b = _phi_gamma(A, frac)
        ad, g0, g1 = phi_a @ phi_b, gam_a, phi_a @ gam_b
    start = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    return np.asarray(
        _states(
            np.ascontiguousarray(ad),
            np.ascontiguousarray(g0),
            np.ascontiguousarray(g1),
            np.ascontiguousarray(u, dtype=float),
            np.ascontiguousarray(start),
        ),
        dtype=float,
    )


def mode_basis(den_scaled: FloatArray, n_samples: int) -> FloatArray:
    """(n_samples, n): free responses of 1/Ã(s') from x0 = e_i.

    That realisation is observable, so the columns span every free response
    c·Φ^k x0 a model with this denominator can make (numerator coprime to it): a
    least-squares fit over these columns *is* the least-squares initial state.
    """
    n = den_scaled.size - 1
    zeros = np.zeros(n_samples)
    cols = [state_responses(den_scaled, zeros, 0.0, np.eye(n)[i])[:, n - 1] for i in range(n)]
    return np.column_stack(cols)


def output_map(num: npt.ArrayLike, den: npt.ArrayLike, sample_period_s: float) -> tuple[FloatArray, float]:
    """(c, d) with y = c·x + d·u for the normalised-time realisation of num/den."""
    a = np.atleast_1d(np.asarray(den, dtype=float))
    b = np.atleast_1d(np.asarray(num, dtype=float)) / a[0]
    n = a.size - 1
    if b.size > a.size:
        raise ConfigError("an improper transfer function (more zeros than poles) cannot be simulated")
    b = np.concatenate([np.zeros(n + 1 - b.size), b])
    b_scaled = b * sample_period_s ** np.arange(n + 1)
    a_scaled = scaled_den(a, sample_period_s)
    return np.asarray(b_scaled[1:] - b_scaled[0] * a_scaled[1:], dtype=float), float(b_scaled[0])


def simulate(
    num: npt.ArrayLike,
    den: npt.ArrayLike,
    u: FloatArray,
    sample_period_s: float,
    *,
    input_delay_s: float = 0.0,
    x0: FloatArray | None = None,
) -> FloatArray:
    """Response of B(s)/A(s) (initial state ``x0`` of the normalised realisation, or 0)."""
    ua = np.asarray(u, dtype=float).reshape(-1)
    a = np.atleast_1d(np.asarray(den, dtype=float))
    c, d = output_map(num, den, sample_period_s)
    k, frac = split_delay(input_delay_s, sample_period_s)
    us = shift_samples(ua, k)
    if a.size == 1:
        return np.asarray(d * us, dtype=float)
    X = state_responses(scaled_den(a, sample_period_s), us, frac, x0)
    direct = us if frac == 0.0 else shift_samples(us, 1)
    return np.asarray(X @ c + d * direct, dtype=float)
