"""Running protocols, saving every run to its own directory, and repeating a run from it.

A run directory holds ``signals.csv`` (every signal), ``metrics.json`` and
``config.json``: the protocol, the controller and plant names, the seed and the complete
rig parameters. ``rerun(dir)`` rebuilds exactly that run from ``config.json``.

Metrics beyond :mod:`hamlab.sim.metrics`:

* ``settling_time_s``: the first time after which the tracking error stays within 5 % of
  the reference's range for the rest of the run (None if it never does);
* ``control_effort``: mean |input| over the metrics window, in the plant's input unit;
  ``force_effort_n``: mean |U| (the muscles' force difference) over the window;
* ``peak_pressure_pa``: the highest line pressure (twin only).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hamlab.control.registry import make_controller
from hamlab.errors import ConfigError
from hamlab.experiments.protocols import Protocol, load_protocol
from hamlab.params.models import RigParams, validation_error_to_config_error
from hamlab.params.presets import load_preset
from hamlab.plant import ThesisPlant, TwinPlant
from hamlab.sim.result import SimulationResult
from hamlab.sim.simulator import LimitWarning, simulate

SETTLING_BAND = 0.05


def make_plant(kind: str, rig: RigParams) -> ThesisPlant | TwinPlant:
    if kind == "thesis":
        return ThesisPlant(rig)
    if kind == "twin":
        return TwinPlant(rig)
    raise ConfigError(f"plant {kind!r} is unknown; expected 'thesis' or 'twin'")


def experiment_metrics(res: SimulationResult) -> dict[str, Any]:
    """The tracking metrics plus settling time, effort and peak pressure."""
    m: dict[str, Any] = dict(res.metrics.to_dict())
    err = np.abs(res.error_rad)
    band = SETTLING_BAND * math.radians(m["reference_range_deg"]) if m["reference_range_deg"] > 0 else 1e-3
    outside = np.nonzero(err > band)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] == err.size - 1:
        settling = None
    else:
        settling = float(res.time_s[outside[-1] + 1])
    window = res.time_s >= res.transient_s - 1e-12
    window[-1] = False  # the last sample's input is never applied
    force = res.extra.get("u_force_n", res.input_applied)
    m.update(
        settling_time_s=settling,
        control_effort=float(np.mean(np.abs(res.input_applied[window]))),
        input_unit=res.input_unit,
        force_effort_n=float(np.mean(np.abs(force[window]))),
        peak_pressure_pa=(
            float(max(res.limits["max_biceps_pressure_pa"], res.limits["max_triceps_pressure_pa"]))
            if res.limits
            else None
        ),
        limits_tripped=list(res.limits.get("tripped", [])),
    )
    return m


@dataclass
class RunRecord:
    label: str
    controller: str
    plant: str
    result: SimulationResult
    metrics: dict[str, Any]
    config: dict[str, Any] = field(repr=False)
    directory: Path | None = None


def run_protocol(
    protocol: Protocol | str,
    controller: str,
    plant: str = "twin",
    *,
    rig: RigParams | None = None,
    seed: int = 0,
    out: Path | None = None,
) -> list[RunRecord]:
    """Run every run of ``protocol`` with ``controller`` on ``plant``; save to ``out``/label."""
    proto = load_protocol(protocol) if isinstance(protocol, str | Path) else protocol
    rig = rig if rig is not None else load_preset("thesis")
    records = []
    for label, reference in proto.runs():
        ctrl = make_controller(controller, rig, plant)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LimitWarning)  # limits are reported in the metrics
            res = simulate(
                make_plant(plant, rig),
                ctrl,
                reference,
                duration_s=proto.duration_s,
                transient_s=proto.transient_s,
                seed=seed,
            )
        config = {
            "hamlab_run": 1,
            "label": label,
            "protocol": proto.model_dump(),
            "controller": controller,
            "plant": plant,
            "seed": seed,
            "rig": rig.model_dump(),
        }
        rec = RunRecord(label, controller, plant, res, experiment_metrics(res), config)
        if out is not None:
            rec.directory = save_run(rec, Path(out) / f"{label}__{controller}__{plant}")
        records.append(rec)
    return records


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def save_run(rec: RunRecord, directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    rec.result.to_csv(directory / "signals.csv")
    (directory / "metrics.json").write_text(json.dumps(_json_safe(rec.metrics), indent=2) + "\n", "utf-8")
    (directory / "config.json").write_text(json.dumps(_json_safe(rec.config), indent=2) + "\n", "utf-8")
    return directory


def rerun(directory: str | Path) -> RunRecord:
    """Repeat the run saved in ``directory`` from its ``config.json`` (nothing else read)."""
    from pydantic import ValidationError

    d = Path(directory)
    cfg_path = d / "config.json"
    if not cfg_path.is_file():
        raise ConfigError(f"{str(d)!r} is not a run directory (no config.json)")
    try:
        cfg = json.loads(cfg_path.read_text("utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{cfg_path}: not valid JSON ({exc})") from None
    if not isinstance(cfg, dict) or cfg.get("hamlab_run") != 1:
        raise ConfigError(f"{cfg_path}: not a hamlab run configuration")
    try:
        rig = RigParams.model_validate(cfg["rig"])
        proto = Protocol.model_validate(cfg["protocol"])
    except ValidationError as exc:
        raise validation_error_to_config_error(exc, str(cfg_path)) from None
    except KeyError as exc:
        raise ConfigError(f"{cfg_path}: missing {exc}") from None
    for rec in run_protocol(proto, cfg["controller"], cfg["plant"], rig=rig, seed=cfg["seed"]):
        if rec.label == cfg["label"]:
            return rec
    raise ConfigError(f"{cfg_path}: run {cfg['label']!r} is not part of its protocol")
