"""Crash-safe run directories for rig runs (after bluesky's event model).

A run directory holds, written as the run goes:

* ``config.json`` — the *start document*, written before the first sample: the rig
  (backend, rig file), the preset, the controller, the protocol, the descriptor (each
  signal's unit), who ran it and why;
* ``signals.csv`` — one row per sample, appended by a writer thread and flushed (and
  fsync'ed) at least every ``flush_interval_s`` (100 ms), so ``kill -9`` loses at most one
  interval; the loop hands rows over through a queue and never waits on the disk;
* ``events.jsonl`` — trips, warnings and operator actions, one JSON object per line,
  flushed at once;
* ``metrics.json``, ``timing.json`` and ``stop.json`` — the *stop document* (how and why
  the run ended, ``"completed": true``), written at the end. A run without
  ``stop.json`` is visibly a crashed run, and every file it has is still readable by
  pandas (complete rows only: a half-written last line is never flushed).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

from hamlab.control.signals import input_column
from hamlab.errors import ConfigError

#: The record's columns by position (each row the loop logs is a tuple in this order).
#: ``command`` is the law's command, ``written`` what the backend wrote (what went out);
#: in ``signals.csv`` both are named with the input's unit, as the simulation's records
#: name them (:func:`record_columns`). SI; the units are in the names.
COLUMNS = (
    "time_s",
    "lateness_s",
    "read_s",
    "compute_s",
    "write_s",
    "reference_rad",
    "reference_rate_rad_per_s",
    "theta_measured_rad",
    "omega_measured_rad_per_s",
    "rod_position_m",
    "biceps_pressure_pa",
    "triceps_pressure_pa",
    "command",
    "written",
    "tripped",
    "missed",
)


def record_columns(input_unit: str) -> tuple[str, ...]:
    """``signals.csv``'s header for a rig whose input is in ``input_unit``: :data:`COLUMNS`
    with the command and the written input named with their unit (one schema with the
    simulation's ``input_command_<unit>`` / ``input_applied_<unit>``)."""
    names = {"command": input_column("command", input_unit), "written": input_column("applied", input_unit)}
    return tuple(names.get(c, c) for c in COLUMNS)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item"):
        return _jsonable(obj.item())
    return obj


class RunRecorder:
    """Writes one rig run's directory (see the module docstring); a context manager."""

    def __init__(
        self,
        directory: str | Path,
        start: dict[str, Any],
        *,
        input_unit: str,
        flush_interval_s: float = 0.1,
    ) -> None:
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(
                f"--out {str(self.directory)!r} cannot be a run directory: {exc.strerror}"
            ) from None
        if (self.directory / "config.json").exists():
            raise ConfigError(
                f"--out {str(self.directory)!r} already holds a run (config.json): recorded data is "
                "never overwritten; choose another directory"
            )
        self.flush_interval_s = float(flush_interval_s)
        self._write_json("config.json", {"kind": "rig-run", "started_unix_s": time.time(), **start})
        self._signals = (self.directory / "signals.csv").open("w", encoding="utf-8", newline="")
        self.columns = record_columns(input_unit)
        self._signals.write(",".join(self.columns) + "\n")
        self._signals.flush()
        self._events = (self.directory / "events.jsonl").open("a", encoding="utf-8")
        self._queue: queue.SimpleQueue[tuple[float, ...] | None] = queue.SimpleQueue()
        self.rows_logged = 0
        self._writer = threading.Thread(target=self._drain, name="hamlab-recorder", daemon=True)
        self._writer.start()
        self._closed = False
        self._lock = threading.Lock()

    def _write_json(self, name: str, data: dict[str, Any]) -> None:
        tmp = self.directory / f".{name}.tmp"
        tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n", "utf-8")
        os.replace(tmp, self.directory / name)  # atomic: a reader sees the old file or the new

    def row(self, values: tuple[float, ...]) -> None:
        """Hand one row to the writer thread (never blocks)."""
        self._queue.put(values)

    def event(self, kind: str, t_s: float, **data: Any) -> None:
        """Append an event (a trip, a warning, an operator action) and flush it at once."""
        line = json.dumps(_jsonable({"event": kind, "t_s": t_s, "unix_s": time.time(), **data}))
        with self._lock:
            if not self._events.closed:
                self._events.write(line + "\n")
                self._events.flush()

    def _drain(self) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        last = time.monotonic()
        done = False
        while not done:
            try:
                item = self._queue.get(timeout=self.flush_interval_s / 2)
            except queue.Empty:
                item = ()
            if item is None:
                done = True
            elif item:
                w.writerow(["" if isinstance(v, float) and math.isnan(v) else repr(v) for v in item])
                self.rows_logged += 1
            now = time.monotonic()
            if done or now - last >= self.flush_interval_s:
                self._signals.write(buf.getvalue())
                buf.seek(0)
                buf.truncate()
                self._signals.flush()
                os.fsync(self._signals.fileno())
                last = now

    def finish(self, *, metrics: dict[str, Any], timing: dict[str, Any], stop: dict[str, Any]) -> None:
        """Flush everything and write the stop document (the run completed)."""
        self.close()
        self._write_json("metrics.json", metrics)
        self._write_json("timing.json", timing)
        self._write_json("stop.json", {"completed": True, "stopped_unix_s": time.time(), **stop})

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._writer.join(timeout=10.0)
        self._signals.close()
        with self._lock:
            self._events.close()

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
