"""A tour of the API: the thesis case, the twin, a comparison, an identification.

python examples/quickstart.py        # writes its figures to ./quickstart-out/
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hamlab import load_preset
from hamlab.control import make_controller
from hamlab.experiments.compare import compare_controllers, markdown_table, overlay_plot
from hamlab.plant import ThesisPlant, TwinPlant
from hamlab.sim import Sine, Step, simulate
from hamlab.sysid.tfest import tfest

OUT = Path("quickstart-out")


def main() -> None:
    rig = load_preset("thesis")  # or load_preset("my-rig.toml"), or load_preset("thesis", joint={...})
    sine = Sine(frequency_hz=0.1, amplitude_rad=math.radians(20.0))

    # 1. The thesis law on the thesis model (eq. 3.12): the ZOH-limited floor.
    res = simulate(ThesisPlant(rig), make_controller("backstepping", rig, "thesis"), sine, duration_s=30.0)
    print(f"thesis model, backstepping: max error {res.metrics.max_error_deg:.3f} deg")
    res.plot(OUT / "thesis_model.png")

    # 2. The same law on the rig twin, driven through the hydraulic chain.
    twin = TwinPlant(rig)
    print("twin workspace:", twin.workspace())
    res = simulate(twin, make_controller("backstepping", rig, "twin"), sine, duration_s=30.0)
    print(
        f"twin, backstepping: max error {res.metrics.max_error_deg:.3f} deg, limits {res.limits['tripped']}"
    )
    res.to_pandas().to_csv(OUT / "twin_run.csv", index=False)

    # 3. Every controller on the same plant.
    recs = compare_controllers("sine-0.1hz", ["backstepping", "adaptive", "pid"], "twin", rig=rig)
    print(markdown_table(recs))
    overlay_plot(recs, path=OUT / "compare.png")

    # 4. Identify the closed loop from a step, as the thesis did with MATLAB.
    step = simulate(
        twin,
        make_controller("backstepping", rig, "twin"),
        Step(math.radians(10.0)),
        duration_s=20.0,
        transient_s=0.0,
    )
    est = tfest(np.degrees(step.reference_rad), np.degrees(step.theta_measured_rad), 0.001, n_poles=2)
    print(
        f"G(s) = {est.num_[0]:.4g} / (s^2 + {est.den_[1]:.4g} s + {est.den_[2]:.4g}), "
        f"fit {est.fit_percent_:.2f} %"
    )


if __name__ == "__main__":
    import warnings

    from hamlab.sim.simulator import LimitWarning

    warnings.simplefilter("ignore", LimitWarning)  # the limits are printed from result.limits
    OUT.mkdir(exist_ok=True)
    main()
