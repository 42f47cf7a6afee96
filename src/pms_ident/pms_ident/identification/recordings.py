"""Recordings from other tools: tables (CSV, text), speed from position, a held command topic.

- :func:`read_table`: a CSV or whitespace-separated text file (MATLAB exports, Arduino
  logs) with columns chosen by header name or index; speed in rad/s, rpm or deg/s, or a
  position in rad or deg turned into speed by :func:`speed_from_position`;
- :func:`speed_from_position`: the three-point central difference, the slope at t[n] of
  the parabola through samples n-1, n, n+1 ((p[n+1] - p[n-1]) / (t[n+1] - t[n-1]) on a
  uniform grid), one-sided at the two ends. It estimates the speed at t[n] itself (a
  backward difference lags by half a sample interval, which a fit would report as dead
  time) and is exact for a position quadratic in time, on irregular sample times too;
- :func:`hold_commands`: an input logged as its own topic (std_msgs/Float64, e.g.
  ``/voltage_command``): each value is held from its log time until the next, and sample
  n gets the value in force at the middle of the interval (t[n-1], t[n]] it acts on
  (SPEC §3), the one held for most of it; a command logged within the interval thus
  shifts the input by less than half an interval, which the fitted dead time absorbs.
  Samples whose interval starts before the first command are dropped.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pms_ident.identification.errors import IdentificationError

__all__ = ['SPEED_UNITS', 'POSITION_UNITS', 'read_table', 'speed_from_position',
           'hold_commands']

#: Speed units and their factor to rad/s.
SPEED_UNITS = {'rad/s': 1.0, 'rpm': 2.0 * math.pi / 60.0, 'deg/s': math.pi / 180.0}
#: Position units and their factor to rad (the speed is then differentiated).
POSITION_UNITS = {'rad': 1.0, 'deg': math.pi / 180.0}


def speed_from_position(*, t: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Return the speed from a position by the central difference (module docstring).

    Parameters
    ----------
    t : numpy.ndarray
        Sample instants [s], strictly increasing, at least 2.
    position : numpy.ndarray
        Position [rad].

    Returns
    -------
    numpy.ndarray
        Speed [rad/s].

    Examples
    --------
    >>> speed_from_position(t=np.array([0.0, 1.0, 3.0]), position=np.array([0.0, 1.0, 9.0]))
    array([1., 2., 4.])
    """
    t = np.asarray(t, dtype=float)
    position = np.asarray(position, dtype=float)
    if t.size < 2:
        raise IdentificationError(f'too short: {t.size} samples, a speed needs at least 2')
    speed = np.empty(t.size)
    before, after = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    speed[1:-1] = ((position[2:] - position[1:-1]) * before / after
                   + (position[1:-1] - position[:-2]) * after / before) / (before + after)
    speed[0] = (position[1] - position[0]) / (t[1] - t[0])
    speed[-1] = (position[-1] - position[-2]) / (t[-1] - t[-2])
    return speed


def hold_commands(*, sample_ns: np.ndarray, command_ns: np.ndarray,
                  values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the held command of each sample, and which samples it covers.

    Parameters
    ----------
    sample_ns : numpy.ndarray of int64
        Sample instants [ns].
    command_ns : numpy.ndarray of int64
        Log times of the commands [ns], same clock.
    values : numpy.ndarray
        The commands [V].

    Returns
    -------
    covered : numpy.ndarray of bool
        Samples whose interval's middle is at or after the first command.
    u : numpy.ndarray
        The command in force at each covered sample's interval middle [V].

    Raises
    ------
    IdentificationError
        No command, or none before the last sample.
    """
    command_ns = np.asarray(command_ns, dtype=np.int64)
    values = np.asarray(values, dtype=float)
    if command_ns.size == 0:
        raise IdentificationError('the input topic has no message')
    order = np.argsort(command_ns, kind='stable')
    command_ns, values = command_ns[order], values[order]
    middles = np.concatenate((sample_ns[:1], sample_ns[:-1] + np.diff(sample_ns) // 2))
    index = np.searchsorted(command_ns, middles, side='right') - 1
    covered = index >= 0
    covered[0] = False  # its interval starts before the recording
    if np.count_nonzero(covered) == 0:
        raise IdentificationError(
            f'the first input command ({command_ns[0] * 1e-9:.6f} s) comes after the last '
            f'sample ({sample_ns[-1] * 1e-9:.6f} s); are they on the same clock?')
    return covered, values[index[covered]]


def read_table(path: str | Path, *, columns: tuple[str, str, str] = ('0', '1', '2'),
               y_unit: str = 'rad/s') -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read t [s], u [V] and y from a CSV or whitespace-separated table.

    Parameters
    ----------
    path : str or pathlib.Path
        The file; a first line that is not all numbers is a header of column names.
    columns : tuple of str
        The t, u and y columns: header names, or indices from 0.
    y_unit : str
        Unit of y: a speed (:data:`SPEED_UNITS`) or a position (:data:`POSITION_UNITS`,
        differentiated by :func:`speed_from_position`).

    Returns
    -------
    t, u, y : numpy.ndarray
        Times [s], input [V], speed [rad/s].

    Raises
    ------
    IdentificationError
        The file cannot be read, the unit is unknown, a column is missing, or a value is
        not a number.
    """
    if y_unit not in SPEED_UNITS and y_unit not in POSITION_UNITS:
        raise IdentificationError(
            f'unknown unit {y_unit!r} for y; use one of '
            f'{", ".join([*SPEED_UNITS, *POSITION_UNITS])}')
    path = Path(path)
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as error:
        raise IdentificationError(f'{path}: cannot read it: '
                                  f'{getattr(error, "strerror", None) or error}') from None
    if not lines:
        raise IdentificationError(f'{path}: empty')
    delimiter = ',' if ',' in lines[0] else None
    first = [field.strip() for field in lines[0].split(delimiter)]
    header = None if all(_is_number(field) for field in first) else first
    rows = lines[1:] if header else lines
    indices = [_column_index(column, header, len(first), path) for column in columns]
    try:
        table = np.array([[float(row.split(delimiter)[i]) for i in indices] for row in rows])
    except (ValueError, IndexError):
        raise IdentificationError(f'{path}: a row has a missing or non-numeric value in '
                                  f'columns {",".join(columns)}') from None
    if table.shape[0] == 0:
        raise IdentificationError(f'{path}: no data rows')
    t, u, y = table.T
    if y_unit in POSITION_UNITS:
        return t, u, speed_from_position(t=t, position=y * POSITION_UNITS[y_unit])
    return t, u, y * SPEED_UNITS[y_unit]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _column_index(column: str, header: list[str] | None, width: int, path: Path) -> int:
    """Return the index of a column given by header name or index."""
    if header and column in header:
        return header.index(column)
    if column.isdigit() and int(column) < width:
        return int(column)
    names = f' (it has {", ".join(header)})' if header else f' (it has {width} columns)'
    raise IdentificationError(f'{path}: no column {column!r}{names}')
