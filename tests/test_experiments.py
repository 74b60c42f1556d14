"""Experiments: protocol signals, run directories, comparisons, the adaptive law,
robustness and the thesis report."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from hamlab import ConfigError, load_preset
from hamlab.cli import main
from hamlab.control import AdaptiveBackstepping, Backstepping, make_controller
from hamlab.experiments.protocols import available_protocols, load_protocol
from hamlab.experiments.report import pairs_of, reproduce_thesis
from hamlab.experiments.robustness import robustness
from hamlab.experiments.runs import rerun, run_protocol
from hamlab.params import RigParams
from hamlab.plant import ThesisPlant, TwinPlant
from hamlab.sim import Sine, Step, simulate


def test_every_builtin_protocol_loads_and_builds() -> None:
    names = available_protocols()
    assert {"step", "sine-0.1hz", "sine-0.2hz", "sweep", "square", "chirp", "prbs"} <= set(names)
    sweep = load_protocol("sweep")
    assert next(label for label, _ in sweep.runs()) == "sweep-0.05hz"
    assert (
        sweep.frequencies_hz is not None
        and min(sweep.frequencies_hz) == 0.05
        and max(sweep.frequencies_hz) == 1.0
    )


def test_protocol_signals_are_exact() -> None:
    t = np.linspace(0, 30, 300001)
    ((_, sine),) = load_protocol("sine-0.2hz").runs()
    a, r, acc = sine.evaluate(t)
    np.testing.assert_allclose(a, np.radians(20) * np.sin(2 * np.pi * 0.2 * t), atol=1e-12)
    np.testing.assert_allclose(r, np.radians(20) * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t), atol=1e-12)
    np.testing.assert_allclose(
        acc, -np.radians(20) * (2 * np.pi * 0.2) ** 2 * np.sin(2 * np.pi * 0.2 * t), atol=1e-12
    )
    ((_, chirp),) = load_protocol("chirp").runs()
    a, r, acc = chirp.evaluate(t)
    np.testing.assert_allclose(np.gradient(a, t)[1:-1], r[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(r, t)[1:-1], acc[1:-1], atol=1e-5)
    # the instantaneous frequency sweeps linearly from f0 (0.05 Hz) to f1 (0.5 Hz at 60 s)
    crossings = t[1:][np.diff(np.sign(a)) != 0]
    mids = 0.5 * (crossings[1:] + crossings[:-1])
    np.testing.assert_allclose(0.5 / np.diff(crossings)[1:], 0.05 + (0.45 / 60) * mids[1:], rtol=0.02)
    ((_, square),) = load_protocol("square").runs()
    a, r, _ = square.evaluate(t)
    assert np.degrees(a.min()) == pytest.approx(-10.0) and np.degrees(a.max()) == pytest.approx(15.0)
    np.testing.assert_allclose(np.gradient(a, t)[1:-1], r[1:-1], atol=1e-5)
    ((_, prbs),) = load_protocol("prbs").runs()
    a, _, _ = prbs.evaluate(np.arange(0.0, 60.0, 2.0) + 1.5)  # mid-hold samples
    np.testing.assert_allclose(np.abs(np.degrees(a)), 10.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            'name = "x"\nduration_s = 10.0\ntransient_s = 1.0\n[reference]\nkind = "sine"\namplitude_deg = 20.0\n',
            "needs frequency_hz",
        ),
        (
            'name = "x"\nduration_s = 10.0\ntransient_s = 12.0\n[reference]\nkind = "step"\namplitude_deg = 5.0\n',
            "transient_s",
        ),
        (
            'name = "x"\nduration_s = 10.0\ntransient_s = 1.0\nfrequencies_hz = [0.1]\n[reference]\nkind = "step"\n'
            "amplitude_deg = 5.0\n",
            "needs a sine or square",
        ),
        (
            'name = "x"\nduration_s = 10.0\ntransient_s = 1.0\n[reference]\nkind = "triangle"\n',
            "reference.kind",
        ),
        ('name = "x"\nduration_s = 10.0\n[reference\n', "not valid TOML"),
    ],
)
def test_bad_protocol_files_give_one_clear_line(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_protocol(f)
    assert "\n" not in str(info.value)


def test_runs_are_saved_and_repeat_exactly_from_their_directory(tmp_path: Path) -> None:
    (rec,) = run_protocol("step", "pid", "twin", out=tmp_path)
    d = rec.directory
    assert d is not None and {p.name for p in d.iterdir()} == {"signals.csv", "metrics.json", "config.json"}
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["rig"]["joint"]["load_mass_kg"] == 1.2247 and cfg["protocol"]["name"] == "step"
    again = rerun(d)
    assert again.metrics["max_error_deg"] == rec.metrics["max_error_deg"]
    np.testing.assert_array_equal(again.result.theta_rad, rec.result.theta_rad)
    assert main(["rerun", str(d), "--json"]) == 0
    with pytest.raises(ConfigError, match="not a run directory"):
        rerun(tmp_path)


def test_signals_csv_is_what_pandas_writes(tmp_path: Path) -> None:
    """The run's CSV writer is pandas' ``to_csv(float_format="%.10g")``, byte for byte."""
    import io

    import pandas as pd

    from hamlab.sim.result import _csv_text

    def by_pandas(signals: dict[str, np.ndarray]) -> str:
        buf = io.StringIO()
        pd.DataFrame(signals).to_csv(buf, index=False, float_format="%.10g")
        return buf.getvalue()

    odd = {
        "x": np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-300, 5e-324, 1.2345678901234, 1e20, 1.5e11]),
        "k": np.arange(10, dtype=np.int8),
        "flag": np.array([True, False] * 5),
        "f32": np.linspace(0.0, 1.0, 10, dtype=np.float32),
        "a,b": np.full(10, np.nan),
    }
    assert _csv_text(odd) == by_pandas(odd)
    (rec,) = run_protocol("step", "pid", "twin")
    path = rec.result.to_csv(tmp_path / "s.csv")
    header = "".join(f"# {k}: {v}\n" for k, v in rec.result.info.items())
    assert path.read_text("utf-8") == header + by_pandas(rec.result.signals())


def test_on_the_twin_pid_is_worse_and_backstepping_error_grows_with_frequency() -> None:
    bs = {
        f: run_protocol(f"sine-{f}hz", "backstepping", "twin")[0].metrics["max_error_deg"]
        for f in ("0.1", "0.2")
    }
    pid = run_protocol("sine-0.1hz", "pid", "twin")[0].metrics["max_error_deg"]
    assert pid > bs["0.1"]
    assert bs["0.2"] > bs["0.1"]  # as the thesis found (1.77° -> 3.08°)


def test_adaptive_law_is_the_thesis_law_with_thesis_gains(rig: RigParams) -> None:
    sine = Sine(0.2, math.radians(20.0))
    a = simulate(
        ThesisPlant(rig),
        AdaptiveBackstepping.thesis_equivalent(10.0, 0.001, rig),
        sine,
        duration_s=4.0,
        transient_s=0.0,
    )
    b = simulate(ThesisPlant(rig), Backstepping.from_params(rig), sine, duration_s=4.0, transient_s=0.0)
    np.testing.assert_allclose(a.input_command, b.input_command, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("plant_kind", ["thesis", "twin"])
def test_adaptive_term_removes_the_steady_error_of_a_30_percent_load_error(
    rig: RigParams, plant_kind: str
) -> None:
    heavy = load_preset("thesis", joint={"load_mass_kg": 1.3 * rig.joint.load_mass_kg})
    plant = ThesisPlant(heavy) if plant_kind == "thesis" else TwinPlant(heavy)
    target = Step(math.radians(5.0), step_time_s=1.0)
    errs = {}
    for name in ("backstepping", "adaptive"):
        res = simulate(
            plant, make_controller(name, rig, plant_kind), target, duration_s=30.0, transient_s=20.0
        )
        errs[name] = abs(math.degrees(res.error_rad[-1]))
    assert errs["backstepping"] > 3.0  # the thesis law cannot remove it (MODEL-NOTES §5)
    assert errs["adaptive"] < 0.05


def test_robustness_reports_a_seeded_distribution(rig: RigParams) -> None:
    a = robustness(rig, "adaptive", "twin", n=40, seed=3, progress=False)
    b = robustness(rig, "adaptive", "twin", n=40, seed=3, progress=False)
    np.testing.assert_array_equal(a.batch.max_error_deg, b.batch.max_error_deg)
    s = a.summary()
    q = s["max_error_deg_quantiles"]
    assert q["0.05"] <= q["0.5"] <= q["0.95"] <= s["max_error_deg_worst"]
    assert s["fraction_within_tolerance"] == pytest.approx(np.mean(a.batch.max_error_deg <= 3.0))
    assert len(set(a.batch.variants["load_mass_scale"].tolist())) == 40
    thesis_rob = robustness(rig, "backstepping", "thesis", n=40, seed=3, progress=False)
    adaptive_rob = robustness(rig, "adaptive", "thesis", n=40, seed=3, progress=False)
    assert adaptive_rob.fraction_within > thesis_rob.fraction_within


def test_cli_compare_and_robustness(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "compare",
                "--protocol",
                "sine-0.2hz",
                "--controllers",
                "backstepping,pid",
                "--json",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    rows = {r["controller"]: r for r in data["rows"]}
    for key in (
        "max_error_deg",
        "rms_error_deg",
        "max_error_pct_of_range",
        "settling_time_s",
        "control_effort",
        "peak_pressure_pa",
    ):
        assert key in rows["pid"]
    assert (tmp_path / "compare.png").is_file() and (tmp_path / "compare.md").is_file()
    assert main(["robustness", "--controller", "pid", "-n", "20", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_variants"] == 20 and 0.0 <= data["fraction_within_tolerance"] <= 1.0
    assert main(["compare", "--controllers", "lqr"]) == 2  # a usage error
    assert "expected names from" in capsys.readouterr().err


def test_reproduce_thesis_report_has_every_figure_and_pair(tmp_path: Path) -> None:
    summary = reproduce_thesis(tmp_path, n_variants=20, progress=False, calibration_evaluations=1)
    report = (tmp_path / "report.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    for name in (
        "fig5_5_identification.png",
        "fig5_5_calibrated_step.png",
        "fig5_6_sine_0p1hz.png",
        "fig5_7_sine_0p2hz.png",
        "fig5_8_backstepping_vs_pid.png",
        "sweep_error_vs_frequency.png",
    ):
        assert name in images
    for img in images:
        assert (tmp_path / img).stat().st_size > 10_000
    assert "measured on the real" in report and "simulation" in report
    saved = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "fig5_5",
        "fidelity",
        "fig5_6",
        "fig5_7",
        "fig5_8",
        "literature",
        "comparison",
        "sweep",
        "robustness",
    ):
        assert key in saved
    pairs = dict(pairs_of(saved))
    assert pairs["fig5_5.fit_linear_percent"]["thesis"] == 94.37
    assert pairs["fig5_5.fit_nonlinear_percent"]["thesis"] == 95.40
    assert pairs["fig5_6.max_error_deg"]["thesis"] == 1.77
    assert pairs["fig5_7.max_error_deg"]["thesis"] == 3.08
    assert pairs["literature.this_thesis_pct"]["thesis"] == pytest.approx(4.425)
    assert all(
        isinstance(p["hamlab"], float | bool | list)
        for k, p in pairs.items()
        if k != "literature.square_like_pct"
    )
    assert [r["max_error_pct_of_range"] for r in saved["literature"]["references"]] == [
        37.5,
        13.875,
        9.453,
        6.238,
        10.0,
    ]
    assert summary["fig5_8"]["pid_worse_than_backstepping"]["hamlab"] is True
