"""Host-side checks on each reading, before the controller: one piece of code for the
rig runner and the simulator's plain loop.

The interlocks (:mod:`hamlab.loop.interlocks`) judge one sample against fixed limits; these
checks judge a reading against its history, the commands applied and the plant's models.
:meth:`HostChecks.check` runs them in this order and returns the first that fails as a
:class:`Trip` (codes of :mod:`hamlab.loop.interlocks`), which the caller latches. Each runs
on the plants that declare what it needs (``measured``, ``input_unit``, ``parts``):

* **spike** (``TRIP_SPIKE``): the angle moved more in one interval than
  ``max_angle_rate_rad_per_s`` allows: at the sample it happens (a spike at the first
  sample: at the second, when the reading jumps back).
* **frozen** (``TRIP_FROZEN_SENSOR``; a rod reading): the angle reading repeats bit for
  bit while the rod travels ``frozen_rod_travel_m``, a line's pressure changes
  ``frozen_pressure_change_pa``, or the lines' oil computed with the frozen angle changes
  ``max_oil_change_m3`` (a closed line keeps its oil: only a joint that moved changes it).
* **model residual** (``TRIP_MODEL_RESIDUAL``; ``parts.rk4_step(θ, ω, u, dt, p)``, the
  thesis plant, whose one sensor is the angle): an observer runs the plant's own model on
  the commands applied, corrected by every reading that moves (:class:`_JointModel`).
  While the reading repeats bit for bit (a stuck 16-bit converter repeats its code) the
  model runs open loop, and the check trips when its joint is ``model_residual_rad``
  from the frozen reading. From rest, a command that asks the joint for an acceleration
  α is seen after √(2 ``model_residual_rad`` / α) plus at most three periods: with the
  default 1°, **within 0.45 s once the command asks for 10°/s²** (0.32 s at 20°/s², 0.63 s
  at 5°/s²). A reading that sticks while the joint moves is seen sooner (mid-sine at
  12.6°/s: 0.05–0.08 s in the tests; at the sine's peak, 0.27–0.86 s).
* **stall** (``TRIP_ACTUATOR_STALL``; a rod reading and a motor voltage or rod target):
  over the last ``stall_time_s`` the command asked the rod (through the actuator's own
  model: its speed-force line at the measured load, its motor lag) for a *signed* mean
  of more than ``stall_command_fraction`` of full speed, and the rod covered less than
  ``stall_travel_fraction`` of that travel. Chatter (sliding mode) asks for nothing on
  average; a rod at the end of its stroke is held by its limit switch, not stalled.
* **leak** (``TRIP_LEAK``; the rod, both lines, ``parts.oil_volumes_at_zero_gauge_m3``):
  a line's oil, from the measured angle, rod and pressure, ``max_oil_change_m3`` away
  from the first sample's.
* **tracking** (``TRIP_TRACKING``): the reading ``max_tracking_error_rad`` from the
  reference, plus an allowance for what no joint could follow (:class:`HostCheckSettings`).

Undetectable while harmless. A stuck reading or a stalled actuator matters only once the
command asks for motion; until then nothing here sees it, and what "harmless" means is:

* thesis plant, stuck reading: until the check trips the model's joint, and so (to the
  model's accuracy) the true one, is within ``model_residual_rad`` of the reading. A law
  that holds its command on a held reference holds the joint; a new step, or an
  integrator winding up on the frozen error, moves the model and trips.
* twin, stuck reading: until the rod has moved ``frozen_rod_travel_m``, a pressure
  ``frozen_pressure_change_pa`` or the oil ``max_oil_change_m3``, the joint, held by the
  closed lines and the worm gear, is within about 0.7° of the reading (0.64° at most in
  the tests). Twin backstepping asks the rod for little when the angle freezes (its
  outer law's gain is 43 N/rad): on a held step nothing moves and nothing trips.
* twin, stalled actuator: while the command asks for less than ``stall_command_fraction``
  of full speed, a still rod is what the worm gear does with a near-zero command.

Nothing assumes a rate: every time is relative to the actual interval (the nominal period
at the first sample). :meth:`HostChecks.warm_up` calls every numba path on scratch data.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from hamlab.control.signals import M_OMEGA, M_PB, M_PT, M_ROD, M_THETA, N_SIGNALS, R_ANGLE
from hamlab.errors import ConfigError
from hamlab.hydraulics.actuator import actuator_speed_command
from hamlab.loop import interlocks as il

FloatArray = npt.NDArray[np.float64]

#: A rod within this of an end of its stroke, asked to go on, is held by the limit
#: switch, not stalled (the rod potentiometer reads to about 0.1 mm).
END_OF_STROKE_M = 0.5e-3


@dataclass(frozen=True)
class HostCheckSettings:
    """What the host-side checks allow, each default argued beside it.

    ``math.inf`` turns a limit off; every value must be > 0. The first seven fields are
    the rig runner's former ``RunnerSettings`` fields, with their names and defaults
    (``stall_command_fraction`` now bounds the *signed* mean command, not the mean |command|).
    """

    #: Rod travel (m) with the angle reading frozen that trips: 1 mm, 13 ms at full speed
    #: and about 0.5° of joint (130 LSB of the 16-bit angle).
    frozen_rod_travel_m: float = 0.001
    #: Fastest angle change (rad/s) a reading may show: 2000°/s, four times the thesis
    #: model's fastest (470°/s at ±450 N) and thirty times the twin's (65°/s at 12 V).
    max_angle_rate_rad_per_s: float = math.radians(2000.0)
    #: A line's pressure change (Pa) with the angle frozen that trips: with the rod still a
    #: closed line's pressure changes only if its muscle moves; 0.2 MPa, a tenth of the rating.
    frozen_pressure_change_pa: float = 2.0e5
    #: The signed mean of the rod speed the command asks for over ``stall_time_s``, as a
    #: fraction of full speed, that counts as asking the rod to move: 5 % asks for 0.76 mm
    #: in 0.2 s, which a healthy rod covers (the clean runs of the tests: no trip). Twin
    #: backstepping asks for about 10 % on the sine, so 15 % (the former default) left its
    #: stall to tracking, 3 s later; at 5 % it trips 0.12 s after the stall.
    stall_command_fraction: float = 0.05
    #: The stall check's window (s): ten motor time constants, and long enough for a
    #: chattering command (sliding mode at 50 Hz is a ±12 V limit cycle of 6 Hz) to average out.
    stall_time_s: float = 0.2
    #: Largest tracking error (rad) outside a reference's jumps: 10°, above the worst of the
    #: shipped laws on the shipped sine (8.4°, PID on the twin), and what a stuck sensor ends
    #: in when nothing else moves.
    max_tracking_error_rad: float = math.radians(10.0)
    #: A line's oil change (m³ at zero gauge) that trips: 0.02 mL of the line's 18 mL (on the
    #: stiff biceps line 0.4 MPa); a 0.1 mL/s leak is seen in 0.2 s. On a real rig the line
    #: model's error sets how small this can be.
    max_oil_change_m3: float = 0.02e-6
    #: The fraction of the asked travel the rod must cover over ``stall_time_s``: a healthy
    #: rod covers at least 94 % of it in every clean run of the tests (the actuator's model
    #: knows its load and lag), a stalled one none; half is a slipping drive.
    stall_travel_fraction: float = 0.5
    #: How far (rad) the model's joint may move from a frozen reading before the residual
    #: trips: 1°, the distance the joint may travel unseen (24° short of the end stops from
    #: the thesis's ±20°); 70 times the model's largest error over the frozen stretches of
    #: clean runs (0.014°: the reading repeats for 60 ms at a sine's peak, for 19 s on a held
    #: step), with no trip when the plant's gravity, stiffness, damping or inertia are 20 %
    #: off its model; and small enough to see 10°/s² within 0.45 s.
    model_residual_rad: float = math.radians(1.0)
    #: Bandwidth (Hz) of the model's observer (three error poles at exp(−2π f dt)): its rate
    #: and load estimates settle within about 0.3 s after the reading moves, and the 16-bit
    #: angle's quantisation moves the load estimate by 0.001 N m at most (1°/s² of model).
    model_observer_hz: float = 5.0
    #: The reference rate (rad/s) a joint can follow: 60°/s, about the twin's at full actuator
    #: speed (65°/s); the shipped references are slower but for the sweep's top sines. The
    #: part of any faster change (a step's jump; the start, from where the joint stands) is
    #: added to the tracking limit.
    tracking_followable_rate_rad_per_s: float = math.radians(60.0)
    #: Time constant (s) of the tracking allowance's decay: 2 s, above the slowest shipped
    #: law's settling (backstepping on the twin: its step error falls by e in 1.25 s), so an
    #: error that decays as fast as the slowest law never trips and one that stays trips.
    tracking_settle_s: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, float | int) and not isinstance(v, bool) and v > 0):
                raise ConfigError(
                    f"host check {f.name} = {v!r} is invalid: expected a number > 0 "
                    "(math.inf turns the check off)"
                )
        for name in ("stall_travel_fraction",):
            if getattr(self, name) >= 1.0:
                raise ConfigError(f"host check {name} = {getattr(self, name)!r} must lie in (0, 1)")


class Trip(NamedTuple):
    """A failed host check: its trip code (:data:`hamlab.loop.interlocks.REASONS`), the
    offending value and the limit it broke (in the code's unit), and a detail for people."""

    code: int
    value: float
    limit: float
    detail: str


def observer_gains(dt_s: float, bandwidth_hz: float) -> tuple[float, float, float]:
    """Gains of a (angle, rate, acceleration-bias) observer whose three error poles sit at
    r = exp(−2π f dt): k_θ = 1 − r³, k_ω = (3c² − 1.5c³)/dt, k_a = c³/dt², c = 1 − r.

    Pole placement (predict, then correct) on the constant-acceleration transition, the
    model's own dynamics being slow beside the observer's; at r = 0 it is the dead-beat
    α-β-γ filter. The poles are exp(−2π f dt) at any dt: the same filter at every rate."""
    r = math.exp(-2.0 * math.pi * bandwidth_hz * dt_s)
    c = 1.0 - r
    return 1.0 - r**3, (3.0 * c * c - 1.5 * c**3) / dt_s, c**3 / (dt_s * dt_s)


class _JointModel:
    """The joint's motion predicted by the plant's own model (``parts.rk4_step``) on the
    commands applied, corrected by the readings while they move (an observer of angle,
    rate and load torque), open loop while the reading is frozen.

    The load torque (N m, the model's ``I_TAU_EXT`` slot) takes up what the model does not
    know (a person's arm, the model's own error) while the reading moves, so a joint that
    holds still under a steady command is predicted to hold still; it stays at its last
    estimate while the reading is frozen."""

    def __init__(
        self, parts: Any, packed: FloatArray, max_step_s: float, settings: HostCheckSettings
    ) -> None:
        self.rk4 = parts.rk4_step
        self.p = np.array(packed, dtype=np.float64)
        self.i_tau = int(parts.I_TAU_EXT)
        self.inertia = float(self.p[int(parts.I_INERTIA)])
        self.tau0 = float(self.p[self.i_tau])
        self.max_step_s = float(max_step_s)
        self.bandwidth_hz = float(settings.model_observer_hz)
        self.reset()

    def reset(self) -> None:
        self.theta = math.nan
        self.omega = 0.0
        self.tau = 0.0
        self.horizon = 0.0
        self.p[self.i_tau] = self.tau0

    def start(self, theta: float, omega: float) -> None:
        """Anchor at a reading: at rest unless a rate is read (a run starts at rest)."""
        self.theta, self.omega = theta, omega if math.isfinite(omega) else 0.0
        self.horizon = 0.0

    def predict(self, u: float, dt: float) -> None:
        """Advance over the last interval under the command applied then."""
        n = max(1, math.ceil(dt / self.max_step_s - 1e-9))
        h = dt / n
        th, w = self.theta, self.omega
        for _ in range(n):
            th, w = self.rk4(th, w, u, h, self.p)
        self.theta, self.omega = float(th), float(w)
        self.horizon += dt

    def correct(self, theta_read: float) -> None:
        """Correct by a reading that moved. The gains are those of one step as long as
        the prediction since the last correction: a reading that stood still for a while
        (a slow creep moves a 16-bit angle by one LSB in hundreds of samples) corrects
        like one long sample, not as if the whole drift were one sample's error."""
        if not self.horizon > 0.0:  # no time has passed: nothing to correct
            return
        k_th, k_w, k_a = observer_gains(self.horizon, self.bandwidth_hz)
        self.horizon = 0.0
        e = theta_read - self.theta
        self.theta += k_th * e
        self.omega += k_w * e
        self.tau += k_a * e * self.inertia
        self.p[self.i_tau] = self.tau0 + self.tau

    def warm_up(self) -> None:
        """Compile (or load) the model's step on scratch data."""
        self.rk4(0.0, 0.0, 0.0, 1e-3, self.p.copy())


def _oil_change(oil: tuple[float, float], ref: tuple[float, float]) -> float:
    return max(abs(oil[0] - ref[0]), abs(oil[1] - ref[1]))


class HostChecks:
    """The host-side checks of one run (see the module docstring).

    Parameters
    ----------
    plant
        A hamlab plant (:class:`~hamlab.plant.ThesisPlant`, :class:`~hamlab.plant.TwinPlant`
        or one like them): what it measures (``measured``), its input (``input_unit``,
        ``input_limits``), its numba ``parts`` and ``packed`` parameters, its ``params``.
        Each check runs where the plant declares what it needs.
    settings
        The limits (:class:`HostCheckSettings`).
    period_s
        The loop's nominal period: the interval assumed at the first sample.
    measured
        The signals this rig's sensors read, if not all the plant's (a rig without
        pressure sensors has no leak check).

    Examples
    --------
    >>> import numpy as np
    >>> from hamlab import load_preset
    >>> from hamlab.plant import ThesisPlant
    >>> checks = HostChecks(ThesisPlant(load_preset("thesis")), HostCheckSettings(), 1e-3)
    >>> checks.warm_up()
    >>> r = np.array([0.0, np.nan, np.nan, np.nan, np.nan])
    >>> checks.check(0.0, r, np.nan, np.zeros(3)) is None
    True
    >>> checks.check(1e-3, r + 0.5, -146.0, np.zeros(3)).code == il.TRIP_SPIKE
    True
    """

    def __init__(
        self,
        plant: Any,
        settings: HostCheckSettings,
        period_s: float,
        *,
        measured: Iterable[str] | None = None,
    ) -> None:
        if not (isinstance(period_s, float | int) and math.isfinite(period_s) and period_s > 0):
            raise ConfigError(f"host checks period_s = {period_s!r}: expected a number of seconds > 0")
        if not isinstance(settings, HostCheckSettings):
            raise ConfigError(f"host checks settings = {settings!r}: expected a HostCheckSettings")
        self.settings = settings
        self.period_s = float(period_s)
        measured = set(plant.measured if measured is None else measured)
        parts = plant.parts
        self._has_rod = "rod_position_m" in measured
        lo, hi = plant.input_limits
        self._u_lo, self._u_hi = float(lo), float(hi)
        # The model residual: where the plant declares its joint's model.
        self._model: _JointModel | None = None
        if all(hasattr(parts, a) for a in ("rk4_step", "I_TAU_EXT", "I_INERTIA")) and math.isfinite(
            settings.model_residual_rad
        ):
            self._model = _JointModel(parts, plant.packed, plant.params.simulation.max_plant_step_s, settings)
        # The stall check: a rod reading and an actuator command (a voltage or a rod target),
        # judged with the actuator's parameters (``[twin.actuator]``).
        self._stall_mode = plant.input_unit if self._has_rod and plant.input_unit in ("V", "m") else ""
        self._stroke = 0.0
        if self._stall_mode:
            act = plant.params.twin.actuator
            self._v0 = float(act.no_load_speed_m_per_s)
            self._v_supply = float(act.supply_voltage_v)
            self._k_pos = float(act.position_gain_per_s)
            self._stroke = float(act.stroke_m)
            self._f_dyn = float(act.dynamic_force_n)
            self._tau_motor = max(float(act.motor_time_constant_s), 1e-6)
        self._force_fn = getattr(parts, "actuator_force_n", None)
        # The leak check: the rod, both lines and the twin's line model.
        self._oil_fn = getattr(parts, "oil_volumes_at_zero_gauge_m3", None)
        if not (self._has_rod and {"biceps_pressure_pa", "triceps_pressure_pa"} <= measured):
            self._oil_fn = None
        self._p = np.array(plant.packed, dtype=np.float64)  # a private copy
        self._y = np.zeros(max(6, int(getattr(parts, "N_STATES", 6))))
        self.reset()

    # -- lifecycle ------------------------------------------------------------------
    def reset(self) -> None:
        """Start afresh (a new run): no history, no reference for the oil."""
        self._k = 0
        self._t_last = math.nan
        self._last = np.full(N_SIGNALS, np.nan)
        self._frozen_rod = math.nan
        self._frozen_p = (math.nan, math.nan)
        self._frozen_since = math.nan
        self._stall: deque[tuple[float, float, float]] = deque()
        self._asked_m = 0.0
        self._v_asked = 0.0
        self._oil0: tuple[float, float] | None = None
        self._oil_last: tuple[float, float] | None = None
        self._frozen_oil: tuple[float, float] | None = None
        self._allow = 0.0
        self._ref_last = math.nan
        if self._model is not None:
            self._model.reset()

    def warm_up(self) -> None:
        """Call every numba path once on scratch data (and :meth:`check` on a few scratch
        samples: a repeat, a spike), then :meth:`reset`: nothing compiles or loads after the
        first sample."""
        if self._model is not None:
            self._model.warm_up()
        if self._oil_fn is not None:
            self._oil_fn(self._y, self._p)
        if self._stall_mode:
            self._asked_speed(0.0, 0.0, 1e6, 1e5)  # the actuator's model (and the force's)
        ref = np.zeros(3)
        base = np.array([0.0, math.nan, 0.5 * self._stroke, 1e6, 1e5])
        moved = base.copy()
        moved[M_THETA] += 1e-4
        moved[M_ROD] += 2e-3
        spike = base.copy()
        spike[M_THETA] = 1.0
        u = 0.5 * (self._u_lo + self._u_hi)
        for k, r in enumerate((base, moved, moved, moved, spike, base)):
            self.check(k * self.period_s, r, u if k else math.nan, ref)
        self.reset()

    @property
    def model_angle_rad(self) -> float:
        """The joint's angle as the model residual's observer has it (NaN on a plant without
        a model): after a model-residual trip, a better guess of where the joint is than
        the frozen reading (the model's joint has moved ``model_residual_rad`` from it)."""
        return math.nan if self._model is None else self._model.theta

    # -- the checks -----------------------------------------------------------------
    def check(
        self, t_s: float, reading: FloatArray, last_command: float, reference: FloatArray
    ) -> Trip | None:
        """Run the checks on the reading at ``t_s``; the first that fails, or None.

        ``reading``: the 5-signal vector (:mod:`hamlab.control.signals`; NaN where not
        measured). ``last_command``: the command applied over the interval that ended now
        (NaN at the first sample, or when unknown: the model then re-anchors to the
        reading). ``reference``: (angle, rate, acceleration) at ``t_s``. Every sample
        updates the checks' state, whatever they find; the caller latches the first trip.
        """
        cfg = self.settings
        t = float(t_s)
        dt = self.period_s if self._k == 0 else max(t - self._t_last, 0.0)
        th = float(reading[M_THETA])
        rod = float(reading[M_ROD])
        pb, pt = float(reading[M_PB]), float(reading[M_PT])
        u = float(last_command)
        u = min(max(u, self._u_lo), self._u_hi) if math.isfinite(u) else math.nan
        th_last = float(self._last[M_THETA])
        frozen = math.isfinite(th) and th == th_last
        trips: list[Trip] = []
        # spike: faster than any joint (the nominal period at least: a late sample is not a spike)
        if math.isfinite(th) and math.isfinite(th_last):
            step = abs(th - th_last)
            allowed = cfg.max_angle_rate_rad_per_s * max(self.period_s, dt)
            if step > allowed:
                trips.append(Trip(il.TRIP_SPIKE, step, allowed, ""))
        oil = self._oil(th, rod, pb, pt)
        # frozen: the rod, a line or the lines' oil moves while the angle reading repeats
        if frozen and not math.isfinite(self._frozen_since):  # the repeats began at the last sample
            self._frozen_since = self._t_last
            self._frozen_rod = float(self._last[M_ROD])
            self._frozen_p = (float(self._last[M_PB]), float(self._last[M_PT]))
            self._frozen_oil = self._oil_last
        elif not frozen:
            self._frozen_since = math.nan
        if frozen and math.isfinite(rod):
            trip = self._frozen_step(t, rod, pb, pt, oil)
            if trip is not None:
                trips.append(trip)
        # model residual: the model's joint leaves a frozen reading
        m = self._model
        if m is not None:
            trip = self._model_step(m, t, th, float(reading[M_OMEGA]), u, dt, frozen)
            if trip is not None:
                trips.append(trip)
        # stall: the command asks the rod to move one way; it does not
        if self._stall_mode and math.isfinite(rod):
            trip = self._stall_step(t, rod, u, dt)
            if trip is not None:
                trips.append(trip)
        # leak: a closed line's oil changes
        if oil is not None:
            if self._oil0 is None:
                self._oil0 = oil
            else:
                drift = _oil_change(oil, self._oil0)
                if drift > cfg.max_oil_change_m3:
                    trips.append(Trip(il.TRIP_LEAK, drift, cfg.max_oil_change_m3, ""))
        self._oil_last = oil
        # tracking: against the limit plus what no joint could follow of the reference
        trip = self._tracking_step(th, float(reference[R_ANGLE]), dt)
        if trip is not None:
            trips.append(trip)
        self._last[:] = reading[:N_SIGNALS]
        self._t_last = t
        self._k += 1
        return trips[0] if trips else None

    def _oil(self, th: float, rod: float, pb: float, pt: float) -> tuple[float, float] | None:
        """Each line's oil (m³ at zero gauge) from the reading, where the plant has the model."""
        if self._oil_fn is None or not (math.isfinite(th) and math.isfinite(rod)):
            return None
        y = self._y
        y[0], y[2], y[4], y[5] = th, rod, pb, pt
        ob, ot = self._oil_fn(y, self._p)
        return float(ob), float(ot)

    def _frozen_step(
        self, t: float, rod: float, pb: float, pt: float, oil: tuple[float, float] | None
    ) -> Trip | None:
        cfg = self.settings
        held = f"the angle reading has not changed for {t - self._frozen_since:.3f} s"
        travel = abs(rod - self._frozen_rod)
        if travel > cfg.frozen_rod_travel_m:
            return Trip(il.TRIP_FROZEN_SENSOR, travel, cfg.frozen_rod_travel_m, f"{held}; the rod moved")
        dp = max(abs(pb - self._frozen_p[0]), abs(pt - self._frozen_p[1]))
        if dp > cfg.frozen_pressure_change_pa:
            return Trip(
                il.TRIP_FROZEN_SENSOR, dp, cfg.frozen_pressure_change_pa, f"{held}; a line's pressure moved"
            )
        # With the angle right, the lines' oil stays what it was (a leak moves the joint,
        # and so the reading, at once: 0.004° is one LSB); with the angle stuck it does not.
        if oil is not None and self._frozen_oil is not None:
            drift = _oil_change(oil, self._frozen_oil)
            if drift > cfg.max_oil_change_m3:
                return Trip(
                    il.TRIP_FROZEN_SENSOR,
                    drift,
                    cfg.max_oil_change_m3,
                    f"{held}; the lines' oil computed with it changed (the joint moved)",
                )
        return None

    def _model_step(
        self, m: _JointModel, t: float, th: float, omega: float, u: float, dt: float, frozen: bool
    ) -> Trip | None:
        if not math.isfinite(m.theta):  # the first sample: at rest, or at the rate read
            if math.isfinite(th):
                m.start(th, omega)
            return None
        if not math.isfinite(u):  # no command known to predict with: anchor to the reading
            if math.isfinite(th):
                m.start(th, m.omega)
            return None
        m.predict(u, dt)
        if not math.isfinite(m.theta):  # the model itself failed: start again from the reading
            m.reset()
            if math.isfinite(th):
                m.start(th, omega)
            return None
        if frozen:
            residual = abs(m.theta - th)
            if residual > self.settings.model_residual_rad:
                held = t - self._frozen_since
                return Trip(
                    il.TRIP_MODEL_RESIDUAL,
                    residual,
                    self.settings.model_residual_rad,
                    f"the angle reading has not changed for {held:.3f} s while the joint's model moved "
                    f"{math.degrees(residual):.2f}° under the commands applied",
                )
        elif math.isfinite(th):
            m.correct(th)
        return None

    def _asked_speed(self, u: float, rod: float, pb: float, pt: float) -> float:
        """The rod speed (m/s) the command asks for at the measured load: the actuator's
        own model (:func:`~hamlab.hydraulics.actuator.actuator_speed_command`), whose
        motor slows linearly with the opposing force (a demand the load takes is no
        demand at all)."""
        # a voltage, or a rod target (the actuator's own servo asks for k (target − rod))
        demand = u / self._v_supply if self._stall_mode == "V" else self._k_pos * (u - rod) / self._v0
        force = 0.0
        if self._force_fn is not None and math.isfinite(pb) and math.isfinite(pt):
            force = float(self._force_fn(pb, pt, 0.0, self._p))
        return float(actuator_speed_command(demand, force, self._v0, self._f_dyn))

    def _stall_step(self, t: float, rod: float, u: float, dt: float) -> Trip | None:
        cfg = self.settings
        last = self._last
        if math.isfinite(u) and math.isfinite(last[M_ROD]) and self._k > 0:
            # the rod's speed follows the motor's command with the motor's lag: the travel
            # over the interval of that first-order response, exactly
            v_cmd = self._asked_speed(u, float(last[M_ROD]), float(last[M_PB]), float(last[M_PT]))
            decay = math.exp(-dt / self._tau_motor)
            self._asked_m += v_cmd * dt + (self._v_asked - v_cmd) * self._tau_motor * (1.0 - decay)
            self._v_asked = v_cmd + (self._v_asked - v_cmd) * decay
        buf = self._stall
        buf.append((t, self._asked_m, rod))
        window = cfg.stall_time_s
        while len(buf) > 1 and buf[1][0] <= t - window:
            buf.popleft()
        t0, asked0, rod0 = buf[0]
        asked = self._asked_m - asked0
        travel = (rod - rod0) * math.copysign(1.0, asked)
        if abs(asked) <= cfg.stall_command_fraction * self._v0 * window:
            return None
        at_end = rod >= self._stroke - END_OF_STROKE_M if asked > 0 else rod <= END_OF_STROKE_M
        if at_end or travel >= cfg.stall_travel_fraction * abs(asked):
            return None
        return Trip(
            il.TRIP_ACTUATOR_STALL,
            t - t0,
            window,
            f"the command asked the rod for {asked * 1e3:+.2f} mm in {t - t0:.3f} s; it moved "
            f"{(rod - rod0) * 1e3:+.2f} mm",
        )

    def _tracking_step(self, th: float, ref: float, dt: float) -> Trip | None:
        cfg = self.settings
        if not math.isfinite(ref):
            return None
        # what no joint could follow: a jump (or the start, from wherever the joint stands)
        last = self._ref_last if math.isfinite(self._ref_last) else th
        if math.isfinite(last):
            jump = abs(ref - last) - cfg.tracking_followable_rate_rad_per_s * (dt if self._k > 0 else 0.0)
            self._allow = self._allow * math.exp(-dt / cfg.tracking_settle_s) + max(jump, 0.0)
            self._ref_last = ref
        if not math.isfinite(th):
            return None
        error = abs(ref - th)
        limit = cfg.max_tracking_error_rad + self._allow
        if error > limit:
            detail = (
                f"with {math.degrees(self._allow):.2f}° allowed for the reference's jumps"
                if self._allow > 1e-9
                else ""
            )
            return Trip(il.TRIP_TRACKING, error, limit, detail)
        return None
