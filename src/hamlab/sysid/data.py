"""Reading recorded data, with one clear error for each way a file can be wrong.

Schemas (CSV, header row first; lines starting with ``#`` are comments anywhere):

* **time series**: ``time_s`` plus named signal columns, uniformly sampled. Angle columns
  are in degrees when named ``*_deg`` and converted to radians by :meth:`TimeSeries.si`.
* **force map** (static muscle characterisation): ``pressure_pa,length_m,force_n``.
* **hanging steady states**: ``mass_kg,pressure_pa,displacement_m,phase``, phase
  ``inflation`` or ``deflation``; displacement from the fully deflated length, up.
* **hanging transients**: ``test,time_s,displacement_m,mass_kg,pressure_pa,phase``: one
  or more tests, each uniformly sampled, told apart by ``test``.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from hamlab.errors import DataError

FloatArray = npt.NDArray[np.float64]

#: Sampling is uniform if every step is within this fraction of the median step.
UNIFORM_TOLERANCE = 1e-3


def read_table(path: str | Path, required: list[str], *, min_rows: int = 2) -> dict[str, np.ndarray]:
    """Read a CSV with the ``required`` columns (others are kept); numeric unless noted."""
    import pandas as pd

    p = Path(path)
    if not p.is_file():
        raise DataError(f"data file {str(p)!r} does not exist")
    try:
        frame = pd.read_csv(p, comment="#", skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: not a readable CSV file ({str(exc).strip()})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    cols = list(frame.columns)
    for name in required:
        if name not in cols:
            close = difflib.get_close_matches(name, cols, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise DataError(f"{p}: missing column {name!r} (found: {', '.join(cols)}){hint}")
    if len(frame) < min_rows:
        raise DataError(f"{p}: {len(frame)} data rows; at least {min_rows} are needed")
    out: dict[str, np.ndarray] = {}
    for name in cols:
        if name in ("phase",):
            values = frame[name].astype(str).str.strip().str.lower().to_numpy()
            bad = ~np.isin(values, ["inflation", "deflation"])
            if bad.any():
                row = int(np.argmax(bad))
                raise DataError(
                    f"{p}: row {row + 1}, column 'phase' = {values[row]!r}: expected "
                    "'inflation' or 'deflation'"
                )
            out[name] = values
            continue
        numeric = pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=float)
        if name in required or name == "time_s":
            bad = ~np.isfinite(numeric)
            if bad.any():
                row = int(np.argmax(bad))
                raise DataError(
                    f"{p}: row {row + 1}, column {name!r} = {frame[name].iloc[row]!r}: "
                    "not a finite number (NaN, empty or text)"
                )
        out[name] = numeric
    return out


def check_uniform_time(t: FloatArray, source: str) -> float:
    """The sample period of a strictly increasing, uniformly sampled time column."""
    steps = np.diff(t)
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0))
        raise DataError(
            f"{source}: time_s must increase strictly, but row {row + 2} ({t[row + 1]!r}) follows {t[row]!r}"
        )
    dt = float(np.median(steps))
    off = np.abs(steps - dt) > UNIFORM_TOLERANCE * dt
    if off.any():
        row = int(np.argmax(off))
        raise DataError(
            f"{source}: time_s is not uniformly sampled: step {steps[row]:.6g} s before row "
            f"{row + 2}, against a median of {dt:.6g} s (resample the data first)"
        )
    return dt


@dataclass(frozen=True)
class TimeSeries:
    """A uniformly sampled recording."""

    time_s: FloatArray
    signals: dict[str, FloatArray]
    sample_period_s: float
    source: str = "data"

    def __getitem__(self, name: str) -> FloatArray:
        if name not in self.signals:
            close = difflib.get_close_matches(name, list(self.signals), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise DataError(f"{self.source}: no column {name!r} (columns: {', '.join(self.signals)}){hint}")
        return self.signals[name]

    def si(self, name: str) -> FloatArray:
        """A column in SI: ``*_deg`` columns come back in radians."""
        values = self[name]
        return np.deg2rad(values) if name.endswith("_deg") else values


def read_timeseries(path: str | Path, columns: list[str], *, min_samples: int = 10) -> TimeSeries:
    """Read ``time_s`` and the named columns of a uniformly sampled recording."""
    table = read_table(path, ["time_s", *columns], min_rows=min_samples)
    dt = check_uniform_time(table["time_s"], str(path))
    return TimeSeries(
        time_s=table["time_s"],
        signals={k: v for k, v in table.items() if k != "time_s" and v.dtype.kind == "f"},
        sample_period_s=dt,
        source=str(path),
    )


def read_force_map(path: str | Path) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(pressure_pa, length_m, force_n) of a static characterisation."""
    t = read_table(path, ["pressure_pa", "length_m", "force_n"], min_rows=5)
    if np.any(t["length_m"] <= 0):
        row = int(np.argmax(t["length_m"] <= 0))
        raise DataError(f"{path}: row {row + 1}: length_m = {t['length_m'][row]!r} must be > 0")
    return t["pressure_pa"], t["length_m"], t["force_n"]


def check_finite_positive(value: float, name: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise DataError(f"{name} = {value!r} must be a finite number > 0")
    return value
