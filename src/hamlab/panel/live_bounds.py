"""The controller fields the panel may change while a run goes, each with its range.

A value typed into the panel reaches the loop at the next sample, so every field the panel
offers is bounded here, in one table, by what the rig can physically follow. A field not
in the table is not offered (the page shows no input for it and ``/api/params`` refuses
it): output limits, control actions, anti-windup modes, horizons and solver settings
change the law's structure, and a controller designed from the preset (LQI, pole
placement, MPC) would need its design redone, not a number swapped.

The ranges are argued on the thesis rig the presets describe, at its 1 kHz sample rate:

* the encoder resolves q = 4.36 rad / 2^16 = 67 µrad, so one count per 1 ms sample is a
  rate step of 0.067 rad/s, and the velocity estimate is low-passed at 25 Hz (157 rad/s);
* the muscles' input spans ±450 N (the twin's actuator ±12 V); the joint's acceleration
  per newton, |g2| of eq. (4.8), is 0.23 rad/s² at 0° (0.18 at ±45°), so the inverse
  I/r that model-based laws multiply by is 4.3 to 5.6 N per rad/s²;
* the muscles' whole torque is 450 N × 12.7 mm = 5.7 N m, the load's gravity torque 2.6 N m.

From these, four rules cover most fields:

* **rate** (1/s): a closed-loop decay rate of at most 200 1/s. Faster, the loop acts on
  the velocity filter's lag (157 rad/s) and on quantisation: at N = 200 the backstepping
  law already moves U by N · I/r · 0.067 rad/s ≈ 57 N per encoder count per sample, an
  eighth of the input range.
* **angle gain** (N/rad): at most 50 000 N/rad, the whole 450 N spent on a 0.5° error
  (135 encoder counts), ω_n = √(|g2| k) ≈ 108 rad/s below the velocity filter. More is a
  bang-bang law within a degree.
* **rate gain** (N s/rad): at most 850 N s/rad, so one count per sample moves the command by
  at most 57 N (an eighth of the range) and |g2| k_d ≤ 200 1/s, the rate rule.
* **integral gain** (N/(rad s)): at most 250 000 N/(rad s), so a 1° error takes at least
  0.1 s to wind the integral across the whole 450 N.

The twin's voltages scale the same rules by 12 V / 450 N. Checked values are also checked
by the controller's own settings (a gain N > 1 for backstepping, positive rates) after
these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hamlab.errors import ConfigError


@dataclass(frozen=True)
class LiveBound:
    """A closed range [lo, hi], or (lo, hi] when ``lo_open``; ``unit`` is for messages."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]{unit}"

    def check(self, name: str, value: Any) -> float:
        """``value`` as a float if in range, else a one-line :class:`ConfigError`."""
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{name} = {_short(value)}: expected a number in {self.describe()}")
        v = float(value)
        low_ok = v > self.lo if self.lo_open else v >= self.lo
        if not (low_ok and v <= self.hi):
            raise ConfigError(f"{name} = {v:g}: outside its live range {self.describe()}")
        return v


@dataclass(frozen=True)
class LiveRatio:
    """``numerator / denominator`` at most ``hi``: a rule two fields make together."""

    numerator: str
    denominator: str
    hi: float
    why: str


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:39] + "…"


# The rules of the module docstring, in the input's unit (N for the thesis plant, V for the twin).
RATE = LiveBound(0.0, 200.0, "1/s", lo_open=True)
ANGLE_GAIN = {"N": LiveBound(0.0, 50_000.0, "N/rad"), "V": LiveBound(0.0, 1_400.0, "V/rad")}
RATE_GAIN = {"N": LiveBound(0.0, 850.0, "N s/rad"), "V": LiveBound(0.0, 22.0, "V s/rad")}
INTEGRAL_GAIN = {"N": LiveBound(0.0, 250_000.0, "N/(rad s)"), "V": LiveBound(0.0, 6_800.0, "V/(rad s)")}

#: Backstepping's N: eq. (4.18) needs N > 1; N is the decay rate of z, so the rate rule.
BACKSTEPPING_N = LiveBound(1.0, 200.0, lo_open=True)
#: The adaptive law's γ: dϑ̂/dt = γ z φ with |φ| = 1/I ≈ 18 /(kg m²); at γ = 100 a rate
#: error of 1 rad/s moves ϑ̂ by 1.8 N m per 1 ms sample, the whole ±2 N m bound in about
#: one sample. Faster, the estimate jumps between its bounds on sensor noise.
ADAPTATION_GAIN = LiveBound(0.0, 100.0)
#: The bound on the estimated load torque: more than the muscles' whole 5.7 N m can only
#: saturate the command.
LOAD_TORQUE_BOUND = LiveBound(0.0, 5.7, "N m", lo_open=True)
#: Sliding mode's K: the muscles give the joint at most |g2| · 450 N ≈ 105 rad/s² (80 at
#: ±45°); a switching term of more than twice that only saturates the command.
SWITCHING_GAIN = LiveBound(0.0, 200.0, "rad/s²", lo_open=True)
#: Sliding mode's layer φ: thinner than one rate count per sample (0.067 rad/s) it is the
#: sign law, which chatters at the sample rate; 50 rad/s is ten times the fastest rate a
#: panel reference asks (±45° at 1 Hz peaks at 4.9 rad/s): wider, the switching term is gone.
BOUNDARY_LAYER = LiveBound(0.07, 50.0, "rad/s")
#: Impedance's K_v: the muscles' whole 5.7 N m on a 0.5° deflection (653 N m/rad);
#: ω_n = √(K_v / I) = 109 rad/s, below the velocity filter.
STIFFNESS = LiveBound(0.0, 650.0, "N m/rad", lo_open=True)
#: Impedance's B_v: one rate count per sample moves the torque by at most 0.67 N m (an
#: eighth of 5.7 N m), and B_v / I ≤ 183 1/s, the rate rule.
DAMPING = LiveBound(0.0, 10.0, "N m s/rad")
#: The twin cascade's rod loop V = k (x_d − x_a): its rate k v0 / V_s (v0 = 76 mm/s no-load,
#: V_s = 12 V) is 95 1/s at 15 000 V/m, where with the motor's 20 ms lag τ its damping
#: 1/(2√(k v0 τ / V_s)) is 0.36. More rings; the preset's 4000 V/m is a rate of 25 1/s.
ROD_GAIN = LiveBound(0.0, 15_000.0, "V/m", lo_open=True)


def _pid(unit: str) -> dict[str, LiveBound]:
    return {"kp": ANGLE_GAIN[unit], "ki": INTEGRAL_GAIN[unit], "kd": RATE_GAIN[unit]}


_ADAPTIVE = {
    "k1_per_s": RATE,
    "k2_per_s": RATE,
    "adaptation_gain": ADAPTATION_GAIN,
    "load_torque_bound_n_m": LOAD_TORQUE_BOUND,
}

#: The laws the twin runs in its generic cascade (only the rod gain is theirs to change live).
_TWIN_CASCADES = ("sliding_mode", "lqi", "pole_placement", "pipff", "fuzzy_pid", "neural", "mpc", "impedance")

#: (controller, the command's unit) -> {field: range}: every field the panel may change.
#: On the twin (unit V) each law runs inside a cascade whose rod gain is live too.
LIVE_BOUNDS: dict[tuple[str, str], dict[str, LiveBound]] = {
    ("backstepping", "N"): {"gain": BACKSTEPPING_N},
    ("backstepping", "V"): {"gain": BACKSTEPPING_N, "position_gain_v_per_m": ROD_GAIN},
    ("adaptive", "N"): dict(_ADAPTIVE),
    ("adaptive", "V"): {**_ADAPTIVE, "position_gain_v_per_m": ROD_GAIN},
    ("pid", "N"): _pid("N"),
    ("pid", "V"): _pid("V"),
    ("sliding_mode", "N"): {
        "lambda_per_s": RATE,
        "switching_gain_rad_per_s2": SWITCHING_GAIN,
        "boundary_layer_rad_per_s": BOUNDARY_LAYER,
    },
    ("pipff", "N"): {
        "kp_n_per_rad": ANGLE_GAIN["N"],
        "ki_n_per_rad_s": INTEGRAL_GAIN["N"],
        "kv_n_s_per_rad": RATE_GAIN["N"],
    },
    # The scheduled gains reach kp_max_scale (kd_max_scale) times these, 2 in the preset.
    ("fuzzy_pid", "N"): _pid("N"),
    ("neural", "N"): {"kp": ANGLE_GAIN["N"], "kd": RATE_GAIN["N"]},
    ("impedance", "N"): {"stiffness_n_m_per_rad": STIFFNESS, "damping_n_m_s_per_rad": DAMPING},
    **{(name, "V"): {"position_gain_v_per_m": ROD_GAIN} for name in _TWIN_CASCADES},
}

#: Rules two live fields make together, checked on the values they would have.
LIVE_RATIOS: dict[tuple[str, str], tuple[LiveRatio, ...]] = {
    ("sliding_mode", "N"): (
        LiveRatio(
            "switching_gain_rad_per_s2",
            "boundary_layer_rad_per_s",
            200.0,
            "inside the layer s decays at K/φ, which the rate rule keeps at most 200 1/s",
        ),
    ),
}


def live_fields(controller: str, unit: str | None) -> dict[str, LiveBound]:
    """The fields of ``controller`` (whose command is in ``unit``) the panel may change."""
    return LIVE_BOUNDS.get((controller, unit or ""), {})


def check_live(controller: str, unit: str | None, current: dict[str, Any], changes: dict[str, Any]) -> None:
    """Refuse, in one line naming the field, the value and the range, any change outside
    the table (``current``: the settings as they are)."""
    bounds = live_fields(controller, unit)
    for name, value in changes.items():
        bound = bounds.get(name)
        if bound is None:
            offered = ", ".join(bounds) or "none"
            raise ConfigError(
                f"{name}: not a parameter the panel changes on {controller} (live parameters: {offered})"
            )
        bound.check(name, value)
    after = {**current, **changes}
    for rule in LIVE_RATIOS.get((controller, unit or ""), ()):
        if rule.numerator not in changes and rule.denominator not in changes:
            continue
        num, den = float(after[rule.numerator]), float(after[rule.denominator])
        if den <= 0 or num / den > rule.hi:
            raise ConfigError(
                f"{rule.numerator} / {rule.denominator} = {num:g} / {den:g}: expected at most "
                f"{rule.hi:g} 1/s ({rule.why})"
            )
