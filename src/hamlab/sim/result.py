"""The result of a closed-loop run: every signal, the metrics, tables and a figure.

Signals are SI with units in their names; ``to_pandas``/``to_csv`` add degree columns
for the angles, since that is what people read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from hamlab.control.signals import input_column
from hamlab.loop.interlocks import TripEvent
from hamlab.sim.metrics import TrackingMetrics, tracking_metrics

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SimulationResult:
    """Signals at every control sample t_k = k T, k = 0..n.

    ``input_command`` is what the controller asked for at t_k, ``input_applied`` what the
    saturated input held over [t_k, t_{k+1}), both in ``input_unit`` (N on the thesis
    plant: the force difference U; V on the twin: the actuator's driver voltage). The
    last sample's input is computed but never applied. ``stop_contact`` marks samples
    with the joint past a limit. ``extra`` holds plant-specific signals (the twin's
    pressures, rod position, ...), ``limits`` what tripped or was exceeded during the run.
    """

    time_s: FloatArray
    reference_rad: FloatArray
    reference_rate_rad_per_s: FloatArray
    reference_accel_rad_per_s2: FloatArray
    theta_rad: FloatArray
    omega_rad_per_s: FloatArray
    theta_measured_rad: FloatArray
    omega_measured_rad_per_s: FloatArray
    input_command: FloatArray
    input_applied: FloatArray
    stop_contact: npt.NDArray[np.bool_]
    transient_s: float
    input_unit: str = "N"
    extra: dict[str, FloatArray] = field(default_factory=dict)
    limits: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    #: The interlocks' trip (time, reason, values), or None; from then on the command
    #: written was the safe one (``tripped`` marks those samples).
    trip: TripEvent | None = None
    tripped: npt.NDArray[np.bool_] | None = None
    #: The plant's monitor statistics (true values: peak pressures, duty budget, ...).
    monitors: dict[str, float] = field(default_factory=dict)

    @property
    def metrics(self) -> TrackingMetrics:
        """Tracking metrics after ``transient_s`` (see :mod:`hamlab.sim.metrics`)."""
        return tracking_metrics(
            self.time_s,
            self.reference_rad,
            self.theta_rad,
            transient_s=self.transient_s,
            input_n=self.input_applied,
            stop_contact=self.stop_contact,
        )

    @property
    def error_rad(self) -> FloatArray:
        """Tracking error, reference − true angle."""
        return self.reference_rad - self.theta_rad

    @property
    def diverged(self) -> bool:
        return not bool(np.all(np.isfinite(self.theta_rad)))

    def signals(self) -> dict[str, FloatArray]:
        """All signals by column name, SI plus degree columns for the angles."""
        return {
            "time_s": self.time_s,
            "reference_rad": self.reference_rad,
            "reference_rate_rad_per_s": self.reference_rate_rad_per_s,
            "reference_accel_rad_per_s2": self.reference_accel_rad_per_s2,
            "theta_rad": self.theta_rad,
            "omega_rad_per_s": self.omega_rad_per_s,
            "theta_measured_rad": self.theta_measured_rad,
            "omega_measured_rad_per_s": self.omega_measured_rad_per_s,
            input_column("command", self.input_unit): self.input_command,
            input_column("applied", self.input_unit): self.input_applied,
            "stop_contact": self.stop_contact.astype(np.int8),
            **({"tripped": self.tripped.astype(np.int8)} if self.tripped is not None else {}),
            **self.extra,
            "reference_deg": np.degrees(self.reference_rad),
            "theta_deg": np.degrees(self.theta_rad),
            "error_deg": np.degrees(self.error_rad),
        }

    def to_pandas(self) -> pd.DataFrame:
        """The signals as a DataFrame indexed by sample."""
        import pandas as pd

        return pd.DataFrame(self.signals())

    def to_csv(self, path: str | Path) -> Path:
        """Write the signals to CSV, with the run's description as ``#`` comment lines."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        header = "".join(f"# {k}: {v}\n" for k, v in self.info.items())
        text = _csv_text(self.signals())
        with p.open("w", encoding="utf-8", newline="") as fh:
            fh.write(header)
            if text is None:
                self.to_pandas().to_csv(fh, index=False, float_format="%.10g")
            else:
                fh.write(text)
        return p

    def summary(self) -> dict[str, Any]:
        """Metrics and run description, JSON-ready."""
        return {
            **self.metrics.to_dict(),
            "input_unit": self.input_unit,
            **self.info,
            **({"limits": self.limits} if self.limits else {}),
            "trip": None if self.trip is None else self.trip.to_dict(),
        }

    def plot(self, path: str | Path | None = None, *, title: str | None = None) -> Figure:
        """Angle vs reference, tracking error and input, on a shared time axis.

        Writes a PNG when ``path`` is given. Returns the figure.
        """
        from hamlab.sim.plotting import plot_result

        return plot_result(self, path=path, title=title)


def _csv_text(signals: dict[str, npt.NDArray[Any]]) -> str | None:
    """The CSV that ``pd.DataFrame(signals).to_csv(index=False, float_format="%.10g")``
    writes, byte for byte, or None for a column type it does not handle.

    pandas formats every float through a Python call per value (seconds for a minute's
    run at 1 kHz); here each row is one ``%`` of a row format, several times faster.
    Floats print as ``%.10g``, NaN as an empty field (pandas' ``na_rep``), integers as
    ``%d`` and booleans as ``str`` does.
    """
    import csv
    import io
    import os

    arrays = [np.asarray(v) for v in signals.values()]
    if any(a.ndim != 1 or a.dtype.kind not in "fiub" for a in arrays) or len({a.size for a in arrays}) > 1:
        return None
    codes, lists = [], []
    for a in arrays:
        values = a.tolist()
        if a.dtype.kind == "f" and np.isnan(a).any():  # a column with gaps: formatted cell by cell
            codes.append("%s")
            values = ["" if v != v else f"{v:.10g}" for v in values]
        else:
            codes.append("%.10g" if a.dtype.kind == "f" else "%s" if a.dtype.kind == "b" else "%d")
        lists.append(values)
    row_format = ",".join(codes) + os.linesep
    head = io.StringIO()
    csv.writer(head, lineterminator=os.linesep).writerow(signals.keys())
    return head.getvalue() + "".join([row_format % row for row in zip(*lists, strict=True)])
