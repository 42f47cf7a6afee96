"""Motor and simulator parameters of the 33-927 PMS, with the presets.

Every value is SI: kg m^2, N m/A, V s/rad, N m s/rad, ohm, H, V, N m, rad/s, s.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import yaml

from pms_sim.errors import ParameterError

__all__ = ['AMPLIFIER_GAIN', 'DESCRIPTIONS', 'MotorParameters', 'Effects', 'SimulatorParameters',
           'PRESETS', 'preset', 'load_parameters']

#: PA150 pre-amp + SA150 servo amplifier: 24 V out for 2.5 V in.
AMPLIFIER_GAIN = 24.0 / 2.5


def _check_finite(owner: str, name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f'{owner}.{name} must be a finite number, got {value!r}')


@dataclasses.dataclass(frozen=True)
class MotorParameters:
    """Linear plant of SPEC §1 (Table 1 of the handout by default).

    Parameters
    ----------
    inertia : float
        Rotor inertia J [kg m^2].
    torque_constant : float
        Kt [N m/A].
    back_emf_constant : float
        Kb [V s/rad].
    damping : float
        Viscous friction d [N m s/rad].
    resistance : float
        Armature resistance R [ohm].
    inductance : float
        Armature inductance L [H].
    amplifier_gain : float
        ka, amplifier volts per DAC volt [V/V].
    """

    inertia: float = 140e-7
    torque_constant: float = 0.052
    back_emf_constant: float = 0.057
    damping: float = 1e-6
    resistance: float = 2.4
    inductance: float = 2.5e-3
    amplifier_gain: float = AMPLIFIER_GAIN

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            _check_finite('motor', field.name, value)
            if field.name == 'damping':
                if value < 0.0:
                    raise ParameterError(f'motor.damping must be >= 0 [N m s/rad], got {value}')
            elif value <= 0.0:
                raise ParameterError(f'motor.{field.name} must be positive, got {value}')


@dataclasses.dataclass(frozen=True)
class Effects:
    """Non-ideal effects of a real rig; the defaults are all off (the ideal plant).

    Parameters
    ----------
    dac_limit : float
        DAC output saturation, +- [V] (inf: none).
    amplifier_limit : float
        Amplifier output saturation, +- [V] (inf: none).
    dead_zone : float
        Amplifier input dead band, +- [V] of DAC voltage.
    coulomb_friction : float
        Kinetic (Coulomb) friction torque [N m].
    stiction : float
        Breakaway torque at rest [N m]; at least ``coulomb_friction`` when non-zero.
    load_torque : float
        Constant load torque opposing positive rotation [N m].
    brake_damping : float
        Magnetic (eddy-current) brake viscous torque [N m s/rad].
    extra_inertia : float
        Inertia disc added to the rotor [kg m^2].
    tach_gain_error : float
        Tachometer calibration error, relative (0.02: reads 2 % high) [1].
    tach_ripple : float
        Tachometer commutator ripple, relative amplitude of the reading [1].
    tach_ripple_cycles : float
        Ripple cycles per shaft revolution [1].
    tach_noise : float
        Tachometer white noise, standard deviation [rad/s].
    encoder_cpr : int
        Encoder counts per revolution (0: angle not quantised) [1].
    computation_delay : float
        Delay from the sample instant until a new command reaches the DAC [s].
    """

    dac_limit: float = math.inf
    amplifier_limit: float = math.inf
    dead_zone: float = 0.0
    coulomb_friction: float = 0.0
    stiction: float = 0.0
    load_torque: float = 0.0
    brake_damping: float = 0.0
    extra_inertia: float = 0.0
    tach_gain_error: float = 0.0
    tach_ripple: float = 0.0
    tach_ripple_cycles: float = 12.0
    tach_noise: float = 0.0
    encoder_cpr: int = 0
    computation_delay: float = 0.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name in ('dac_limit', 'amplifier_limit'):
                if isinstance(value, bool) or not isinstance(value, (int, float)) \
                        or math.isnan(value) or value <= 0.0:
                    raise ParameterError(
                        f'effects.{field.name} must be positive [V] (inf for none), got {value!r}')
                continue
            _check_finite('effects', field.name, value)
            if field.name == 'tach_gain_error':
                if value <= -1.0:
                    raise ParameterError(f'effects.tach_gain_error must be > -1, got {value}')
            elif field.name != 'load_torque' and value < 0.0:
                raise ParameterError(f'effects.{field.name} must be >= 0, got {value}')
        if self.encoder_cpr != int(self.encoder_cpr):
            raise ParameterError(f'effects.encoder_cpr must be a whole number, got '
                                 f'{self.encoder_cpr!r}')
        if 0.0 < self.stiction < self.coulomb_friction:
            raise ParameterError(f'effects.stiction ({self.stiction} N m) must be at least '
                                 f'effects.coulomb_friction ({self.coulomb_friction} N m)')


@dataclasses.dataclass(frozen=True)
class SimulatorParameters:
    """Everything the simulator needs: the plant and its non-ideal effects."""

    motor: MotorParameters = MotorParameters()
    effects: Effects = Effects()

    def replace(self, **changes: Any) -> 'SimulatorParameters':
        """Return a copy with fields changed by flat name (``inertia=...``, ``tach_noise=...``).

        Raises
        ------
        ParameterError
            A name is neither a motor nor an effects field, or a value is invalid.
        """
        motor_names = {f.name for f in dataclasses.fields(MotorParameters)}
        effect_names = {f.name for f in dataclasses.fields(Effects)}
        unknown = sorted(set(changes) - motor_names - effect_names)
        if unknown:
            raise ParameterError(f'unknown simulator parameter(s): {", ".join(unknown)}')
        motor = dataclasses.replace(
            self.motor, **{k: v for k, v in changes.items() if k in motor_names})
        effects = dataclasses.replace(
            self.effects, **{k: v for k, v in changes.items() if k in effect_names})
        return SimulatorParameters(motor=motor, effects=effects)

    def as_flat_dict(self) -> dict[str, float]:
        """Return every field by flat name (the driver's parameter names)."""
        return {**dataclasses.asdict(self.motor), **dataclasses.asdict(self.effects)}


#: The virtual PMS: a plausible real unit. Each value and why:
#: dac_limit 2.5 V -- the DAC range of the lab's card (+-2.5 V);
#: amplifier_limit 23.0 V -- the SA150 on a 24 V supply loses about 1 V to its output stage;
#: dead_zone 0.01 V -- amplifier input offset/dead band of a few tens of mV at 24 V;
#: coulomb_friction 2 mN m, stiction 3 mN m -- brushes and bearings; about 40 mA of no-load
#: current, typical of this motor class;
#: tach_gain_error 0.02 -- tachometer calibration within a few per cent;
#: tach_ripple 0.01 at 12 cycles/rev -- commutator ripple of a small DC tachometer;
#: tach_noise 0.5 rad/s (about 5 rpm) -- ADC and pick-up noise of the tach channel;
#: encoder_cpr 2048 -- a 512-line quadrature encoder read in x4 mode;
#: computation_delay 0.2 ms -- PC computation and I/O latency at a 1 kHz sample rate;
#: load_torque, brake_damping, extra_inertia 0 -- magnetic brake and inertia disc not fitted.
PRESETS: dict[str, SimulatorParameters] = {
    'ideal': SimulatorParameters(),
    'virtual_pms': SimulatorParameters(effects=Effects(
        dac_limit=2.5, amplifier_limit=23.0, dead_zone=0.01, coulomb_friction=2e-3,
        stiction=3e-3, tach_gain_error=0.02, tach_ripple=0.01, tach_ripple_cycles=12.0,
        tach_noise=0.5, encoder_cpr=2048, computation_delay=2e-4)),
}


def preset(name: str) -> SimulatorParameters:
    """Return the named preset: 'ideal' or 'virtual_pms'.

    Raises
    ------
    ParameterError
        Unknown preset name.
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise ParameterError(
            f'unknown preset {name!r}; choose one of {", ".join(sorted(PRESETS))}') from None


def load_parameters(path: str | Path) -> SimulatorParameters:
    """Read simulator parameters from YAML: an optional ``preset`` plus flat overrides.

    Example file::

        preset: ideal
        inertia: 2.8e-5      # with the inertia disc
        load_torque: 0.005
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as error:
        raise ParameterError(f'cannot read parameter file {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ParameterError(f'parameter file {path} is not valid YAML: {error}') from None
    if not isinstance(data, dict):
        raise ParameterError(f'parameter file {path} must hold a mapping')
    data = dict(data)
    base = preset(str(data.pop('preset', 'ideal')))
    return base.replace(**data)


#: What each flat simulator parameter is, with its unit (for ROS parameter descriptors).
DESCRIPTIONS: dict[str, str] = {
    'inertia': 'rotor inertia J [kg m^2]',
    'torque_constant': 'torque constant Kt [N m/A]',
    'back_emf_constant': 'back-EMF constant Kb [V s/rad]',
    'damping': 'viscous friction d [N m s/rad]',
    'resistance': 'armature resistance R [ohm]',
    'inductance': 'armature inductance L [H]',
    'amplifier_gain': 'amplifier gain ka [V/V]',
    'dac_limit': 'DAC output saturation +- [V] (inf: none)',
    'amplifier_limit': 'amplifier output saturation +- [V] (inf: none)',
    'dead_zone': 'amplifier input dead band +- [V of DAC voltage]',
    'coulomb_friction': 'Coulomb friction torque [N m]',
    'stiction': 'breakaway torque at rest [N m] (>= coulomb_friction)',
    'load_torque': 'constant load torque opposing positive rotation [N m]',
    'brake_damping': 'magnetic brake viscous torque [N m s/rad]',
    'extra_inertia': 'inertia disc added to the rotor [kg m^2]',
    'tach_gain_error': 'tachometer calibration error, relative [1]',
    'tach_ripple': 'tachometer ripple, relative amplitude [1]',
    'tach_ripple_cycles': 'tachometer ripple cycles per revolution [1]',
    'tach_noise': 'tachometer noise standard deviation [rad/s]',
    'encoder_cpr': 'encoder counts per revolution (0: not quantised) [1]',
    'computation_delay': 'delay from sample instant to DAC update [s] (< sample period)',
}
