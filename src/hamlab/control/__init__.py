"""Controllers behind one interface: :class:`Controller`."""

from hamlab.control.adaptive import AdaptiveBackstepping
from hamlab.control.backstepping import Backstepping, backstepping_law, lyapunov_v2
from hamlab.control.base import Controller, KernelSpec, Measurement, ReferenceSample
from hamlab.control.cascade import TwinBackstepping
from hamlab.control.open_loop import OpenLoop
from hamlab.control.pid import PID
from hamlab.control.registry import CONTROLLER_NAMES, make_controller, twin_pid

__all__ = [
    "CONTROLLER_NAMES",
    "PID",
    "AdaptiveBackstepping",
    "Backstepping",
    "Controller",
    "KernelSpec",
    "Measurement",
    "OpenLoop",
    "ReferenceSample",
    "TwinBackstepping",
    "backstepping_law",
    "lyapunov_v2",
    "make_controller",
    "twin_pid",
]
