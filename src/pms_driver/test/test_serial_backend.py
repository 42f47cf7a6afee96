"""SerialBackend against the real emulator program on a pseudo-terminal.

The emulator runs as a subprocess (``python -m pms_driver.serial_emulator``); its first
stdout line says it is ready, and each control command is answered once it has taken
effect, so nothing here waits by sleeping. The only sleeps pace the driver-like tick loop.
"""

import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import pms_driver
import pms_sim
from pms_driver.calibration import CalibrationError
from pms_driver.errors import BackendError, BackendUnavailable, SampleMissed
from pms_driver.serial_backend import SerialBackend
from pms_driver.serial_emulator import EMULATOR_BOARD_ID
from pms_driver.serial_protocol import HelloAck, encode

from emulator_process import Emulator

K_IDEAL = 168.28  # rad/s per V, SPEC §1
TAU = 10.17e-3  # s
PERIOD = 0.01  # s, the tick of these tests
DAC_STEP = 2.5 / 2047  # V, the emulator's default DAC
#: a fault test waits this long for a SAMPLE, so a busy test machine does not add timeouts
PATIENT = 0.2  # s


@pytest.fixture
def start_emulator(tmp_path):
    """Start emulators with extra arguments; each is stopped at teardown."""
    started = []

    def start(*args):
        emulator = Emulator(tmp_path, *args)
        started.append(emulator)
        return emulator

    yield start
    for emulator in started:
        emulator.stop()


@pytest.fixture
def emulator(start_emulator):
    return start_emulator('--preset', 'ideal')


@pytest.fixture
def backends():
    """Backends made by a test; closed at teardown."""
    made = []
    yield made
    for backend in made:
        backend.close()


def make_backend(emulator, backends, **settings):
    backend = SerialBackend(port=str(emulator.link), **settings)
    backends.append(backend)
    return backend


def tick(backend, *, seconds, voltage=None, until=None):
    """Run a driver-like loop (sample, then apply) every PERIOD for ``seconds``.

    Returns the samples and the BackendErrors; stops early when ``until(sample)`` is true.
    """
    samples, errors = [], []
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < seconds:
        try:
            sample = backend.sample()
        except BackendError as error:
            errors.append(error)
        else:
            samples.append(sample)
            if until is not None and until(sample):
                break
        if voltage is not None:
            backend.apply(voltage)
        k += 1
        time.sleep(max(0.0, start + k * PERIOD - time.monotonic()))
    return samples, errors


def test_handshake_reports_the_bridge_and_starts_at_rest(start_emulator, backends):
    emulator = start_emulator('--preset', 'ideal', '--cpr', '1000', '--tach-scale', '40')
    backend = make_backend(emulator, backends)
    first = backend.open(sample_time=PERIOD)
    assert first.time == 0.0 and first.position == 0.0 and first.voltage == 0.0
    assert backend.state() == 'ok'
    bridge = backend.bridge
    assert (bridge.version, bridge.board_id, bridge.counts_per_rev) == (1, EMULATOR_BOARD_ID, 1000)
    assert bridge.tach_counts_per_rad_s == 40.0 and bridge.dac_code_limit == 2047
    assert emulator.status()['first_command'] == '0'  # open() drives 0 V first


def test_open_loop_step_reaches_the_dc_gain(emulator, backends):
    backend = make_backend(emulator, backends)  # default timeout: half a period
    backend.open(sample_time=PERIOD)
    backend.apply(1.0)
    samples, errors = tick(backend, seconds=30 * TAU, voltage=1.0)
    assert len(errors) <= len(samples) // 4, errors  # a loaded machine may miss a few
    final = samples[-1]
    applied = round(1.0 / DAC_STEP) * DAC_STEP
    assert final.voltage == pytest.approx(applied)
    assert final.velocity == pytest.approx(K_IDEAL * applied, rel=0.02)  # 25 tau after
    times = [s.time for s in samples]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert final.position == pytest.approx(K_IDEAL * applied * (final.time - TAU), rel=0.1)
    assert backend.counters()['samples'] == len(samples) + 1


def test_calibration_arguments_override_the_bridge_defaults(emulator, backends):
    backend = make_backend(emulator, backends, tach_counts_per_rad_s=100.0,
                           dac_volts_per_code=2 * DAC_STEP, counts_per_rev=4096)
    backend.open(sample_time=PERIOD)
    backend.apply(1.0)  # half the emulator's code: 0.5 V really applied
    samples, _ = tick(backend, seconds=30 * TAU, voltage=1.0)
    assert samples[-1].voltage == pytest.approx(1.0, abs=2 * DAC_STEP)
    # the real speed is k * 0.5 V; read with twice the counts per rad/s it shows half that
    assert samples[-1].velocity == pytest.approx(K_IDEAL * 0.25, rel=0.02)


@pytest.mark.parametrize('fault, counter', [
    ('corrupt 1', 'crc_errors'), ('drop 1', 'dropped_frames')], ids=['crc', 'drop'])
def test_a_lost_sample_times_out_and_is_counted(emulator, backends, fault, counter):
    backend = make_backend(emulator, backends, timeout=PATIENT)
    backend.open(sample_time=PERIOD)
    emulator.control(fault)
    with pytest.raises(SampleMissed, match='no SAMPLE .* within 200 ms'):
        backend.sample()
    assert backend.state().startswith('degraded: no SAMPLE')
    backend.sample()  # the next frame shows the gap / the link works again
    counts = backend.counters()
    assert counts[counter] == 1 and counts['timeouts'] == 1
    assert backend.state() == 'ok'


def test_a_new_sample_time_moves_the_sample_timeout(emulator, backends):
    backend = make_backend(emulator, backends)  # no timeout: half the sample period
    backend.open(sample_time=PERIOD)
    backend.reconfigure(sample_time=0.4)  # the driver's rate_hz changed to 2.5 Hz
    emulator.control('drop 1')
    with pytest.raises(SampleMissed, match='no SAMPLE .* within 200 ms'):
        backend.sample()
    with pytest.raises(CalibrationError, match='sample_time'):
        backend.reconfigure(sample_time=0.0)


def test_three_lost_samples_in_a_row_are_a_fault(emulator, backends):
    backend = make_backend(emulator, backends, timeout=PATIENT, stall_timeout=5.0)
    backend.open(sample_time=PERIOD)
    emulator.control('drop 3')
    errors = []
    for _ in range(3):
        with pytest.raises(BackendError) as caught:
            backend.sample()
        errors.append(caught.value)
    # two missed samples keep the command; the third in a row is a device fault (0 V)
    assert [isinstance(error, SampleMissed) for error in errors] == [True, True, False]
    assert '3 in a row' in str(errors[2])
    backend.sample()
    assert backend.counters()['timeouts'] == 3 and backend.state() == 'ok'


def test_garbage_is_skipped_without_losing_the_sample(emulator, backends):
    backend = make_backend(emulator, backends, timeout=PATIENT)
    backend.open(sample_time=PERIOD)
    emulator.control('garbage 50')
    backend.sample()
    counts = backend.counters()
    assert counts['garbage_bytes'] == 50 and counts['timeouts'] == 0


def test_a_stall_times_out_then_late_answers_are_discarded(emulator, backends):
    backend = make_backend(emulator, backends, timeout=0.02)
    backend.open(sample_time=PERIOD)
    emulator.control('stall 150')
    samples, errors = tick(backend, seconds=2.0, until=lambda sample: True)
    assert samples and errors, 'the stall must show as timeouts, then end'
    assert all('no SAMPLE' in str(error) for error in errors)
    counts = backend.counters()
    assert counts['timeouts'] == len(errors) and counts['stale_samples'] >= 1
    assert counts['reconnects'] == 0  # shorter than stall_timeout: the session survived


def test_a_long_stall_reconnects(emulator, backends):
    backend = make_backend(emulator, backends, timeout=0.02, stall_timeout=0.1,
                           reconnect_interval=0.05)
    backend.open(sample_time=PERIOD)
    emulator.control('stall 300')
    samples, errors = tick(backend, seconds=3.0, until=lambda sample: True)
    assert samples, errors
    assert any('stalled' in str(error) for error in errors)
    assert backend.counters()['reconnects'] == 1


def test_disconnect_reconnects_and_applies_no_voltage_until_told(emulator, backends):
    backend = make_backend(emulator, backends, timeout=PATIENT, reconnect_interval=0.05)
    backend.open(sample_time=PERIOD)
    backend.apply(1.0)
    assert backend.sample().voltage > 0.9
    emulator.control('disconnect 200')
    with pytest.raises(BackendError, match='port lost'):
        backend.sample()
    assert backend.state().startswith('reconnecting')
    backend.apply(1.0)  # while disconnected: must not survive into the new session
    samples, errors = tick(backend, seconds=5.0, voltage=None, until=lambda sample: True)
    assert samples, errors
    assert emulator.readline(timeout=5.0) == 'serial_emulator: disconnected'
    assert emulator.readline(timeout=5.0).startswith('serial_emulator: listening on /dev/')
    held, _ = tick(backend, seconds=5 * PERIOD)
    assert all(sample.voltage == 0.0 for sample in samples + held)
    status = emulator.status()
    assert (status['connections'], status['first_command'], status['nonzero_commands']) == \
        ('2', '0', '0')
    counts = backend.counters()
    assert counts['disconnects'] == 1 and counts['reconnects'] == 1
    assert counts['reconnect_failures'] >= 1  # the port was gone for 200 ms
    backend.apply(0.5)
    assert backend.sample().voltage == pytest.approx(0.5, abs=DAC_STEP)
    assert backend.state() == 'ok'


def test_reset_zeroes_the_encoder_and_the_time(emulator, backends):
    backend = make_backend(emulator, backends, timeout=PATIENT)
    backend.open(sample_time=PERIOD)
    samples, _ = tick(backend, seconds=10 * PERIOD, voltage=1.0)
    assert samples[-1].position > 1.0
    zero = backend.reset()
    assert zero.time == 0.0 and zero.position == 0.0 and zero.voltage == 0.0
    # the bridge clock ticks in plant steps: a sample within the same step has time 0 too
    after, errors = tick(backend, seconds=3 * PERIOD)
    times = [sample.time for sample in after]
    assert times, errors
    assert times == sorted(times) and 0.0 < times[-1] < 1.0


def test_no_bridge_on_the_port_is_unavailable(tmp_path):
    master, slave = os.openpty()  # a port nobody answers on
    try:
        backend = SerialBackend(port=os.ttyname(slave), open_timeout=0.2)
        with pytest.raises(BackendUnavailable, match='no HELLO_ACK .* within 0.2 s'):
            backend.open(sample_time=PERIOD)
        missing = SerialBackend(port=str(tmp_path / 'nothing'))
        with pytest.raises(BackendUnavailable, match='cannot open .*nothing'):
            missing.open(sample_time=PERIOD)
        with pytest.raises(BackendError, match='call open'):
            missing.sample()
    finally:
        os.close(master)
        os.close(slave)


def test_a_bridge_of_another_protocol_version_is_refused():
    master, slave = os.openpty()
    done = threading.Event()

    def future_bridge():  # answers anything with a version-2 HELLO_ACK
        while not done.is_set():
            if select.select([master], [], [], 0.05)[0]:
                os.read(master, 4096)
                os.write(master, encode(HelloAck(2, 0x0001, 2048, 50.0, 1e-3, 2047), seq=0))

    responder = threading.Thread(target=future_bridge)
    responder.start()
    try:
        backend = SerialBackend(port=os.ttyname(slave), open_timeout=5.0)
        with pytest.raises(BackendUnavailable, match='speaks protocol version 2, this driver '
                                                     'version 1'):
            backend.open(sample_time=PERIOD)
        assert backend.state() == 'closed'
    finally:
        done.set()
        responder.join()
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize('settings, match', [
    ({'tach_volts_per_rad_s': 0.02}, 'both tach_volts_per_rad_s and adc_volts_per_count'),
    ({'timeout': 0.0}, 'timeout must be positive'), ({'counts_per_rev': 2.5}, 'counts_per_rev'),
    ({'port': ''}, 'port')], ids=['half-tach', 'timeout', 'cpr', 'port'])
def test_bad_settings_are_refused(settings, match):
    with pytest.raises(ValueError, match=match):
        SerialBackend(**{'port': '/dev/null', **settings})


def test_emulator_exits_cleanly_on_sigterm_and_removes_its_files(start_emulator):
    emulator = start_emulator('--preset', 'virtual_pms')
    assert emulator.link.is_symlink() and emulator.control_path.exists()
    assert emulator.stop(signal.SIGTERM) == 0
    assert not emulator.link.exists() and not emulator.control_path.exists()


@pytest.mark.system
def test_emulator_refuses_bad_arguments(tmp_path):
    result = subprocess.run([sys.executable, '-m', 'pms_driver.serial_emulator',
                             '--inject', 'explode'], capture_output=True, text=True,
                            env=dict(os.environ, PYTHONPATH=os.pathsep.join(
                                str(Path(m.__file__).parents[1]) for m in (pms_driver, pms_sim))),
                            timeout=60)
    assert result.returncode == 2 and "unknown command 'explode'" in result.stderr
