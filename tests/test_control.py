"""Controllers: the thesis law as printed, its Lyapunov function, the digital PID."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hamlab import ConfigError
from hamlab.control import PID, Backstepping, Measurement, OpenLoop, ReferenceSample, lyapunov_v2
from hamlab.params import RigParams
from hamlab.plant import ThesisPlant
from hamlab.sim import Sine, simulate


def test_backstepping_is_equation_4_21(rig: RigParams) -> None:
    ctrl = Backstepping.from_params(rig)
    j, m = rig.joint, rig.muscle
    Ml, Mf, L, r, g = (
        j.load_mass_kg,
        j.forearm_mass_kg,
        j.load_distance_m,
        j.muscle_moment_arm_m,
        j.gravity_m_per_s2,
    )
    I, N = j.inertia_kg_m2, 10.0
    rng = np.random.default_rng(2)
    for _ in range(50):
        x1, x2 = rng.uniform(-0.7, 0.7), rng.uniform(-2, 2)
        x1d, dx1d, ddx1d = rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), rng.uniform(-1, 1)
        x, xd = r * math.sin(x1), r * x2 * math.cos(x1)
        K = m.stiffness_inflation(x) + m.stiffness_deflation(x)
        C = m.damping_inflation(xd) + m.damping_deflation(xd)
        U = (1 / (-(r / I) * math.cos(x1))) * (
            -N * (x2 + x1 - x1d - dx1d)
            + ddx1d
            + (Ml * g * L + Mf * g * L / 2) / I * math.sin(math.pi / 4 + x1)
            + r**2 / I * C * x2 * math.cos(x1) ** 2
            + r**2 / I * K * math.sin(x1) * math.cos(x1)
        )
        got = ctrl.step(0.0, Measurement(x1, x2), ReferenceSample(x1d, dx1d, ddx1d))
        assert got == pytest.approx(U, rel=1e-10)


@pytest.mark.parametrize("gain", [1.0, 0.5, -3.0])
def test_backstepping_gain_must_exceed_one(gain: float) -> None:
    with pytest.raises(ConfigError, match="N > 1"):
        Backstepping(gain=gain, sample_period_s=0.001)


def _v2_run(ideal_rig: RigParams, ts: float, x0: list[float]) -> tuple[np.ndarray, np.ndarray, float]:
    from hamlab import load_preset

    rig = load_preset(
        "thesis",
        sensor={"bits": 32, "velocity": "true"},
        controller={"backstepping": {"sample_period_s": ts}},
    )
    res = simulate(
        ThesisPlant(rig),
        Backstepping.from_params(rig),
        Sine(0.1, math.radians(20.0)),
        duration_s=20.0,
        initial_state=x0,
        transient_s=10.0,
    )
    v2 = lyapunov_v2(res.theta_rad, res.omega_rad_per_s, res.reference_rad, res.reference_rate_rad_per_s)
    return res.time_s, v2, res.metrics.max_error_deg


def test_lyapunov_v2_decreases_between_samples_up_to_the_zoh_effect(ideal_rig: RigParams) -> None:
    """On the exact model, V2 of (4.16) falls at every sample until it meets the ZOH floor;
    the increases left there shrink like T³ (the ZOH's perturbation of V̇2)."""
    rises = []
    for ts in (0.002, 0.001):
        t, v2, _ = _v2_run(ideal_rig, ts, [math.radians(-10.0), 0.0])
        dv = np.diff(v2)
        above_floor = v2[:-1] > 1e-4 * v2[0]
        assert np.all(dv[above_floor] < 0)
        # V̇2 ≤ −2 min(1, N − 1) V2 in continuous time: the sampled decay is close to that.
        k = int(np.argmax(~above_floor))
        assert v2[k] < v2[0] * math.exp(-1.9 * t[k])
        rises.append(max(dv.max(), 0.0))
    assert rises[1] < rises[0] / 4


def test_tracking_error_falls_to_the_zoh_floor_and_pid_is_worse(ideal_rig: RigParams) -> None:
    _, _, e2 = _v2_run(ideal_rig, 0.002, [0.0, 0.0])
    _, _, e1 = _v2_run(ideal_rig, 0.001, [0.0, 0.0])
    assert e1 < 0.05  # degrees, at 1 ms
    assert e2 / e1 == pytest.approx(2.0, rel=0.1)  # the floor is first order in T
    pid = simulate(
        ThesisPlant(ideal_rig),
        PID.from_params(ideal_rig),
        Sine(0.1, math.radians(20.0)),
        duration_s=20.0,
        transient_s=10.0,
    )
    assert pid.metrics.max_error_deg > 10 * e1


def _pid(**kw: object) -> PID:
    args: dict = {
        "kp": 0.0,
        "ki": 0.0,
        "kd": 0.0,
        "sample_period_s": 0.01,
    }
    args.update(kw)
    return PID(**args)


def test_pid_terms() -> None:
    p = _pid(kp=100.0, ki=50.0)
    outs = [p.step(0.01 * k, Measurement(0.0, 0.0), ReferenceSample(0.1)) for k in range(3)]
    # P = 10, integral grows by ki T e = 0.05 per sample after each output
    assert outs == pytest.approx([10.0, 10.05, 10.10])
    p.reset()
    assert p.step(0.0, Measurement(0.0, 0.0), ReferenceSample(0.1)) == pytest.approx(10.0)
    rev = _pid(kp=100.0, action="reverse")
    assert rev.step(0.0, Measurement(0.0, 0.0), ReferenceSample(0.1)) == pytest.approx(-10.0)


def test_pid_derivative_is_filtered_and_on_measurement() -> None:
    kd, tf, ts = 2.0, 0.05, 0.001
    p = _pid(kd=kd, derivative_filter_s=tf, sample_period_s=ts)
    # A reference step gives no derivative kick.
    assert p.step(0.0, Measurement(0.0, 0.0), ReferenceSample(1.0)) == 0.0
    # A measurement ramp of slope 3 rad/s: the filtered derivative settles at −kd·3.
    outs = [p.step(ts * k, Measurement(3.0 * ts * k, 0.0), ReferenceSample(1.0)) for k in range(1, 2000)]
    assert outs[-1] == pytest.approx(-kd * 3.0, rel=1e-6)
    # ... through a first-order lag of time constant tf: 63 % after tf.
    assert outs[round(tf / ts) - 1] == pytest.approx(-kd * 3.0 * (1 - math.exp(-1)), rel=0.03)


@pytest.mark.parametrize("mode", ["clamp", "back-calculation"])
def test_pid_anti_windup_recovers_faster_than_none(mode: str) -> None:
    def run(aw: str) -> int:
        p = _pid(
            kp=1.0,
            ki=10.0,
            output_min=-1.0,
            output_max=1.0,
            anti_windup=aw,
            tracking_time_s=0.05,
        )
        for k in range(300):  # saturated for 3 s on a large error
            p.step(0.01 * k, Measurement(0.0, 0.0), ReferenceSample(5.0))
        for k in range(300, 3000):  # the error reverses: count samples until the output leaves +1
            if p.step(0.01 * k, Measurement(0.0, 0.0), ReferenceSample(-0.5)) < 1.0:
                return k - 300
        return 10**6

    assert run(mode) < run("none") / 5


def test_pid_bumpless_start_and_time_injection() -> None:
    p = _pid(kp=100.0, ki=10.0)
    p.bumpless_start(-146.0, Measurement(0.1, 0.0), ReferenceSample(0.2))
    assert p.step(0.0, Measurement(0.1, 0.0), ReferenceSample(0.2)) == pytest.approx(-146.0)
    with pytest.raises(ConfigError, match="time must increase"):
        p.step(0.0, Measurement(0.1, 0.0), ReferenceSample(0.2))
    # The integrator uses the injected time step, not the nominal period.
    q = _pid(ki=1.0)
    q.step(0.0, Measurement(0.0, 0.0), ReferenceSample(1.0))
    assert q.step(0.5, Measurement(0.0, 0.0), ReferenceSample(1.0)) == pytest.approx(0.01)
    assert q.step(1.5, Measurement(0.0, 0.0), ReferenceSample(1.0)) == pytest.approx(0.51)


def test_pid_rejects_bad_settings() -> None:
    with pytest.raises(ConfigError, match="kp"):
        _pid(kp=-1.0)
    with pytest.raises(ConfigError, match="anti_windup"):
        _pid(anti_windup="magic")
    with pytest.raises(ConfigError, match="sample_period_s"):
        _pid(sample_period_s=0.0)


def test_open_loop_passes_the_command_through() -> None:
    ol = OpenLoop(lambda t: 3.0 * t, sample_period_s=0.01)
    assert ol.step(2.0, Measurement(1.0, 1.0), ReferenceSample(0.0)) == 6.0
    with pytest.raises(ConfigError, match="strictly increasing"):
        OpenLoop(([0.0, 0.0], [1.0, 2.0]), sample_period_s=0.01)
