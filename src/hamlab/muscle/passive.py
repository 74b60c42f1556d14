"""The phenomenological muscle, eqs. (3.4)–(3.8) (after Reynolds et al. 2003).

One muscle is a contractile element in parallel with a nonlinear spring K(x) and a
nonlinear damper C(ẋ), with separate coefficients while the muscle inflates and while it
deflates. For the hanging-mass test of Fig. 3.2::

    M ẍ + C(ẋ) ẋ + K(x) x = F_c − M g                                   (3.4)

x is the displacement of the mass, x = 0 fully deflated, positive upward (contraction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hamlab._jit import jit
from hamlab._math import quadratic
from hamlab.params.models import DampingPolynomial, MuscleParams, StiffnessPolynomial

FloatArray = npt.NDArray[np.float64]

#: Layout of the 12 passive coefficients (ascending powers) in a packed vector, from its
#: offset: K_i, K_d, C_i, C_d.
N_PASSIVE = 12


@jit
def passive_force_n(x: float, v: float, c: FloatArray, i0: int) -> float:
    """−C(v) v − K(x) x of one muscle; coefficients at ``c[i0 : i0 + 12]`` (see
    :data:`N_PASSIVE`). The muscle is inflating while it contracts or rests (v ≥ 0),
    deflating while it extends: the one place this switch is written."""
    if v >= 0.0:
        k = quadratic(x, c[i0], c[i0 + 1], c[i0 + 2])
        d = quadratic(v, c[i0 + 6], c[i0 + 7], c[i0 + 8])
    else:
        k = quadratic(x, c[i0 + 3], c[i0 + 4], c[i0 + 5])
        d = quadratic(v, c[i0 + 9], c[i0 + 10], c[i0 + 11])
    return float(-d * v - k * x)


def pack_passive(muscle: MuscleParams) -> FloatArray:
    """The 12 coefficients :func:`passive_force_n` takes, from a preset's muscle."""
    return np.array(
        [
            *muscle.stiffness_inflation.coefficients(),
            *muscle.stiffness_deflation.coefficients(),
            *muscle.damping_inflation.coefficients(),
            *muscle.damping_deflation.coefficients(),
        ],
        dtype=np.float64,
    )


@dataclass(frozen=True)
class PassiveElement:
    """The spring and damper of one muscle, with the inflation/deflation switch."""

    stiffness_inflation: StiffnessPolynomial
    stiffness_deflation: StiffnessPolynomial
    damping_inflation: DampingPolynomial
    damping_deflation: DampingPolynomial

    @classmethod
    def from_params(cls, muscle: MuscleParams) -> PassiveElement:
        return cls(
            muscle.stiffness_inflation,
            muscle.stiffness_deflation,
            muscle.damping_inflation,
            muscle.damping_deflation,
        )

    def stiffness_n_per_m(self, x_m: float, inflating: bool) -> float:
        """K_i(x) while inflating, K_d(x) while deflating (eq. 3.8)."""
        return (self.stiffness_inflation if inflating else self.stiffness_deflation)(x_m)

    def damping_n_s_per_m(self, v_m_per_s: float, inflating: bool) -> float:
        """C_i(ẋ) while inflating, C_d(ẋ) while deflating (eq. 3.8)."""
        return (self.damping_inflation if inflating else self.damping_deflation)(v_m_per_s)

    def force_n(self, x_m: float, v_m_per_s: float, inflating: bool | None = None) -> float:
        """The passive force −C(ẋ) ẋ − K(x) x that the muscle adds to its contractile force.

        ``inflating`` defaults to the direction of motion (contracting, ẋ ≥ 0, is
        inflation), which is how the hanging-mass tests distinguish the two phases.
        """
        c = np.array(
            [
                *self.stiffness_inflation.coefficients(),
                *self.stiffness_deflation.coefficients(),
                *self.damping_inflation.coefficients(),
                *self.damping_deflation.coefficients(),
            ]
        )
        if inflating is None:
            return float(passive_force_n(float(x_m), float(v_m_per_s), c, 0))
        return (
            -self.damping_n_s_per_m(v_m_per_s, inflating) * v_m_per_s
            - self.stiffness_n_per_m(x_m, inflating) * x_m
        )


def hanging_mass_dynamics(
    t_s: float,
    state: FloatArray,
    contractile_force_n: float,
    passive: PassiveElement,
    mass_kg: float,
    gravity_m_per_s2: float = 9.80665,
) -> FloatArray:
    """Eq. (3.4) as ``dynamics(t, x, u)``: state (x, ẋ), input F_c."""
    x, v = float(state[0]), float(state[1])
    a = (contractile_force_n + passive.force_n(x, v) - mass_kg * gravity_m_per_s2) / mass_kg
    return np.array([v, a])
