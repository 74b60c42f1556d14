"""Small example data sets shipped with hamlab (all synthetic, made by the twin and the
models; ``examples/make_example_data.py`` regenerates them)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from hamlab.errors import ConfigError

EXAMPLES = ("twin_step", "twin_prbs", "force_map", "hanging_steady", "hanging_transient")


def example_path(name: str) -> Path:
    """Path of a shipped example CSV, e.g. ``example_path("twin_step")``."""
    if name not in EXAMPLES:
        raise ConfigError(f"example {name!r} is unknown; available: {', '.join(EXAMPLES)}")
    return Path(str(resources.files("hamlab.data") / "examples" / f"{name}.csv"))
