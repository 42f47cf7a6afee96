"""Linear model of the PMS velocity loop (SPEC §1, handout Q1–Q4) with python-control.

State x = [w, i] (rad/s, A), input the DAC voltage u [V] (amplified by ka), output w.
"""

from __future__ import annotations

import dataclasses

import control
import numpy as np

from pms_sim.first_order import RPM_PER_RAD_PER_S, FirstOrderModel
from pms_sim.parameters import MotorParameters

__all__ = ['state_matrices', 'state_space', 'transfer_function', 'poles',
           'DominantPoleApproximation', 'first_order_approximation']


def state_matrices(motor: MotorParameters, *, amplifier: bool = True,
                   extra_damping: float = 0.0, extra_inertia: float = 0.0):
    """Return A, B, C, D of x = [w, i], input u [V], output w [rad/s].

    Parameters
    ----------
    motor : MotorParameters
        The plant.
    amplifier : bool
        Include ka, so the input is the DAC voltage; otherwise the armature voltage.
    extra_damping : float
        Viscous load (magnetic brake) added to d [N m s/rad].
    extra_inertia : float
        Inertia disc added to J [kg m^2].
    """
    inertia = motor.inertia + extra_inertia
    damping = motor.damping + extra_damping
    gain = motor.amplifier_gain if amplifier else 1.0
    a = np.array([[-damping / inertia, motor.torque_constant / inertia],
                  [-motor.back_emf_constant / motor.inductance,
                   -motor.resistance / motor.inductance]])
    b = np.array([[0.0], [gain / motor.inductance]])
    c = np.array([[1.0, 0.0]])
    d = np.zeros((1, 1))
    return a, b, c, d


def state_space(motor: MotorParameters = MotorParameters(), *, units: str = 'si',
                amplifier: bool = True) -> control.StateSpace:
    """Return the plant as a python-control StateSpace.

    Parameters
    ----------
    units : {'si', 'lab'}
        Output in rad/s ('si') or rpm ('lab', C scaled by kw = 60/(2 pi)).
    amplifier : bool
        Input is the DAC voltage (True) or the armature voltage (False).
    """
    a, b, c, d = state_matrices(motor, amplifier=amplifier)
    if units == 'lab':
        c = c * RPM_PER_RAD_PER_S
    elif units != 'si':
        raise ValueError(f"units must be 'si' or 'lab', got {units!r}")
    return control.ss(a, b, c, d, inputs='u', outputs='w', states=['w', 'i'])


def transfer_function(motor: MotorParameters = MotorParameters(), *, units: str = 'si',
                      amplifier: bool = True) -> control.TransferFunction:
    """Return G(s) from voltage to speed [rad/s per V, or rpm per V with units='lab'].

    G(s) = ka Kt / (J L s^2 + (d L + J R) s + d R + Kt Kb), from (1)-(5) of SPEC §1.
    """
    if units not in ('si', 'lab'):
        raise ValueError(f"units must be 'si' or 'lab', got {units!r}")
    m = motor
    gain = m.amplifier_gain if amplifier else 1.0
    if units == 'lab':
        gain *= RPM_PER_RAD_PER_S
    jl = m.inertia * m.inductance
    return control.tf([gain * m.torque_constant / jl],
                      [1.0, (m.damping * m.inductance + m.inertia * m.resistance) / jl,
                       (m.damping * m.resistance + m.torque_constant * m.back_emf_constant) / jl],
                      inputs='u', outputs='w')


def poles(motor: MotorParameters = MotorParameters()) -> np.ndarray:
    """Return the two real poles [rad/s], dominant (slowest) first."""
    values = control.poles(state_space(motor))
    return values[np.argsort(-values.real)]


@dataclasses.dataclass(frozen=True)
class DominantPoleApproximation:
    """First-order approximation of the second-order plant by its dominant pole.

    Attributes
    ----------
    model : FirstOrderModel
        k = the plant's DC gain [rad/s per V], tau = -1/p_dominant [s].
    pole_ratio : float
        |p_fast| / |p_dominant|: the larger, the better the approximation.
    tau_low_frequency : float
        The low-frequency equivalent time constant, sum of both time constants [s].
    """

    model: FirstOrderModel
    pole_ratio: float
    tau_low_frequency: float


def first_order_approximation(motor: MotorParameters = MotorParameters()
                              ) -> DominantPoleApproximation:
    """Return the dominant-pole first-order approximation of the plant (handout Q3)."""
    slow, fast = poles(motor)
    dc_gain = float(np.real(control.dcgain(state_space(motor))))
    tau = -1.0 / float(slow.real)
    model = FirstOrderModel(
        k=dc_gain, tau=tau, method='dominant_pole',
        tau_definition='dominant pole: tau = -1/p_slow, DC gain kept',
        experiment='Table 1 parameters')
    return DominantPoleApproximation(
        model=model, pole_ratio=float(fast.real / slow.real),
        tau_low_frequency=tau + (-1.0 / float(fast.real)))
