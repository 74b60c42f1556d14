"""Several controllers on one protocol and one plant: one table, one overlaid figure."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hamlab.errors import ConfigError
from hamlab.experiments.protocols import Protocol, load_protocol
from hamlab.experiments.runs import RunRecord, run_protocol
from hamlab.params.models import RigParams

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COLUMNS = (
    ("controller", "controller", "{}"),
    ("run", "label", "{}"),
    ("max error (°)", "max_error_deg", "{:.3f}"),
    ("RMS (°)", "rms_error_deg", "{:.3f}"),
    ("% of range", "max_error_pct_of_range", "{:.2f}"),
    ("settling (s)", "settling_time_s", "{:.2f}"),
    ("effort", "control_effort", "{:.3g}"),
    ("mean abs U (N)", "force_effort_n", "{:.1f}"),
    ("peak p (MPa)", "peak_pressure_mpa", "{:.2f}"),
)


def compare_controllers(
    protocol: Protocol | str,
    controllers: list[str],
    plant: str = "twin",
    *,
    rig: RigParams | None = None,
    seed: int = 0,
    out: Path | None = None,
) -> list[RunRecord]:
    """Run ``protocol`` with each controller (each named once) on ``plant``; save to ``out``/runs."""
    if not controllers:
        raise ConfigError("controllers: expected at least one controller name")
    twice = sorted({c for c in controllers if controllers.count(c) > 1})
    if twice:
        raise ConfigError(f"controllers: {', '.join(twice)} given more than once; name each controller once")
    proto = load_protocol(protocol) if isinstance(protocol, str | Path) else protocol
    records: list[RunRecord] = []
    for c in controllers:
        records.extend(run_protocol(proto, c, plant, rig=rig, seed=seed, out=out / "runs" if out else None))
    return records


def table_rows(records: list[RunRecord]) -> list[dict[str, Any]]:
    rows = []
    for r in records:
        m = dict(r.metrics)
        m["controller"] = r.controller
        m["label"] = r.label
        m["peak_pressure_mpa"] = m["peak_pressure_pa"] / 1e6 if m.get("peak_pressure_pa") else None
        rows.append(m)
    return rows


def markdown_table(records: list[RunRecord]) -> str:
    head = "| " + " | ".join(c[0] for c in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    lines = [head, sep]
    for row in table_rows(records):
        cells = [("n/a" if row.get(key) is None else fmt.format(row[key])) for _, key, fmt in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def overlay_plot(
    records: list[RunRecord], *, path: str | Path | None = None, title: str | None = None
) -> Figure:
    """Reference and each controller's angle (like Fig. 5.8), and their errors."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 5.2), constrained_layout=True)
    ax, ax_e = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    first = records[0].result
    ax.plot(first.time_s, np.degrees(first.reference_rad), color="#1f77b4", lw=1.8, label="reference")
    styles = [("#d62728", "--"), ("#2ca02c", (0, (6, 2, 1, 2))), ("#9467bd", ":"), ("#ff7f0e", "-.")]
    for i, rec in enumerate(records):
        colour, ls = styles[i % len(styles)]
        r = rec.result
        ax.plot(
            r.time_s,
            np.degrees(r.theta_rad),
            color=colour,
            ls=ls,
            lw=1.3,
            label=f"{rec.controller} (max {rec.metrics['max_error_deg']:.2f}°)",
        )
        ax_e.plot(r.time_s, np.degrees(r.error_rad), color=colour, ls=ls, lw=1.0)
    ax.set_ylabel("angle θ (°)")
    ax.legend(fontsize=8, frameon=False, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2)
    ax.grid(alpha=0.3)
    ax_e.axvspan(first.time_s[0], first.transient_s, color="0.88", lw=0)
    ax_e.set_ylabel("error (°)")
    ax_e.set_xlabel("time (s)")
    ax_e.grid(alpha=0.3)
    ax_e.set_xlim(first.time_s[0], first.time_s[-1])
    fig.suptitle(title or f"{records[0].label} on the {records[0].plant} plant", fontsize=10)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=150)
    return fig
