"""Check a recording and find its segments: from the experiment's marks, or from u alone.

A recording is three equally long arrays of one synchronous experiment: ``t`` [s] strictly
increasing, ``u`` [V] the voltage held over the interval that *ended* at each sample (u[k]
acted on (t[k-1], t[k]], SPEC §3) and ``y`` [rad/s] the tachometer speed. A segment owns the
samples with ``start < t <= end`` (see :mod:`pms_ident.segment_marks`).

Detection from the input (a bag from a hand-made experiment) looks for

- holds: runs of constant u (within ``tolerance``) lasting at least ``min_hold``. A hold
  entered by a jump of at least ``min_step`` to a non-zero level is a ``step`` (offset = the
  level before, amplitude = the jump); any other hold is a ``rest``;
- sines: between holds, upward crossings of the mid-range level give the period of each
  cycle (sample k's input placed at the middle of its hold interval, t[k] - dt/2); runs of
  at least ``min_cycles`` cycles of at least 4 samples with equal periods (within 5 %)
  that a sine explains (fit >= 90 %) are ``sine`` segments, their frequency refined by
  least squares on the samples. A sine that fills the stretch between two holds runs from
  the one to the other; its start is moved one sample earlier when its phase shows it was
  commanded as offset + A sin(w (t - start)) (:meth:`pms_ident.segment_marks.Segment.command`),
  whose first sample sits at the offset and so looks like part of the hold. Back-to-back
  sines of different frequencies are split at the crossing where the period changes. The
  first quarter of the whole cycles (at least one) is marked as settling.

Chirp and PRBS segments are not detected; they need marks.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import scipy.optimize

from pms_ident.identification.errors import IdentificationError
from pms_ident.segment_marks import Segment

__all__ = ['MIN_SAMPLES', 'check_recording', 'segment_span', 'find_segments',
           'detect_segments']

#: Fewest samples any identification accepts.
MIN_SAMPLES = 10
#: Relative period agreement of consecutive cycles of one sine.
_PERIOD_TOLERANCE = 0.05
#: Fit [%] a stretch of cycles must reach to count as a sine.
_SINE_MIN_FIT = 90.0
#: Fewest samples per cycle of a detected sine (noise crosses zero every 2 or 3).
_MIN_SAMPLES_PER_PERIOD = 4


def check_recording(*, t: np.ndarray, u: np.ndarray, y: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Return t, u (and y) as float arrays after checking them.

    Parameters
    ----------
    t : array_like
        Sample instants [s], strictly increasing.
    u : array_like
        Input voltage held over the interval ending at each sample [V].
    y : array_like, optional
        Measured speed [rad/s].

    Raises
    ------
    IdentificationError
        The arrays are not 1-D and equally long, have fewer than :data:`MIN_SAMPLES`
        samples, hold NaN or inf, or t does not increase strictly.
    """
    arrays = {'t': t, 'u': u} if y is None else {'t': t, 'u': u, 'y': y}
    checked = {}
    for name, value in arrays.items():
        array = np.asarray(value, dtype=float)
        if array.ndim != 1:
            raise IdentificationError(f'{name} must be a 1-D array, got shape {array.shape}')
        checked[name] = array
    lengths = {name: array.size for name, array in checked.items()}
    if len(set(lengths.values())) != 1:
        raise IdentificationError(
            't, u and y must be equally long, got '
            + ', '.join(f'{name}: {size}' for name, size in lengths.items()))
    if lengths['t'] < MIN_SAMPLES:
        raise IdentificationError(
            f'too short: {lengths["t"]} samples, identification needs at least {MIN_SAMPLES}')
    times = checked['t']
    # fast path, one pass per array: a finite sum has no NaN or inf terms, and times that
    # increase strictly between finite ends are finite; otherwise find what is wrong
    with np.errstate(over='ignore'):
        if (bool((times[1:] > times[:-1]).all()) and math.isfinite(times[0] + times[-1])
                and all(math.isfinite(array.sum()) for name, array in checked.items()
                        if name != 't')):
            return times, checked['u'], checked.get('y')
    for name, array in checked.items():
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            raise IdentificationError(
                f'{name} has {bad.size} NaN or inf values, the first at sample {bad[0]}; '
                'cut the recording or repair those samples')
    steps = np.diff(times)
    if not np.all(steps > 0.0):
        first = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise IdentificationError(
            f'sample times must increase strictly; sample {first} at {times[first]!r} s '
            'does not (a merged or reordered recording?)')
    return times, checked['u'], checked.get('y')


def segment_span(*, t: np.ndarray, start: float, end: float) -> slice:
    """Return the slice of the samples with ``start < t <= end``.

    Times within a thousandth of the mean sample interval of a sample instant count as that
    instant, so marks that went through a different float conversion still match.

    Parameters
    ----------
    t : numpy.ndarray
        Sample instants [s], strictly increasing.
    start, end : float
        Segment limits [s].
    """
    slack = 1e-3 * (t[-1] - t[0]) / (t.size - 1)
    first, stop = np.searchsorted(t, [start + slack, end + slack], side='right')
    return slice(int(first), int(stop))


def find_segments(*, t: np.ndarray, u: np.ndarray, segments: Sequence[Segment] | None = None,
                  min_hold: float = 0.1, min_step: float = 0.05, min_cycles: int = 2,
                  tolerance: float = 1e-4) -> tuple[Segment, ...]:
    """Return the recording's segments: the marks cut to the recording, else detected ones.

    Parameters
    ----------
    t : array_like
        Sample instants [s].
    u : array_like
        Input voltage [V] (u[k] held over (t[k-1], t[k]]).
    segments : sequence of Segment, optional
        The experiment's marks (:func:`pms_ident.segment_marks.segments_from_marks`). Segments
        outside the recording are dropped, ends beyond it are cut to its last sample.
        Without marks the segments are detected from u (:func:`detect_segments`).
    min_hold, min_step, min_cycles, tolerance
        Detection settings, see :func:`detect_segments`.

    Raises
    ------
    IdentificationError
        The recording is invalid, no mark falls inside it, or (without marks) detection
        fails.
    """
    t, u, _ = check_recording(t=t, u=u)
    if segments is None:
        return detect_segments(t=t, u=u, min_hold=min_hold, min_step=min_step,
                               min_cycles=min_cycles, tolerance=tolerance)
    inside = tuple(
        segment if segment.end <= t[-1] else dataclasses.replace(segment, end=float(t[-1]))
        for segment in sorted(segments, key=lambda segment: segment.start)
        if segment.start < t[-1] and segment.end > t[0])
    if not inside:
        raise IdentificationError(
            f'none of the {len(segments)} segment marks falls inside the recording '
            f'({t[0]:.3f} s to {t[-1]:.3f} s); are they from another run or clock?')
    return inside


def detect_segments(*, t: np.ndarray, u: np.ndarray, min_hold: float = 0.1,
                    min_step: float = 0.05, min_cycles: int = 2,
                    tolerance: float = 1e-4) -> tuple[Segment, ...]:
    """Find step, rest and sine segments from the input alone.

    Parameters
    ----------
    t : array_like
        Sample instants [s].
    u : array_like
        Input voltage [V] (u[k] held over (t[k-1], t[k]]).
    min_hold : float
        Shortest constant stretch that counts as a hold [s].
    min_step : float
        Smallest jump into a hold that makes it a step [V].
    min_cycles : int
        Fewest whole cycles of a sine segment, >= 2.
    tolerance : float
        Largest change of u that still counts as constant [V]; raise it for an input that
        was measured rather than commanded.

    Returns
    -------
    tuple of Segment
        Sorted by start and numbered from 0.

    Raises
    ------
    IdentificationError
        The recording is invalid, the input is constant, or it has neither a step nor a
        sine.
    """
    t, u, _ = check_recording(t=t, u=u)
    if not (min_hold > 0.0 and min_step > 0.0 and tolerance >= 0.0 and min_cycles >= 2):
        raise IdentificationError(
            'detection needs min_hold > 0 s, min_step > 0 V, tolerance >= 0 V and '
            'min_cycles >= 2')
    if np.ptp(u) <= tolerance:
        raise IdentificationError(
            f'constant input: u stays at {u[0]:.4g} V for the whole recording, so it holds no '
            'excitation; record a step or sine experiment')
    # time at which each sample's input is centred: the middle of its hold interval
    interval = np.diff(t, prepend=t[0] - (t[1] - t[0]))
    middle = t - 0.5 * interval
    holds = _holds(t, u, min_hold=min_hold, tolerance=tolerance)
    found = [_hold_segment(t, u, first, stop, min_step=min_step, tolerance=tolerance)
             for first, stop in holds]
    edges = [0] + [index for pair in holds for index in pair] + [u.size]
    for first, stop in zip(edges[::2], edges[1::2]):
        if stop - first >= 2:
            found.extend(_sines(t, u, middle, first, stop, min_cycles=min_cycles))
    if not any(segment.kind in ('step', 'sine') for segment in found):
        raise IdentificationError(
            f'no excitation: u varies but has no step held >= {min_hold:g} s and no sine of '
            f'>= {min_cycles} cycles; check the experiment or the detection settings')
    found.sort(key=lambda segment: segment.start)
    segments = []
    for position, segment in enumerate(found):
        if position + 1 < len(found) and found[position + 1].start < segment.end:
            segment = dataclasses.replace(segment, end=found[position + 1].start)
        if segment.kind == 'sine':
            segment = _count_cycles(segment)
            if segment is None:
                continue
        segments.append(dataclasses.replace(segment, index=len(segments)))
    return tuple(segments)


def _holds(t: np.ndarray, u: np.ndarray, *, min_hold: float,
           tolerance: float) -> list[tuple[int, int]]:
    """Return [first, stop) sample ranges of constant u lasting at least ``min_hold``."""
    breaks = np.flatnonzero(np.abs(np.diff(u)) > tolerance) + 1
    firsts = np.concatenate(([0], breaks))
    stops = np.concatenate((breaks, [u.size]))
    # the run of samples first..stop-1 spans (t[first-1], t[stop-1]]
    begins = t[np.maximum(firsts - 1, 0)]
    long = (t[stops - 1] - begins) >= min_hold
    firsts, stops = firsts[long], stops[long]
    # the spread of the long runs only: reduce over [first, stop) and drop the gaps
    # between them (the last reduction runs to the end of u)
    bounds = np.column_stack((firsts, stops)).ravel()
    if bounds.size and bounds[-1] == u.size:
        bounds = bounds[:-1]
    spread = (np.maximum.reduceat(u, bounds) - np.minimum.reduceat(u, bounds))[::2] \
        if bounds.size else np.zeros(0)
    keep = spread <= tolerance
    return list(zip(firsts[keep].tolist(), stops[keep].tolist()))


def _hold_segment(t: np.ndarray, u: np.ndarray, first: int, stop: int, *, min_step: float,
                  tolerance: float) -> Segment:
    """Classify the hold of samples first..stop-1 as a step or a rest."""
    level = float(np.mean(u[first:stop]))
    start = float(t[max(first - 1, 0)])
    end = float(t[stop - 1])
    if first > 0 and abs(level) > tolerance and abs(level - u[first - 1]) >= min_step:
        before = float(u[first - 1])
        return Segment(index=0, kind='step', start=start, end=end, amplitude=level - before,
                       offset=before)
    return Segment(index=0, kind='rest', start=start, end=end, offset=level)


def _sines(t: np.ndarray, u: np.ndarray, middle: np.ndarray, first: int, stop: int, *,
           min_cycles: int) -> list[Segment]:
    """Find sine segments among samples first..stop-1 (between holds)."""
    # the holds' samples next to the stretch close its first and last cycles
    lo, hi = max(first - 1, 0), min(stop + 1, u.size)
    values = u[lo:hi]
    level = values - 0.5 * (values.max() + values.min())
    rising = np.flatnonzero((level[:-1] < 0.0) & (level[1:] >= 0.0))
    if rising.size < 2:
        return []
    times = middle[lo:hi]
    fraction = -level[rising] / (level[rising + 1] - level[rising])
    crossings = times[rising] + fraction * (times[rising + 1] - times[rising])
    periods = np.diff(crossings)
    changes = np.abs(np.diff(periods)) > _PERIOD_TOLERANCE * periods[:-1]
    bounds = np.concatenate(([0], np.flatnonzero(changes) + 1, [periods.size]))
    found = []
    for begin, finish in zip(bounds[:-1], bounds[1:]):
        group = periods[begin:finish]
        if np.ptp(group) > _PERIOD_TOLERANCE * group.mean():
            continue
        cycles = int(finish - begin)
        period = float(group.mean())
        if period < _MIN_SAMPLES_PER_PERIOD * _local_interval(t, crossings[begin]):
            continue
        # a rising crossing at middle time c is commanded at c - dt/2 by the sine law
        start = _nearest_sample(t, crossings[begin] - 0.5 * _local_interval(t, crossings[begin]))
        end = _nearest_sample(t, crossings[finish] - 0.5 * _local_interval(t, crossings[finish]))
        # a sine reaching the stretch's ends runs from the hold before to the hold after
        from_hold = first > 0 and start - t[first - 1] <= 1.5 * period
        if from_hold:
            start = float(t[first - 1])
        if t[stop - 1] - end <= 1.5 * period:
            end = float(t[stop - 1])
        if round((end - start) / period) < min_cycles:
            continue
        span = slice(*np.searchsorted(t, [start, end], side='right'))
        # crossings next to a hold are off by up to a sample: refine w on the samples
        frequency = _refine_frequency(middle[span], u[span], 2.0 * math.pi / period,
                                      cycles=cycles)
        if from_hold:
            start = _phase_start(t, u, middle, first, stop, frequency)
        segment = _sine_segment(t, u, middle, start, end, frequency)
        if segment is not None:
            found.append(segment)
    return found


def _refine_frequency(times: np.ndarray, values: np.ndarray, frequency: float, *,
                      cycles: int) -> float:
    """Return the frequency [rad/s] near ``frequency`` whose sine fits ``values`` best.

    The search stays within a quarter of the spectral main lobe (1 / cycles), so it cannot
    jump to a side lobe.
    """
    elapsed = times - times[0]

    def residual(candidate: float) -> float:
        remainder = _sine_least_squares(candidate * elapsed, values)[3]
        return float(remainder @ remainder)

    width = frequency * min(0.02, 0.25 / cycles)
    solution = scipy.optimize.minimize_scalar(
        residual, bounds=(frequency - width, frequency + width), method='bounded',
        options={'xatol': 1e-10 * frequency})
    return float(solution.x)


def _sine_least_squares(phase: np.ndarray, values: np.ndarray, *, residual: bool = True
                        ) -> tuple[float, float, float, np.ndarray | None]:
    """Fit values = a sin(phase) + b cos(phase) + offset; return a, b, offset, residual.

    The offset is eliminated by centring, and the 2x2 normal equations of the centred sin
    and cos are solved in closed form (well conditioned over a cycle or more; ``lstsq``
    when sin and cos are nearly collinear over the samples). The residual is formed
    directly (None unless ``residual``), so its sum of squares keeps full precision even
    for a noise-free sine.
    """
    count = values.size
    mean = float(values.sum()) / count
    sine, cosine = np.sin(phase), np.cos(phase)
    mean_sine, mean_cosine = float(sine.sum()) / count, float(cosine.sum()) / count
    sine -= mean_sine
    cosine -= mean_cosine
    ss, cc, sc = float(sine @ sine), float(cosine @ cosine), float(sine @ cosine)
    determinant = ss * cc - sc * sc
    if not determinant > 1e-9 * ss * cc:
        basis = np.column_stack((np.sin(phase), np.cos(phase), np.ones_like(phase)))
        coefficients, *_ = np.linalg.lstsq(basis, values, rcond=None)
        return (*(float(value) for value in coefficients), values - basis @ coefficients)
    remainder = values - mean
    sv, cv = float(sine @ remainder), float(cosine @ remainder)
    a = (sv * cc - cv * sc) / determinant
    b = (cv * ss - sv * sc) / determinant
    offset = mean - a * mean_sine - b * mean_cosine
    if not residual:
        return a, b, offset, None
    sine *= a
    cosine *= b
    remainder -= sine
    remainder -= cosine
    return a, b, offset, remainder


def _phase_start(t: np.ndarray, u: np.ndarray, middle: np.ndarray, first: int, stop: int,
                 frequency: float) -> float:
    """Return when the sine after a hold started [s].

    The stretch starts at t[first - 1], unless the sine's phase says it started one sample
    earlier at phase 0: offset + A sin(w (t - start)) puts its first sample at the offset,
    which then looks like the last sample of a hold at that level.
    """
    reference = float(t[first - 1])
    a, b, _, _ = _sine_least_squares(frequency * (middle[first:stop] - reference),
                                     u[first:stop], residual=False)
    interval = float(t[first] - t[first - 1])
    period = 2.0 * math.pi / frequency
    # A sin(w (m - reference) + phi) = A sin(w (m - dt/2 - start)) for start:
    lead = (-0.5 * interval - math.atan2(b, a) / frequency + 0.5 * period) % period
    start = reference + lead - 0.5 * period
    if first > 1 and abs(start - t[first - 2]) <= 0.5 * interval:
        return float(t[first - 2])
    return reference


def _sine_segment(t: np.ndarray, u: np.ndarray, middle: np.ndarray, start: float,
                  end: float, frequency: float) -> Segment | None:
    """Return the sine segment from start to end [s], or None if no sine explains it."""
    span = slice(*np.searchsorted(t, [start, end], side='right'))
    if span.stop - span.start < 4:
        return None
    values = u[span]
    a, b, offset, residual = _sine_least_squares(frequency * (middle[span] - start), values)
    spread = values - values.mean()
    if np.linalg.norm(residual) > (1.0 - _SINE_MIN_FIT / 100.0) * np.linalg.norm(spread):
        return None
    return Segment(index=0, kind='sine', start=start, end=end, amplitude=math.hypot(a, b),
                   offset=offset, frequency=float(frequency))


def _count_cycles(segment: Segment) -> Segment | None:
    """Split a detected sine's whole cycles into settle + measured; None if none is left."""
    cycles = math.floor(segment.duration / segment.period + 1e-6)
    if cycles < 1:
        return None
    settle = max(1, math.ceil(cycles / 4)) if cycles > 1 else 0
    return dataclasses.replace(segment, settle_cycles=settle, measured_cycles=cycles - settle)


def _local_interval(t: np.ndarray, time: float) -> float:
    """Return the sample interval around ``time`` [s]."""
    index = int(np.clip(np.searchsorted(t, time), 1, t.size - 1))
    return float(t[index] - t[index - 1])


def _nearest_sample(t: np.ndarray, time: float) -> float:
    """Return the sample instant nearest to ``time`` [s]."""
    index = int(np.clip(np.searchsorted(t, time), 1, t.size - 1))
    return float(t[index] if t[index] - time < time - t[index - 1] else t[index - 1])
