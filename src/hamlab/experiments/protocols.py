"""Experiment protocols as data: a reference, a duration and a metrics window, in TOML.

Built-in protocols (``hamlab protocols`` lists them): ``step``, ``sine-0.1hz`` and
``sine-0.2hz`` (the thesis's Figs. 5.6–5.8), ``sweep`` (0.05 to 1 Hz, one run per
frequency), ``square``, ``chirp`` and ``prbs``. A user protocol is a TOML file with the
same fields; angles are in degrees there, as in every file a person writes.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal, Self

from pydantic import Field, ValidationError, model_validator

from hamlab.errors import ConfigError
from hamlab.params.base import _Params
from hamlab.params.models import validation_error_to_config_error
from hamlab.sim.references import Chirp, Prbs, Reference, Sine, Square, Step

_NEEDS = {
    "step": ("amplitude_deg",),
    "sine": ("frequency_hz", "amplitude_deg"),
    "square": ("frequency_hz", "low_deg", "high_deg"),
    "chirp": ("f0_hz", "f1_hz", "sweep_s", "amplitude_deg"),
    "prbs": ("amplitude_deg", "hold_s"),
}


class ReferenceSpec(_Params):
    """One reference; which fields are needed depends on ``kind``."""

    kind: Literal["step", "sine", "square", "chirp", "prbs"]
    amplitude_deg: float | None = None
    offset_deg: float = 0.0
    frequency_hz: float | None = Field(default=None, gt=0.0)
    step_time_s: float = Field(default=1.0, ge=0.0)
    rise_time_s: float = Field(default=0.0, ge=0.0)
    low_deg: float | None = None
    high_deg: float | None = None
    transition_s: float = Field(default=0.5, gt=0.0)
    f0_hz: float | None = Field(default=None, gt=0.0)
    f1_hz: float | None = Field(default=None, gt=0.0)
    sweep_s: float | None = Field(default=None, gt=0.0)
    hold_s: float | None = Field(default=None, gt=0.0)
    seed: int = 0

    @model_validator(mode="after")
    def _complete(self) -> Self:
        missing = [f for f in _NEEDS[self.kind] if getattr(self, f) is None]
        if missing:
            raise ValueError(f"a {self.kind} reference needs {', '.join(missing)}")
        return self

    def build(self, duration_s: float, frequency_hz: float | None = None) -> Reference:
        off = math.radians(self.offset_deg)
        amp = math.radians(self.amplitude_deg) if self.amplitude_deg is not None else 0.0
        if self.kind == "step":
            return Step(amp, self.step_time_s, off, self.rise_time_s)
        if self.kind == "sine":
            return Sine(frequency_hz or self.frequency_hz or 0.0, amp, off)
        if self.kind == "square":
            return Square(
                frequency_hz or self.frequency_hz or 0.0,
                math.radians(self.low_deg or 0.0),
                math.radians(self.high_deg or 0.0),
                transition_s=self.transition_s,
                duration_s=duration_s + 1.0,
            )
        if self.kind == "chirp":
            return Chirp(self.f0_hz or 0.0, self.f1_hz or 0.0, self.sweep_s or 0.0, amp, off)
        return Prbs(
            amp,
            self.hold_s or 0.0,
            offset_rad=off,
            seed=self.seed,
            transition_s=self.transition_s,
            duration_s=duration_s + 1.0,
        )


class Protocol(_Params):
    """An experiment: reference, duration, metrics window; ``frequencies_hz`` makes a sweep."""

    name: str
    description: str = ""
    duration_s: float = Field(gt=0.0)
    transient_s: float = Field(ge=0.0)
    reference: ReferenceSpec
    frequencies_hz: list[float] | None = None

    @model_validator(mode="after")
    def _window(self) -> Self:
        if self.transient_s >= self.duration_s:
            raise ValueError(f"transient_s ({self.transient_s}) must be < duration_s ({self.duration_s})")
        if self.frequencies_hz is not None:
            if self.reference.kind not in ("sine", "square"):
                raise ValueError("frequencies_hz (a sweep) needs a sine or square reference")
            if not self.frequencies_hz or any(f <= 0 or not math.isfinite(f) for f in self.frequencies_hz):
                raise ValueError("frequencies_hz must be a non-empty list of frequencies > 0")
        return self

    def runs(self) -> list[tuple[str, Reference]]:
        """(label, reference) of each run: one, or one per sweep frequency."""
        if self.frequencies_hz is None:
            return [(self.name, self.reference.build(self.duration_s))]
        return [
            (f"{self.name}-{f:g}hz", self.reference.build(self.duration_s, f)) for f in self.frequencies_hz
        ]


def available_protocols() -> list[str]:
    folder = resources.files("hamlab.experiments") / "protocols"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_protocol(name_or_path: str | Path) -> Protocol:
    """A built-in protocol by name, or a TOML file."""
    text_name = str(name_or_path)
    path = Path(text_name)
    if text_name.endswith(".toml") or path.is_file():
        if not path.is_file():
            raise ConfigError(f"protocol file {text_name!r} does not exist")
        source, text = text_name, path.read_text("utf-8")
    elif text_name in available_protocols():
        source = f"protocol {text_name!r}"
        text = (resources.files("hamlab.experiments") / "protocols" / f"{text_name}.toml").read_text("utf-8")
    else:
        raise ConfigError(
            f"protocol {text_name!r} is neither built in ({', '.join(available_protocols())}) "
            "nor a .toml file"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    try:
        return Protocol.model_validate(data)
    except ValidationError as exc:
        raise validation_error_to_config_error(exc, source) from None
