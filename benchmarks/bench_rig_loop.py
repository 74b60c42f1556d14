"""Timing of the real-time loop on the simulated rig (issue 9).

The case: 10 s on the simulated rig (the thesis model in wall-clock time) under the
thesis backstepping law, at 1 kHz and at 500 Hz, recording to a run directory as a rig
run does. Reported per rate: lateness p50/p99/max (ms), missed deadlines, and the
loop's compute time p99 (ms: estimate, interlocks, law). The baseline, in the same run,
is the bare clock: the same absolute-deadline loop doing nothing, whose lateness is what
the OS and the spin give; the ratio says what the loop's own work adds.

Usage: ``python benchmarks/bench_rig_loop.py [--json] [--duration S] [--realtime]``
(``--realtime`` adds runs with SCHED_FIFO and locked memory, as ``hamlab rig run --realtime``).
Targets on a 2-core machine: p99 lateness <= 0.3 ms, no missed deadline at 500 Hz.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hamlab import load_preset
from hamlab.control import Backstepping
from hamlab.rig.runner import RigSession, RunnerSettings, WallClock
from hamlab.rig.simulated import SimulatedRig
from hamlab.sim import Sine


def bare_clock(rate_hz: float, duration_s: float) -> dict[str, float]:
    clock = WallClock(1.0 / rate_hz, duration_s)
    for _ in clock:
        pass
    late = np.asarray(clock.lateness_s) * 1e3
    return {"lateness_p99_ms": float(np.percentile(late, 99)), "missed_deadlines": clock.missed_total}


def rig_run(rate_hz: float, duration_s: float, realtime: bool = False) -> dict[str, Any]:
    rig = load_preset("thesis")
    sim = SimulatedRig(rig, plant="thesis", rate_hz=rate_hz)
    ctrl = Backstepping.from_params(rig)
    with tempfile.TemporaryDirectory() as d, sim:
        res = RigSession(
            sim,
            ctrl,
            Sine(0.1, math.radians(20.0)),
            duration_s=duration_s,
            out=Path(d) / "run",
            settings=RunnerSettings(realtime_priority=realtime),
        ).run()
    t = res.timing
    return {
        "lateness_p50_ms": t["lateness_p50_ms"],
        "lateness_p99_ms": t["lateness_p99_ms"],
        "lateness_max_ms": t["lateness_max_ms"],
        "missed_deadlines": t["missed_deadlines"],
        "compute_p99_ms": t["compute_p99_ms"],
        "max_error_deg": res.metrics["max_error_deg"],
        "trip": None if res.trip is None else res.trip.message(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    ap.add_argument("--realtime", action="store_true", help="also run with SCHED_FIFO and locked memory")
    args = ap.parse_args()
    out: dict[str, Any] = {}
    for rate in (1000.0, 500.0):
        key = f"{rate:g}hz"
        base = bare_clock(rate, min(args.duration, 3.0))
        run = rig_run(rate, args.duration)
        run["bare_clock_lateness_p99_ms"] = base["lateness_p99_ms"]
        run["lateness_p99_over_bare_clock"] = (
            run["lateness_p99_ms"] / base["lateness_p99_ms"] if base["lateness_p99_ms"] > 0 else None
        )
        out[key] = run
    if args.realtime:  # SCHED_FIFO where the OS allows (root, or CAP_SYS_NICE): the sleep's wake-ups
        for rate in (1000.0, 500.0):
            out[f"{rate:g}hz_realtime"] = rig_run(rate, args.duration, realtime=True)
    # The keys, for the 1 kHz run.
    out.update({k: out["1000hz"][k] for k in ("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms",
                                               "missed_deadlines", "compute_p99_ms")})  # fmt: skip
    if args.json:
        print(json.dumps(out))
        return
    for key in [k for k in out if k.endswith("hz") or k.endswith("realtime")]:
        r = out[key]
        print(
            f"{key:>7}: lateness p50 {r['lateness_p50_ms']:.4f} ms, p99 {r['lateness_p99_ms']:.4f} ms, "
            f"max {r['lateness_max_ms']:.3f} ms; {r['missed_deadlines']} missed; compute p99 "
            f"{r['compute_p99_ms']:.3f} ms"
            + (
                f"; bare clock p99 {r['bare_clock_lateness_p99_ms']:.4f} ms"
                if "bare_clock_lateness_p99_ms" in r
                else ""
            )
        )


if __name__ == "__main__":
    main()
