"""Plants: the thesis elbow of eq. (3.12) (and, later, the hydraulic rig twin)."""

from hamlab.plant.model import ThesisPlant
from hamlab.plant.twin import TwinPlant

__all__ = ["ThesisPlant", "TwinPlant"]
