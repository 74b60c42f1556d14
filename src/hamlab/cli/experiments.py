"""CLI commands for experiments: protocols, runs, comparisons, robustness, the thesis report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from hamlab.cli._common import CONTROLLER_CHOICE, JSON_OPTION, PLANT_CHOICE, PRESET_OPTION, dump_json
from hamlab.control.registry import CONTROLLER_NAMES

_PLANT = click.option("--plant", type=PLANT_CHOICE, default="twin", show_default=True)
_PRESET = PRESET_OPTION
_JSON = JSON_OPTION
_CONTROLLERS = CONTROLLER_NAMES
_dump = dump_json


@click.command()
def protocols() -> None:
    """List the built-in experiment protocols."""
    from hamlab.experiments.protocols import available_protocols, load_protocol

    for name in available_protocols():
        click.echo(f"{name:12s} {load_protocol(name).description}")


@click.command()
@click.argument("protocol", metavar="PROTOCOL|FILE.toml")
@click.option("--controller", type=CONTROLLER_CHOICE, default="backstepping", show_default=True)
@_PLANT
@_PRESET
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs"),
    show_default=True,
    metavar="DIR",
    help="Each run is saved to DIR/<run>__<controller>__<plant>/.",
)
@_JSON
def run(protocol: str, controller: str, plant: str, preset: str, seed: int, out: Path, as_json: bool) -> None:
    """Run a protocol and save every run (signals, metrics, exact configuration)."""
    from hamlab.experiments.runs import run_protocol
    from hamlab.params import load_preset

    recs = run_protocol(protocol, controller, plant, rig=load_preset(preset), seed=seed, out=out)
    data = [{"run": r.label, "directory": str(r.directory), **r.metrics} for r in recs]
    if as_json:
        click.echo(_dump({"runs": data}))
        return
    for d in data:
        click.echo(
            f"{d['run']}: max {d['max_error_deg']:.3f}°, RMS {d['rms_error_deg']:.3f}° -> {d['directory']}"
        )


@click.command()
@click.argument("directory", type=click.Path(file_okay=False, path_type=Path))
@_JSON
def rerun(directory: Path, as_json: bool) -> None:
    """Repeat a saved run from its directory and check it gives the same metrics."""
    from hamlab.errors import DataError
    from hamlab.experiments.runs import rerun as do_rerun

    rec = do_rerun(directory)
    saved_path = directory / "metrics.json"
    try:
        saved = json.loads(saved_path.read_text("utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{saved_path}: cannot read the saved metrics ({exc})") from None
    same = all(
        saved.get(k) == rec.metrics.get(k)
        or (isinstance(saved.get(k), float) and abs(saved[k] - rec.metrics[k]) < 1e-9)
        for k in ("max_error_deg", "rms_error_deg")
    )
    data = {"run": rec.label, "identical": same, **rec.metrics}
    if as_json:
        click.echo(_dump(data))
    else:
        click.echo(
            f"{rec.label}: max {rec.metrics['max_error_deg']:.4f}° ({'identical' if same else 'DIFFERENT'})"
        )


@click.command()
@click.option("--protocol", default="sine-0.1hz", show_default=True, metavar="PROTOCOL|FILE.toml")
@click.option(
    "--controllers",
    default="backstepping,pid",
    show_default=True,
    metavar="A,B,...",
    help=f"Comma-separated, from {', '.join(_CONTROLLERS)}.",
)
@_PLANT
@_PRESET
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    metavar="DIR",
    help="Write compare.md, compare.png, compare.json and the runs here.",
)
@_JSON
def compare(
    protocol: str, controllers: str, plant: str, preset: str, out: Path | None, as_json: bool
) -> None:
    """Several controllers on one protocol and plant: one table, one overlaid plot."""
    from hamlab.errors import ConfigError
    from hamlab.experiments.compare import compare_controllers, markdown_table, overlay_plot, table_rows
    from hamlab.params import load_preset

    names = [c.strip() for c in controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in _CONTROLLERS]
    if bad or not names:
        raise ConfigError(f"--controllers {controllers!r}: expected names from {', '.join(_CONTROLLERS)}")
    recs = compare_controllers(protocol, names, plant, rig=load_preset(preset), out=out)
    rows = table_rows(recs)
    table = markdown_table(recs)
    data: dict[str, Any] = {"protocol": protocol, "plant": plant, "rows": rows}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        labels = sorted({r.label for r in recs})
        pngs = []
        for label in labels:
            png = out / (f"compare_{label}.png" if len(labels) > 1 else "compare.png")
            overlay_plot([r for r in recs if r.label == label], path=png)
            pngs.append(str(png))
        (out / "compare.md").write_text(table + "\n", "utf-8")
        (out / "compare.json").write_text(_dump(data) + "\n", "utf-8")
        data["png"] = pngs
    if as_json:
        click.echo(_dump(data))
    else:
        click.echo(table)


@click.command("robustness")
@click.option("--controller", type=CONTROLLER_CHOICE, default="backstepping", show_default=True)
@_PLANT
@_PRESET
@click.option("--protocol", default="sine-0.1hz", show_default=True, metavar="PROTOCOL|FILE.toml")
@click.option("-n", "--variants", type=click.IntRange(min=1, max=1_000_000), default=1000, show_default=True)
@click.option(
    "--spread",
    type=click.FloatRange(min=0.0, max=1.0, max_open=True),
    default=0.2,
    show_default=True,
    help="Each parameter scaled uniformly in [1-spread, 1+spread].",
)
@click.option("--noise-max", type=click.FloatRange(min=0.0), default=0.05, show_default=True, metavar="DEG")
@click.option(
    "--tolerance",
    type=click.FloatRange(min=0.0, min_open=True),
    default=3.0,
    show_default=True,
    metavar="DEG",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None, metavar="DIR")
@_JSON
def robustness_cmd(
    controller: str,
    plant: str,
    preset: str,
    protocol: str,
    variants: int,
    spread: float,
    noise_max: float,
    tolerance: float,
    seed: int,
    out: Path | None,
    as_json: bool,
) -> None:
    """Max-error distribution of one controller over N sampled plant variants."""
    from hamlab.experiments.robustness import robustness
    from hamlab.params import load_preset

    res = robustness(
        load_preset(preset),
        controller,
        plant,
        protocol=protocol,
        n=variants,
        spread=spread,
        noise_max_deg=noise_max,
        tolerance_deg=tolerance,
        seed=seed,
        progress=None if not as_json else False,
    )
    data = res.summary()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        res.histogram(path=out / "robustness.png")
        res.batch.to_pandas().to_csv(out / "variants.csv", index=False)
        (out / "robustness.json").write_text(_dump(data) + "\n", "utf-8")
        data["png"] = str(out / "robustness.png")
        data["variants_csv"] = str(out / "variants.csv")
    if as_json:
        click.echo(_dump(data))
        return
    q = data["max_error_deg_quantiles"]
    click.echo(f"{controller} on {data['n_variants']} {plant} variants ({data['protocol']}):")
    click.echo("  max error quantiles 5/25/50/75/95 %: " + ", ".join(f"{q[k]:.3g}°" for k in q))
    click.echo(
        f"  within {tolerance:g}°: {100 * data['fraction_within_tolerance']:.1f} %; "
        f"diverged: {data['diverged']}"
    )


@click.group()
def reproduce() -> None:
    """Reproduce a published experiment chapter."""


@reproduce.command("thesis")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, metavar="DIR")
@_PRESET
@click.option(
    "-n",
    "--variants",
    type=click.IntRange(min=10, max=100_000),
    default=500,
    show_default=True,
    help="Plant variants per controller in the robustness section.",
)
@_JSON
def reproduce_thesis_cmd(out: Path, preset: str, variants: int, as_json: bool) -> None:
    """Chapter 5 on the rig twin: report.md with figures, and summary.json of (thesis, hamlab) pairs."""
    from hamlab.experiments.report import reproduce_thesis
    from hamlab.params import load_preset

    summary = reproduce_thesis(
        out, rig=load_preset(preset), n_variants=variants, progress=None if not as_json else False
    )
    if as_json:
        click.echo(_dump({"report": str(out / "report.md"), "summary": str(out / "summary.json"), **summary}))
    else:
        click.echo(f"wrote {out / 'report.md'} and {out / 'summary.json'}")
        for fig in ("fig5_6", "fig5_7"):
            pair = summary[fig]["max_error_deg"]
            click.echo(f"  {fig}: max error thesis {pair['thesis']:.2f}°, hamlab twin {pair['hamlab']:.2f}°")
