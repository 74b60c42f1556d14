"""Regenerate hamlab's shipped example data (all synthetic) from the twin and the models.

    python examples/make_example_data.py

* twin_step.csv: the twin under the thesis backstepping cascade, a 10° reference step,
  sampled at 10 ms with 0.02° of sensor noise (the thesis identified its closed loop
  from such a step: reference angle in, measured angle out).
* twin_prbs.csv: the twin driven open loop by a ±3 V pseudo-random binary voltage,
  5 ms, 0.02° noise; for grey-box calibration.
* force_map.csv: a static force map from Tondu–Lopez with a 60 kPa dead zone, 1 N noise.
* hanging_steady.csv / hanging_transient.csv: hanging-mass tests of eq. (3.4) with the
  thesis preset's K_i, K_d, C_i, C_d as the truth, 0.02 mm displacement noise.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hamlab import load_preset
from hamlab.control import OpenLoop, make_controller
from hamlab.muscle import PassiveElement
from hamlab.plant import TwinPlant
from hamlab.sim import Step, simulate
from hamlab.sim.simulator import LimitWarning
from hamlab.sysid.characterize import _force_per_pa

OUT = Path(__file__).resolve().parents[1] / "src" / "hamlab" / "data" / "examples"
G = 9.80665


def write(name: str, frame: pd.DataFrame, comment: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.csv"
    with path.open("w", encoding="utf-8", newline="") as fh:
        fh.write("".join(f"# {line}\n" for line in comment.splitlines()))
        frame.to_csv(fh, index=False, float_format="%.8g")
    print(f"wrote {path} ({len(frame)} rows)")


def main() -> None:
    rng = np.random.default_rng(2024)
    rig = load_preset("thesis")
    twin = TwinPlant(rig)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LimitWarning)
        step = simulate(
            twin,
            make_controller("backstepping", rig, "twin"),
            Step(math.radians(10.0), step_time_s=1.0),
            duration_s=20.0,
            transient_s=0.0,
        )
        k = slice(None, None, 10)
        write(
            "twin_step",
            pd.DataFrame(
                {
                    "time_s": step.time_s[k],
                    "reference_deg": np.degrees(step.reference_rad[k]),
                    "theta_deg": np.degrees(step.theta_rad[k]) + rng.normal(0, 0.02, step.time_s[k].size),
                }
            ),
            "SYNTHETIC: rig twin (thesis preset), backstepping cascade, 10 deg step at 1 s.\n"
            "Made by examples/make_example_data.py. Reference angle in, measured angle out.",
        )
        t = np.arange(0.0, 10.0, 0.005)
        volts = np.repeat(rng.choice([-3.0, 3.0], size=t.size // 100 + 1), 100)[: t.size]
        ol = simulate(
            twin,
            OpenLoop((t, volts), 0.005),
            Step(0.0),
            duration_s=float(t[-1]),
            transient_s=0.0,
            hold_start=False,
        )
        write(
            "twin_prbs",
            pd.DataFrame(
                {
                    "time_s": ol.time_s,
                    "voltage_v": ol.input_applied,
                    "theta_deg": np.degrees(ol.theta_rad) + rng.normal(0, 0.02, ol.time_s.size),
                }
            ),
            "SYNTHETIC: rig twin (thesis preset) driven open loop by a +-3 V PRBS, 5 ms.\n"
            "Made by examples/make_example_data.py. For hamlab calibrate.",
        )
    # force map with a dead zone
    P, L = np.meshgrid(np.linspace(0.0, 1.0e6, 11), np.linspace(0.095, 0.127, 9))
    eps = (0.127 - L) / 0.127
    F = np.maximum(np.maximum(P - 6e4, 0) * _force_per_pa(eps, 0.00635, math.radians(30.0), 1.2), 0)
    F = np.maximum(F + rng.normal(0, 1.0, F.shape), 0.0)
    write(
        "force_map",
        pd.DataFrame({"pressure_pa": P.ravel(), "length_m": L.ravel(), "force_n": F.ravel()}),
        "SYNTHETIC: Tondu-Lopez (D0 6.35 mm, a0 30 deg, k 1.2, L0 127 mm) with a 60 kPa dead zone,\n"
        "1 N noise, forces floored at zero. Made by examples/make_example_data.py.",
    )
    # hanging-mass tests: K(x) x = F_c - M g at rest; (3.4) in motion
    pe = PassiveElement.from_params(rig.muscle)
    levels = {2.0e5: 26.0, 3.0e5: 29.0, 4.0e5: 32.0}  # contractile force of each pressure level (N)
    rows, trows = [], []
    for phase, infl in (("inflation", True), ("deflation", False)):
        for p_pa, fc in levels.items():
            for m in np.linspace(2.2, 2.6, 6):
                x = brentq(
                    lambda x, i=infl, f=fc, mm=m: pe.stiffness_n_per_m(x, i) * x - (f - mm * G), -0.05, 0.08
                )
                rows.append((m, p_pa, x + rng.normal(0, 2e-5), phase))
    write(
        "hanging_steady",
        pd.DataFrame(rows, columns=["mass_kg", "pressure_pa", "displacement_m", "phase"]),
        "SYNTHETIC: hanging-mass steady states of eq. (3.4), thesis preset K_i = K_d as truth.\n"
        "Made by examples/make_example_data.py.",
    )
    test = 0
    for phase, infl in (("inflation", True), ("deflation", False)):
        for p_pa, fc in levels.items():
            m = 2.4
            x_eq = brentq(
                lambda x, i=infl, f=fc, mm=m: pe.stiffness_n_per_m(x, i) * x - (f - mm * G), -0.05, 0.08
            )
            x0 = x_eq - 0.004 if infl else x_eq + 0.004

            def rhs(t: float, s: np.ndarray, fc: float = fc, m: float = m, infl: bool = infl) -> list[float]:
                x, v = s
                k, c = pe.stiffness_n_per_m(x, infl), pe.damping_n_s_per_m(v, infl)
                return [v, (fc - m * G - c * v - k * x) / m]

            tt = np.arange(0.0, 1.5, 0.002)
            sol = solve_ivp(rhs, (0, tt[-1]), [x0, 0.0], t_eval=tt, rtol=1e-10, atol=1e-12)
            for ti, xi in zip(tt, sol.y[0], strict=True):
                trows.append((test, ti, xi + rng.normal(0, 2e-5), m, p_pa, phase))
            test += 1
    write(
        "hanging_transient",
        pd.DataFrame(trows, columns=["test", "time_s", "displacement_m", "mass_kg", "pressure_pa", "phase"]),
        "SYNTHETIC: hanging-mass transients of eq. (3.4), released 4 mm from rest, thesis preset\n"
        "K and C as truth. Made by examples/make_example_data.py.",
    )


if __name__ == "__main__":
    main()
