"""Figures of simulation results, sized and labelled for a paper (degrees at this edge)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from hamlab.sim.result import SimulationResult


def plot_result(
    result: SimulationResult, *, path: str | Path | None = None, title: str | None = None
) -> Figure:
    """Three stacked panels: angle and reference, error (with the metrics window), input."""
    from matplotlib.figure import Figure

    has_p = "biceps_pressure_pa" in result.extra
    fig = Figure(figsize=(7.0, 7.6 if has_p else 6.0), constrained_layout=True)
    ratios = [2.2, 1.2, 1.2] + ([1.2] if has_p else [])
    axes = fig.subplots(len(ratios), 1, sharex=True, height_ratios=ratios)
    ax_angle, ax_err, ax_u = axes[0], axes[1], axes[2]
    t = result.time_s
    m = result.metrics
    ax_angle.plot(t, np.degrees(result.reference_rad), color="#1f77b4", lw=1.6, label="reference")
    ax_angle.plot(t, np.degrees(result.theta_rad), color="#d62728", lw=1.2, ls="--", label="joint angle")
    ax_angle.set_ylabel("angle θ (°)")
    ax_angle.legend(loc="upper right", fontsize=8, frameon=False)
    ax_angle.grid(alpha=0.3)

    ax_err.plot(t, np.degrees(result.error_rad), color="#2ca02c", lw=1.0)
    ax_err.axvspan(t[0], m.window_start_s, color="0.85", lw=0, label="transient (excluded)")
    ax_err.axhline(0.0, color="0.4", lw=0.6)
    ax_err.set_ylabel("error (°)")
    ax_err.legend(loc="upper right", fontsize=8, frameon=False)
    ax_err.grid(alpha=0.3)
    label = f"max {m.max_error_deg:.3g}°   RMS {m.rms_error_deg:.3g}°"
    if m.max_error_pct_of_range is not None:
        label += f"   {m.max_error_pct_of_range:.3g} % of range"
    ax_err.text(
        0.01,
        0.95,
        label,
        transform=ax_err.transAxes,
        va="top",
        fontsize=8,
    )

    ax_u.step(t[:-1], result.input_applied[:-1], where="post", color="#9467bd", lw=1.0)
    unit = result.input_unit
    ax_u.set_ylabel("input U (N)" if unit == "N" else f"actuator input ({unit})")
    ax_u.grid(alpha=0.3)
    ax_u.set_xlim(t[0], t[-1])
    if has_p:
        ax_p = axes[3]
        ax_p.plot(
            t,
            result.extra["biceps_pressure_pa"] / 1e6,
            color="#d62728",
            lw=1.0,
            label="biceps line",
        )
        ax_p.plot(
            t,
            result.extra["triceps_pressure_pa"] / 1e6,
            color="#1f77b4",
            lw=1.0,
            label="triceps line",
        )
        rating = result.limits.get("pressure_rating_pa")
        if rating:
            ax_p.axhline(rating / 1e6, color="0.3", ls=":", lw=1.0, label="rating")
        ax_p.set_ylabel("pressure (MPa)")
        ax_p.legend(loc="upper right", fontsize=8, frameon=False, ncol=3)
        ax_p.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    if title is None:
        info = result.info
        title = (
            f"{info.get('controller', '')} on the {info.get('plant', '')} plant: {info.get('reference', '')}"
        )
    fig.suptitle(title, fontsize=10)
    if path is not None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=150)
    return fig
