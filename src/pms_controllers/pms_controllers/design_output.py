"""Output of a controller design: ROS parameter files, every number, figures, a table.

:func:`write_design` writes what ``pms_controllers design`` and the lab leave on disk;
:func:`design_numbers` is every number of a :class:`~pms_controllers.design.Design` as
plain values.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import textwrap
from typing import Any, Optional

from matplotlib.figure import Figure
import numpy as np
import yaml

from pms_controllers.design import Design
from pms_controllers.errors import DesignError
from pms_controllers.pid import PidGains
from pms_controllers.simulation import LOOPS, StepMetrics
from pms_sim.first_order import RPM_PER_RAD_PER_S

__all__ = ['PARAMETER_NAMES', 'parameter_file', 'parameter_text', 'design_numbers',
           'metrics_table', 'write_figures', 'write_design']

#: The parameters written to the ROS parameter files (all doubles except the strategy).
PARAMETER_NAMES = ('p', 'i', 'd', 'setpoint_weight', 'u_clamp_min', 'u_clamp_max',
                   'antiwindup_strategy', 'tracking_time_constant')


def parameter_file(*, gains: PidGains) -> dict[str, Any]:
    """Return the ROS 2 parameter-file mapping ``{'/**': {'ros__parameters': {...}}}``.

    Doubles are Python floats (YAML ``1.0``, never ``1``, which a double parameter
    refuses); the strategy is a string.
    """
    gains.validate()
    values: dict[str, Any] = {}
    for name in PARAMETER_NAMES:
        value = getattr(gains, name)
        values[name] = value if isinstance(value, str) else float(value)
    return {'/**': {'ros__parameters': values}}


#: Units of the parameters in each loop, for the comments of the parameter files.
_UNITS = {
    'velocity': {'p': 'V per rad/s', 'i': 'V per rad', 'd': 'V per rad/s^2'},
    'position': {'p': 'V per rad', 'i': 'V per rad s', 'd': 'V per rad/s (tachometer)'},
}
_COMMON_UNITS = {'setpoint_weight': 'b, 0..1', 'u_clamp_min': 'V', 'u_clamp_max': 'V',
                 'antiwindup_strategy': 'back_calculation | conditional_integration | none',
                 'tracking_time_constant': 's, 0 = sqrt(d/i), else p/i'}


def parameter_text(*, gains: PidGains, loop: str, comment: str) -> str:
    """Return a ROS 2 parameter file for ``gains`` with a unit comment on every parameter.

    Parameters
    ----------
    gains : PidGains
        The gains (validated).
    loop : {'velocity', 'position'}
        Chooses the units in the comments.
    comment : str
        First-line comment (what the gains are, where they come from).
    """
    if loop not in LOOPS:
        raise DesignError(f"loop must be 'velocity' or 'position', got {loop!r}")
    units = {**_UNITS[loop], **_COMMON_UNITS}
    lines = textwrap.wrap(comment, width=97, initial_indent='# ', subsequent_indent='# ')
    for line in yaml.safe_dump(parameter_file(gains=gains), sort_keys=False).splitlines():
        name = line.strip().split(':')[0]
        lines.append(f'{line}  # [{units[name]}]' if name in units else line)
    return '\n'.join(lines) + '\n'


def design_numbers(design: Design) -> dict[str, Any]:
    """Return every number of ``design`` as plain Python values (SI units, lab units noted)."""
    vp, pi, pos = design.velocity_p, design.velocity_pi, design.position
    return {
        'model': {'k': design.model.k, 'k_rpm_per_volt': design.model.k_rpm_per_volt,
                  'tau': design.model.tau, 'delay': design.model.delay,
                  'method': design.model.method},
        'velocity_open_loop': design.open_loop.as_dict(),
        'velocity_p': {
            'setpoint': vp.setpoint, 'setpoint_rpm': vp.setpoint * RPM_PER_RAD_PER_S,
            'sample_time': vp.sample_time, 'u_clamp': list(vp.u_clamp),
            'stability_limit': vp.stability_limit,
            'stability_limit_rpm': vp.stability_limit / RPM_PER_RAD_PER_S,
            'cases': [{'kp_rpm': case.kp_rpm, 'kp': case.kp,
                       'closed_loop_pole': -(1.0 + case.kp * design.model.k) / design.model.tau,
                       'steady_state_error': case.steady_state_error,
                       'discrete_pole': case.discrete_pole,
                       'final_error': case.final_error,
                       'saturated_fraction': case.saturated_fraction,
                       'linear': case.linear.as_dict()} for case in vp.cases]},
        'velocity_pi': {
            **parameter_file(gains=pi.gains)['/**']['ros__parameters'],
            'natural_frequency': pi.natural_frequency, 'zero': pi.zero,
            'poles': _complex_list(pi.poles),
            'max_overshoot': pi.max_overshoot, 'max_settling_time': pi.max_settling_time,
            'meets_spec': pi.meets_spec, **pi.margins, 'speed_ratio': pi.speed_ratio,
            'requested_speed_ratio': pi.requested_speed_ratio, 'dead_time': pi.dead_time,
            'min_phase_margin': pi.min_phase_margin,
            'linear_step_limit': pi.linear_step_limit,
            'linear_step_limit_rpm': pi.linear_step_limit * RPM_PER_RAD_PER_S,
            'metrics': {key: value.as_dict() for key, value in pi.metrics.items()},
            'undershoot': pi.undershoot},
        'position_p': {
            'design_tau': pos.model.tau, 'dead_time': pos.dead_time,
            'overshoot_target': pos.overshoot, 'damping': pos.damping,
            'p': pos.p_gains.p, 'poles': _complex_list(pos.p_poles), **pos.p_margins,
            'metrics': pos.p_metrics.as_dict()},
        'position_tachometer': {
            'overshoot_target': pos.tachometer_overshoot,
            'damping': pos.tachometer_damping, 'p': pos.tachometer_gains.p,
            'd': pos.tachometer_gains.d, 'poles': _complex_list(pos.tachometer_poles),
            **pos.tachometer_margins, 'metrics': pos.tachometer_metrics.as_dict(),
            'time_step': pos.time_step},
    }


def _complex_list(values: np.ndarray) -> list[list[float]]:
    return [[float(value.real), float(value.imag)] for value in np.asarray(values, complex)]


def metrics_table(design: Design) -> str:
    """Return the step-metrics table (one row per loop and case) as text."""
    header = (f'{"loop / case":34s} {"p":>10s} {"i":>9s} {"d":>9s} {"b":>6s} {"OS %":>7s} '
              f'{"Tr [s]":>9s} {"Ts [s]":>9s} {"US %":>6s} {"e_ss %":>7s}')
    rows = [header, '-' * len(header)]

    def row(name: str, gains: Optional[PidGains], metrics: StepMetrics,
            error: float = 0.0) -> None:
        p, i, d, b = ((gains.p, gains.i, gains.d, gains.setpoint_weight) if gains
                      else (math.nan,) * 4)
        rows.append(f'{name:34s} {p:10.4g} {i:9.4g} {d:9.4g} {b:6.3g} '
                    f'{metrics.overshoot:7.3g} {metrics.rise_time:9.4g} '
                    f'{metrics.settling_time:9.4g} {metrics.undershoot:6.2g} '
                    f'{100.0 * error:7.3g}')

    row('velocity open loop G(s)', None, design.open_loop)
    for case in design.velocity_p.cases:
        row(f'velocity P Kp={case.kp_rpm:g} V/rpm (linear)', PidGains(p=case.kp),
            case.linear, case.steady_state_error)
    for label, metrics in design.velocity_pi.metrics.items():
        gains = dataclasses.replace(design.velocity_pi.gains,
                                    setpoint_weight=float(label[2:]))
        row(f'velocity PI {label}', gains, metrics)
    position = design.position
    row(f'position P ({position.overshoot:g} % OS)', position.p_gains, position.p_metrics)
    row('position P + tachometer', position.tachometer_gains, position.tachometer_metrics)
    notes = ['units: velocity p [V per rad/s], i [V per rad]; position p [V per rad], '
             'd [V per rad/s] on the tachometer speed; OS, US, e_ss in % of the step',
             f'velocity P with the clamp at {1.0 / design.velocity_p.sample_time:g} Hz, '
             f'step {design.velocity_p.setpoint * RPM_PER_RAD_PER_S:g} rpm:']
    for case in design.velocity_p.cases:
        notes.append(f'  Kp={case.kp_rpm:g} V/rpm: final error '
                     f'{100.0 * case.final_error:.3g} %, clamped '
                     f'{100.0 * case.saturated_fraction:.3g} % of samples, sampled-loop pole '
                     f'{case.discrete_pole:.3g}')
    notes.append(f'  sampled loop stable for Kp < '
                 f'{design.velocity_p.stability_limit / RPM_PER_RAD_PER_S:.4g} V/rpm')
    return '\n'.join(rows + notes) + '\n'


def write_figures(design: Design, *, directory: str | Path) -> list[Path]:
    """Draw the design figures as PNG files (matplotlib Agg, no display needed).

    Files: ``velocity_p_root_locus.png`` (pole and steady-state error versus Kp),
    ``velocity_p_saturation.png`` (plant output and input with the clamp),
    ``velocity_pi_step.png``, ``position_root_locus.png`` and ``position_step.png``.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []

    def save(figure, name: str) -> None:
        figure.tight_layout()
        path = directory / name
        figure.savefig(path, dpi=120)
        written.append(path)

    vp = design.velocity_p
    figure = Figure(figsize=(9.0, 4.0))
    pole_axes, error_axes = figure.subplots(1, 2)
    gains_rpm = vp.gains / RPM_PER_RAD_PER_S
    pole_axes.loglog(gains_rpm, -vp.poles)
    pole_axes.set(xlabel='Kp [V/rpm]', ylabel='-closed-loop pole [rad/s]',
                  title='Velocity P root locus (real axis)')
    error_axes.loglog(gains_rpm, 100.0 * vp.steady_state_error)
    error_axes.set(xlabel='Kp [V/rpm]', ylabel='steady-state error 1/(1 + Kp k) [%]',
                   title='Velocity P steady-state error')
    for axes in (pole_axes, error_axes):
        for case in vp.cases:
            axes.axvline(case.kp_rpm, color='gray', linestyle=':')
        axes.axvline(vp.stability_limit / RPM_PER_RAD_PER_S, color='red', linestyle='--',
                     label=f'sampled-loop limit at {1.0 / vp.sample_time:g} Hz')
        axes.grid(True, which='both', alpha=0.3)
    error_axes.legend()
    save(figure, 'velocity_p_root_locus.png')

    figure = Figure(figsize=(4.5 * len(vp.cases), 6.0))
    axes = figure.subplots(2, len(vp.cases), squeeze=False)
    for column, case in enumerate(vp.cases):
        response = case.response
        milliseconds = 1e3 * response.t
        axes[0, column].plot(milliseconds, response.setpoint * RPM_PER_RAD_PER_S, 'k--',
                             label='setpoint')
        axes[0, column].plot(milliseconds, response.output * RPM_PER_RAD_PER_S,
                             label='speed')
        axes[0, column].set(ylabel='speed [rpm]',
                            title=f'Velocity P, Kp = {case.kp_rpm:g} V/rpm')
        axes[1, column].step(milliseconds, response.voltage, where='post', label='u')
        for limit in vp.u_clamp:
            axes[1, column].axhline(limit, color='red', linestyle=':')
        axes[1, column].set(xlabel='t [ms]', ylabel='plant input u [V]')
        for row in axes[:, column]:
            row.grid(True, alpha=0.3)
        axes[0, column].legend()
    save(figure, 'velocity_p_saturation.png')

    pi = design.velocity_pi
    figure = Figure(figsize=(7.0, 6.0))
    speed_axes, voltage_axes = figure.subplots(2, 1, sharex=True)
    amplitude = vp.setpoint
    for label, response in pi.responses.items():
        milliseconds = 1e3 * response.t
        speed_axes.plot(milliseconds, response.output * amplitude * RPM_PER_RAD_PER_S,
                        label=label)
        voltage_axes.plot(milliseconds, response.voltage * amplitude, label=label)
    final = amplitude * RPM_PER_RAD_PER_S
    speed_axes.axhline(final * (1.0 + pi.max_overshoot / 100.0), color='red', linestyle=':',
                       label=f'{pi.max_overshoot:g} % overshoot')
    for band in (0.98, 1.02):
        speed_axes.axhline(final * band, color='gray', linestyle=':')
    speed_axes.set(ylabel='speed [rpm]', title=f'Velocity PI: p = {pi.gains.p:.4g} V s/rad, '
                   f'i = {pi.gains.i:.4g} V/rad, step {final:g} rpm (linear)')
    voltage_axes.set(xlabel='t [ms]', ylabel='plant input u [V]')
    for axes in (speed_axes, voltage_axes):
        axes.grid(True, alpha=0.3)
        axes.legend()
    save(figure, 'velocity_pi_step.png')

    position = design.position
    figure = Figure(figsize=(7.0, 6.0))
    axes = figure.subplots()
    for name, color, locus, poles, zeta in (
            ('P', 'C0', position.p_locus, position.p_poles, position.damping),
            ('P + tachometer', 'C1', position.tachometer_locus, position.tachometer_poles,
             position.tachometer_damping)):
        axes.plot(locus.real.ravel(), locus.imag.ravel(), '.', markersize=2, color=color)
        axes.plot(poles.real, poles.imag, 'x', markersize=10, color=color,
                  label=f'{name}: poles at the design gain (zeta = {zeta:.3f})')
        reach = 1.5 * np.max(np.abs(poles))
        angle = math.acos(zeta)
        axes.plot([-reach * math.cos(angle), 0.0, -reach * math.cos(angle)],
                  [reach * math.sin(angle), 0.0, -reach * math.sin(angle)], ':', color=color)
    reach = 2.0 * max(np.max(np.abs(position.p_poles)),
                      np.max(np.abs(position.tachometer_poles)))
    axes.set(xlim=(-reach, 0.1 * reach), ylim=(-reach, reach), xlabel='Re s [rad/s]',
             ylabel='Im s [rad/s]', title='Position root loci (gain Kp), damping rays')
    axes.grid(True, alpha=0.3)
    axes.legend(loc='lower left')
    save(figure, 'position_root_locus.png')

    figure = Figure(figsize=(7.0, 6.0))
    angle_axes, voltage_axes = figure.subplots(2, 1, sharex=True)
    for (label, response), (gains, metrics) in zip(
            position.responses.items(),
            ((position.p_gains, position.p_metrics),
             (position.tachometer_gains, position.tachometer_metrics))):
        milliseconds = 1e3 * response.t
        angle_axes.plot(milliseconds, response.output,
                        label=f'{label}: Kp = {gains.p:.4g} V/rad, Kd = {gains.d:.3g} V s/rad,'
                        f' OS {metrics.overshoot:.3g} %, Tr {1e3 * metrics.rise_time:.3g} ms')
        voltage_axes.plot(milliseconds, response.voltage, label=label)
    angle_axes.set(ylabel='angle per unit step [rad/rad]', title='Position step (linear)')
    voltage_axes.set(xlabel='t [ms]', ylabel='u per unit step [V/rad]')
    for axes in (angle_axes, voltage_axes):
        axes.grid(True, alpha=0.3)
        axes.legend(fontsize='small')
    save(figure, 'position_step.png')
    return written


def write_design(design: Design, *, output: str | Path, figures: bool = True) -> list[Path]:
    """Write parameter files, figures, the metrics table and every number under ``output``.

    Files: ``velocity_controller.yaml`` (PI with setpoint weight), ``position_controller.yaml``
    (P + tachometer), ``design.yaml`` (:meth:`Design.to_dict`), ``step_metrics.txt`` and,
    with ``figures``, ``figures/*.png`` (:func:`write_figures`).

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    directory = Path(output)
    directory.mkdir(parents=True, exist_ok=True)
    model = design.model
    pi, position = design.velocity_pi, design.position
    origin = (f'designed by `ros2 run pms_controllers design` for k = {model.k:.5g} rad/s per '
              f'V, tau = {model.tau:.5g} s, loop dead time {pi.dead_time:.3g} s')
    files = (
        ('velocity_controller', pi.gains, 'velocity',
         f'velocity PI, closed-loop double pole at {-pi.natural_frequency:.4g} rad/s '
         f'(wn tau {pi.speed_ratio:.3g}), setpoint weight cancelling the PI zero; {origin}'),
        ('position_controller', position.tachometer_gains, 'position',
         f'position P + tachometer feedback (d acts on the tachometer speed), '
         f'{position.tachometer_overshoot:g} % overshoot at the rise time of P alone; '
         f'{origin}'))
    written = []
    for name, gains, loop, what in files:
        path = directory / f'{name}.yaml'
        path.write_text(parameter_text(gains=gains, loop=loop, comment=f'{name}: {what}'))
        written.append(path)
    path = directory / 'design.yaml'
    path.write_text(yaml.safe_dump(design_numbers(design), sort_keys=False))
    written.append(path)
    path = directory / 'step_metrics.txt'
    path.write_text(metrics_table(design))
    written.append(path)
    if figures:
        written += write_figures(design, directory=directory / 'figures')
    return written
