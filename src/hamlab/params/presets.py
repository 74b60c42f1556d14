"""Loading presets: built-in ones by name, user TOML files that override any subset."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from hamlab.errors import ConfigError
from hamlab.params.models import RigParams, validation_error_to_config_error

__all__ = ["available_presets", "load_preset", "merge_overrides"]


def available_presets() -> list[str]:
    """Names of the built-in presets."""
    folder = resources.files("hamlab.params") / "presets"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def _builtin_dict(name: str) -> dict[str, Any]:
    if name not in available_presets():
        raise ConfigError(
            f"preset {name!r} is not a built-in preset (available: "
            f"{', '.join(available_presets())}) nor an existing .toml file"
        )
    text = (resources.files("hamlab.params") / "presets" / f"{name}.toml").read_text("utf-8")
    return tomllib.loads(text)


def merge_overrides(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge ``overrides`` onto ``base`` (tables merge, values replace)."""
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_overrides(out[key], value)
        else:
            out[key] = value
    return out


def load_preset(name_or_path: str | Path = "thesis", **overrides: Any) -> RigParams:
    """Load a built-in preset by name, or a user TOML file laid over a built-in one.

    A user file may hold any subset of the fields; it extends ``thesis`` unless it sets
    ``extends = "<name>"``. Keyword ``overrides`` are merged last (tables as dicts).

    Raises
    ------
    ConfigError
        One line naming the file, the field, the value and what was expected.

    Examples
    --------
    >>> rig = load_preset("thesis")
    >>> round(rig.joint.inertia_kg_m2, 5)
    0.05465
    >>> load_preset("thesis", joint={"load_mass_kg": 2.0}).joint.load_mass_kg
    2.0
    """
    text_name = str(name_or_path)
    path = Path(text_name)
    if text_name.endswith(".toml") or path.is_file():
        if not path.is_file():
            raise ConfigError(f"preset file {text_name!r} does not exist")
        try:
            user = tomllib.loads(path.read_text("utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{text_name}: not valid TOML: {exc}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{text_name}: not a UTF-8 text file") from None
        base_name = user.pop("extends", "thesis")
        if not isinstance(base_name, str):
            raise ConfigError(f"{text_name}: field 'extends' = {base_name!r} must be a preset name (string)")
        data = merge_overrides(_builtin_dict(base_name), user)
        if "name" not in user:
            data["name"] = path.stem
        source = text_name
    else:
        data = _builtin_dict(text_name)
        source = f"preset {text_name!r}"
    data = merge_overrides(data, overrides)
    try:
        return RigParams.model_validate(data)
    except ValidationError as exc:
        raise validation_error_to_config_error(exc, source) from None
