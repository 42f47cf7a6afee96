"""System tests of the closed loops: driver + controller processes, lockstep virtual PMS.

The gains come from running the installed design CLI on the ideal first-order model
(k = 168.28 rad/s per V, tau = 10.17 ms, the dominant pole); the position loop's also on
the first-order model by the average residence time (:func:`residence_time_model`), as
the dominant-pole design overshoots by 15 % instead of 10 % on the rig. Every run is
lockstep at 1 kHz with ``lockstep_subscribers = 2`` (controller and this test's
listener), so sample 0 reaches both and the run is deterministic for a seed; the setpoint
step is the controller's ``setpoint`` parameter at launch: a step at sample 0 from rest.

The runs are recorded with a deep reader queue (``ros_helpers.RECORDING_QOS``): a
lockstep run outpaces the Python probe. Step metrics of the rig are computed from
joint_states by :func:`measured_step_metrics` and printed next to the design tool's
(linear, continuous) and those of discrete simulations (``simulate_discrete``, 1 kHz,
clamp) on the first-order model and on the full Table-1 model; run with ``-s`` to see them.
"""

import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import SetBool

from pms_controllers.controller_node import STATE_FIELDS
from pms_controllers.simulation import FirstOrderPlant, measured_step_metrics, simulate_discrete
from pms_controllers.pid import PidGains
from pms_driver import interface
from pms_driver.processes import executable_path
from pms_sim import model as motor_model
from pms_sim.first_order import FirstOrderModel, save_model
from pms_sim.parameters import preset
from pms_sim.simulator import MotorSimulator

from emulator_process import Emulator
from ros_helpers import (RECORDING_QOS, CommandRelay, Listener, ParameterSetter,
                         TopicRecorder, get_parameter, set_parameters)

MODEL = FirstOrderModel(k=168.28, tau=0.01017, method='dominant_pole')
RATE = 1000.0
DT = 1.0 / RATE


def residence_time_model():
    """Return the first-order model of the sampled Table-1 plant by its residence time.

    The dominant-pole approximation drops the electrical pole (-862 rad/s) and the
    zero-order hold; with the rig's 0.2 ms computation delay that is about 6 degrees of
    phase at the position loop's 60 rad/s crossover, and the designed 10 % overshoot
    becomes about 15 % on the rig (14.8 % even on the ideal preset). Matching the first
    moment instead keeps those lags in tau: for G = b0 / (s^2 + a1 s + a0) the average
    residence time is a1 / a0 (the sum of the two time constants, 11.33 ms), plus T/2 for
    the hold: tau = 11.83 ms.
    """
    _, a1, a0 = motor_model.transfer_function().den[0][0]
    return FirstOrderModel(k=MODEL.k, tau=a1 / a0 + DT / 2.0, method='residence_time')


RIG_MODEL = residence_time_model()
RIG = preset('virtual_pms').effects
VELOCITY_STEP = 1000.0 * 2.0 * math.pi / 60.0  # 1000 rpm [rad/s], the design's step
#: Smoothing of the tachometer for the metrics: one ripple period at 1000 rpm (5 ms).
TACH_WINDOW = 2.0 * math.pi / (RIG.tach_ripple_cycles * VELOCITY_STEP)
POSITION_STEP = 3.0  # [rad]: keeps Kp r within the 2.5 V clamp for both position designs
COLUMN = {name: index for index, name in enumerate(STATE_FIELDS)}


def run_design(directory, model, *args):
    """Run the installed design CLI on ``model``; return (directory, design.yaml numbers)."""
    model_file = save_model(model, directory / 'model.yaml')
    subprocess.run([str(executable_path('pms_controllers', 'design')), '--model',
                    str(model_file), '--output', str(directory), *args], check=True,
                   capture_output=True, text=True)
    return directory, yaml.safe_load((directory / 'design.yaml').read_text())


@pytest.fixture(scope='module')
def design(tmp_path_factory):
    """Design for MODEL (the dominant-pole approximation, as config/ holds it)."""
    return run_design(tmp_path_factory.mktemp('design'), MODEL)


@pytest.fixture(scope='module')
def rig_design(tmp_path_factory):
    """Design for RIG_MODEL (average residence time of the sampled plant)."""
    return run_design(tmp_path_factory.mktemp('rig_design'), RIG_MODEL)


def gains_file(directory, loop):
    return directory / f'{loop}_controller.yaml'


def file_gains(path, **overrides):
    values = yaml.safe_load(Path(path).read_text())['/**']['ros__parameters']
    return PidGains(**{**values, **overrides})


def driver_params(**overrides):
    params = {'time_mode': 'lockstep', 'preset': 'virtual_pms', 'rate_hz': RATE, 'seed': 3,
              'lockstep_timeout': 5.0, 'lockstep_subscribers': 2}
    params.update(overrides)
    return params


class LoopRun:
    """A controller and the lockstep driver, recorded by this test.

    With ``hold`` the controller's voltage_command is remapped to a :class:`CommandRelay`
    that keeps the answer to sample ``hold`` back. Stop it with :meth:`stop` before the
    next run.
    """

    def __init__(self, launch, ros_node, executable, *, params, param_files=(), driver=None,
                 hold=None):
        self.listener = Listener(ros_node, qos=RECORDING_QOS)
        self.states = TopicRecorder(ros_node, Float64MultiArray, f'/{executable}/state',
                                    RECORDING_QOS, convert=lambda msg: np.array(msg.data))
        self.relay = CommandRelay(ros_node, hold=hold) if hold is not None else None
        remap = {interface.VOLTAGE_COMMAND: CommandRelay.TOPIC} if self.relay else None
        self.controller = launch('pms_controllers', executable,
                                 params={'sample_period': DT, **params},
                                 param_files=param_files, remap=remap)
        self.states.wait_for_publisher()
        self.driver = launch('pms_driver', 'driver', params=driver_params(**(driver or {})))

    def samples(self):
        """Return the joint_states samples so far."""
        return np.array(self.listener.samples).reshape(-1, 4)

    def collect(self, samples):
        """Return the first ``samples`` joint_states samples and the ~/state rows of them."""
        self.listener.probe.spin_until(lambda: len(self.listener.samples) >= samples,
                                       timeout=60.0,
                                       message=f'{samples} joint_states samples')
        data = self.samples()[:samples]
        rows = self.states.wait_for(samples)
        assert np.array_equal(rows[:, COLUMN['stamp']], data[:, 0])
        return data, rows

    def stop(self):
        """Stop the driver, then the controller, and the test's endpoints."""
        self.driver.stop()
        self.controller.stop()
        for endpoint in (self.listener, self.states, self.relay):
            if endpoint is not None:
                endpoint.close()


def step_run(launch, ros_node, executable, *, samples, params, param_files):
    """Run a step from rest; return its samples and ~/state rows."""
    run = LoopRun(launch, ros_node, executable, params=params, param_files=param_files)
    try:
        return run.collect(samples)
    finally:
        run.stop()


def table1_plant():
    """Return a plant step function of the full Table-1 model (pms_sim, ideal preset)."""
    simulator = MotorSimulator(preset('ideal'), sample_time=DT)
    simulator.reset()

    def plant(voltage, dt):
        sample = simulator.step(voltage)
        return sample.position, sample.velocity

    return plant


def simulations(gains, *, loop, step, samples):
    """Simulate ``gains`` in discrete time (1 kHz, clamp); return the report rows."""
    rows = []
    for name, plant in (('sim: first order, 1 kHz', FirstOrderPlant(MODEL)),
                        ('sim: Table 1 (ideal preset), 1 kHz', table1_plant())):
        response = simulate_discrete(gains=gains, plant=plant, setpoint=np.full(samples, step),
                                     sample_time=DT, loop=loop)
        rows.append((name, measured_step_metrics(response.t, response.output)))
    return rows


def print_table(title, rows):
    print(f'\n{title}')
    print(f'  {"":34s} {"OS %":>7s} {"Tr [s]":>8s} {"Ts 2% [s]":>9s}')
    for name, metrics in rows:
        overshoot = metrics.get('Overshoot', metrics.get('overshoot'))
        rise = metrics.get('RiseTime', metrics.get('rise_time'))
        settling = metrics.get('SettlingTime', metrics.get('settling_time'))
        print(f'  {name:34s} {overshoot:7.2f} {rise:8.4f} {settling:9.4f}')


def test_velocity_step_meets_the_pi_specification(design, launch, ros_node):
    directory, numbers = design
    samples = 700
    data, rows = step_run(
        launch, ros_node, 'velocity_controller', samples=samples,
        params={'setpoint': VELOCITY_STEP}, param_files=[gains_file(directory, 'velocity')])
    rig = measured_step_metrics(data[:, 0], data[:, 2], window=TACH_WINDOW)
    pi = numbers['velocity_pi']
    sims = simulations(file_gains(gains_file(directory, 'velocity')), loop='velocity',
                       step=VELOCITY_STEP, samples=samples)
    print_table(f'velocity PI step {VELOCITY_STEP:.4g} rad/s (p {pi["p"]:.4g}, i {pi["i"]:.4g},'
                f' b {pi["setpoint_weight"]:.3g})',
                [('design (linear)', pi['metrics'][f'b={pi["setpoint_weight"]:.3g}']), *sims,
                 ('rig (virtual_pms, lockstep)', rig)])
    assert rig['Overshoot'] < pi['max_overshoot']
    assert rig['SettlingTime'] < pi['max_settling_time']
    # the loop regulates the tachometer reading to the setpoint (integral action)
    assert rig['SteadyStateValue'] == pytest.approx(VELOCITY_STEP, abs=RIG.tach_noise)
    # every sample was answered: the command of sample k is the effort of sample k + 1
    assert np.array_equal(data[1:, 3], rows[:-1, COLUMN['output']])


def test_position_step_p_overshoot_and_tachometer_feedback(design, rig_design, launch,
                                                           ros_node):
    samples = 400
    runs = {}
    # P alone is the P design with d = 0 over the P + tachometer parameter file; the
    # dominant-pole P design runs for the report (it overshoots by the neglected lags)
    cases = (('P', rig_design, 'position_p'),
             ('P + tachometer', rig_design, 'position_tachometer'),
             ('P, dominant-pole design', design, 'position_p'))
    for label, (directory, numbers), key in cases:
        gains = numbers[key]
        overrides = {'p': gains['p'], 'd': 0.0} if key == 'position_p' else {}
        data, _ = step_run(
            launch, ros_node, 'position_controller', samples=samples,
            params={'setpoint': POSITION_STEP, **overrides},
            param_files=[gains_file(directory, 'position')])
        runs[label] = rig = measured_step_metrics(data[:, 0], data[:, 1])
        sims = simulations(file_gains(gains_file(directory, 'position'), **overrides),
                           loop='position', step=POSITION_STEP, samples=samples)
        print_table(f'position {label} step {POSITION_STEP:g} rad (model tau '
                    f'{numbers["model"]["tau"]:.5g} s; p {gains["p"]:.4g}, '
                    f'd {gains.get("d", 0.0):.3g})',
                    [('design (linear)', gains['metrics']), *sims,
                     ('rig (virtual_pms, lockstep)', rig)])
    p, tacho = runs['P'], runs['P + tachometer']
    assert p['Overshoot'] == pytest.approx(rig_design[1]['position_p']['overshoot_target'],
                                           abs=2.0)
    assert tacho['Overshoot'] < p['Overshoot'] - 2.0
    # the design equalises the rise times; on the rig allow one sample of difference
    assert tacho['RiseTime'] <= p['RiseTime'] + DT


def test_gain_change_acts_on_the_next_sample_without_a_jump(design, launch, ros_node):
    directory, _ = design
    hold, samples = 300, 400
    old = file_gains(gains_file(directory, 'velocity'))
    # the driver cannot step while the answer to sample `hold` is kept back
    run = LoopRun(launch, ros_node, 'velocity_controller', params={'setpoint': 50.0},
                  param_files=[gains_file(directory, 'velocity')], hold=hold)
    run.relay.wait_held()
    for values, words in [({'p': -1.0}, 'p'), ({'p': math.nan}, 'p'),
                          ({'u_clamp_min': 2.5}, 'u_clamp_min'),
                          ({'u_clamp_max': -2.5}, 'u_clamp_max'),
                          ({'antiwindup_strategy': 'bogus'}, 'antiwindup_strategy'),
                          ({'setpoint': math.inf}, 'setpoint')]:
        result, = set_parameters(ros_node, 'velocity_controller', **values)
        assert not result.successful and words in result.reason, (values, result.reason)
    result, = set_parameters(ros_node, 'velocity_controller', p=2.0 * old.p)
    assert result.successful
    assert get_parameter(ros_node, 'velocity_controller', 'p') == 2.0 * old.p
    run.relay.release()
    data, rows = run.collect(samples)
    run.stop()
    weighted = old.setpoint_weight * rows[:, COLUMN['setpoint']] - rows[:, COLUMN['measurement']]
    effective_p = rows[:, COLUMN['p_term']] / weighted
    assert np.allclose(effective_p[:hold + 1], old.p, rtol=1e-12)
    assert np.allclose(effective_p[hold + 1:], 2.0 * old.p, rtol=1e-12)
    # no jump: the step of the output at the change is within the sample-to-sample
    # variation the tachometer noise causes before it; without the bumpless transfer it
    # would be p (b r - y), about 0.3 V here
    output = rows[:, COLUMN['output']]
    noise_steps = np.abs(np.diff(output[hold - 100:hold + 1]))
    jump = old.p * np.mean(weighted[hold - 100:hold + 1])
    assert abs(output[hold + 1] - output[hold]) <= noise_steps.max() < abs(jump)
    # the driver applied what the controller computed, one sample later
    assert np.array_equal(data[1:, 3], output[:-1])


def test_back_calculation_cuts_the_overshoot_of_a_saturated_start(design, launch, ros_node):
    directory, _ = design
    samples, step = 300, 300.0  # 300 rad/s needs 1.8 V, the first samples ask for > 2.5 V
    overshoot = {}
    for strategy in ('none', 'back_calculation'):
        data, rows = step_run(
            launch, ros_node, 'velocity_controller', samples=samples,
            params={'setpoint': step, 'antiwindup_strategy': strategy},
            param_files=[gains_file(directory, 'velocity')])
        assert rows[0, COLUMN['saturated']] == 1.0
        overshoot[strategy] = measured_step_metrics(data[:, 0], data[:, 2],
                                                    window=TACH_WINDOW)['Overshoot']
    print(f'\nvelocity step {step:g} rad/s from rest, clamp 2.5 V: overshoot '
          f'{overshoot["none"]:.2f} % without anti-windup, '
          f'{overshoot["back_calculation"]:.2f} % with back-calculation')
    assert overshoot['back_calculation'] < 0.5 * overshoot['none']


def test_killed_controller_trips_the_driver_watchdog(design, launch, ros_node):
    directory, _ = design
    command_timeout = 0.05
    run = LoopRun(launch, ros_node, 'velocity_controller', params={'setpoint': VELOCITY_STEP},
                  param_files=[gains_file(directory, 'velocity')],
                  driver={'command_timeout': command_timeout})
    run.collect(200)
    # without the controller the driver steps on its lockstep timeout: make that short
    result, = set_parameters(ros_node, 'pms_driver', lockstep_timeout=0.005)
    assert result.successful
    run.controller.kill()
    ros_node.spin_until(lambda: run.listener.samples[-1][3] == 0.0,
                        message='effort back at 0 V')
    data = run.samples()
    assert np.allclose(np.diff(data[:, 0]), DT)  # no sample missed
    last_commanded = data[data[:, 3] != 0.0][-1, 0]
    first_zero = data[(data[:, 0] > last_commanded) & (data[:, 3] == 0.0)][0, 0]
    assert first_zero - last_commanded <= command_timeout + DT + 1e-9
    run.stop()


#: Injected sample gaps [ms]: a descheduled driver, a stalled bridge, a lost serial link; the
#: longer ones outlast the watchdog (command_timeout 0.1 s), so the motor coasts on 0 V.
GAPS_MS = (5, 20, 50, 100, 200)
GAP_SETPOINT = 100.0  # [rad/s]


def test_velocity_loop_rides_through_sample_gaps(design, launch, ros_node):
    directory, numbers = design
    max_overshoot = numbers['velocity_pi']['max_overshoot']
    run = LoopRun(launch, ros_node, 'velocity_controller', params={'setpoint': GAP_SETPOINT},
                  param_files=[gains_file(directory, 'velocity')])
    settle = 500  # samples of steady running before each gap and after the last
    inject = ParameterSetter(ros_node, 'pms_driver')
    inject(inject_sample_gap=0)  # answered: a gap request below is served once, not resent

    def gap_since(first):  # only the new samples: the probe must keep up with the loop
        stamps = [sample[0] for sample in run.listener.samples[first - 1:]]
        return np.any(np.diff(stamps) > 1.5 * DT)

    for gap_ms in GAPS_MS:
        start = len(run.listener.samples)
        ros_node.spin_until(lambda: len(run.listener.samples) >= start + settle,
                            message='the loop to settle')
        seen = len(run.listener.samples)
        result, = inject(inject_sample_gap=gap_ms)
        assert result.successful, result.reason
        ros_node.spin_until(lambda: gap_since(seen), message=f'the {gap_ms} ms gap')
    inject.close()
    end = len(run.listener.samples)
    ros_node.spin_until(lambda: len(run.listener.samples) >= end + settle,
                        message='the loop to settle after the last gap')
    data = run.samples()
    states = run.states.wait_for(len(data))
    run.stop()
    gap_ends = np.flatnonzero(np.diff(data[:, 0]) > 1.5 * DT) + 1
    assert np.round(np.diff(data[:, 0])[gap_ends - 1] * 1e3).tolist() == [
        gap + 1 for gap in GAPS_MS]
    # the tachometer reading averaged over one ripple period (its ripple alone is +-2 %)
    window = round(2.0 * math.pi / (RIG.tach_ripple_cycles * GAP_SETPOINT) / DT)
    velocity = np.convolve(data[:, 2], np.ones(window) / window, mode='same')
    margin = 1.0  # [%] beyond the specification
    peaks, lows = [], []
    for gap_ms, first in zip(GAPS_MS, gap_ends):
        # over a gap the motor runs on the held command (its noise included) until the
        # watchdog drives 0 V: judge what the loop does once the samples are back, from the
        # higher of the setpoint and the speed it resumed at
        after = velocity[first:first + settle]
        reference = max(GAP_SETPOINT, velocity[first])
        peaks.append(100.0 * (after.max() - reference) / GAP_SETPOINT)
        lows.append(after.min())
        print(f'gap {gap_ms:3d} ms: resumed at {velocity[first]:7.2f} rad/s, peak '
              f'{after.max():7.2f} rad/s ({peaks[-1]:+.2f} % beyond {reference:.2f}), '
              f'minimum {after.min():7.2f} rad/s')
    assert max(peaks) < max_overshoot + margin, f'runaway after a gap: peaks {peaks} %'
    assert min(lows) > -3.0 * RIG.tach_noise, f'reversed after a gap: minima {lows} rad/s'
    column = COLUMN['sample_gaps']
    # the gaps longer than max_gap_periods (10 periods, the default) were counted
    assert states[-1, column] == sum(gap + 1 > 10 for gap in GAPS_MS)


def test_a_disabled_driver_does_not_wind_the_controller_up(design, launch, ros_node):
    directory, numbers = design
    pi = numbers['velocity_pi']
    run = LoopRun(launch, ros_node, 'velocity_controller', params={'setpoint': VELOCITY_STEP},
                  param_files=[gains_file(directory, 'velocity')])
    enable = ros_node.node.create_client(SetBool, '/pms_driver/enable')
    run.collect(500)  # settled at the setpoint
    assert ros_node.call(enable, SetBool.Request(data=False)).success
    ros_node.spin_until(lambda: run.listener.samples[-1][3] == 0.0, message='0 V applied')
    off = len(run.listener.samples) - 1
    # 1 s of sample time on 0 V while the error is the whole setpoint (the motor stops)
    ros_node.spin_until(lambda: len(run.listener.samples) > off + round(RATE),
                        message='1 s disabled')
    assert ros_node.call(enable, SetBool.Request(data=True)).success
    ros_node.spin_until(lambda: run.listener.samples[-1][3] != 0.0, message='commands again')
    on = len(run.listener.samples) - 1
    data, rows = run.collect(on + 700)
    run.stop()
    # the integral was conditioned on the 0 V applied: the command stayed within a few
    # samples' integral increments of 0 V (two, the late-answer allowance, and the change
    # of the P term) instead of sitting in the 2.5 V clamp
    disabled = rows[off + 2:on - 1]
    assert np.all(disabled[:, COLUMN['output']] < 3.0 * pi['i'] * VELOCITY_STEP * DT)
    # re-enabled bumplessly, the step from rest meets the specification again
    again = measured_step_metrics(data[on:, 0] - data[on, 0], data[on:, 2], window=TACH_WINDOW)
    print(f'\nafter 1 s disabled: overshoot {again["Overshoot"]:.2f} % (spec '
          f'{pi["max_overshoot"]} %), first command {data[on, 3]:.3f} V')
    assert again['Overshoot'] < pi['max_overshoot']


#: A velocity sine (Q13's shape, faster, so that a setpoint one sample off shows): 2 cycles
#: of 60 rad/s (0.21 s) about 1000 rpm, from the first sample.
STAMPED_SINE = {'sequence': ['sine'], 'initial_rest': 0.0, 'final_rest': 0.0,
                'sine.amplitude': 30.0, 'sine.offset': VELOCITY_STEP,
                'sine.start_frequency': 60.0, 'sine.stop_frequency': 60.0,
                'sine.per_decade': 1, 'sine.settle_cycles': 0, 'sine.measured_cycles': 2,
                'sine.min_settle_time': 0.0, 'sine.min_measured_time': 0.0, 'sine.rest': 0.0}


def stamped_sine_run(design, launch, ros_node, *, samples):
    """Run STAMPED_SINE through the experiment's stamped setpoint.

    Returns the samples, the ~/state rows and the stamped setpoints the experiment
    published (stamp ns -> r rad/s).
    """
    directory, _ = design
    setpoints = TopicRecorder(
        ros_node, JointState, interface.STAMPED_SETPOINTS[interface.VELOCITY_SETPOINT][0],
        RECORDING_QOS, convert=lambda msg: interface.read_stamped_setpoint(msg, 'velocity'))
    # the driver waits for the controller, the experiment and this test's listener
    run = LoopRun(launch, ros_node, 'velocity_controller', params={},
                  param_files=[gains_file(directory, 'velocity')],
                  driver={'lockstep_subscribers': 3})
    experiment = launch('pms_ident', 'experiment', params={
        'target': interface.VELOCITY_SETPOINT, 'stamped_target': True, 'target_readers': 2,
        **STAMPED_SINE})
    try:
        data, rows = run.collect(samples)
        ros_node.spin_until(lambda: sum(value is not None for _, value in setpoints.values)
                            >= samples, message=f'{samples} stamped setpoints')
    finally:
        run.stop()
        experiment.stop()
        setpoints.close()
    return data, rows, {stamp: value for stamp, value in setpoints.values if value is not None}


def test_a_stamped_sine_setpoint_repeats_exactly_in_lockstep(design, launch, ros_node):
    """The experiment's setpoint answering sample k acts at sample k+1, in every run.

    On the Float64 topic the controller takes the answer to sample k before or after its
    own answer to k, as the two processes happen to run (Q13's sine repeated only to ~10 %
    of its rms error); stamped, the controller pairs it with its next sample.
    """
    samples = 200  # within the program's 210
    runs = [stamped_sine_run(design, launch, ros_node, samples=samples) for _ in range(2)]
    for data, rows, answers in runs:
        stamps_ns = np.round(data[:, 0] * 1e9).astype(np.int64)
        assert stamps_ns[0] == 0 and answers[0] == VELOCITY_STEP  # sin(0): the offset
        # the first sample before any answer, at the setpoint parameter; then one behind
        expected = [0.0] + [answers[int(stamp)] for stamp in stamps_ns[:-1]]
        assert rows[:, COLUMN['setpoint']].tolist() == expected
        assert np.ptp(expected[1:]) > 1.9 * STAMPED_SINE['sine.amplitude']  # a sine ran
    (first, first_rows, _), (second, second_rows, _) = runs
    assert np.array_equal(first, second)
    assert np.array_equal(first_rows, second_rows, equal_nan=True)  # nan: measurement_rate


# ---- realtime: the sim backend and the serial bridge (emulator on a pty) -----------------
REALTIME_RATE = 500.0  # Hz: what the serial bridge runs at in the lab test


@pytest.fixture(scope='module')
def realtime_design(tmp_path_factory):
    """Design for a realtime loop at REALTIME_RATE, as the lab designs for realtime.

    MODEL with the Table-1 plant's lag beyond the dominant pole as its delay (the
    residence time a1/a0 minus tau, 1.16 ms), and the loop's hold and computation delay
    (half a period plus a period) as the CLI's ``--loop-delay``.
    """
    _, a1, a0 = motor_model.transfer_function().den[0][0]
    model = FirstOrderModel(k=MODEL.k, tau=MODEL.tau, delay=a1 / a0 - MODEL.tau,
                            method='dominant_pole + lag as delay')
    return run_design(tmp_path_factory.mktemp('realtime_design'), model,
                      '--loop-delay', str(1.5 / REALTIME_RATE))


@pytest.mark.parametrize('backend', ['sim', 'serial'])
def test_realtime_velocity_step_meets_the_pi_specification(backend, design, realtime_design,
                                                           launch, ros_node, tmp_path):
    """The velocity PI step in realtime, on the simulated motor and through the serial bridge.

    Within the PI specification on both, with the design for the loop's dead time (the
    delay-free design, wn tau = 2, overshoots by some 20 % here).

    The controller first regulates 0 rad/s; the step is a message on velocity_setpoint once
    ~/state shows it answering, so the step is not also the start-up of the controller
    process (its first answers are late). A topic, as the lab steps, not the ``setpoint``
    parameter: a set_parameters call creates a service client, whose discovery in every
    process delayed the driver's samples just at the step (intervals of 3.4-5.7 ms), and
    the integral charged the new error over them: 3.1-10 % overshoot in 4 of 28 runs on
    the serial backend. Metrics from the sample before the first ~/state row with the new
    setpoint.
    """
    directory, numbers = realtime_design
    assert numbers['velocity_pi']['speed_ratio'] < design[1]['velocity_pi']['speed_ratio']
    params = {'time_mode': 'realtime', 'rate_hz': REALTIME_RATE, 'preset': 'virtual_pms',
              'seed': 3}
    emulator = None
    if backend == 'serial':
        # on time as hardware is, whatever else the machine runs
        emulator = Emulator(tmp_path, '--preset', 'virtual_pms', '--seed', '3',
                            '--realtime-priority', '60')
        params.update({'backend': 'serial', 'serial.port': str(emulator.link)})
    samples = int(0.6 * REALTIME_RATE)
    try:
        listener = Listener(ros_node, qos=RECORDING_QOS)
        states = TopicRecorder(ros_node, Float64MultiArray, '/velocity_controller/state',
                               RECORDING_QOS, convert=lambda msg: np.array(msg.data))
        setpoint = ros_node.node.create_publisher(Float64, interface.VELOCITY_SETPOINT,
                                                  interface.COMMAND_QOS)
        launch('pms_driver', 'driver', params=params)
        launch('pms_controllers', 'velocity_controller',
               params={'sample_period': 1.0 / REALTIME_RATE, 'setpoint': 0.0},
               param_files=[gains_file(directory, 'velocity')])
        states.wait_for(int(0.2 * REALTIME_RATE))
        listener.wait_for(1)

        def step_stamp():
            stepped = [row[COLUMN['stamp']] for row in states.values
                       if row[COLUMN['setpoint']] == VELOCITY_STEP]
            return stepped[0] if stepped else None

        published = [-math.inf]

        def stepped():
            """Publish the step until the controller shows it; true once its answer is recorded.

            Again every 0.2 s: a reader may match late.
            """
            if step_stamp() is None:
                if time.monotonic() - published[0] > 0.2:
                    setpoint.publish(Float64(data=VELOCITY_STEP))
                    published[0] = time.monotonic()
                return False
            return listener.samples[-1][0] >= step_stamp()

        ros_node.spin_until(stepped, message='the setpoint step')
        stamps = np.array(listener.samples)[:, 0]
        first = int(np.searchsorted(stamps, step_stamp()))
        ros_node.spin_until(lambda: len(listener.samples) > first + samples,
                            message=f'{samples} samples of the controlled step')
    finally:
        if emulator is not None:
            emulator.stop()
    data = np.array(listener.samples)[first:first + samples]
    assert data[0, 0] == step_stamp()
    # two ripple periods: five samples at 500 Hz
    rig = measured_step_metrics(data[:, 0], data[:, 2], window=2.0 * TACH_WINDOW)
    pi = numbers['velocity_pi']
    print_table(f'velocity PI step {VELOCITY_STEP:.4g} rad/s, {backend} realtime '
                f'{REALTIME_RATE:g} Hz (wn tau {pi["speed_ratio"]:.3g})',
                [('design (linear)', pi['metrics'][f'b={pi["setpoint_weight"]:.3g}']),
                 (f'rig ({backend}, realtime)', rig)])
    assert rig['Overshoot'] < pi['max_overshoot']
    assert rig['SettlingTime'] < pi['max_settling_time']
