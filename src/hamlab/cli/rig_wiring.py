"""``hamlab rig wiring``: the channel plan of a rig file (no hardware, no driver needed)."""

from __future__ import annotations

from typing import Any

import click

from hamlab.cli._common import JSON_OPTION, dump_json

_SIGNALS = ("elbow", "rod", "biceps_pressure", "triceps_pressure")


def _scaling(row: dict[str, Any]) -> str:
    unit = row["unit"]
    if unit == "rad":
        sign = "+" if row["sign"] > 0 else "-"
        lo, hi = row["angle_range_deg"]
        return (
            f"theta = {sign}(v - {row['mid_v']:g} V) / {row['volts_per_rad']:.4g} V/rad; "
            f"{row['lsb_deg']:.4f} deg/code; the range reads {lo:+.1f}..{hi:+.1f} deg"
        )
    if unit == "m":
        per = f"; {row['m_per_v'] * 1e3:.4g} mm/V" if "m_per_v" in row else ""
        return f"x = 0 m at {row['retracted_v']:g} V, full stroke at {row['extended_v']:g} V{per}"
    return f"p = (v - {row['offset_v']:g} V) x {row['pa_per_v'] / 1e6:.4g} MPa/V (gauge)"


def _text(plan: dict[str, Any]) -> list[str]:
    lines = [
        f"rig {plan['name']} (backend {plan['backend']}, device {plan['device']}, preset {plan['preset']})",
        f"loop: {plan['rate_hz']:g} Hz ({plan['period_s'] * 1e3:.3g} ms); {plan['read']}",
        "analog inputs (one task):",
    ]
    wired = set()
    for row in plan["analog_inputs"]:
        wired.add(row["signal"])
        lines.append(
            f"  {row['signal']:<17} {row['physical_channel']:<10} {row['terminal']:<11} "
            f"{row['min_v']:g}..{row['max_v']:g} V (+-{row['device_range_v']:g} V range, "
            f"{row['lsb_v'] * 1e3:.3g} mV/code)"
        )
        lines.append(f"  {'':<17} {_scaling(row)}")
    missing = [s for s in _SIGNALS if s not in wired]
    if missing:
        lines.append(f"  not wired (NaN in the readings): {', '.join(missing)}")
    a = plan["actuator"]
    sign = "+" if a["polarity"] > 0 else "-"
    lo, hi = a["command_limits_v"]
    lines.append(
        f"actuator: {a['physical_channel']}  {a['min_v']:g}..{a['max_v']:g} V; "
        f"AO = {sign}{a['volts_per_command_v']:.4g} x command (driver V); "
        f"command {lo:g}..{hi:g} V; safe {a['safe_v']:g} V"
    )
    e = plan["estop"]
    if e is None:
        lines.append("e-stop: not wired (the host cannot see an e-stop; it must cut the driver's power)")
    else:
        level = "low (an open loop or a cut wire stops the rig)" if e["active_low"] else "high"
        lines.append(f"e-stop: {e['physical_channel']}, active {level}")
    return lines


@click.command()
@click.option(
    "--rig-file",
    default="thesis-usb6221",
    show_default=True,
    metavar="NAME|RIG.toml",
    help="Built-in rig file name, or a rig file.",
)
@JSON_OPTION
def wiring(rig_file: str, as_json: bool) -> None:
    """Print the channel plan of a rig file: what is wired where, ranges, scaling, rate.

    Needs neither the hardware nor the NI driver.
    """
    from hamlab.params.presets import load_preset
    from hamlab.rig.rigfile import load_rig_file

    rf = load_rig_file(rig_file)
    plan = rf.wiring_plan(load_preset(rf.preset))
    if as_json:
        click.echo(dump_json(plan))
        return
    if plan["backend"] == "serial":
        click.echo(f"{plan['name']}: the rig's microcontroller ({plan['board']}) on {plan['port']}")
        click.echo(
            f"  {plan['baud']} baud, {plan['rate_hz']:g} Hz, command watchdog {plan['watchdog_ms']} ms"
        )
        return
    for line in _text(plan):
        click.echo(line)
