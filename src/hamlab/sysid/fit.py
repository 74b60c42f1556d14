"""Goodness of fit, exactly as MATLAB reports it.

* ``fit_percent``: MATLAB's ``compare`` figure, 100 · (1 − ‖y − ŷ‖₂ / ‖y − mean(y)‖₂).
* ``nrmse``: ‖y − ŷ‖₂ / ‖y − mean(y)‖₂ (``goodnessOfFit(..., 'NRMSE')``); fit = 100 (1 − nrmse).
* ``r2``: the coefficient of determination, 1 − ‖y − ŷ‖₂² / ‖y − mean(y)‖₂². Not the fit.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hamlab.errors import DataError
from hamlab.sysid._checks import as_vector


def _pair(y: npt.ArrayLike, y_hat: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    a = as_vector(y, "y")
    b = as_vector(y_hat, "y_hat")
    if a.shape != b.shape:
        raise DataError(f"measured and simulated outputs differ in length ({a.size} vs {b.size})")
    if a.size < 2 or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise DataError("outputs must hold at least 2 finite samples")
    if np.ptp(a) == 0:
        raise DataError("the measured output is constant: fit is undefined")
    return a, b


def nrmse(y: npt.ArrayLike, y_hat: npt.ArrayLike) -> float:
    """‖y − ŷ‖ / ‖y − mean(y)‖."""
    a, b = _pair(y, y_hat)
    return float(np.linalg.norm(a - b) / np.linalg.norm(a - a.mean()))


def fit_percent(y: npt.ArrayLike, y_hat: npt.ArrayLike) -> float:
    """MATLAB ``compare`` fit: 100 (1 − NRMSE).

    Examples
    --------
    >>> fit_percent([0.0, 1.0, 2.0], [0.0, 1.0, 2.0])
    100.0
    >>> round(fit_percent([0.0, 1.0, 2.0], [0.0, 1.0, 1.0]), 2)
    29.29
    """
    return 100.0 * (1.0 - nrmse(y, y_hat))


def r2(y: npt.ArrayLike, y_hat: npt.ArrayLike) -> float:
    """Coefficient of determination 1 − SSE/SST."""
    return 1.0 - nrmse(y, y_hat) ** 2
