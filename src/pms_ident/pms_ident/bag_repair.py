"""``bag-repair BAG``: turn a bag whose recording was killed into a complete one, in place.

Usage::

    ros2 run pms_ident bag-repair recordings/step_2v5

Every message of every complete chunk is kept (what ``bag-info`` reads from it); the
original storage files and ``metadata.yaml`` are kept beside it as ``*.orig``
(:mod:`pms_ident.bag.repair`). Afterwards rosbags, mcap's readers and ``ros2 bag info``
open the bag. Exit codes: 0 repaired (or nothing to repair), 1 the bag cannot be repaired
(one line on stderr), 2 bad usage.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pms_ident.bag.repair import repair_bag
from pms_ident.errors import BagError

__all__ = ['main']

_PROG = 'bag-repair'


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` if omitted.

    Returns
    -------
    int
        The exit code: 0 on success, 1 if the bag cannot be repaired.
    """
    parser = argparse.ArgumentParser(prog=_PROG, description=__doc__.splitlines()[0])
    parser.add_argument('bag', help='bag directory (MCAP storage)')
    args = parser.parse_args(argv)
    try:
        result = repair_bag(args.bag)
    except BagError as exc:
        print(f'{_PROG}: error: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:
        print(f'{_PROG}: error: {args.bag}: {exc.strerror or exc}', file=sys.stderr)
        return 1
    info = result.info
    if not result.repaired:
        print(f'{_PROG}: {result.path}: complete, nothing to repair '
              f'({info.message_count} messages)')
        return 0
    print(f'{_PROG}: {result.path}: repaired: {info.message_count} messages on '
          f'{len(info.topics)} topics in {", ".join(f.name for f in info.files)}; originals '
          f'kept as {", ".join(b.name for b in result.backups)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
