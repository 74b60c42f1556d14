"""hamlab: artificial muscles in antagonistic pairs, from the muscle to the controlled joint."""

from hamlab.errors import ConfigError, DataError, HamlabError, HardwareError, SafetyTrip
from hamlab.params import load_preset

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DataError",
    "HamlabError",
    "HardwareError",
    "SafetyTrip",
    "__version__",
    "load_preset",
]
