"""Time-stepping simulator of the PMS: exact ZOH discretisation plus a real rig's effects.

One call of :meth:`MotorSimulator.step` holds a DAC voltage over one sample period and
returns the measurement at the end of it. The linear part (angle, speed, current) is
integrated exactly with the matrix exponential of the augmented system, so it is exact
for any step size; friction and load enter as a torque held over the (sub-)step, and the
computation delay splits each step into the old command for ``computation_delay`` and the
new one for the rest. Arithmetic per step is on plain floats (no numpy allocation).

scipy is imported where it is used, not at the top: every node imports this module (for
:class:`Sample`), and scipy.linalg and scipy.signal cost each of them ~1 s of start-up.
"""

from __future__ import annotations

import math
import random
from typing import NamedTuple

import numpy as np

from pms_sim.errors import ParameterError
from pms_sim.parameters import SimulatorParameters

__all__ = ['Sample', 'MotorSimulator', 'simulate']

_TWO_PI = 2.0 * math.pi


class Sample(NamedTuple):
    """One synchronous measurement.

    Attributes
    ----------
    time : float
        Sample instant since the last reset [s].
    position : float
        Encoder angle [rad] (quantised to 2 pi / cpr when cpr > 0).
    velocity : float
        Tachometer speed [rad/s] (with gain error, ripple and noise).
    voltage : float
        DAC voltage applied over the interval that ended at this sample [V].
    """

    time: float
    position: float
    velocity: float
    voltage: float


class _Segment:
    """Exact ZOH matrices of the augmented system for one sub-step of length h [s]."""

    __slots__ = ('length', 'phi', 'gamma_v', 'gamma_t', 'stuck_decay', 'stuck_gain')

    def __init__(self, params: SimulatorParameters, length: float) -> None:
        m, e = params.motor, params.effects
        inertia = m.inertia + e.extra_inertia
        damping = m.damping + e.brake_damping
        # state [theta, w, i]; inputs [armature voltage v, external torque tau]
        a = np.array([[0.0, 1.0, 0.0],
                      [0.0, -damping / inertia, m.torque_constant / inertia],
                      [0.0, -m.back_emf_constant / m.inductance, -m.resistance / m.inductance]])
        b = np.array([[0.0, 0.0], [0.0, -1.0 / inertia], [1.0 / m.inductance, 0.0]])
        big = np.zeros((5, 5))
        big[:3, :3] = a
        big[:3, 3:] = b
        import scipy.linalg  # see the module docstring
        ad = scipy.linalg.expm(big * length)
        self.length = length
        self.phi = tuple(tuple(float(x) for x in row) for row in ad[:3, :3])
        self.gamma_v = tuple(float(x) for x in ad[:3, 3])
        self.gamma_t = tuple(float(x) for x in ad[:3, 4])
        # shaft held by stiction: w = 0, di/dt = (v - R i) / L
        self.stuck_decay = math.exp(-m.resistance / m.inductance * length)
        self.stuck_gain = (1.0 - self.stuck_decay) / m.resistance


class MotorSimulator:
    """The virtual PMS, stepped one sample period at a time.

    Parameters
    ----------
    params : SimulatorParameters
        Plant and effects (see :mod:`pms_sim.parameters` for presets).
    sample_time : float
        Sample period [s]; must exceed ``effects.computation_delay``.
    seed : int
        Seed of the tachometer noise; the same seed reproduces a run bit for bit.

    Examples
    --------
    >>> from pms_sim.parameters import preset
    >>> sim = MotorSimulator(preset('ideal'), sample_time=1e-3, seed=0)
    >>> for _ in range(200):
    ...     sample = sim.step(1.0)
    >>> round(sample.velocity, 1)
    168.3
    """

    def __init__(self, params: SimulatorParameters, *, sample_time: float, seed: int = 0) -> None:
        self._params = params
        self._seed = seed
        self._configure(sample_time)
        self.reset()

    @property
    def params(self) -> SimulatorParameters:
        """The simulated plant and effects."""
        return self._params

    @property
    def sample_time(self) -> float:
        """Sample period [s]."""
        return self._sample_time

    @property
    def last_sample(self) -> Sample:
        """The measurement at the current instant (the one the last step returned)."""
        return self._last

    @property
    def true_state(self) -> tuple[float, float, float]:
        """Noise-free state: angle [rad], speed [rad/s], current [A]."""
        return self._theta, self._w, self._i

    def reconfigure(self, params: SimulatorParameters | None = None, *,
                    sample_time: float | None = None) -> None:
        """Change parameters and/or sample time, keeping the physical state."""
        old = self._params, self._sample_time
        if params is not None:
            self._params = params
        try:
            self._configure(self._sample_time if sample_time is None else sample_time)
        except ParameterError:
            self._params = old[0]
            self._configure(old[1])
            raise

    def _configure(self, sample_time: float) -> None:
        if not math.isfinite(sample_time) or sample_time <= 0.0:
            raise ParameterError(f'sample_time must be positive [s], got {sample_time!r}')
        delay = self._params.effects.computation_delay
        if delay >= sample_time:
            raise ParameterError(f'effects.computation_delay ({delay} s) must be shorter than '
                                 f'the sample time ({sample_time} s)')
        self._sample_time = sample_time
        self._delayed = _Segment(self._params, delay) if delay > 0.0 else None
        self._rest = _Segment(self._params, sample_time - delay)
        e, m = self._params.effects, self._params.motor
        self._quantum = _TWO_PI / e.encoder_cpr if e.encoder_cpr else 0.0
        self._tach_gain = 1.0 + e.tach_gain_error
        self._amp_gain = m.amplifier_gain
        self._kt = m.torque_constant

    def reset(self, *, position: float = 0.0, velocity: float = 0.0) -> Sample:
        """Put the rotor at ``position`` [rad] and ``velocity`` [rad/s]; return the measurement.

        At rest electrically; the time and the noise sequence restart.
        """
        self._theta = float(position)
        self._w = float(velocity)
        self._i = 0.0
        self._step_count = 0
        self._previous_voltage = 0.0
        effects = self._params.effects
        self._stuck = self._w == 0.0 and (effects.coulomb_friction > 0.0 or effects.stiction > 0.0)
        self._rng = random.Random(self._seed)
        self._last = self._measure(0.0)
        return self._last

    def step(self, voltage: float) -> Sample:
        """Hold DAC ``voltage`` [V] over one sample period and return the next sample.

        The voltage first passes the DAC limit; what reaches the motor then passes the dead
        zone, the amplifier gain and the amplifier limit.
        """
        limit = self._params.effects.dac_limit
        dac = min(max(float(voltage), -limit), limit)
        if self._delayed is not None:
            self._advance(self._delayed, self._previous_voltage)
        self._advance(self._rest, dac)
        self._previous_voltage = dac
        self._step_count += 1
        self._last = self._measure(dac)
        return self._last

    def _armature_voltage(self, dac: float) -> float:
        e = self._params.effects
        if dac > e.dead_zone:
            dac -= e.dead_zone
        elif dac < -e.dead_zone:
            dac += e.dead_zone
        else:
            dac = 0.0
        limit = e.amplifier_limit
        return min(max(dac * self._amp_gain, -limit), limit)

    def _advance(self, seg: _Segment, dac: float) -> None:
        e = self._params.effects
        v = self._armature_voltage(dac)
        theta, w, i = self._theta, self._w, self._i
        friction = e.coulomb_friction
        if self._stuck:
            drive = self._kt * i - e.load_torque
            if abs(drive) <= e.stiction:
                self._i = seg.stuck_decay * i + seg.stuck_gain * v
                return
            self._stuck = False
            tau = e.load_torque + math.copysign(friction, drive)
        else:
            tau = e.load_torque + (math.copysign(friction, w) if w != 0.0 else 0.0)
        p, gv, gt = seg.phi, seg.gamma_v, seg.gamma_t
        self._theta = p[0][0] * theta + p[0][1] * w + p[0][2] * i + gv[0] * v + gt[0] * tau
        self._w = p[1][0] * theta + p[1][1] * w + p[1][2] * i + gv[1] * v + gt[1] * tau
        self._i = p[2][0] * theta + p[2][1] * w + p[2][2] * i + gv[2] * v + gt[2] * tau
        if friction > 0.0 and w * self._w < 0.0:
            # friction may stop the shaft, never reverse it: it sticks at the zero crossing
            self._w = 0.0
            self._stuck = True

    def _measure(self, dac: float) -> Sample:
        e = self._params.effects
        theta = self._theta
        speed = self._w * self._tach_gain
        if e.tach_ripple:
            speed *= 1.0 + e.tach_ripple * math.sin(e.tach_ripple_cycles * theta)
        if e.tach_noise:
            speed += self._rng.gauss(0.0, e.tach_noise)
        if self._quantum:
            theta = math.floor(theta / self._quantum) * self._quantum
        return Sample(self._step_count * self._sample_time, theta, speed, dac)


def simulate(params: SimulatorParameters, voltages, *, sample_time: float,
             seed: int = 0) -> dict[str, np.ndarray]:
    """Simulate a whole DAC voltage sequence from rest; vectorised where the plant is linear.

    Parameters
    ----------
    params : SimulatorParameters
        Plant and effects.
    voltages : array_like
        DAC voltage held over each sample period [V]; sample k+1 ends period k.
    sample_time : float
        Sample period [s].
    seed : int
        Noise seed (the same sequence as :class:`MotorSimulator` with this seed).

    Returns
    -------
    dict
        'time' [s], 'position' [rad], 'velocity' [rad/s], 'voltage' [V]: N+1 samples, the
        first being the state at rest before any command (as ``MotorSimulator.reset``).
    """
    u = np.asarray(voltages, dtype=float)
    if u.ndim != 1 or not np.all(np.isfinite(u)):
        raise ParameterError('voltages must be a 1-D array of finite values [V]')
    sim = MotorSimulator(params, sample_time=sample_time, seed=seed)
    e = params.effects
    if e.coulomb_friction or e.stiction or e.load_torque:
        samples = [sim.last_sample] + [sim.step(value) for value in u]
        return {name: np.array([getattr(s, name) for s in samples]) for name in Sample._fields}
    return _simulate_linear(sim, u)


def _simulate_linear(sim: MotorSimulator, u: np.ndarray) -> dict[str, np.ndarray]:
    """Linear plant: the recursion of step() run as IIR filters (scipy.signal.lfilter).

    x[k+1] = Ad x[k] + B_now v[k] + B_prev v[k-1], with v[-1] = 0 and x[0] = 0.
    """
    e = sim.params.effects
    dac = np.clip(u, -e.dac_limit, e.dac_limit)
    v = np.sign(dac) * np.maximum(np.abs(dac) - e.dead_zone, 0.0)
    v = np.clip(v * sim.params.motor.amplifier_gain, -e.amplifier_limit, e.amplifier_limit)
    ad = np.array(sim._rest.phi)
    b_now = np.array(sim._rest.gamma_v)[:, None]
    b_prev = np.zeros((3, 1))
    if sim._delayed is not None:
        b_prev = ad @ np.array(sim._delayed.gamma_v)[:, None]
        ad = ad @ np.array(sim._delayed.phi)
    v_now = np.concatenate((v, [0.0]))
    v_prev = np.concatenate(([0.0], v))
    theta, w = (_filter(ad, b_now, row, v_now) + _filter(ad, b_prev, row, v_prev)
                for row in range(2))
    speed = w * (1.0 + e.tach_gain_error)
    if e.tach_ripple:
        speed *= 1.0 + e.tach_ripple * np.sin(e.tach_ripple_cycles * theta)
    if e.tach_noise:
        rng = random.Random(sim._seed)
        speed += np.array([rng.gauss(0.0, e.tach_noise) for _ in range(len(speed))])
    if e.encoder_cpr:
        quantum = _TWO_PI / e.encoder_cpr
        theta = np.floor(theta / quantum) * quantum
    time = np.arange(len(u) + 1) * sim.sample_time
    return {'time': time, 'position': theta, 'velocity': speed,
            'voltage': np.concatenate(([0.0], dac))}


def _filter(ad: np.ndarray, b: np.ndarray, row: int, v: np.ndarray) -> np.ndarray:
    """Return state ``row`` of x[k+1] = Ad x[k] + b v[k] from x[0] = 0, for k = 0..len(v)-1."""
    if not b.any():
        return np.zeros_like(v)
    import scipy.signal  # see the module docstring
    num, den = scipy.signal.ss2tf(ad, b, np.eye(3)[row:row + 1], np.zeros((1, 1)))
    return scipy.signal.lfilter(num[0], den, v)
