"""Discrete PI(D) controller core, one call per sample, with clamp and anti-windup.

The control law (two-degree-of-freedom PID, Astrom & Murray, *Feedback Systems*, ch. 10)::

    u = ff r + p (b r - y) + I + d D,      I = sum of i e dt,   e = r - y
    D = derivative of (c r - y), optionally filtered by 1 / (Tf s + 1)
    output = clamp(u, u_clamp_min, u_clamp_max)

with the setpoint r, the measurement y, the setpoint weights b (proportional) and c
(derivative; c = 0 is derivative on measurement, no derivative kick on setpoint steps).

The handout's position law (Figure 5), ``u = Kp (r - theta) - Kd w`` with the tachometer
speed w as velocity feedback, is the same controller: ``PidGains(p=Kp, d=Kd)`` (and an
optional ``i``), stepped with the encoder angle as measurement and the tachometer speed as
``measurement_rate``; then D = c dr/dt - w instead of a difference quotient of theta::

    pid = Pid(PidGains(p=0.418, d=0.004))
    u = pid.step(setpoint, theta, dt, measurement_rate=w)

Units follow the loop: for the velocity loop y is in rad/s, so p is in V per rad/s, i in
V per rad and d in V s^2 per rad; for the position loop p is in V per rad, i in V per rad s
and d in V s per rad.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections import deque
from typing import Optional

from pms_controllers.errors import GainsError, InputError

__all__ = ['ANTIWINDUP_STRATEGIES', 'GapLimits', 'PidGains', 'PidState', 'Pid']

#: Largest difference [V] between an output and the applied voltage reported for its
#: interval that still means "the plant got that output" (the DAC resolution).
_APPLIED_TOLERANCE = 1e-3
#: Outputs [1] an applied voltage is compared with: on a loaded machine a realtime answer
#: may land some intervals late, and the plant then gets an older output, not a limit.
_APPLIED_HISTORY = 8
#: Age [outputs] beyond which a match with an output that was itself conditioned on the
#: applied voltage means the driver still limits (a held 0 V matches the 0 V the law gave
#: when conditioned): so the output drifts at most two increments from a limit.
_ON_TIME_AGE = 2

#: Accepted values of ``PidGains.antiwindup_strategy`` (the ros2_controllers names).
ANTIWINDUP_STRATEGIES = ('back_calculation', 'conditional_integration', 'none')


@dataclasses.dataclass(frozen=True)
class PidGains:
    """Gains and limits of :class:`Pid`; field names are the ROS parameter names.

    Build a candidate (``dataclasses.replace(gains, p=...)``), call :meth:`validate`, and
    hand it to :meth:`Pid.set_gains`. Construction does not validate, so a node can build
    a candidate from a parameter change and report the reason of a rejection.

    Parameters
    ----------
    p : float
        Proportional gain [V per unit error], >= 0.
    i : float
        Integral gain [V per unit error-second], >= 0.
    d : float
        Derivative gain [V s per unit error], >= 0.
    setpoint_weight : float
        Setpoint weight b of the proportional term, in [0, 1]: P = p (b r - y). b < 1 moves
        the zero of the setpoint response without changing disturbance rejection.
    derivative_setpoint_weight : float
        Setpoint weight c of the derivative term, in [0, 1]; 0 (the default) is derivative
        on measurement.
    derivative_filter_time_constant : float
        Time constant Tf [s] of the first-order filter on the derivative, >= 0; 0 = none.
    u_clamp_min, u_clamp_max : float
        Output limits [V], u_clamp_min < u_clamp_max; +-inf disables a limit. The defaults
        are the DAC range of the PMS rig.
    antiwindup_strategy : {'back_calculation', 'conditional_integration', 'none'}
        How the integral is kept from winding up while the output is clamped.
    tracking_time_constant : float
        Back-calculation tracking time constant Tt [s], >= 0. 0 selects the default of
        ros2_controllers / control_toolbox: sqrt(Ti Td) = sqrt(d / i) when d > 0, else
        Ti = p / i; if that is also 0 (pure I control), one sample. The tracking gain
        dt / Tt is limited to 1 (integral reset in one sample), so a Tt shorter than the
        sample time cannot make the integral oscillate.
    feedforward_gain : float
        Setpoint feedforward [V per unit setpoint]: u gets feedforward_gain * r (for the
        velocity loop, 1 / k puts the steady-state voltage on directly).
    """

    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    setpoint_weight: float = 1.0
    derivative_setpoint_weight: float = 0.0
    derivative_filter_time_constant: float = 0.0
    u_clamp_min: float = -2.5
    u_clamp_max: float = 2.5
    antiwindup_strategy: str = 'back_calculation'
    tracking_time_constant: float = 0.0
    feedforward_gain: float = 0.0

    def validate(self) -> None:
        """Check every field; raise on the first bad one.

        Raises
        ------
        GainsError
            A field is not a finite number where one is needed, is out of its range, or
            the clamp is empty; ``error.field`` names the field.
        """
        units = {'p': 'V per unit error', 'i': 'V per unit error-second',
                 'd': 'V s per unit error', 'setpoint_weight': '1',
                 'derivative_setpoint_weight': '1', 'derivative_filter_time_constant': 's',
                 'tracking_time_constant': 's', 'feedforward_gain': 'V per unit setpoint'}
        for name, unit in units.items():
            value = _number(self, name)
            if not math.isfinite(value):
                raise GainsError(name, f'must be a finite number [{unit}], got {value!r}')
            if name != 'feedforward_gain' and value < 0.0:
                raise GainsError(name, f'must be >= 0 [{unit}], got {value!r}')
        for name in ('setpoint_weight', 'derivative_setpoint_weight'):
            if getattr(self, name) > 1.0:
                raise GainsError(name, f'must be in [0, 1], got {getattr(self, name)!r}')
        for name in ('u_clamp_min', 'u_clamp_max'):
            if math.isnan(_number(self, name)):
                raise GainsError(name, 'must be a number [V] (+-inf for no limit), got nan')
        if not self.u_clamp_min < self.u_clamp_max:
            raise GainsError('u_clamp_min', f'must be < u_clamp_max [V], got '
                             f'{self.u_clamp_min!r} >= {self.u_clamp_max!r}')
        if self.antiwindup_strategy not in ANTIWINDUP_STRATEGIES:
            raise GainsError('antiwindup_strategy', f'must be one of '
                             f'{", ".join(ANTIWINDUP_STRATEGIES)}, got '
                             f'{self.antiwindup_strategy!r}')

    @property
    def effective_tracking_time_constant(self) -> float:
        """Back-calculation time constant Tt [s] actually used (0 means one sample)."""
        if self.tracking_time_constant > 0.0:
            return self.tracking_time_constant
        if self.i <= 0.0:
            return 0.0
        if self.d > 0.0:
            return math.sqrt(self.d / self.i)
        return self.p / self.i


@dataclasses.dataclass(frozen=True)
class GapLimits:
    """How :meth:`Pid.step` treats a long sample interval (a late or lost sample).

    Backward Euler charges the error of one sample over the whole interval before it: after
    a 50 ms gap in the samples, the tachometer ripple and noise of that one sample (a few
    rad/s) become a step of the integral worth tens of normal samples, and the loop
    overshoots by 20-30 %. So the integral advances by at most ``max_integration_dt`` of
    error per sample, and an interval longer than ``max_sample_gap`` is a gap: the
    integral does not advance over it, and the derivative restarts from this sample. When
    the step is told the voltage the plant received over the gap (``applied``: the driver
    held the last command, or its watchdog dropped to 0 V), the controller restarts
    bumplessly from it, as after enable: its output continues from what the plant got and
    the integral takes over from there. A restart of the integral from 0 instead (as at
    start-up) commands p (b r - y) < 0 V at once when the motor runs above b r: in a
    15-minute realtime soak on a loaded machine that reversed the motor (-410 rad/s) after
    gaps whose effort was merely a late command. Without ``applied`` the integral keeps its
    value.

    Parameters
    ----------
    max_integration_dt : float
        Longest interval the integral and the back-calculation act over [s], > 0; inf for
        no limit.
    max_sample_gap : float
        Intervals longer than this are gaps [s], > 0; inf for none.
    """

    max_integration_dt: float = math.inf
    max_sample_gap: float = math.inf

    def validate(self) -> None:
        """Raise GainsError naming the field unless both limits are positive (or inf)."""
        for name in ('max_integration_dt', 'max_sample_gap'):
            value = getattr(self, name)
            if not value > 0.0:
                raise GainsError(name, f'must be > 0 [s] (inf for no limit), got {value!r}')


def _number(gains: PidGains, name: str) -> float:
    value = getattr(gains, name)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise GainsError(name, f'must be a number, got {type(value).__name__} {value!r}')
    return float(value)


@dataclasses.dataclass(frozen=True)
class PidState:
    """What one :meth:`Pid.step` did, for a ``~/state`` topic; voltages in V.

    Parameters
    ----------
    enabled : bool
        Whether the controller was enabled (False: ``output`` is the hold voltage).
    dt : float
        Sample interval [s].
    setpoint, measurement : float
        The inputs [unit of the loop].
    measurement_rate : float
        The measured rate given to the step [unit per s], nan when the rate was estimated
        from the measurement.
    error : float
        r - y [unit of the loop].
    p_term, i_term, d_term, feedforward_term : float
        The contributions [V]; ``i_term`` is the integral after anti-windup.
    unsaturated_output : float
        Sum of the terms before the clamp [V].
    output : float
        The clamped output [V].
    saturated : bool
        The clamp was active.
    integrating : bool
        The integral advanced by i e dt this sample (False while conditional integration
        holds it, on the first sample after enable, with i == 0, or when disabled).
    gap : bool
        ``dt`` exceeded :attr:`GapLimits.max_sample_gap`: the integral was frozen.
    sample_gaps : int
        Gaps since the controller was created [1].
    """

    enabled: bool = False
    dt: float = 0.0
    setpoint: float = 0.0
    measurement: float = 0.0
    measurement_rate: float = math.nan
    error: float = 0.0
    p_term: float = 0.0
    i_term: float = 0.0
    d_term: float = 0.0
    feedforward_term: float = 0.0
    unsaturated_output: float = 0.0
    output: float = 0.0
    saturated: bool = False
    integrating: bool = False
    gap: bool = False
    sample_gaps: int = 0

    def as_dict(self) -> dict[str, float | bool]:
        """Return the fields as a plain mapping (field order as declared)."""
        return dataclasses.asdict(self)


class Pid:
    """Discrete PI(D) controller: one :meth:`step` per received sample.

    Parameters
    ----------
    gains : PidGains
        Initial gains; validated here.
    enabled : bool
        Start enabled (default) or disabled (``step`` returns the hold voltage 0 V).
    gap_limits : GapLimits
        How long intervals are treated (default: no limits); validated here.

    Notes
    -----
    Integration is backward Euler: the integral first advances by i e h, then the
    output is formed; back-calculation then pulls the integral by min(h / Tt, 1) times
    (output - unsaturated output). h is dt bounded by ``gap_limits.max_integration_dt``;
    over a gap (dt > ``gap_limits.max_sample_gap``) the integral does not advance.
    Conditional integration skips the advance when the output would be clamped and the
    advance pushes further into the clamp.

    Anti-windup from the applied voltage: ``step(..., applied=v)`` tells the controller
    what the plant received over the interval that ends now (the driver's joint_states
    effort). When v differs from each of the last 8 outputs the law commanded by more than
    the DAC resolution, something outside the controller limited the plant
    (the driver was disabled, its watchdog or ``max_voltage`` cut in, another node
    commanded): the integral is then conditioned on v, set so that this sample's output
    equals v, instead of advancing. So a disabled, watchdogged or limited driver never
    winds the integral up, and when it takes the commands again the output continues from
    what the plant has been getting (bumpless). When v is one of those outputs (an answer
    some intervals late on a loaded machine: the plant got an older output, not a limit),
    the integral advances as usual rather than being conditioned on a stale voltage; only
    a match older than two outputs with an output itself conditioned on v still counts as
    limited (a held 0 V matches the 0 V the law gave when conditioned), so while the
    driver limits the output drifts at most two integral increments from v. Not with
    ``antiwindup_strategy`` 'none',
    without integral action (i == 0), over a gap (see :class:`GapLimits`), or at the first
    sample after start, :meth:`reset` or :meth:`enable` (no interval the law commanded).

    The integral is stored in volts (a sum of i e dt), so a change of ``i`` never moves
    the output. A change of ``p``, ``setpoint_weight`` or ``feedforward_gain`` is made
    bumpless too when the new gains have integral action (i > 0): the change of those
    terms at the last sample is moved into the integral, which integral action then
    adjusts as the error requires. Without integral action (i == 0) there is nothing to
    absorb the change: it acts at once. Setting i to 0 freezes the integral at its value;
    :meth:`reset` clears it. A change of ``d`` acts at once (the D term is transient).

    Not thread-safe: call ``set_gains``, ``enable`` and ``step`` from one thread (a ROS
    node's single-threaded executor does).

    Examples
    --------
    >>> pid = Pid(PidGains(p=0.0178, i=2.34, setpoint_weight=0.667))
    >>> round(pid.step(104.7, 0.0, 0.001), 3)
    1.488
    >>> round(pid.state.p_term, 3), round(pid.state.i_term, 3)
    (1.243, 0.245)
    """

    def __init__(self, gains: PidGains, *, enabled: bool = True,
                 gap_limits: GapLimits = GapLimits()) -> None:
        gains.validate()
        gap_limits.validate()
        self._gains = gains
        self._gap_limits = gap_limits
        self._sample_gaps = 0
        self._pending: Optional[PidGains] = None
        self._enabled = enabled
        self._hold_output = 0.0
        self._start_output: Optional[float] = None
        self._integral = 0.0
        self._rate = 0.0
        self._last: Optional[tuple[float, float]] = None
        # (output [V], conditioned on the applied voltage), newest last
        self._recent_outputs: deque[tuple[float, bool]] = deque(maxlen=_APPLIED_HISTORY)
        self._state = PidState(enabled=enabled)

    @property
    def gains(self) -> PidGains:
        """The gains in use (a pending change is applied at the top of the next step)."""
        return self._gains

    @property
    def pending_gains(self) -> Optional[PidGains]:
        """Gains accepted by :meth:`set_gains` and not yet applied, or None."""
        return self._pending

    @property
    def gap_limits(self) -> GapLimits:
        """How long sample intervals are treated."""
        return self._gap_limits

    @gap_limits.setter
    def gap_limits(self, limits: GapLimits) -> None:
        limits.validate()
        self._gap_limits = limits

    @property
    def enabled(self) -> bool:
        """Whether :meth:`step` computes the control law."""
        return self._enabled

    @property
    def output(self) -> float:
        """The last output [V]."""
        return self._state.output

    @property
    def state(self) -> PidState:
        """The record of the last effective step."""
        return self._state

    def set_gains(self, gains: PidGains) -> None:
        """Validate ``gains`` and apply them at the top of the next step (atomic swap).

        Raises
        ------
        GainsError
            The candidate is invalid; nothing changes (a pending candidate stays).
        """
        gains.validate()
        self._pending = gains

    def enable(self, *, output: float = 0.0) -> None:
        """Enable, starting bumplessly from the voltage being applied now.

        On the next step P, D and feedforward take their values from that sample and the
        integral is set to ``output`` minus their sum, so the first output equals
        ``output`` (clamped); from there the integral evolves as usual and removes the
        offset as the error requires. With i == 0 the integral is 0 and the first output
        is P + D + feedforward (no way to avoid the jump). The derivative starts from
        the current sample (no kick). Enabling an enabled controller does nothing.

        Parameters
        ----------
        output : float
            The voltage applied now [V], e.g. ``joint_states.effort``.
        """
        if not math.isfinite(output):
            raise InputError(f'enable output must be finite [V], got {output!r}')
        if not self._enabled:
            self._enabled = True
            self._start_output = output
            self._last = None

    def disable(self, *, output: float = 0.0) -> None:
        """Disable: :meth:`step` then returns ``output`` [V] (clamped) and holds the integral.

        Parameters
        ----------
        output : float
            The voltage to command while disabled [V].
        """
        if not math.isfinite(output):
            raise InputError(f'disable output must be finite [V], got {output!r}')
        self._enabled = False
        self._hold_output = output

    def reset(self) -> None:
        """Clear the integral, the derivative history and the last output; keep the gains."""
        self._integral = 0.0
        self._rate = 0.0
        self._last = None
        self._start_output = None
        self._recent_outputs.clear()
        self._state = PidState(enabled=self._enabled)

    def step(self, setpoint: float, measurement: float, dt: float, *,
             measurement_rate: Optional[float] = None, applied: Optional[float] = None) -> float:
        """Advance one sample and return the clamped output [V].

        Parameters
        ----------
        setpoint : float
            r [unit of the loop: rad/s for velocity, rad for position].
        measurement : float
            y [same unit].
        dt : float
            Time since the previous sample [s]; 0 returns the last output unchanged.
        measurement_rate : float, optional
            Measured dy/dt [unit per s] (the tachometer speed in the position loop); when
            given, the derivative uses it instead of a difference quotient of y.
        applied : float, optional
            The voltage the plant received over the interval that ends now [V] (the
            driver's joint_states effort). When it differs from what the law commanded,
            the integral is conditioned on it (anti-windup from the applied voltage, see
            Notes); after a gap the controller restarts bumplessly from it.

        Returns
        -------
        float
            The output [V], within [u_clamp_min, u_clamp_max].

        Raises
        ------
        InputError
            dt < 0 or a non-finite input; the controller state is unchanged.
        """
        for name, value in (('dt', dt), ('setpoint', setpoint), ('measurement', measurement),
                            ('measurement_rate', measurement_rate), ('applied', applied)):
            if value is not None and not math.isfinite(value):
                raise InputError(f'{name} must be finite, got {value!r}: sample refused, '
                                 'controller state unchanged')
        if dt < 0.0:
            raise InputError(f'dt must be >= 0 [s], got {dt!r}: samples out of order? '
                             'sample refused, controller state unchanged')
        if dt == 0.0:
            return self._state.output
        if self._pending is not None:
            self._swap_gains(self._pending)
        gains = self._gains
        gap = dt > self._gap_limits.max_sample_gap
        if gap:
            self._sample_gaps += 1
            self._last = None  # the derivative restarts from this sample
            if applied is not None and self._enabled:
                self._start_output = float(applied)  # bumpless from what the plant got
        # only an interval the law commanded (not the first after start, reset or enable)
        limited = (applied is not None and self._last is not None and gains.i > 0.0
                   and self._enabled and gains.antiwindup_strategy != 'none'
                   and self._limited_to(applied))
        h = min(dt, self._gap_limits.max_integration_dt)
        r, y = float(setpoint), float(measurement)
        error = r - y
        p_term = gains.p * (gains.setpoint_weight * r - y)
        ff_term = gains.feedforward_gain * r
        d_term = gains.d * self._derivative(gains, r, y, dt, measurement_rate)
        self._last = (r, y)
        integrating = False
        if not self._enabled:
            self._publish(gains, dt, r, y, measurement_rate, p_term, d_term, ff_term,
                          self._hold_output, integrating, gap)
            return self._state.output
        if self._start_output is not None:
            start = min(max(self._start_output, gains.u_clamp_min), gains.u_clamp_max)
            self._integral = start - p_term - d_term - ff_term if gains.i > 0.0 else 0.0
            self._start_output = None
        elif limited:  # the plant got `applied`, not the law's output: condition on it
            self._integral = applied - p_term - d_term - ff_term
        elif gains.i > 0.0 and not gap:
            increment = gains.i * error * h
            if gains.antiwindup_strategy == 'conditional_integration':
                trial = p_term + self._integral + increment + d_term + ff_term
                if ((trial > gains.u_clamp_max and increment > 0.0)
                        or (trial < gains.u_clamp_min and increment < 0.0)):
                    increment = 0.0
            integrating = increment != 0.0
            self._integral += increment
        unsaturated = p_term + self._integral + d_term + ff_term
        output = min(max(unsaturated, gains.u_clamp_min), gains.u_clamp_max)
        if gains.antiwindup_strategy == 'back_calculation' and gains.i > 0.0 and not gap:
            tracking = gains.effective_tracking_time_constant
            weight = 1.0 if tracking <= h else h / tracking
            self._integral += weight * (output - unsaturated)
        self._publish(gains, dt, r, y, measurement_rate, p_term, d_term, ff_term,
                      unsaturated, integrating, gap)
        self._recent_outputs.append((self._state.output, limited))
        return self._state.output

    def _limited_to(self, applied: float) -> bool:
        """Return whether the plant got ``applied`` [V] from a limit, not from this law.

        Not if it is one of the last outputs (the newest match counts), unless that one is
        older than ``_ON_TIME_AGE`` and was itself conditioned on the applied voltage.
        """
        for age, (output, conditioned) in enumerate(reversed(self._recent_outputs), start=1):
            if abs(applied - output) <= _APPLIED_TOLERANCE:
                return conditioned and age > _ON_TIME_AGE
        return True

    def _swap_gains(self, new: PidGains) -> None:
        """Apply ``new``, moving the jump of P and feedforward into the integral if i > 0."""
        old = self._gains
        if new.i > 0.0 and self._last is not None and self._enabled:
            r, y = self._last
            before = old.p * (old.setpoint_weight * r - y) + old.feedforward_gain * r
            after = new.p * (new.setpoint_weight * r - y) + new.feedforward_gain * r
            self._integral += before - after
        self._gains = new
        self._pending = None

    def _derivative(self, gains: PidGains, r: float, y: float, dt: float,
                    rate: Optional[float]) -> float:
        """Return the (filtered) rate of c r - y [unit per s] and update the filter."""
        c = gains.derivative_setpoint_weight
        if self._last is None:
            raw = 0.0 if rate is None else -rate
        else:
            last_r, last_y = self._last
            if rate is None:
                raw = (c * (r - last_r) - (y - last_y)) / dt
            else:
                raw = c * (r - last_r) / dt - rate
        tf = gains.derivative_filter_time_constant
        if tf > 0.0 and self._last is not None:
            self._rate += dt / (tf + dt) * (raw - self._rate)
        else:
            self._rate = raw
        return self._rate

    def _publish(self, gains: PidGains, dt: float, r: float, y: float,
                 rate: Optional[float], p_term: float, d_term: float, ff_term: float,
                 unsaturated: float, integrating: bool, gap: bool) -> None:
        output = min(max(unsaturated, gains.u_clamp_min), gains.u_clamp_max)
        self._state = PidState(
            enabled=self._enabled, dt=dt, setpoint=r, measurement=y,
            measurement_rate=math.nan if rate is None else float(rate), error=r - y,
            p_term=p_term, i_term=self._integral, d_term=d_term, feedforward_term=ff_term,
            unsaturated_output=unsaturated, output=output, saturated=output != unsaturated,
            integrating=integrating, gap=gap, sample_gaps=self._sample_gaps)
