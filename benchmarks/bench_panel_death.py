"""How soon the panel shows a run as tripped after its loop's process is killed (issue 21,
item 7: within 2 control periods + 5 ms).

A panel on the simulated twin at 200 Hz, its loop in a process of its own (``hamlab
panel``'s default), runs a sine; the loop's process is killed with SIGKILL, and the time
until the panel's state says ``tripped`` is taken (polled every 0.5 ms), then the time
until the run is over (the panel makes the rig safe from its own process, which makes and
configures a fresh rig). The kernel closes a killed process's pipe only once its memory
is freed, so the pipe alone would say it 0.1-0.3 s late; the panel also reads the
process's state (``PF_EXITING``) when its rows pause.

Usage: ``python benchmarks/bench_panel_death.py [--trials N] [--json]``
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hamlab import load_preset
from hamlab.panel.state import Panel
from hamlab.rig.runner import RunnerSettings
from hamlab.rig.simulated import SimulatedRig

RATE_HZ = 200.0


def _wait(cond: Any, timeout_s: float, poll_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > t_end:
            raise TimeoutError("the panel did not get there in time")
        time.sleep(poll_s)


def measure(trials: int) -> dict[str, Any]:
    rig = load_preset("thesis")
    calm = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)
    shown_ms: list[float] = []
    over_ms: list[float] = []
    with tempfile.TemporaryDirectory() as d:
        factory = functools.partial(
            SimulatedRig, rig, plant="twin", rate_hz=RATE_HZ, watchdog_s=0.5, linger_s=0.0
        )
        panel = Panel(factory, Path(d) / "runs", settings=calm, loop="process")
        try:
            for _ in range(trials):
                panel.start(
                    "bench", {"reference": {"kind": "sine", "amplitude_deg": 10, "frequency_hz": 0.5}}
                )
                _wait(lambda: panel.session is not None and len(panel.session.rows) >= 100, 60.0, 0.01)
                pid = panel.snapshot("bench")["loop"]["pid"]
                t_kill = time.monotonic()
                os.kill(pid, signal.SIGKILL)
                _wait(lambda: panel.state == "tripped", 10.0, 0.0005)
                shown_ms.append(1e3 * (time.monotonic() - t_kill))
                _wait(lambda: not panel.running, 60.0, 0.005)
                over_ms.append(1e3 * (time.monotonic() - t_kill))
                panel.reset("bench")
        finally:
            panel.close()
    shown = np.asarray(shown_ms)
    return {
        "rate_hz": RATE_HZ,
        "trials": trials,
        "target_ms": 2e3 / RATE_HZ + 5.0,
        "tripped_shown_p50_ms": float(np.percentile(shown, 50)),
        "tripped_shown_p99_ms": float(np.percentile(shown, 99)),
        "tripped_shown_max_ms": float(shown.max()),
        "run_over_p50_ms": float(np.percentile(over_ms, 50)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10, help="kills to time [10]")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    out = measure(args.trials)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.1f}" if isinstance(v, float) else f"{k}: {v}")


if __name__ == "__main__":
    main()
