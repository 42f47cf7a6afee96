"""Decode all sensor_msgs/msg/JointState messages of a topic into numpy arrays, fast.

One joint is read: the first, or the one named (``joint=``, for a multi-joint JointState
such as ros2_control's joint_state_broadcaster publishes).

The PMS driver publishes one joint (``pms_motor``) with one-element position, velocity
and effort arrays and a constant ``frame_id``, so every message of a recording has the same
CDR byte layout; only the stamp and the three doubles change. The decoder walks the layout
of the first message, checks that every message has the same length and the same bytes in
all structural places (encapsulation, strings, sequence lengths), and reads the topic chunk
by chunk of the bag with a numpy structured dtype over the chunk's payloads
(:meth:`pms_ident.bag.reader.BagReader.payload_columns`). If any message differs it decodes
message by message with rosbags instead (same result, slower).
"""

from __future__ import annotations

import dataclasses
import os
import struct
from collections.abc import Sequence

import numpy as np

from pms_ident.bag.decode import decode
from pms_ident.bag.reader import BagMessage, BagReader
from pms_ident.errors import BagError

__all__ = ['JOINT_STATE_TYPE', 'JointStates', 'decode_joint_states', 'read_joint_states']

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
_CDR_LE = b'\x00\x01'
_ARRAYS = ('position', 'velocity', 'effort')
_U32 = struct.Struct('<I')


@dataclasses.dataclass(frozen=True, eq=False)
class JointStates:
    """The first joint of every JointState message of a topic, one element per message.

    Parameters
    ----------
    stamp_ns : numpy.ndarray of int64
        ``header.stamp``, the sample instant [ns].
    log_time_ns : numpy.ndarray of int64
        Receive time recorded in the bag [ns since the epoch].
    position : numpy.ndarray of float64
        Joint position [rad] (NaN where the message has none).
    velocity : numpy.ndarray of float64
        Joint velocity [rad/s] (NaN where the message has none).
    effort : numpy.ndarray of float64
        Joint effort; the PMS driver puts the applied voltage u there [V].
    joint : str
        Name of the joint read ('' without messages).
    empty : frozenset of str
        Arrays ('position', 'velocity', 'effort') empty in every message (their values
        are NaN), as opposed to filled with NaN.

    Notes
    -----
    Instances compare by identity; compare the arrays with ``numpy.array_equal``.
    """

    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    joint: str = ''
    empty: frozenset[str] = frozenset()

    @property
    def stamp(self) -> np.ndarray:
        """``header.stamp`` [s] (float64: sub-microsecond resolution for epoch times)."""
        return self.stamp_ns * 1e-9

    def __len__(self) -> int:
        """Return the number of messages."""
        return len(self.stamp_ns)


@dataclasses.dataclass(frozen=True, eq=False)
class _Layout:
    """Where the fields of a JointState payload are, and which bytes must match.

    ``structure`` views a payload's structural bytes as unsigned integer fields of 8, 4,
    2 and 1 bytes; ``reference`` holds their values in the first payload.
    """

    size: int
    dtype: np.dtype
    structure: np.dtype
    reference: np.ndarray
    joint: str
    empty: frozenset[str]


def read_joint_states(bag: BagReader | str | os.PathLike, *, topic: str = '/joint_states',
                      joint: str | None = None) -> JointStates:
    """Read and decode all JointState messages of a topic of a bag.

    Parameters
    ----------
    bag : BagReader or path
        An open reader, or the bag to open.
    topic : str
        The JointState topic.
    joint : str, optional
        The joint to read; the first of each message if omitted.

    Returns
    -------
    JointStates
        Arrays in log-time order.

    Raises
    ------
    BagError
        The bag cannot be read, the topic is missing or not a JointState topic, or a
        message lacks the joint.
    """
    if not isinstance(bag, BagReader):
        with BagReader(bag) as reader:
            return read_joint_states(reader, topic=topic, joint=joint)
    info = bag.topics.get(topic)
    if info is None or info.type != JOINT_STATE_TYPE:
        found = info.type if info else 'missing'
        raise BagError(f'{bag.info.path}: topic {topic} is not a {JOINT_STATE_TYPE} ({found})')
    layouts: list[_Layout] = []

    def columns(rows: np.ndarray) -> dict[str, np.ndarray] | None:
        if not layouts:
            layout = _layout(rows[0].tobytes(), joint)
            if layout is None:
                return None
            layouts.append(layout)
        if rows.shape[1] != layouts[0].size or not _same_structure(rows, layouts[0]):
            return None
        return _columns(rows, layouts[0])

    table = bag.payload_columns(topic, columns)
    if table is not None:
        return _joint_states(table[0], table[1], layouts[0])
    return decode_joint_states(list(bag.messages(topics=[topic])), joint=joint)


def decode_joint_states(messages: Sequence[BagMessage], *,
                        joint: str | None = None) -> JointStates:
    """Decode JointState messages into arrays, vectorised when all share one layout.

    Parameters
    ----------
    messages : sequence of BagMessage
        Messages of one JointState topic, e.g. from ``BagReader.messages(topics=[...])``.
    joint : str, optional
        The joint to read; the first of each message if omitted.

    Returns
    -------
    JointStates
        One element per message, in the given order.

    Raises
    ------
    BagError
        A message is not a decodable JointState, or lacks the joint.

    Examples
    --------
    >>> states = decode_joint_states(list(bag.messages(topics=['/joint_states'])))
    ... # doctest: +SKIP
    >>> states.velocity.mean()                                      # doctest: +SKIP
    """
    log_time_ns = np.fromiter((m.log_time_ns for m in messages), np.int64, len(messages))
    payloads = [m.data for m in messages]
    layout = _layout(payloads[0], joint) if payloads else None
    if layout is not None and all(len(payload) == layout.size for payload in payloads):
        rows = np.frombuffer(b''.join(payloads), dtype=np.uint8).reshape(-1, layout.size)
        if _same_structure(rows, layout):
            return _joint_states(log_time_ns, _columns(rows, layout), layout)
    return _decode_each(payloads, log_time_ns, joint)


def _same_structure(rows: np.ndarray, layout: _Layout) -> bool:
    """Return whether every payload row has the structural bytes of the layout's first.

    The rows (C-contiguous along each row) are viewed with ``layout.structure`` and
    compared as integers: no copy of the payloads.
    """
    view = rows.view(layout.structure)[:, 0]
    return all(bool((view[name] == layout.reference[name]).all())
               for name in layout.structure.names)


def _columns(rows: np.ndarray, layout: _Layout) -> dict[str, np.ndarray]:
    """Return the stamps [ns] and the joint's position, velocity and effort of the rows."""
    fields = rows.view(layout.dtype)[:, 0]
    return {'stamp_ns': fields['sec'].astype(np.int64) * 1_000_000_000 + fields['nanosec'],
            **{name: (fields[name].astype(np.float64) if name in fields.dtype.names
                      else np.full(len(fields), np.nan)) for name in _ARRAYS}}


def _joint_states(log_time_ns: np.ndarray, columns: dict[str, np.ndarray],
                  layout: _Layout) -> JointStates:
    return JointStates(log_time_ns=log_time_ns, **columns, joint=layout.joint,
                       empty=layout.empty)


def _layout(payload: bytes, joint: str | None) -> _Layout | None:
    """Walk one little-endian JointState payload; None if it is not one (or lacks joint)."""
    if payload[:2] != _CDR_LE:
        return None
    walker = _Walker(payload)
    try:
        walker.string()
        names = [walker.string() for _ in range(walker.count())]
        arrays = {name: walker.doubles() for name in _ARRAYS}
    except (struct.error, IndexError, UnicodeDecodeError):
        return None
    if not 0 <= len(payload) - walker.end < 4:
        return None
    index = 0 if joint is None else (names.index(joint) if joint in names else -1)
    if index < 0 or any(0 < count <= index for _, count in arrays.values()):
        return None
    fields = {'sec': ('<i4', 4), 'nanosec': ('<u4', 8)}
    fields.update({name: ('<f8', offset + 8 * index)
                   for name, (offset, count) in arrays.items() if count})
    dtype = np.dtype({
        'names': list(fields), 'formats': [f for f, _ in fields.values()],
        'offsets': [o for _, o in fields.values()], 'itemsize': len(payload)})
    edges = np.flatnonzero(np.diff(np.concatenate(([0], walker.structural.view(np.int8), [0]))))
    pieces = []  # (offset, bytes)
    for start, stop in zip(edges[::2].tolist(), edges[1::2].tolist()):
        while start < stop:
            width = next(width for width in (8, 4, 2, 1) if width <= stop - start)
            pieces.append((start, width))
            start += width
    structure = np.dtype({
        'names': [f'piece{index}' for index in range(len(pieces))],
        'formats': [f'<u{width}' for _, width in pieces],
        'offsets': [start for start, _ in pieces], 'itemsize': len(payload)})
    return _Layout(len(payload), dtype, structure,
                   np.frombuffer(payload, dtype=structure)[0], names[index] if names else '',
                   frozenset(name for name, (_, count) in arrays.items() if not count))


class _Walker:
    """Reads a CDR payload, remembering which bytes are structure (not stamp, value, pad)."""

    def __init__(self, payload: bytes) -> None:
        self._payload = payload
        self.structural = np.zeros(len(payload), dtype=bool)
        self.structural[:2] = True
        self.end = 12

    def count(self) -> int:
        self._align(4)
        (value,) = _U32.unpack_from(self._payload, self.end)
        self.structural[self.end:self.end + 4] = True
        self.end += 4
        return value

    def string(self) -> str:
        size = self.count()
        if size < 1 or len(self._payload) < self.end + size:
            raise IndexError('string beyond the payload')
        text = self._payload[self.end:self.end + size - 1].decode()
        self.structural[self.end:self.end + size] = True
        self.end += size
        return text

    def doubles(self) -> tuple[int, int]:
        """Skip a float64 sequence; return the offset of its first element and its length."""
        size = self.count()
        if not size:
            return 0, 0
        self._align(8)
        offset = self.end
        self.end += 8 * size
        if len(self._payload) < self.end:
            raise IndexError('sequence beyond the payload')
        return offset, size

    def _align(self, size: int) -> None:
        # CDR aligns relative to the end of the 4-byte encapsulation header.
        self.end += -(self.end - 4) % size


def _decode_each(payloads: list[bytes], log_time_ns: np.ndarray,
                 joint: str | None = None) -> JointStates:
    messages = [decode(JOINT_STATE_TYPE, payload) for payload in payloads]
    indices = []
    for number, message in enumerate(messages):
        if joint is None:
            indices.append(0)
        elif joint in message.name:
            indices.append(list(message.name).index(joint))
        else:
            raise BagError(f'JointState message {number} has no joint {joint!r} (it has '
                           f'{", ".join(message.name) or "none"}); pass --joint NAME')
    return JointStates(
        stamp_ns=np.array(
            [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in messages],
            dtype=np.int64),
        log_time_ns=log_time_ns,
        **{name: np.array([_element(getattr(m, name), i) for m, i in zip(messages, indices)],
                          dtype=np.float64)
           for name in _ARRAYS},
        joint=(messages[0].name[indices[0]] if messages and messages[0].name else ''),
        empty=frozenset(name for name in _ARRAYS
                        if not any(len(getattr(m, name)) for m in messages)))


def _element(values: np.ndarray, index: int) -> float:
    return float(values[index]) if len(values) > index else np.nan
