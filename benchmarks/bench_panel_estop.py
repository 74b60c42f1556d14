"""Latency of the panel's e-stop, from the request to the loop's safe command (issue 21, item 1).

The case: ``hamlab panel``'s loop, a :class:`~hamlab.rig.isolated.ProcessSession` (the loop
in its own process, real-time priority where the OS allows, as ``hamlab panel`` asks by
default) on the simulated twin at 1 kHz under the backstepping law, recording to a run
directory; each trial is a fresh run, e-stopped at a random time 0.2-1.2 s after its first
samples, as the panel does it (``estop()`` on the handle, then a bounded wait for the latch).

Measured per trial, from the moment ``estop()`` is called (monotonic clock):

* ``estop_call``: how long ``estop()`` itself took (it must return at once);
* ``latch_seen``: until the panel's side sees the loop's latch in the shared interlocks'
  state (``wait_tripped``: what the API waits for before it answers);
* ``loop_latch``: until the loop latched it (the time the loop wrote into the e-stop's slot);
* ``safe_row``: until the write of the first tripped row of ``signals.csv`` returned: the
  row's ``time_s`` on the recorded clock, made monotonic with the clock's t0 (the shared
  telemetry's), plus its ``read_s``, ``compute_s`` and ``write_s``.

Target: ``safe_row`` p99 at most one control period plus 5 ms. The baseline, in the same
run, is the pipe alone (the path before the shared-memory slot: the message a thread of the
loop's process reads), on every ``--baseline-every``-th trial; ratios are of p99s.

``--load`` runs a CPU-burning process on each core for the whole benchmark. A trial whose
run tripped before the e-stop (an overrun, a watchdog) is counted and left out; ``--calm``
(the panel tests' settings: watchdogs of 0.5 s, no overrun trip) keeps such a loop running
so its e-stop is measured too (what ``--no-realtime`` under ``--load`` needs).

Usage: ``python benchmarks/bench_panel_estop.py [--trials 50] [--json] [--load]
[--no-realtime] [--calm] [--rate HZ] [--baseline-every N] [--verbose]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hamlab import load_preset
from hamlab.loop import interlocks as il
from hamlab.rig import isolated
from hamlab.rig.isolated import ProcessSession, SessionJob
from hamlab.rig.runner import RunnerSettings
from hamlab.rig.simulated import SimulatedRig
from hamlab.sim import Sine

RIG = load_preset("thesis")
#: The pipe's e-stop message alone: the baseline (the e-stop's only path before the slot).
PIPE_ESTOP = isolated._ESTOP_MESSAGE
#: ``--calm``: the loop's and the board's watchdogs (s), and no overrun trip.
CALM_WATCHDOG_S = 0.5


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "n": 0}
    a = np.asarray(values) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "n": int(a.size),
    }


def _wait(cond: Any, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.002)
    return bool(cond())


def trial(
    ps: ProcessSession,
    i: int,
    root: Path,
    rate_hz: float,
    realtime: bool,
    calm: bool,
    pipe_only: bool,
    rng: random.Random,
    measured: Callable[[], None],
) -> dict[str, Any]:
    """One run on ``ps``, e-stopped at a random time: the latencies (s), or why it does not
    count. ``measured`` is called once the e-stop's latch is seen (the panel warms its next
    loop process while a run goes on; here it does so when it no longer disturbs a trial)."""
    run_dir = root / f"run-{i:03d}"
    default = RunnerSettings(realtime_priority=realtime)
    settings = (
        dataclasses.replace(default, watchdog_s=CALM_WATCHDOG_S, max_missed_in_window=100)
        if calm
        else default
    )
    board_watchdog_s = CALM_WATCHDOG_S if calm else None  # None: the board's default, max(5 T, 20 ms)
    # A simulated rig with its own board process takes its watchdog and linger; one without does not.
    board = {"linger_s": 0.0, "watchdog_s": board_watchdog_s}
    accepted = inspect.signature(SimulatedRig).parameters
    job = SessionJob(
        rig_factory=functools.partial(
            SimulatedRig,
            RIG,
            plant="twin",
            rate_hz=rate_hz,
            seed=i,
            **{k: v for k, v in board.items() if k in accepted},
        ),
        controller="backstepping",
        controller_changes={},
        reference=Sine(0.25, math.radians(10.0)),
        duration_s=8.0,
        rate_hz=rate_hz,
        out=run_dir,
        start_document={"source": "bench_panel_estop"},
        settings=settings,
    )
    try:
        ps.start(job, rate_hz=rate_hz, input_unit="V")
        # the run's first samples (the child imports, the board warms, the loop's parts load)
        if not _wait(lambda: len(ps.rows) >= 100 or not ps.alive, 120.0):
            measured()
            return {"skipped": "no samples within 120 s"}
        time.sleep(rng.uniform(0.2, 1.2))  # a random moment of the run (not a synchronisation)
        if ps.tripped or not ps.alive:
            measured()
            ev = ps.trip_event()
            return {"skipped": f"tripped before the e-stop: {ev.reason if ev else ps.error or 'ended'}"}
        t_req = time.monotonic()
        if pipe_only:
            ps._post(PIPE_ESTOP)  # the path before the slot: the pipe, read by a thread of the child
        else:
            ps.estop()
        t_ret = time.monotonic()
        ev = ps.wait_tripped(5.0)
        t_seen = time.monotonic()
        measured()
        ps.join(20.0)
        t0 = ps.t0
        slot = ps.estop_slot
    finally:
        ps.close()
    if ev is None or ev.code != il.TRIP_ESTOP:
        return {"skipped": f"the loop did not latch the e-stop: {ev.reason if ev else 'no trip'}"}
    rows = pd.read_csv(run_dir / "signals.csv")
    tripped = rows[rows["tripped"] == 1.0]
    if tripped.empty:
        return {"skipped": "no tripped row in signals.csv"}
    r = tripped.iloc[0]
    t_write = t0 + r["time_s"] + np.nan_to_num(r["read_s"]) + r["compute_s"] + r["write_s"]
    stop = json.loads((run_dir / "stop.json").read_text())
    return {
        "estop_call_s": t_ret - t_req,
        "latch_seen_s": t_seen - t_req,
        "loop_latch_s": slot.acted_s - t_req if not pipe_only else math.nan,
        "safe_row_s": t_write - t_req,
        "stop_reason": stop["reason"],
    }


def _burners() -> list[subprocess.Popen[bytes]]:
    n = os.cpu_count() or 1
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def run(
    trials: int,
    rate_hz: float,
    load: bool,
    realtime: bool,
    calm: bool,
    baseline_every: int,
    seed: int,
    verbose: bool,
) -> dict[str, Any]:
    rng = random.Random(seed)
    burners = _burners() if load else []
    results: dict[str, list[dict[str, Any]]] = {"slot": [], "pipe": []}
    skipped: dict[str, int] = {}
    spare: list[ProcessSession] = []

    def warm_next() -> None:
        if not spare:
            spare.append(ProcessSession())

    try:
        with tempfile.TemporaryDirectory() as d:
            k = 0
            for i in range(trials):
                kinds = ["slot"] + (["pipe"] if baseline_every and i % baseline_every == 0 else [])
                for kind in kinds:
                    warm_next()
                    res = trial(
                        spare.pop(), k, Path(d), rate_hz, realtime, calm, kind == "pipe", rng, warm_next
                    )
                    k += 1
                    if "skipped" in res:
                        skipped[res["skipped"]] = skipped.get(res["skipped"], 0) + 1
                    else:
                        results[kind].append(res)
                    if verbose:
                        print(f"{kind} trial {k}: {res}", file=sys.stderr, flush=True)
    finally:
        for ps in spare:
            ps.close()
        for b in burners:
            b.terminate()
        for b in burners:
            b.wait(10)
    period_ms = 1e3 / rate_hz
    out: dict[str, Any] = {
        "rate_hz": rate_hz,
        "load": load,
        "realtime_priority": realtime,
        "calm": calm,
        "trials": trials,
        "target_ms": period_ms + 5.0,
        "skipped": skipped,
    }
    for kind, rs in results.items():
        for key in ("estop_call", "latch_seen", "loop_latch", "safe_row"):
            vals = [r[f"{key}_s"] for r in rs if math.isfinite(r[f"{key}_s"])]
            if vals:
                out[f"{kind}_{key}"] = _stats(vals)
        if rs:
            out[f"{kind}_stop_reasons"] = sorted({r["stop_reason"] for r in rs})
    slot_p99 = out.get("slot_safe_row", {}).get("p99_ms")
    # within the target only if every slot trial was measured (a run that tripped on its own
    # before its e-stop says nothing of the e-stop's latency: --calm measures it)
    out["within_target"] = (
        slot_p99 is not None and slot_p99 <= out["target_ms"] and len(results["slot"]) == trials
    )
    pipe_p99 = out.get("pipe_safe_row", {}).get("p99_ms")
    if slot_p99 and pipe_p99:
        out["pipe_over_slot_safe_row_p99"] = pipe_p99 / slot_p99
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50, help="e-stopped runs through the shared-memory slot")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--load", action="store_true", help="a CPU-burning process on each core")
    ap.add_argument("--rate", type=float, default=1000.0, help="the loop's rate (Hz)")
    ap.add_argument("--no-realtime", dest="realtime", action="store_false", help="no SCHED_FIFO for the loop")
    ap.add_argument(
        "--baseline-every", type=int, default=5, metavar="N", help="a pipe-only trial every N (0: none)"
    )
    ap.add_argument(
        "--calm",
        action="store_true",
        help="watchdogs of 0.5 s and no overrun trip (the panel tests' settings): a loop that "
        "cannot keep its rate is still measured, not tripped before its e-stop",
    )
    ap.add_argument("--seed", type=int, default=0, help="seeds the e-stop times")
    ap.add_argument("--verbose", action="store_true", help="each trial's numbers on stderr")
    args = ap.parse_args()
    out = run(
        args.trials,
        args.rate,
        args.load,
        args.realtime,
        args.calm,
        args.baseline_every,
        args.seed,
        args.verbose,
    )
    if args.json:
        print(json.dumps(out))
        return
    print(
        f"e-stop at {out['rate_hz']:g} Hz, {'loaded' if out['load'] else 'quiet'}, "
        f"{'real-time priority' if out['realtime_priority'] else 'no real-time priority'}"
        f"{', calm watchdogs' if out['calm'] else ''}; "
        f"target p99 <= {out['target_ms']:g} ms (request to safe row)"
    )
    for kind in ("slot", "pipe"):
        for key in ("estop_call", "loop_latch", "latch_seen", "safe_row"):
            s = out.get(f"{kind}_{key}")
            if s:
                print(
                    f"  {kind:>4} {key:<10}: p50 {s['p50_ms']:8.3f} ms  p99 {s['p99_ms']:8.3f} ms  "
                    f"max {s['max_ms']:8.3f} ms  (n={s['n']})"
                )
    if "pipe_over_slot_safe_row_p99" in out:
        print(f"  pipe / slot, safe row p99: x{out['pipe_over_slot_safe_row_p99']:.1f}")
    print(f"  within target: {out['within_target']}; skipped: {out['skipped'] or 'none'}")


if __name__ == "__main__":  # the loop's process is spawned: it imports this module
    main()
