"""The exception hierarchy of hamlab.

Every error a user can cause (a bad preset field, a bad CLI flag, a malformed data file)
is a :class:`HamlabError`; the CLI turns it into one line on stderr and a non-zero exit.
"""

from __future__ import annotations


class HamlabError(Exception):
    """Base class of every error hamlab raises on purpose."""


class ConfigError(HamlabError, ValueError):
    """A parameter, preset field or option is invalid.

    The message names the field, the value received and what was expected.
    """


class DataError(HamlabError, ValueError):
    """A data file (reference trajectory, recording) is malformed."""


class SafetyTrip(HamlabError):
    """A safety interlock stopped a run (reserved for the rig layer)."""


class HardwareError(HamlabError):
    """A hardware backend failed (reserved for the rig layer)."""


class RigFault(HardwareError):
    """The one declared way a backend reports that the rig stopped or can no longer be
    reached: raised from ``read()`` or ``write()``, it ends the run with a trip whose
    reason is the fault's :attr:`kind` (the runner maps each kind to its trip code)."""

    #: "estop" (an e-stop input), "device" (the rig's own controller tripped), "link"
    #: (the connection to the rig is gone).
    kind = "hardware"


class EStopPressed(RigFault):
    """The rig's e-stop input is active (the rig is stopped in hardware)."""

    kind = "estop"


class DeviceFault(RigFault, SafetyTrip):
    """The rig's own controller (a microcontroller, a drive) tripped."""

    kind = "device"


class LinkLost(RigFault):
    """The connection to the rig is lost (a pulled cable, a dead port, timeouts)."""

    kind = "link"
