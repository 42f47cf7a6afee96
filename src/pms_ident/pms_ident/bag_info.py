"""``bag-info BAG``: print a summary of a bag, like ``ros2 bag info``.

Usage::

    ros2 run pms_ident bag-info recordings/step_2v5
    python -m pms_ident.bag_info recordings/step_2v5/step_2v5_0.mcap

Exit codes: 0 printed, 1 the bag cannot be read (one line on stderr), 2 bad usage.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence

from pms_ident.bag.reader import BagInfo, BagReader
from pms_ident.errors import BagError

__all__ = ['main', 'format_info']

_PROG = 'bag-info'
_UNITS = ('B', 'KiB', 'MiB', 'GiB', 'TiB')
_INDENT = ' ' * 19


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` if omitted.

    Returns
    -------
    int
        The exit code: 0 on success, 1 if the bag cannot be read.
    """
    parser = argparse.ArgumentParser(prog=_PROG, description=__doc__.splitlines()[0])
    parser.add_argument('bag', help='bag directory, or a .mcap, .mcap.zstd or .db3 file')
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            with BagReader(args.bag) as bag:
                info = bag.info
    except BagError as exc:
        print(f'{_PROG}: error: {exc}', file=sys.stderr)
        return 1
    for warning in caught:
        print(f'{_PROG}: warning: {warning.message}', file=sys.stderr)
    print(format_info(info))
    return 0


def format_info(info: BagInfo) -> str:
    """Format a bag summary the way ``ros2 bag info`` does.

    Parameters
    ----------
    info : BagInfo
        The summary.

    Returns
    -------
    str
        Lines ``Files:``, ``Bag size:``, ..., ``Topic information:``; times in local time
        with nanoseconds.
    """
    lines = [
        _field('Files', [path.name for path in info.files]),
        _field('Bag size', [_size(info.size_bytes)]),
        _field('Storage id', [info.storage_identifier]),
        _field('ROS Distro', [info.ros_distro or 'unknown']),
        _field('Duration', [f'{_seconds(info.duration_ns)}s']),
        _field('Start', [_time_point(info.start_ns)]),
        _field('End', [_time_point(info.end_ns)]),
        _field('Messages', [str(info.message_count)]),
        _field('Topic information', [
            f'Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | '
            f'Serialization Format: {t.serialization_format}' for t in info.topics]),
    ]
    if info.compression_mode:
        lines.append(_field('Compression', [
            f'{info.compression_format} ({info.compression_mode})']))
    if not info.complete:
        lines.append(_field('Complete', ['no: not closed cleanly, read up to the last '
                                         'complete chunk']))
    return '\n'.join(lines)


def _field(name: str, values: Sequence[str]) -> str:
    head = f'{name}:'.ljust(len(_INDENT))
    return head + f'\n{_INDENT}'.join(values or [''])


def _size(size_bytes: int) -> str:
    size = float(size_bytes)
    unit = 0
    while size >= 1024 and unit < len(_UNITS) - 1:
        size /= 1024
        unit += 1
    return f'{size:.{0 if unit == 0 else 1}f} {_UNITS[unit]}'


def _seconds(nanoseconds: int) -> str:
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return f'{sec}.{nsec:09d}'


def _time_point(nanoseconds: int) -> str:
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    local = time.strftime('%b %e %Y %H:%M:%S', time.localtime(sec))
    return f'{local}.{nsec:09d} ({_seconds(nanoseconds)})'


if __name__ == '__main__':
    sys.exit(main())
