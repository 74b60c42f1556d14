"""Helpers shared by the CLI's commands: option checks, strict JSON, common options."""

from __future__ import annotations

import json
import math
from typing import Any

import click

from hamlab.control.registry import CONTROLLER_NAMES, PLANT_NAMES


def _finite(_ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"{value!r} is not a finite number", param=param)
    return value


def _jsonable(obj: Any) -> Any:
    """Replace non-finite floats by None so the output is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", None) == 0:
        return _jsonable(obj.item())  # a NumPy scalar (np.bool_, np.float64, ...)
    return obj


def dump_json(data: Any) -> str:
    """One line of strict JSON (non-finite floats become null)."""
    return json.dumps(_jsonable(data))


PRESET_OPTION = click.option(
    "--preset",
    default="thesis",
    show_default=True,
    metavar="NAME|FILE.toml",
    help="Built-in preset name, or a TOML file overriding any of its fields.",
)
JSON_OPTION = click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout.")
CONTROLLER_CHOICE = click.Choice(list(CONTROLLER_NAMES))
PLANT_CHOICE = click.Choice(list(PLANT_NAMES))
