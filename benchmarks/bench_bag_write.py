"""Bag write speed: the mcap library's own writer against BagWriter.

Both write uncompressed 768 KiB chunks of JointState-sized payloads (one ``pms_motor``
joint, as the driver publishes) to a temporary directory; the time includes closing (the
summary). Prints messages per second, their ratio, and the margin over the driver's
1 kHz sample rate. Run::

    PYTHONPATH=src/pms_ident .venv/bin/python benchmarks/bench_bag_write.py
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from mcap.writer import CompressionType, Writer

from pms_ident.bag.definitions import message_definition
from pms_ident.bag.joint_states import JOINT_STATE_TYPE
from pms_ident.bag.mcap_file import DEFAULT_CHUNK_SIZE
from pms_ident.bag.metadata import make_qos_profile
from pms_ident.bag.synthetic import joint_state_cdr
from pms_ident.bag.writer import BagWriter

#: The driver's sample rate [messages/s].
DRIVER_RATE = 1000.0
_PERIOD_NS = 1_000_000


def write_raw_mcap(directory: Path, payload: bytes, count: int) -> None:
    """Write ``count`` messages with :class:`mcap.writer.Writer` (no rosbag2 metadata)."""
    with open(directory / 'raw.mcap', 'wb') as stream:
        writer = Writer(stream, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE)
        writer.start(profile='ros2', library='bench')
        schema = writer.register_schema(
            name=JOINT_STATE_TYPE, encoding='ros2msg',
            data=message_definition(JOINT_STATE_TYPE).encode())
        channel = writer.register_channel(
            topic='/joint_states', message_encoding='cdr', schema_id=schema)
        for k in range(count):
            writer.add_message(channel, log_time=k * _PERIOD_NS + 1, data=payload,
                               publish_time=k * _PERIOD_NS)
        writer.finish()


def write_bag(directory: Path, payload: bytes, count: int) -> None:
    """Write ``count`` messages with :class:`pms_ident.bag.writer.BagWriter`."""
    with BagWriter(directory / 'bag') as bag:
        bag.add_topic('/joint_states', JOINT_STATE_TYPE,
                      offered_qos_profiles=[make_qos_profile()])
        for k in range(count):
            bag.write('/joint_states', payload, log_time_ns=k * _PERIOD_NS + 1,
                      publish_time_ns=k * _PERIOD_NS)


def best_rate(write: Callable[[Path, bytes, int], None], payload: bytes, count: int,
              repeat: int) -> float:
    """Return the best of ``repeat`` runs [messages/s]."""
    rates = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as directory:
            start = time.perf_counter()
            write(Path(directory), payload, count)
            rates.append(count / (time.perf_counter() - start))
    return max(rates)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the rates.

    Parameters
    ----------
    argv : sequence of str, optional
        ``--messages N`` (default 200000) and ``--repeat R`` (default 3).

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--messages', type=int, default=200_000)
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args(argv)
    payload = joint_state_cdr(stamp_ns=1_700_000_000_000_000_000, position=0.1,
                              velocity=10.0, effort=0.5)
    raw = best_rate(write_raw_mcap, payload, args.messages, args.repeat)
    ours = best_rate(write_bag, payload, args.messages, args.repeat)
    print(f'{args.messages} JointState messages of {len(payload)} B, best of {args.repeat}')
    print(f'mcap.writer.Writer: {raw:12,.0f} messages/s')
    print(f'BagWriter:          {ours:12,.0f} messages/s')
    print(f'ratio BagWriter / mcap.writer.Writer: {ours / raw:.2f}')
    print(f'BagWriter margin over {DRIVER_RATE:.0f} Hz: {ours / DRIVER_RATE:.0f}x')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
