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
