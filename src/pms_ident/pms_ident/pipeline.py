"""Recordings + segments -> models, validation, figures and model files (handout Q5–Q9).

The one routine behind both ``pms_ident identifier`` (fed live or by the player) and the
``identify`` command line tool (fed from bags), so both give the same numbers:

1. each :class:`Recording` (stamps [ns], u [V], y [rad/s], its segment marks) is checked
   and cut into segments: from its marks, else detected from u
   (:func:`pms_ident.identification.find_segments`; a recording in which none is found,
   such as a PRBS or chirp without marks, has none, and only the whole-record method
   runs on it). Several recordings are put one after the other on one time line, each
   shifted to start a sample interval after the previous one ends (segments are found in
   each recording on its own first, so none spans two; record each starting and ending at
   rest, as the experiment node does: the whole-record fit simulates across the joins);
2. the held-out experiment is the first step of ``validation_amplitude`` [V] (signed,
   within 10 mV); every step of that amplitude is left out of identification;
3. four first-order models: ``step`` (the handout's log-slope method), ``step_nonlinear``
   (least squares with dead time), ``frequency`` (Bode fit with dead time) and
   ``output_error`` (the whole record, :func:`pms_ident.identification.fit_output_error`,
   fitted without the held-out step's window, or without the last quarter of the record
   when there is no held-out step); a method that cannot run (no step, fewer than two
   sines) is reported, not fatal;
4. each model is simulated on the held-out step (from the middle of the segment before it
   to its end) and on the whole record, and compared with the measurement (NRMSE fit
   [%]); the recommended model is the one with the best fit on the held-out step, or,
   without one, on the whole record (the summary says which and why);
5. :func:`write_outputs` writes ``model_<method>.yaml`` (:func:`pms_sim.first_order.save_model`,
   with the validation in ``fit.validation`` and the whole-record fit in
   ``fit.record_validation``), ``summary.txt`` and the figures: per step y(t) with the
   fits and the log plot, the Bode plot, per model the prediction of the held-out step,
   and the whole-record fit's prediction of the whole record.

Sample times are ``stamp_ns * 1e-9`` [s] here and nowhere else, so a node that buffers
integer stamps and a bag reader give bit-identical inputs.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pms_ident.identification import (
    FrequencyResult, IdentificationError, OutputErrorFit, StepIdentification, ValidationResult,
    check_recording, find_segments, fit_output_error, identify_frequency, identify_steps,
    validate_model)
from pms_ident.segment_marks import Segment, SegmentMark, segments_from_marks
from pms_sim.first_order import FirstOrderModel, save_model

__all__ = ['METHODS', 'VALIDATION_TOLERANCE', 'HOLDOUT_FRACTION', 'Recording', 'SampleBuffer',
           'MethodResult', 'PipelineResult', 'identify', 'write_outputs', 'figure_jobs']

#: Identification methods, in the order they are reported.
METHODS = ('step', 'step_nonlinear', 'frequency', 'output_error')
#: A step is the held-out one when its amplitude is within this of the validation amplitude [V].
VALIDATION_TOLERANCE = 0.01
#: Without a held-out step the whole-record fit holds out this last part of the record.
HOLDOUT_FRACTION = 0.25
_SHORT_DEFINITION = {'step': 'log-slope', 'step_nonlinear': 'least squares + delay',
                     'frequency': 'Bode fit + delay', 'output_error': 'whole-record fit'}


@dataclasses.dataclass(frozen=True, eq=False)
class Recording:
    """One synchronous recording of the motor.

    Parameters
    ----------
    stamp_ns : numpy.ndarray of int64
        Sample instants, ``joint_states`` ``header.stamp`` [ns].
    u : numpy.ndarray
        Voltage applied over the interval that ended at each sample (``effort``) [V].
    y : numpy.ndarray
        Tachometer speed (``velocity``) [rad/s].
    marks : tuple of SegmentMark
        The experiment's segment marks; empty to detect the segments from u.
    name : str
        Where it came from (a bag path, a topic), for the model files.
    """

    stamp_ns: np.ndarray
    u: np.ndarray
    y: np.ndarray
    marks: tuple[SegmentMark, ...] = ()
    name: str = ''

    @property
    def t(self) -> np.ndarray:
        """Sample instants [s]."""
        return np.asarray(self.stamp_ns, dtype=np.int64) * 1e-9


class SampleBuffer:
    """Growing numpy buffers of (stamp [ns], u [V], y [rad/s]) samples, doubled when full.

    Parameters
    ----------
    capacity : int
        Initial number of samples.

    Examples
    --------
    >>> buffer = SampleBuffer(capacity=2)
    >>> for k in range(5):
    ...     buffer.append(k * 1_000_000, 1.0, 2.0 * k)
    >>> len(buffer), buffer.recording().y.tolist()
    (5, [0.0, 2.0, 4.0, 6.0, 8.0])
    """

    def __init__(self, *, capacity: int = 65536) -> None:
        self._stamp = np.empty(max(capacity, 1), dtype=np.int64)
        self._u = np.empty(self._stamp.size)
        self._y = np.empty(self._stamp.size)
        self._size = 0

    def __len__(self) -> int:
        """Return the number of samples held."""
        return self._size

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the newest sample [ns], None when empty."""
        return int(self._stamp[self._size - 1]) if self._size else None

    def append(self, stamp_ns: int, u: float, y: float) -> None:
        """Add one sample: stamp [ns], applied voltage [V], speed [rad/s]."""
        if self._size == self._stamp.size:
            for name in ('_stamp', '_u', '_y'):
                old = getattr(self, name)
                grown = np.empty(2 * old.size, dtype=old.dtype)
                grown[:old.size] = old
                setattr(self, name, grown)
        self._stamp[self._size] = stamp_ns
        self._u[self._size] = u
        self._y[self._size] = y
        self._size += 1

    def clear(self) -> None:
        """Forget every sample (the buffers are kept)."""
        self._size = 0

    def recording(self, *, marks: Sequence[SegmentMark] = (), name: str = '') -> Recording:
        """Return a copy of the samples as a :class:`Recording`."""
        size = self._size
        return Recording(stamp_ns=self._stamp[:size].copy(), u=self._u[:size].copy(),
                         y=self._y[:size].copy(), marks=tuple(marks), name=name)


@dataclasses.dataclass(frozen=True, eq=False)
class MethodResult:
    """One method's model and its validation, or why there is none.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    model : FirstOrderModel or None
        The model (``fit.validation`` added when validated), None when not identified.
    error : str
        Why the method gave no model ('' when it did).
    validation : ValidationResult or None
        The model simulated on the held-out step.
    record : ValidationResult or None
        The model simulated on the whole record.
    """

    method: str
    model: FirstOrderModel | None
    error: str = ''
    validation: ValidationResult | None = None
    record: ValidationResult | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class PipelineResult:
    """Everything one identification produced.

    Attributes
    ----------
    t, u, y : numpy.ndarray
        The recordings on one time line [s], [V], [rad/s].
    segments : tuple of Segment
        Their segments (marked or detected), sorted by start.
    held_out : Segment or None
        The validation step.
    validation_error : str
        Why no model was validated ('' when they were).
    steps : StepIdentification or None
        The step method's result.
    frequency : FrequencyResult or None
        The frequency method's result.
    output_error : OutputErrorFit or None
        The whole-record method's result.
    methods : tuple of MethodResult
        One per :data:`METHODS`.
    experiment : str
        What was identified (kept in the model files).
    recommended : str
        The method whose model is recommended ('' when none has a fit).
    recommendation : str
        Why: which fit it won and by how much.
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    segments: tuple[Segment, ...]
    held_out: Segment | None
    validation_error: str
    steps: StepIdentification | None
    frequency: FrequencyResult | None
    output_error: OutputErrorFit | None
    methods: tuple[MethodResult, ...]
    experiment: str
    recommended: str = ''
    recommendation: str = ''

    @property
    def models(self) -> dict[str, FirstOrderModel]:
        """The identified models by method."""
        return {result.method: result.model for result in self.methods if result.model}

    def summary(self) -> str:
        """Return one line: k [rad/s/V and rpm/V], tau [ms] per method, and the NRMSE fits.

        Examples
        --------
        ``12345 samples, 27 segments; step (log-slope): k 168.3 rad/s/V = 1607 rpm/V,
        tau 10.48 ms, NRMSE fit 99.6 %; ...; validated on step +2.5 V (segment 9)``
        (one line).
        """
        parts = [f'{self.t.size} samples, {len(self.segments)} segments']
        for result in self.methods:
            name = f'{result.method} ({_SHORT_DEFINITION[result.method]})'
            model = result.model
            if model is None:
                parts.append(f'{name}: not identified ({result.error})')
                continue
            text = (f'{name}: k {model.k:.5g} rad/s/V = {model.k_rpm_per_volt:.5g} rpm/V, '
                    f'tau {1e3 * model.tau:.4g} ms')
            if model.delay:
                text += f', delay {1e3 * model.delay:.3g} ms'
            if result.validation is not None:
                text += f', NRMSE fit {result.validation.fit_percent:.1f} %'
            parts.append(text)
        if self.held_out is not None and not self.validation_error:
            parts.append(f'validated on {_label(self.held_out)}')
        else:
            parts.append(f'not validated ({self.validation_error})')
        if self.recommended:
            parts.append(f'recommended: {self.recommended} ({self.recommendation})')
        return '; '.join(parts)

    def summary_rows(self) -> list[tuple[str, str, dict[str, Any]]]:
        """Return per method (name, one-line message, values) for a status message.

        Values: k [rad/s per V], k_rpm_per_volt, tau [s], delay [s], their standard errors,
        fit_percent (NRMSE on the held-out step) [%], record_fit_percent (NRMSE on the
        whole record) [%], recommended (bool), tau_definition, experiment, samples.
        """
        rows = []
        for result in self.methods:
            model = result.model
            if model is None:
                rows.append((result.method, f'not identified: {result.error}', {}))
                continue
            values: dict[str, Any] = {
                'k': model.k, 'k_rpm_per_volt': model.k_rpm_per_volt, 'tau': model.tau,
                'delay': model.delay, 'k_stderr': model.fit.get('k_stderr', math.nan),
                'tau_stderr': model.fit.get('tau_stderr', math.nan),
                'delay_stderr': model.fit.get('delay_stderr', math.nan),
                'fit_percent': (result.validation.fit_percent if result.validation
                                else math.nan),
                'record_fit_percent': (result.record.fit_percent if result.record
                                       else math.nan),
                'recommended': result.method == self.recommended,
                'tau_definition': model.tau_definition, 'experiment': model.experiment,
                'samples': int(self.t.size)}
            message = (f'k {model.k:.5g} rad/s/V ({model.k_rpm_per_volt:.5g} rpm/V), '
                       f'tau {1e3 * model.tau:.4g} ms')
            rows.append((result.method, message, values))
        return rows


def identify(recordings: Sequence[Recording], *, validation_amplitude: float = 2.5,
             experiment: str = '', input_before: float | None = None) -> PipelineResult:
    """Identify first-order models from recordings and validate them on a held-out step.

    Parameters
    ----------
    recordings : sequence of Recording
        One or more recordings (see the module docstring for how several are joined).
    validation_amplitude : float
        Amplitude of the held-out step [V] (signed); 0 holds nothing out and validates
        nothing.
    experiment : str
        Description kept in the models ('' : the recordings' names).
    input_before : float, optional
        Input held before the first recording's first sample [V], for a recording that
        starts at the instant the input changed (see
        :func:`pms_ident.identification.fit_output_error`); used by the whole-record fit.

    Returns
    -------
    PipelineResult
        Models, validations and every intermediate result for figures.

    Raises
    ------
    IdentificationError
        A recording is invalid (too short, NaN, times not increasing), holds no
        excitation (constant input), or no method could identify it.
    SegmentFormatError
        The segment marks contradict each other.
    """
    if not recordings:
        raise IdentificationError('no recording to identify')
    t, u, y, segments, detection_error = _join(recordings)
    experiment = experiment or ', '.join(r.name for r in recordings if r.name)
    held_out = None
    if validation_amplitude:
        held_out = next((s for s in segments if _is_held_out(s, validation_amplitude)), None)
    identify_on = [s for s in segments if not _is_held_out(s, validation_amplitude)]
    validation_error = ''
    if held_out is None:
        validation_error = (f'no step of {validation_amplitude:g} V to hold out'
                            if validation_amplitude else 'validation amplitude is 0')
    holdout = (_window(held_out, segments) if held_out is not None
               else (float(t[int((1.0 - HOLDOUT_FRACTION) * (t.size - 1))]), float(t[-1])))

    def validate(method: str, model: FirstOrderModel, error: str) -> tuple[MethodResult, str]:
        """Validate one method's model on the held-out step and the whole record."""
        validation, error_text = None, ''
        if held_out is not None:
            try:
                validation = validate_model(model=model, t=t, u=u, y=y, start=holdout[0],
                                            end=holdout[1], experiment=_label(held_out))
            except IdentificationError as failure:
                error_text = str(failure)
            else:
                model = dataclasses.replace(model, fit={**model.fit, 'validation': {
                    'experiment': validation.experiment,
                    'fit_percent': validation.fit_percent, 'rmse': validation.rmse}})
        record = validate_model(model=model, t=t, u=u, y=y, experiment='whole record',
                                input_before=input_before)
        model = dataclasses.replace(model, fit={**model.fit, 'record_validation': {
            'fit_percent': record.fit_percent, 'rmse': record.rmse}})
        return MethodResult(method=method, model=model, error=error, validation=validation,
                            record=record), error_text

    # each validation simulates the whole record in numpy loops, which release the GIL: in
    # two worker threads, the step models' run beside the frequency fit (Python-bound), the
    # frequency and whole-record models' together after the whole-record fit
    validations: dict[str, concurrent.futures.Future] = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        steps, step_error = None, detection_error
        try:
            if not detection_error:
                steps = identify_steps(t=t, u=u, y=y, segments=identify_on)
        except IdentificationError as error:
            step_error = str(error)
            if held_out is not None and not any(s.kind == 'step' for s in identify_on):
                step_error += (f' (the {validation_amplitude:g} V steps are held out for '
                               'validation; set the validation amplitude to 0 to use them)')
        if steps is not None:
            for method, nonlinear in (('step', False), ('step_nonlinear', True)):
                validations[method] = pool.submit(
                    validate, method, steps.model(nonlinear=nonlinear, experiment=experiment),
                    step_error)
        frequency, frequency_error = None, detection_error
        try:
            if not detection_error:
                frequency = identify_frequency(t=t, u=u, y=y, segments=identify_on,
                                               fit_delay=True)
        except IdentificationError as error:
            frequency_error = str(error)
        # the whole-record fit runs alone, so that its time (a profile's, a benchmark's)
        # is its own
        concurrent.futures.wait(validations.values())
        whole, whole_error = None, ''
        try:
            whole = fit_output_error(t=t, u=u, y=y, holdout=holdout, input_before=input_before)
        except IdentificationError as error:
            whole_error = str(error)
        if steps is None and frequency is None and whole is None:
            raise IdentificationError(
                f'not identified: whole-record fit: {whole_error}; step method: {step_error}; '
                f'frequency method: {frequency_error}')
        for method, fit, error in (('frequency', frequency, frequency_error),
                                   ('output_error', whole, whole_error)):
            if fit is not None:
                validations[method] = pool.submit(
                    validate, method, fit.model(experiment=experiment), error)
        errors = {'step': step_error, 'step_nonlinear': step_error,
                  'frequency': frequency_error, 'output_error': whole_error}
        validated = [validations[method].result() if method in validations else
                     (MethodResult(method=method, model=None, error=errors[method],
                                   validation=None, record=None), '')
                     for method in METHODS]
    methods = [method for method, _ in validated]
    validation_error = next((text for _, text in reversed(validated) if text),
                            validation_error)
    recommended, recommendation = _recommend(methods, held_out)
    return PipelineResult(t=t, u=u, y=y, segments=segments, held_out=held_out,
                          validation_error=validation_error, steps=steps,
                          frequency=frequency, output_error=whole, methods=tuple(methods),
                          experiment=experiment, recommended=recommended,
                          recommendation=recommendation)


def write_outputs(result: PipelineResult, output: str | Path, *,
                  figures: bool = True) -> tuple[Path, ...]:
    """Write the model files, ``summary.txt`` and (optionally) the figures.

    Parameters
    ----------
    result : PipelineResult
        What :func:`identify` returned.
    output : str or pathlib.Path
        Directory (created if needed). A method without a model has its old
        ``model_<method>.yaml`` removed, so the directory never mixes two runs' models.
    figures : bool
        Also write ``figures/*.png``.

    Returns
    -------
    tuple of pathlib.Path
        The files written.

    Raises
    ------
    OSError
        The directory or a file cannot be written.
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    written = []
    for method in result.methods:
        path = output / f'model_{method.method}.yaml'
        if method.model is not None:
            written.append(save_model(method.model, path))
        elif path.exists():
            path.unlink()
    summary = output / 'summary.txt'
    summary.write_text(result.summary() + '\n')
    written.append(summary)
    if figures:
        written += [function(*args)
                    for function, args in figure_jobs(result, output / 'figures')]
    return tuple(written)


def figure_jobs(result: PipelineResult, directory: str | Path
                ) -> list[tuple[Callable[..., Path], tuple[Any, Path]]]:
    """Return the step, log, Bode and validation figures as (function, (subject, path)).

    ``function(subject, path)`` draws one into ``directory``; :func:`write_outputs` calls
    them in turn, the lab in worker processes (:mod:`pms_ident.lab.rendering`).
    """
    from pms_ident.identification import figures

    directory = Path(directory)
    jobs = []
    for step in result.steps.steps if result.steps else ():
        name = f'step_segment{step.segment.index}'
        jobs.append((figures.plot_step, (step, directory / f'{name}.png')))
        jobs.append((figures.plot_step_log, (step, directory / f'{name}_log.png')))
    if result.frequency is not None:
        jobs.append((figures.plot_bode, (result.frequency, directory / 'bode.png')))
    for method in result.methods:
        if method.validation is not None:
            jobs.append((figures.plot_validation,
                         (method.validation, directory / f'validation_{method.method}.png')))
    whole = next(method for method in result.methods if method.method == 'output_error')
    if whole.record is not None:
        jobs.append((figures.plot_validation,
                     (whole.record, directory / 'record_output_error.png')))
    return jobs


def _join(recordings: Sequence[Recording]
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[Segment, ...], str]:
    """Put the recordings on one time line; return t, u, y, their segments and why none."""
    times, inputs, outputs, segments, errors = [], [], [], [], []
    shift = 0.0
    for number, recording in enumerate(recordings):
        t, _, _ = check_recording(t=recording.t, u=recording.u, y=recording.y)
        marked = segments_from_marks(recording.marks) if recording.marks else None
        try:
            found = find_segments(t=t, u=recording.u, segments=marked)
        except IdentificationError as error:
            if marked is not None:
                raise
            found = []
            errors.append(f'{recording.name or f"recording {number}"}: {error}')
        if number:
            shift = float(times[-1][-1] + np.median(np.diff(times[-1])) - t[0])
            t = t + shift
            found = [dataclasses.replace(s, start=s.start + shift, end=s.end + shift)
                     for s in found]
        times.append(t)
        inputs.append(np.asarray(recording.u, dtype=float))
        outputs.append(np.asarray(recording.y, dtype=float))
        segments += found
    if len(recordings) > 1:
        segments = [dataclasses.replace(s, index=index) for index, s in enumerate(segments)]
    error = '' if segments else '; '.join(errors)
    return (np.concatenate(times), np.concatenate(inputs), np.concatenate(outputs),
            tuple(segments), error)


def _is_held_out(segment: Segment, amplitude: float) -> bool:
    return (bool(amplitude) and segment.kind == 'step'
            and abs(segment.amplitude - amplitude) <= VALIDATION_TOLERANCE)


def _window(held_out: Segment, segments: Sequence[Segment]) -> tuple[float, float]:
    """Return the validation window: the middle of the segment before the step to its end."""
    before = [s for s in segments if s.end <= held_out.start + 1e-9 and s is not held_out]
    start = (0.5 * (before[-1].start + before[-1].end) if before else held_out.start)
    return start, held_out.end


def _recommend(methods: Sequence[MethodResult], held_out: Segment | None) -> tuple[str, str]:
    """Return the method with the best validation fit, and why."""
    if held_out is not None and any(m.validation is not None for m in methods):
        fits = {m.method: m.validation.fit_percent for m in methods if m.validation}
        where = f'the held-out {_label(held_out)}'
    else:
        fits = {m.method: m.record.fit_percent for m in methods if m.record}
        where = 'the whole record (no held-out step)'
    if not fits:
        return '', ''
    ranked = sorted(fits, key=fits.get, reverse=True)
    reason = f'best NRMSE fit on {where}: {fits[ranked[0]]:.1f} %'
    if len(ranked) > 1:
        reason += f', next {ranked[1]} {fits[ranked[1]]:.1f} %'
    return ranked[0], reason


def _label(segment: Segment) -> str:
    return f'step {segment.amplitude:+g} V (segment {segment.index})'
