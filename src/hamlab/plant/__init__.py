"""Plants: the thesis elbow of eq. (3.12) and the hydraulic rig twin.

Each plant is two modules: ``*_dynamics`` holds its pure equations as numba functions
on a packed parameter vector (what the compiled loop calls), ``*_plant`` the object users
hold (``dynamics(t, x, u)``, a reset/step lifecycle, ``to_nlsys()``).
"""

from hamlab.plant.thesis_plant import ThesisPlant
from hamlab.plant.twin_plant import TwinPlant

__all__ = ["ThesisPlant", "TwinPlant"]
