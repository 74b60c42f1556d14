"""Argument checks shared by the public identification functions, the warning class, and a
guard that keeps native (LAPACK/BLAS) messages off stdout.

Every public entry point converts its array arguments here, so a string or a ragged list
gives one :class:`~hamlab.errors.DataError` naming the argument instead of NumPy's
``could not convert string to float``.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

from hamlab.errors import ConfigError, DataError

FloatArray = npt.NDArray[np.float64]


class IdentificationWarning(UserWarning):
    """A fit finished, but its result deserves a second look (a pole beyond Nyquist, an
    undetermined coefficient, a diverging free run). The CLI prints these as
    ``hamlab: warning: ...`` and lists them in its JSON ``warnings``."""


def as_vector(value: object, name: str) -> FloatArray:
    """``value`` as a 1-D float array, or a DataError naming ``name``."""
    if isinstance(value, str | bytes):
        raise DataError(f"{name} = {value!r}: expected a sequence of numbers, not a string")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name}: expected a sequence of numbers ({exc})") from None
    return np.ascontiguousarray(arr.reshape(-1))


def as_positive(value: object, name: str) -> float:
    """``value`` as a finite float > 0, or a ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ConfigError(f"{name} = {value!r}: expected a number > 0")
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{name} = {value!r} must be a finite number > 0")
    return v


def as_choice(value: object, name: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ConfigError(f"{name} = {value!r}: expected one of {', '.join(map(repr, choices))}")
    return str(value)


@contextlib.contextmanager
def native_stdout_to_stderr() -> Iterator[None]:
    """Redirect file descriptor 1 while native code runs; what it printed goes to stderr.

    LAPACK's ``xerbla`` and OpenBLAS print straight to the C-level stdout, which would
    corrupt ``--json`` output. Python's own stdout is flushed first and restored after, so
    only native writes are diverted; they are re-emitted on stderr, prefixed.
    """
    sys.stdout.flush()
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real descriptor (e.g. a StringIO)
        yield
        return
    saved = os.dup(fd)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), fd)
        try:
            yield
        finally:
            _flush_c_stdio()
            os.dup2(saved, fd)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace").strip()
            for line in text.splitlines():
                if line.strip():
                    print(f"hamlab: native library: {line.strip()}", file=sys.stderr)


def _flush_c_stdio() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no libc (e.g. Windows)
        pass
