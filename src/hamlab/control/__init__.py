"""Controllers behind one interface: :class:`Controller`."""

from hamlab.control.backstepping import Backstepping, backstepping_law, lyapunov_v2
from hamlab.control.base import Controller, KernelSpec, Measurement, ReferenceSample
from hamlab.control.open_loop import OpenLoop
from hamlab.control.pid import PID

__all__ = [
    "PID",
    "Backstepping",
    "Controller",
    "KernelSpec",
    "Measurement",
    "OpenLoop",
    "ReferenceSample",
    "backstepping_law",
    "lyapunov_v2",
]
