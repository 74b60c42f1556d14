"""Tracking metrics, in degrees at the edge.

The tracking error is reference − true joint angle. The metrics window runs from
``transient_s`` to the end, so the start-up transient does not count; the thesis preset
sets 5 s (five and a half time constants of the thesis law's slow pole at N = 10). The
percentage normalises the maximum error by the reference's range (max − min over the
whole run), as the thesis does when it compares with other papers (1.77° over a 40°
range is 4.4 %).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from hamlab.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackingMetrics:
    max_error_deg: float
    rms_error_deg: float
    max_error_pct_of_range: float | None
    reference_range_deg: float
    window_start_s: float
    window_end_s: float
    max_abs_input: float
    stop_contact_s: float

    def to_dict(self) -> dict[str, float | None]:
        return asdict(self)


def tracking_metrics(
    time_s: FloatArray,
    reference_rad: FloatArray,
    angle_rad: FloatArray,
    *,
    transient_s: float,
    input_n: FloatArray | None = None,
    stop_contact: npt.NDArray[np.bool_] | None = None,
) -> TrackingMetrics:
    """Max and RMS error (°) and max error as % of the reference's range, after ``transient_s``."""
    t = np.asarray(time_s, dtype=float)
    if not 0 <= transient_s < t[-1]:
        raise ConfigError(f"transient_s = {transient_s!r} must lie in [0, {t[-1]:g}) s, the run's duration")
    window = t >= transient_s - 1e-12
    err = np.asarray(reference_rad, dtype=float)[window] - np.asarray(angle_rad, dtype=float)[window]
    if not np.all(np.isfinite(err)):
        max_err = rms = math.inf
    else:
        max_err = float(np.degrees(np.max(np.abs(err))))
        rms = float(np.degrees(np.sqrt(np.mean(err**2))))
    ref = np.asarray(reference_rad, dtype=float)
    rng = float(np.degrees(np.max(ref) - np.min(ref)))
    pct = 100.0 * max_err / rng if rng > 0 and math.isfinite(max_err) else None
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    u_max = float(np.max(np.abs(input_n[:-1]))) if input_n is not None and input_n.size > 1 else 0.0
    contact = float(np.count_nonzero(stop_contact)) * dt if stop_contact is not None else 0.0
    return TrackingMetrics(
        max_error_deg=max_err,
        rms_error_deg=rms,
        max_error_pct_of_range=pct,
        reference_range_deg=rng,
        window_start_s=float(t[window][0]),
        window_end_s=float(t[-1]),
        max_abs_input=u_max,
        stop_contact_s=contact,
    )
