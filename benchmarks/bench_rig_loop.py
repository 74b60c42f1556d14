"""Timing of the real-time loop on the simulated rig (issue 9).

The case: 10 s on the simulated rig (the thesis model in wall-clock time) under the
thesis backstepping law, at 1 kHz and at 500 Hz, recording to a run directory as a rig
run does. Reported per rate: lateness p50/p99/max (ms), missed deadlines, and the
loop's compute time p99 (ms: estimate, interlocks, law). The baseline, in the same run,
is the bare clock: the same absolute-deadline loop doing nothing, whose lateness is what
the OS and the spin give; the ratio says what the loop's own work adds.

Usage: ``python benchmarks/bench_rig_loop.py [--json] [--duration S] [--panel] [--repeats N]``,
or ``--spurious N``: N clean runs at 1 kHz (3 s each unless ``--duration`` is shorter) with a
second process loading the other core, counting the trips (all spurious; target at most 1
in 200) and their reasons.
The headline runs ask for SCHED_FIFO and locked memory, as ``hamlab rig run`` does by
default; ``*_no_realtime`` are the same without (``--no-realtime``). ``--panel`` measures
the panel's run with Debian's chromium showing the page and streaming, against the same
run through the panel with no browser: ``panel_lateness_p99_ms``,
``runner_alone_lateness_p99_ms`` and their ratio, target <= 1.5 (medians of interleaved
repeats). Both run as ``hamlab panel`` does by default: the loop in its own process with
real-time priority where the OS allows. ``panel_no_realtime_*`` and ``panel_thread_*``
are the browser run without the priority (``--no-realtime``) and with the loop in a
thread (``--loop thread``).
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


def panel_run(
    rate_hz: float, duration_s: float, browser: bool, loop: str = "process", realtime: bool = False
) -> dict[str, Any]:
    """A sine through the panel's API on the simulated twin, with or without a page open,
    the loop in its own process (``hamlab panel``'s default) or in a thread."""
    import functools
    import time
    import urllib.request

    from hamlab.panel.server import PanelServer
    from hamlab.panel.state import Panel

    rig = load_preset("thesis")
    with tempfile.TemporaryDirectory() as d:
        settings = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100, realtime_priority=realtime)
        factory = functools.partial(SimulatedRig, rig, plant="twin", rate_hz=rate_hz)
        panel = Panel(factory, Path(d) / "runs", settings=settings, loop=loop)
        server = PanelServer(panel, "127.0.0.1", 0).start()
        pw = None
        try:
            if browser:
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                b = pw.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
                page = b.new_page(viewport={"width": 1000, "height": 1600})
                page.goto(server.url)
                page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=60_000)
            body = json.dumps({"reference": {"kind": "sine", "amplitude_deg": 10.0, "frequency_hz": 0.1},
                               "duration_s": duration_s}).encode()  # fmt: skip
            headers = {"Content-Type": "application/json", "X-Hamlab-Client": "bench"}
            api = server.url.rstrip("/") + "/api"
            req = urllib.request.Request(api + "/start", data=body, method="POST", headers=headers)
            urllib.request.urlopen(req, timeout=30).close()
            while panel.running:
                time.sleep(0.2)
                # the bench client is the controlling one: keep it present
                state = urllib.request.Request(api + "/state", headers=headers)
                urllib.request.urlopen(state, timeout=30).close()
            res = panel.result
        finally:
            if pw is not None:
                pw.stop()
            server.stop()
            panel.close()
    assert res is not None, panel.error
    t = res.timing
    return {"lateness_p99_ms": t["lateness_p99_ms"], "missed_deadlines": t["missed_deadlines"]}


#: As ``hamlab rig run`` runs by default: real-time priority where the OS allows.
AS_CLI = RunnerSettings(realtime_priority=True)


def _burn(stop: Any) -> None:  # a second process loading the other core
    x = 0.0
    while not stop.is_set():
        for i in range(100_000):
            x += i * 1e-9


def spurious(n_runs: int, duration_s: float, rate_hz: float = 1000.0) -> dict[str, Any]:
    """``n_runs`` clean runs (no fault) of the thesis backstepping law on the simulated twin at
    ``rate_hz``, with another process loading the second core and the runner's default
    settings (watchdog, deadline policy, host checks): every trip is spurious. Target: at
    most 1 in 200."""
    import multiprocessing as mp

    from tqdm import tqdm

    from hamlab.control import make_controller

    rig = load_preset("thesis")
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    burner = ctx.Process(target=_burn, args=(stop,), daemon=True)
    burner.start()
    reasons: dict[str, int] = {}
    first_sample_ms: list[float] = []
    try:
        for i in tqdm(range(n_runs), desc="clean runs", disable=None):
            sim = SimulatedRig(rig, plant="twin", rate_hz=rate_hz, seed=i)
            ctrl = make_controller("backstepping", rig, "twin")
            with sim:
                res = RigSession(
                    sim, ctrl, Sine(0.1, math.radians(20.0)), duration_s=duration_s, settings=AS_CLI
                ).run()
            if res.trip is not None:
                reasons[res.trip.reason] = reasons.get(res.trip.reason, 0) + 1
            if res.rows:
                first_sample_ms.append(res.rows[0][3] * 1e3)
    finally:
        stop.set()
        burner.join(5)
    tripped = sum(reasons.values())
    return {
        "spurious_runs": n_runs,
        "spurious_duration_s": duration_s,
        "spurious_rate_hz": rate_hz,
        "spurious_trips": tripped,
        "spurious_fraction": tripped / n_runs,
        "spurious_reasons": reasons,
        "first_sample_compute_p99_ms": float(np.percentile(first_sample_ms, 99)) if first_sample_ms else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    ap.add_argument("--panel", action="store_true", help="also the panel's run with chromium streaming")
    ap.add_argument("--repeats", type=int, default=3, help="panel runs of each kind (median reported)")
    ap.add_argument(
        "--spurious", type=int, default=0, metavar="N", help="only N clean 1 kHz runs under load: count trips"
    )
    args = ap.parse_args()
    out: dict[str, Any] = {}
    if args.spurious:
        out = spurious(args.spurious, min(args.duration, 3.0))
        print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
        return
    # As ``hamlab rig run`` runs by default: real-time priority where the OS allows (root, or
    # CAP_SYS_NICE); then without it (``--no-realtime``), and the bare clock.
    for rate in (1000.0, 500.0):
        out[f"{rate:g}hz"] = rig_run(rate, args.duration, realtime=True)
    for rate in (1000.0, 500.0):
        base = bare_clock(rate, min(args.duration, 3.0))
        run = rig_run(rate, args.duration)
        run["bare_clock_lateness_p99_ms"] = base["lateness_p99_ms"]
        run["bare_clock_missed_deadlines"] = base["missed_deadlines"]
        out[f"{rate:g}hz_no_realtime"] = run
    if args.panel:
        # As ``hamlab panel`` runs by default: the loop in its own process, real-time priority
        # where the OS allows; the same run through the panel with no browser is the baseline.
        # Interleaved repeats, medians: at microseconds one run's p99 is noise.
        runs: dict[str, list[dict[str, Any]]] = {"alone": [], "shown": [], "no_rt": [], "thread": []}
        kinds: dict[str, dict[str, Any]] = {
            "alone": {"browser": False, "realtime": True},
            "shown": {"browser": True, "realtime": True},
            "no_rt": {"browser": True},
            "thread": {"browser": True, "loop": "thread", "realtime": True},
        }
        for _ in range(max(1, args.repeats)):
            for kind, kw in kinds.items():
                runs[kind].append(panel_run(1000.0, args.duration, **kw))

        def med(kind: str, key: str) -> float:
            return float(np.median([r[key] for r in runs[kind]]))

        out["runner_alone_lateness_p99_ms"] = med("alone", "lateness_p99_ms")
        out["runner_alone_missed_deadlines"] = med("alone", "missed_deadlines")
        out["panel_lateness_p99_ms"] = med("shown", "lateness_p99_ms")
        out["panel_over_runner_alone"] = out["panel_lateness_p99_ms"] / out["runner_alone_lateness_p99_ms"]
        out["panel_missed_deadlines"] = med("shown", "missed_deadlines")
        out["panel_lateness_p99_ms_each"] = [r["lateness_p99_ms"] for r in runs["shown"]]
        out["runner_alone_lateness_p99_ms_each"] = [r["lateness_p99_ms"] for r in runs["alone"]]
        # What each of the two choices buys: no real-time priority, and the loop in a thread.
        for key, kind in (("panel_no_realtime", "no_rt"), ("panel_thread", "thread")):
            out[f"{key}_lateness_p99_ms"] = med(kind, "lateness_p99_ms")
            out[f"{key}_missed_deadlines"] = med(kind, "missed_deadlines")
    # The keys, for the 1 kHz run.
    out.update({k: out["1000hz"][k] for k in ("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms",
                                               "missed_deadlines", "compute_p99_ms")})  # fmt: skip
    if args.json:
        print(json.dumps(out))
        return
    if args.panel:
        shown, alone = out["panel_lateness_p99_ms"], out["runner_alone_lateness_p99_ms"]
        print(f"panel: lateness p99 {shown:.4f} ms with chromium streaming, {alone:.4f} ms without "
              f"(x{out['panel_over_runner_alone']:.2f}); without real-time priority "
              f"{out['panel_no_realtime_lateness_p99_ms']:.4f} ms, the loop in a thread "
              f"{out['panel_thread_lateness_p99_ms']:.4f} ms")  # fmt: skip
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


if __name__ == "__main__":  # the panel's loop process is spawned: it imports this module
    main()
