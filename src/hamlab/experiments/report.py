"""``hamlab reproduce thesis``: chapter 5 of the thesis on the rig twin, in one report.

Writes ``report.md`` with PNG figures and ``summary.json``, where every number the
thesis reports stands beside hamlab's as ``{"thesis": ..., "hamlab": ...}``. The thesis's
numbers were measured on the real rig (G(s) was identified from those measurements);
hamlab's are simulations of the rig twin with the thesis preset, unless marked as the
thesis *model* (3.12). The report says so at the top.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from hamlab.experiments.compare import markdown_table, overlay_plot
from hamlab.experiments.fidelity import fidelity_section
from hamlab.experiments.protocols import load_protocol
from hamlab.experiments.robustness import robustness
from hamlab.experiments.runs import RunRecord, _json_safe, run_protocol
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.sysid.nonlinear import HammersteinWiener
from hamlab.sysid.plots import compare_plot
from hamlab.sysid.tfest import TransferFunctionEstimator

THESIS: dict[str, Any] = {
    "fit_linear_percent": 94.37,
    "fit_nonlinear_percent": 95.40,
    "G_num": [2.8828],
    "G_den": [1.0, 0.9634, 3.3839],
    "max_error_0p1hz_deg": 1.77,
    "max_error_0p2hz_deg": 3.08,
    "range_deg": 40.0,
}
LITERATURE = [
    ("[85] PID, combined pneumatic/hydraulic", 37.5, "15° over a 40° range, 0.1 Hz"),
    ("[37] MPC with RLS, water hydraulic", 13.875, "sine of 20° amplitude, 0.1 Hz"),
    ("[73] sliding-mode impedance, sine", 9.453, "1.21 mm over 6.4 mm amplitude, 0.25 Hz"),
    ("[73] sliding-mode impedance, square-like", 6.238, "0.786 mm, 6.4 to 19 mm"),
    ("[44] cascaded PI-P + feed-forward", 10.0, "under 1° over a 10° range, 0.25 Hz (an upper bound)"),
]


def _pair(thesis: Any, hamlab: Any) -> dict[str, Any]:
    return {"thesis": thesis, "hamlab": hamlab}


def _tracking_figure(rec: RunRecord, path: Path, title: str) -> None:
    """Reference and measured angle, and the error on its own axis below (scaled to the
    metrics window), as Figs. 5.6 and 5.7 show them."""
    from matplotlib.figure import Figure

    from hamlab.sim.figure_tools import legend_outside, minmax_decimate, window_ylim

    r = rec.result
    fig = Figure(figsize=(7.6, 4.6), constrained_layout=True)
    ax, ax_e = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    ax.plot(
        *minmax_decimate(r.time_s, np.degrees(r.reference_rad)),
        color="#1f77b4",
        lw=1.6,
        label="reference trajectory",
    )
    ax.plot(
        *minmax_decimate(r.time_s, np.degrees(r.theta_measured_rad)),
        color="#d62728",
        ls="--",
        lw=1.3,
        label="measured trajectory",
    )
    err = np.degrees(r.error_rad)
    ax_e.plot(*minmax_decimate(r.time_s, err), color="#2ca02c", lw=1.1, label="error angle")
    ax_e.axhline(0.0, color="0.4", lw=0.6)
    lim = window_ylim(err, r.time_s >= r.transient_s - 1e-12)
    if lim is not None:
        ax_e.set_ylim(*lim)
    for a in (ax, ax_e):
        a.axvspan(r.time_s[0], r.transient_s, color="0.9", lw=0)
        a.grid(alpha=0.3)
        legend_outside(a)
    ax.set_ylabel("angle (°)")
    ax_e.set_ylabel("error (°)")
    ax_e.set_xlabel("time (s)")
    ax.set_title(title, fontsize=10)
    fig.savefig(path, dpi=150)


def _sweep_figure(rows: dict[str, list[tuple[float, float]]], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 3.8), constrained_layout=True)
    ax = fig.subplots()
    for name, pts in rows.items():
        f, e = zip(*pts, strict=True)
        ax.plot(f, e, "o-", lw=1.2, ms=4, label=name)
    ax.plot(
        [0.1, 0.2],
        [THESIS["max_error_0p1hz_deg"], THESIS["max_error_0p2hz_deg"]],
        "k*",
        ms=10,
        label="thesis, real rig (backstepping)",
    )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("sine frequency (Hz), ±20°")
    ax.set_ylabel("maximum error (°)")
    ax.set_title("tracking error against frequency on the rig twin", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    from hamlab.sim.figure_tools import legend_outside

    legend_outside(ax)  # outside the axes: it covers no curve
    fig.savefig(path, dpi=150)


def reproduce_thesis(
    out: str | Path,
    *,
    rig: RigParams | None = None,
    n_variants: int = 500,
    progress: bool | None = None,
    calibration_evaluations: int = 60,
) -> dict[str, Any]:
    """Run the whole chapter-5 reproduction and write the report into ``out``.

    ``calibration_evaluations`` bounds the calibration of every default field to G(s) in
    the fidelity section (:mod:`hamlab.experiments.fidelity`)."""
    rig = rig if rig is not None else load_preset("thesis")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    show = sys.stderr.isatty() if progress is None else progress
    steps = tqdm(total=8, desc="reproducing chapter 5", unit="step", disable=not show, file=sys.stderr)
    summary: dict[str, Any] = {
        "about": {
            "thesis": "measured on the real OHAM rig (G(s) identified from those measurements)",
            "hamlab": "simulated on the rig twin with the thesis preset, unless a key says thesis_model",
            "preset": rig.name,
        }
    }
    runs_dir = out / "runs"

    # Fig. 5.5: identification from a step.
    step = run_protocol("step", "backstepping", "twin", rig=rig, out=runs_dir)[0]
    r = step.result
    u, y, ts = np.degrees(r.reference_rad), np.degrees(r.theta_measured_rad), r.info["sample_period_s"]
    lin = TransferFunctionEstimator(n_poles=2, n_zeros=0).fit(u, y, sample_period_s=ts)
    hw = HammersteinWiener(n_poles=2, input_degree=3, output_degree=3).fit(u, y, sample_period_s=ts)
    compare_plot(
        r.time_s,
        y,
        {
            "identified 2-pole model": (lin.y_hat_, lin.fit_percent_),
            "Hammerstein–Wiener": (hw.y_hat_, hw.fit_percent_),
        },
        ylabel="angle (°)",
        path=out / "fig5_5_identification.png",
        title="Fig. 5.5 counterpart: step response of the twin and identified models",
    )
    summary["fig5_5"] = {
        "fit_linear_percent": _pair(THESIS["fit_linear_percent"], lin.fit_percent_),
        "fit_nonlinear_percent": _pair(THESIS["fit_nonlinear_percent"], hw.fit_percent_),
        "G_num": _pair(THESIS["G_num"], [float(v) for v in lin.num_]),
        "G_den": _pair(THESIS["G_den"], [float(v) for v in lin.den_]),
    }
    steps.update()

    # Fidelity: the twin calibrated to G(s) (fitted), backstepping's errors (predicted).
    summary["fidelity"], fidelity_lines = fidelity_section(rig, out, full_evaluations=calibration_evaluations)
    steps.update()

    # Figs. 5.6, 5.7: backstepping at 0.1 and 0.2 Hz; Fig. 5.8: against PID.
    bs1 = run_protocol("sine-0.1hz", "backstepping", "twin", rig=rig, out=runs_dir)[0]
    bs2 = run_protocol("sine-0.2hz", "backstepping", "twin", rig=rig, out=runs_dir)[0]
    _tracking_figure(
        bs1, out / "fig5_6_sine_0p1hz.png", "Fig. 5.6 counterpart: backstepping, ±20° at 0.1 Hz (twin)"
    )
    _tracking_figure(
        bs2, out / "fig5_7_sine_0p2hz.png", "Fig. 5.7 counterpart: backstepping, ±20° at 0.2 Hz (twin)"
    )
    steps.update()
    pid1 = run_protocol("sine-0.1hz", "pid", "twin", rig=rig, out=runs_dir)[0]
    overlay_plot(
        [bs1, pid1],
        path=out / "fig5_8_backstepping_vs_pid.png",
        title="Fig. 5.8 counterpart: backstepping and PID, ±20° at 0.1 Hz (twin)",
    )
    summary["fig5_6"] = {"max_error_deg": _pair(THESIS["max_error_0p1hz_deg"], bs1.metrics["max_error_deg"])}
    summary["fig5_7"] = {"max_error_deg": _pair(THESIS["max_error_0p2hz_deg"], bs2.metrics["max_error_deg"])}
    summary["fig5_8"] = {
        "backstepping_max_error_deg": _pair(THESIS["max_error_0p1hz_deg"], bs1.metrics["max_error_deg"]),
        "pid_max_error_deg": _pair(None, pid1.metrics["max_error_deg"]),
        "pid_worse_than_backstepping": _pair(
            True, bool(pid1.metrics["max_error_deg"] > bs1.metrics["max_error_deg"])
        ),
    }
    thesis_model = run_protocol("sine-0.1hz", "backstepping", "thesis", rig=rig)[0]
    summary["fig5_6"]["thesis_model_max_error_deg"] = _pair(None, thesis_model.metrics["max_error_deg"])
    steps.update()

    # The literature comparison (max error as % of range).
    sq = run_protocol("square", "backstepping", "twin", rig=rig, out=runs_dir)[0]
    thesis_pct = 100 * THESIS["max_error_0p1hz_deg"] / THESIS["range_deg"]
    summary["literature"] = {
        "references": [{"work": w, "max_error_pct_of_range": p, "case": c} for w, p, c in LITERATURE],
        "this_thesis_pct": _pair(thesis_pct, bs1.metrics["max_error_pct_of_range"]),
        "square_like_pct": _pair(None, sq.metrics["max_error_pct_of_range"]),
    }
    steps.update()

    # Beyond the thesis: every controller on the same plant, a frequency sweep, robustness.
    controllers = ["backstepping", "adaptive", "pid"]
    done = {
        ("sine-0.1hz", "backstepping"): bs1,
        ("sine-0.2hz", "backstepping"): bs2,
        ("sine-0.1hz", "pid"): pid1,
    }
    comparison = {  # the runs above are these very runs (same protocol, rig and seed): not run twice
        p: [done.get((p, c)) or run_protocol(p, c, "twin", rig=rig, out=runs_dir)[0] for c in controllers]
        for p in ("sine-0.1hz", "sine-0.2hz")
    }
    overlay_plot(
        comparison["sine-0.1hz"],
        path=out / "compare_sine_0p1hz.png",
        title="every controller on the same twin, ±20° at 0.1 Hz",
    )
    summary["comparison"] = {
        p: {rec.controller: rec.metrics for rec in recs} for p, recs in comparison.items()
    }
    steps.update()
    sweep = load_protocol("sweep")
    rows: dict[str, list[tuple[float, float]]] = {}
    rod_speed: dict[str, float] = {}
    v0 = rig.twin.actuator.no_load_speed_m_per_s
    freqs = sweep.frequencies_hz or []
    for c in controllers:
        recs = run_protocol(sweep, c, "twin", rig=rig)
        rows[c] = [(f, rec.metrics["max_error_deg"]) for f, rec in zip(freqs, recs, strict=True)]
        if c == "backstepping":
            rod_speed = {
                f"{f:g}": float(np.max(np.abs(rec.result.extra["rod_speed_m_per_s"])) / v0)
                for f, rec in zip(freqs, recs, strict=True)
            }
    _sweep_figure(rows, out / "sweep_error_vs_frequency.png")
    summary["sweep"] = {c: {f"{f:g}": e for f, e in pts} for c, pts in rows.items()}
    summary["sweep"]["backstepping_peak_rod_speed_fraction_of_no_load"] = rod_speed
    steps.update()
    rob = {
        c: robustness(rig, c, "twin", n=n_variants, tolerance_deg=3.0, seed=1, progress=False)
        for c in controllers
    }
    for c, res in rob.items():
        res.histogram(path=out / f"robustness_{c}.png")
    summary["robustness"] = {c: res.summary() for c, res in rob.items()}
    steps.update()
    # Every registered controller (also ones added later) on the thesis protocols.
    from hamlab.experiments.compare import all_controllers_section

    all_md, summary["all_controllers"] = all_controllers_section(rig, out)
    steps.close()

    (out / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2) + "\n", "utf-8")
    from hamlab.experiments.report_notes import notes_section

    notes = "\n".join(notes_section(_json_safe(summary), rig.twin.max_pressure_pa))
    (out / "report.md").write_text(
        _markdown(summary, comparison, lin, rob, n_variants, fidelity_lines) + all_md + notes, "utf-8"
    )
    return summary


def _fmt(v: Any, spec: str = ".2f") -> str:
    return "—" if v is None else format(v, spec)


def _markdown(
    summary: dict[str, Any],
    comparison: dict[str, list[RunRecord]],
    lin: TransferFunctionEstimator,
    rob: dict[str, Any],
    n_variants: int,
    fidelity_lines: list[str] | None = None,
) -> str:
    f55, f56, f57, f58 = summary["fig5_5"], summary["fig5_6"], summary["fig5_7"], summary["fig5_8"]
    num = " ".join(f"{v:.4g}" for v in lin.num_)
    den = lin.den_
    lit = summary["literature"]
    lines = [
        "# The thesis's chapter 5, reproduced on the rig twin",
        "",
        "**What is what.** Every *thesis* number below was measured on the real OHAM rig (the transfer "
        "function G(s) was identified from those measurements). Every *hamlab* number is a simulation: "
        "the rig twin (actuator, rocking arm, cylinders, closed oil lines, muscles, joint) with the thesis "
        "preset, whose unmeasured parameters (braid angle, tubing length, entrained air, pre-charge, damping, "
        "PID gains) are choices argued in the preset file, not measurements. Where the two agree, the twin is "
        "plausible; where they differ, the numbers say by how much. One thing was fitted: the twin's PID "
        "gains, to the thesis's G(s) (the fidelity section); no tracking number was tuned to agree.",
        "",
        "## Fig. 5.5: identification from a step",
        "",
        "![identification](fig5_5_identification.png)",
        "",
        "| | thesis: G(s) to the rig's data | hamlab: a model of the twin's own step |",
        "|---|---|---|",
        f"| best linear fit (2 poles, 0 zeros) | {f55['fit_linear_percent']['thesis']:.2f} % | "
        f"{f55['fit_linear_percent']['hamlab']:.2f} % |",
        f"| best nonlinear fit | {f55['fit_nonlinear_percent']['thesis']:.2f} % | "
        f"{f55['fit_nonlinear_percent']['hamlab']:.2f} % (Hammerstein–Wiener) |",
        f"| G(s) | 2.8828 / (s² + 0.9634 s + 3.3839) | {num} / (s² + {den[1]:.4g} s + {den[2]:.4g}) |",
        "",
        "Fit is MATLAB's `compare` figure on the simulated output, input the reference angle, output the "
        "measured angle, as the thesis identified its closed loop. The two fit columns do not compare the "
        "twin with the rig: the hamlab column fits a 2-pole model to the twin's own step (under "
        "backstepping), so it only says how second-order the twin's loop is, and its G(s) is the twin's, "
        "overdamped where the rig's rings. How close the twin comes to the rig's G(s) is the next section.",
        "",
        *(fidelity_lines or []),
        "## Figs. 5.6 and 5.7: backstepping tracking ±20° sines",
        "",
        "![0.1 Hz](fig5_6_sine_0p1hz.png)",
        "",
        "![0.2 Hz](fig5_7_sine_0p2hz.png)",
        "",
        "| maximum error | thesis (real rig) | hamlab (twin) |",
        "|---|---|---|",
        f"| 0.1 Hz | {f56['max_error_deg']['thesis']:.2f}° | {f56['max_error_deg']['hamlab']:.2f}° |",
        f"| 0.2 Hz | {f57['max_error_deg']['thesis']:.2f}° | {f57['max_error_deg']['hamlab']:.2f}° |",
        f"| 0.1 Hz on the thesis *model* (3.12) | — | {f56['thesis_model_max_error_deg']['hamlab']:.3f}° |",
        "",
        "On its own model the thesis law is exact up to the 1 ms zero-order hold; the twin's chain (rod lag, "
        "line compliance, the static inverse) is what brings the error to degrees.",
        "",
        "## Fig. 5.8: backstepping against PID",
        "",
        "![backstepping vs PID](fig5_8_backstepping_vs_pid.png)",
        "",
        f"Backstepping {f58['backstepping_max_error_deg']['hamlab']:.2f}°, PID "
        f"{f58['pid_max_error_deg']['hamlab']:.2f}° (the thesis gives no PID number: 'barely stable', "
        "'tracking performance is poor').",
        "",
        "## Comparison with the literature (maximum error as % of the reference's range)",
        "",
        "| work | % of range | case |",
        "|---|---|---|",
        *[f"| {r['work']} | {r['max_error_pct_of_range']:.3f} | {r['case']} |" for r in lit["references"]],
        f"| this thesis, backstepping, real rig | {lit['this_thesis_pct']['thesis']:.3f} | 1.77° over 40°, 0.1 Hz |",
        f"| hamlab twin, backstepping | {lit['this_thesis_pct']['hamlab']:.3f} | 0.1 Hz, ±20° |",
        f"| hamlab twin, backstepping, square-like | {_fmt(lit['square_like_pct']['hamlab'], '.3f')} | "
        "−10° to 15°, 0.1 Hz |",
        "",
        "As the thesis says itself, rigs differ (muscles, pressures, loads), so only the rows of one rig "
        "compare controllers. The next section does that.",
        "",
        "## Beyond the thesis: every controller on the same plant",
        "",
        "![comparison](compare_sine_0p1hz.png)",
        "",
        "### ±20° at 0.1 Hz",
        "",
        markdown_table(comparison["sine-0.1hz"]),
        "",
        "### ±20° at 0.2 Hz",
        "",
        markdown_table(comparison["sine-0.2hz"]),
        "",
        "`adaptive` is the generalised backstepping law with an adaptive load-torque term "
        "(`hamlab.control.adaptive`); effort is the mean |actuator voltage|.",
        "",
        "### Error against frequency",
        "",
        "![sweep](sweep_error_vs_frequency.png)",
        "",
        "Peak actuator rod speed under backstepping, as a fraction of its no-load speed: "
        + ", ".join(
            f"{f} Hz {v:.2f}"
            for f, v in summary["sweep"]["backstepping_peak_rod_speed_fraction_of_no_load"].items()
        )
        + ". Where it reaches about 1, the actuator, not the controller, limits the tracking.",
        "",
        f"### Robustness: {n_variants} twins, load, K, C, pre-charge, bulk modulus and air ±20 %, "
        "noise up to 0.05°",
        "",
        "| controller | median | 95 % | worst | within 3° | over the pressure rating |",
        "|---|---|---|---|---|---|",
    ]
    for c, res in rob.items():
        s = res.summary()
        q = s["max_error_deg_quantiles"]
        lines.append(
            f"| {c} | {_fmt(q['0.5'])}° | {_fmt(q['0.95'])}° | {_fmt(s['max_error_deg_worst'])}° | "
            f"{100 * s['fraction_within_tolerance']:.1f} % | {100 * (s.get('fraction_over_pressure_rating') or 0):.1f} % |"
        )
    lines += [
        "",
        *[f"![robustness {c}](robustness_{c}.png)" for c in rob],
        "",
        "Every run is saved under `runs/` with its signals, metrics and exact configuration; "
        "`hamlab rerun runs/<dir>` repeats it.",
        "",
    ]
    return "\n".join(lines)


def pairs_of(summary: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """Every (key path, pair) in a summary (for checking that it is complete)."""
    found: list[tuple[str, dict[str, Any]]] = []

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict):
            if set(node) == {"thesis", "hamlab"}:
                found.append((path, node))
                return
            for k, v in node.items():
                walk(v, f"{path}.{k}" if path else str(k))

    walk(summary, "")
    return found
