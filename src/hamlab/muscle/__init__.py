"""Muscle models: static force laws, braided geometry and the phenomenological element."""

from hamlab.muscle.geometry import NEUTRAL_BRAID_ANGLE_RAD, Braid
from hamlab.muscle.passive import PassiveElement, hanging_mass_dynamics
from hamlab.muscle.static import (
    chou_hannaford_force_n,
    contractile_force,
    contraction_of,
    schulte_force_n,
    tondu_lopez_force_n,
)

__all__ = [
    "NEUTRAL_BRAID_ANGLE_RAD",
    "Braid",
    "PassiveElement",
    "chou_hannaford_force_n",
    "contractile_force",
    "contraction_of",
    "hanging_mass_dynamics",
    "schulte_force_n",
    "tondu_lopez_force_n",
]
