"""Storage files of a bag: MCAP (plain, zstd-compressed, or truncated) and sqlite3.

An MCAP file with a summary is read chunk by chunk from its chunk indexes, each chunk's
Message records sliced out with :mod:`struct` (the payloads as bytes, nothing decoded), when
the chunks follow each other in log time (every recorder writes them so); chunks that
overlap in log time are merged by :class:`mcap.reader.SeekingReader` (log-time order). A
file without a usable summary -- the writer was killed, or the file was cut -- is scanned
record by record from the start with :class:`mcap.stream_reader.StreamReader` over a stream
that refuses short reads, so the scan stops at the first incomplete record: every message
of every complete chunk is kept, the incomplete tail is dropped. Those messages are held in
memory and sorted by log time.

sqlite3 bags are read with :class:`rosbags.rosbag2.Reader`; Jazzy's sqlite3 storage keeps
only the receive time, which is returned as the publish time too.
"""

from __future__ import annotations

import dataclasses
import io
import operator
import struct
import tempfile
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader as RosbagsReader

from pms_ident.bag.mcap_file import MAGIC
from pms_ident.bag.metadata import TopicInfo, qos_profile_dict, qos_profiles_from_bag
from pms_ident.errors import BagError

__all__ = ['BagMessage', 'Span', 'McapStorage', 'Sqlite3Storage', 'open_storage']

# Errors a damaged MCAP file can raise inside the mcap library.
_MCAP_ERRORS = (McapError, EOFError, struct.error, ValueError, OSError, zstandard.ZstdError)


class BagMessage(NamedTuple):
    """One serialized message of a bag."""

    topic: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclasses.dataclass(frozen=True)
class Span:
    """Number of messages and first and last log time [ns since the epoch] of a storage."""

    count: int = 0
    start_ns: int = 0
    end_ns: int = 0

    def merge(self, other: Span) -> Span:
        """Return the span of both (an empty span is neutral)."""
        if not other.count:
            return self
        if not self.count:
            return other
        return Span(self.count + other.count, min(self.start_ns, other.start_ns),
                    max(self.end_ns, other.end_ns))


class McapStorage:
    """One MCAP file, optionally zstd-compressed as a whole (``.mcap.zstd``).

    Parameters
    ----------
    path : Path
        The file.

    Attributes
    ----------
    topics : dict of str to TopicInfo
        Topics with message counts, definitions, QoS and hashes from the channel records.
    span : Span
        Message count and log-time range.
    complete : bool
        False if the file had no summary and was scanned (messages of incomplete chunks
        are lost).
    rosbag2_metadata : str
        ``serialized_metadata`` of the last ``rosbag2`` metadata record ('' if none).

    Raises
    ------
    BagError
        The file is empty, not an MCAP file, or not zstd data.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stream = _open_mcap(path)
        self._reader = SeekingReader(self._stream)
        self._messages: list[BagMessage] | None = None
        try:
            self._load()
        except BagError:
            self._stream.close()
            raise

    def messages(self, topics: Collection[str] | None) -> Iterator[BagMessage]:
        """Yield the messages of the selected topics (all if None) in log-time order."""
        if self._messages is not None:
            return (m for m in self._messages if topics is None or m.topic in topics)
        if self._chunks_in_order:
            return self._chunked_messages(topics)
        return self._indexed_messages(None if topics is None else list(topics))

    def close(self) -> None:
        """Close the file."""
        self._stream.close()

    def _load(self) -> None:
        summary = _summary(self._stream, self._reader)
        if summary is None:
            scan = _scan(self._stream)
            if not scan.header:
                raise BagError(f'{self.path}: truncated inside the MCAP header, nothing to read')
            self._messages = scan.messages
            self.complete = scan.complete
            self.rosbag2_metadata = scan.rosbag2_metadata
            channels, schemas, counts = scan.channels, scan.schemas, scan.counts
            self.span = _span_of(scan.messages)
        else:
            channels, schemas = summary.channels, summary.schemas
            stats = summary.statistics
            counts = stats.channel_message_counts
            self.complete = True
            self._chunk_indexes = sorted(summary.chunk_indexes,
                                         key=operator.attrgetter('chunk_start_offset'))
            self._chunks_in_order = all(
                before.message_end_time <= after.message_start_time
                for before, after in zip(self._chunk_indexes, self._chunk_indexes[1:]))
            self.rosbag2_metadata = self._read_rosbag2_metadata()
            self.span = Span(stats.message_count, stats.message_start_time,
                             stats.message_end_time)
        self.topics = {
            channel.topic: _topic_info(channel, schemas.get(channel.schema_id),
                                       counts.get(channel.id, 0))
            for channel in channels.values()
        }
        self._channel_ids = {channel.topic: channel.id for channel in channels.values()}

    def payload_chunks(self, topic: str) -> Iterator[tuple[np.ndarray, np.ndarray] | None] | None:
        """Yield per chunk (log times [ns], payloads as rows of a 2-D uint8 array) of ``topic``.

        Reads whole chunks and slices the message records out with numpy, with no Python
        object per message: records back to back (a chunk of that topic only) are a
        strided view of the chunk, others are gathered. Yields None for a chunk whose
        messages of ``topic`` differ in size; chunks without the topic are skipped.
        Returns None when the file has no summary or lacks the topic (use
        :meth:`messages` then). Chunks come in file order.

        Raises
        ------
        BagError
            A chunk is damaged (raised while iterating).
        """
        if self._messages is not None or topic not in self._channel_ids:
            return None
        return self._payload_chunks(self._channel_ids[topic])

    def _payload_chunks(self, channel: int) -> Iterator[tuple[np.ndarray, np.ndarray] | None]:
        try:
            for index in self._chunk_indexes:
                records = self._chunk_records(index)
                offsets, lengths = _message_records(records, channel)
                if not offsets.size:
                    continue
                if (lengths != lengths[0]).any():
                    yield None
                    continue
                # each record: opcode, length, channel, sequence, log time, publish time,
                # payload
                data = np.frombuffer(records, dtype=np.uint8)
                stride = 9 + int(lengths[0])
                if offsets[-1] - offsets[0] == stride * (offsets.size - 1):
                    block = data[offsets[0]:offsets[-1] + stride].reshape(-1, stride)
                else:
                    block = data[offsets[:, None] + np.arange(stride)]
                yield (block[:, 15:23].copy().view('<u8').ravel().astype(np.int64),
                       block[:, 31:])
        except _MCAP_ERRORS as exc:
            raise BagError(f'{self.path}: damaged chunk: {_one_line(exc)}') from None

    def _chunk_records(self, index) -> bytes | memoryview:
        """Return the uncompressed records of the chunk that ``index`` points to."""
        self._stream.seek(index.chunk_start_offset)
        raw = memoryview(self._stream.read(index.chunk_length))  # slices without copies
        # opcode, record length, start, end, uncompressed size, crc, compression, records
        uncompressed_size, = struct.unpack_from('<Q', raw, 25)
        name_length, = struct.unpack_from('<I', raw, 37)
        compression = bytes(raw[41:41 + name_length]).decode()
        start = 41 + name_length + 8
        records = raw[start:start + struct.unpack_from('<Q', raw, start - 8)[0]]
        if compression == 'zstd':
            return zstandard.ZstdDecompressor().decompress(records,
                                                           max_output_size=uncompressed_size)
        if compression == 'lz4':
            import lz4.frame  # optional (python3-lz4): only for the rare lz4-chunked bags
            return lz4.frame.decompress(records)
        if compression:
            raise BagError(f'{self.path}: unknown chunk compression {compression!r}')
        return records

    def _chunked_messages(self, topics: Collection[str] | None) -> Iterator[BagMessage]:
        """Yield the messages chunk by chunk (the chunks follow each other in log time)."""
        channels = {channel: topic for topic, channel in self._channel_ids.items()
                    if topics is None or topic in topics}
        try:
            for index in self._chunk_indexes:
                if channels.keys() & index.message_index_offsets.keys() \
                        or not index.message_index_offsets:
                    # bytes, so that each payload is bytes (an uncompressed chunk's
                    # records are a memoryview of the file's)
                    yield from _chunk_messages(bytes(self._chunk_records(index)), channels)
        except _MCAP_ERRORS as exc:
            raise BagError(f'{self.path}: damaged chunk: {_one_line(exc)}') from None

    def _indexed_messages(self, topics: list[str] | None) -> Iterator[BagMessage]:
        try:
            for _, channel, message in self._reader.iter_messages(
                    topics=topics, log_time_order=True):
                yield BagMessage(channel.topic, message.data, message.log_time,
                                 message.publish_time)
        except _MCAP_ERRORS as exc:
            raise BagError(f'{self.path}: damaged chunk: {_one_line(exc)}') from None

    def _read_rosbag2_metadata(self) -> str:
        try:
            records = [m for m in self._reader.iter_metadata() if m.name == 'rosbag2']
        except _MCAP_ERRORS as exc:
            raise BagError(f'{self.path}: damaged metadata record: {_one_line(exc)}') from None
        return records[-1].metadata.get('serialized_metadata', '') if records else ''


class Sqlite3Storage:
    """A sqlite3 bag (directory or ``.db3`` file), read with rosbags.

    Parameters
    ----------
    path : Path
        The bag directory (with metadata.yaml) or a ``.db3`` file.

    Raises
    ------
    BagError
        rosbags cannot open it; the message says why.
    """

    complete = True
    rosbag2_metadata = ''

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._reader = RosbagsReader(path)
            self._reader.open()
        except Exception as exc:  # rosbags raises many types for a broken bag
            raise BagError(f'{path}: cannot read the sqlite3 bag: {_one_line(exc)}') from None
        self._connections = {conn.topic: conn for conn in self._reader.connections}
        self.topics = {
            topic: _sqlite3_topic_info(conn) for topic, conn in self._connections.items()}
        count = self._reader.message_count
        # rosbags reports the end as one past the last message.
        start, end = self._reader.start_time, self._reader.end_time - 1
        self.span = Span(count, start, end) if count else Span()

    def messages(self, topics: Collection[str] | None) -> Iterator[BagMessage]:
        """Yield the messages of the selected topics (all if None) in log-time order."""
        selected = [conn for topic, conn in self._connections.items()
                    if topics is None or topic in topics]
        if not selected:
            return iter(())
        return (
            BagMessage(conn.topic, bytes(data), stamp, stamp)
            for conn, stamp, data in self._reader.messages(connections=selected)
        )

    def close(self) -> None:
        """Close the database."""
        self._reader.close()


def open_storage(path: Path, storage_identifier: str) -> McapStorage | Sqlite3Storage:
    """Open one storage of a bag.

    Parameters
    ----------
    path : Path
        An MCAP file, or for sqlite3 the bag directory or ``.db3`` file.
    storage_identifier : str
        ``mcap`` or ``sqlite3``.

    Returns
    -------
    McapStorage or Sqlite3Storage
        The open storage.

    Raises
    ------
    BagError
        Unknown storage identifier, or the storage cannot be read.
    """
    if storage_identifier == 'mcap':
        return McapStorage(path)
    if storage_identifier == 'sqlite3':
        return Sqlite3Storage(path)
    raise BagError(f'{path}: storage {storage_identifier!r} is not supported (mcap, sqlite3)')


@dataclasses.dataclass
class _Scan:
    schemas: dict[int, Schema] = dataclasses.field(default_factory=dict)
    channels: dict[int, Channel] = dataclasses.field(default_factory=dict)
    counts: dict[int, int] = dataclasses.field(default_factory=dict)
    messages: list[BagMessage] = dataclasses.field(default_factory=list)
    rosbag2_metadata: str = ''
    header: bool = False
    complete: bool = False


class _StrictStream:
    """A binary stream whose ``read(n)`` raises EOFError instead of returning fewer bytes."""

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream

    def read(self, size: int) -> bytes:
        data = self._stream.read(size)
        if len(data) < size:
            raise EOFError('truncated record')
        return data


_MESSAGE_OPCODE = 0x05
# opcode, record length
_RECORD_HEAD = struct.Struct('<BQ')
# a Message record's channel id, sequence, log time, publish time (then the payload)
_MESSAGE_FIELDS = struct.Struct('<HIQQ')


def _chunk_messages(records: bytes, channels: dict[int, str]) -> list[BagMessage]:
    """Return the messages of ``channels`` (id to topic) in a chunk's records, by log time.

    Each payload is a slice of ``records`` (one bytes object per message, nothing parsed);
    a chunk whose messages are out of log-time order is sorted (stably, as MCAP's
    log-time order keeps file order for equal times).
    """
    messages = []
    head, fields = _RECORD_HEAD.unpack_from, _MESSAGE_FIELDS.unpack_from
    position, total = 0, len(records)
    while position < total:
        opcode, length = head(records, position)
        start = position + 9
        position = start + length
        if opcode == _MESSAGE_OPCODE:
            channel, _sequence, log_time, publish_time = fields(records, start)
            topic = channels.get(channel)
            if topic is not None:
                messages.append(BagMessage(topic, records[start + _MESSAGE_FIELDS.size:position],
                                           log_time, publish_time))
    if position != total:
        raise McapError(f'a record runs {position - total} bytes past the end of its chunk')
    times = [message.log_time_ns for message in messages]
    if any(later < earlier for earlier, later in zip(times, times[1:])):
        messages.sort(key=operator.attrgetter('log_time_ns'))
    return messages


def _message_records(records: bytes | memoryview,
                     channel: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets and lengths of the Message records of ``channel`` in a chunk's records.

    A chunk of one topic and one message size is found in one vectorised check (a fixed
    stride); a mixed chunk is walked record header by record header.
    """
    data = np.frombuffer(records, dtype=np.uint8)
    total = len(records)
    first = 0
    while first < total and records[first] != _MESSAGE_OPCODE:  # schema/channel records
        first += 9 + struct.unpack_from('<Q', records, first + 1)[0]
    if first < total:
        length = struct.unpack_from('<Q', records, first + 1)[0]
        stride = 9 + length
        if (total - first) % stride == 0:
            block = data[first:].reshape(-1, stride)
            lengths = block[:, 1:9].copy().view('<u8').ravel()
            if ((block[:, 0] == _MESSAGE_OPCODE).all() and (lengths == length).all()
                    and (block[:, 9:11].copy().view('<u2') == channel).all()):
                return np.arange(first, total, stride), lengths
    offsets, lengths, position = [], [], 0
    while position < total:
        length = struct.unpack_from('<Q', records, position + 1)[0]
        if (records[position] == _MESSAGE_OPCODE
                and struct.unpack_from('<H', records, position + 9)[0] == channel):
            offsets.append(position)
            lengths.append(length)
        position += 9 + length
    return np.array(offsets, dtype=np.int64), np.array(lengths, dtype=np.uint64)


def _open_mcap(path: Path) -> BinaryIO:
    try:
        stream = _decompressed(path) if path.suffix == '.zstd' else open(path, 'rb')
    except OSError as exc:
        raise BagError(f'{path}: cannot open: {exc.strerror}') from None
    head = stream.read(len(MAGIC))
    stream.seek(0)
    if head == MAGIC:
        return stream
    stream.close()
    if not head:
        raise BagError(f'{path}: empty file, not an MCAP file')
    raise BagError(f'{path}: not an MCAP file (no MCAP magic at the start)')


def _decompressed(path: Path) -> BinaryIO:
    target = tempfile.TemporaryFile()
    try:
        with open(path, 'rb') as source:
            zstandard.ZstdDecompressor().copy_stream(source, target)
    except zstandard.ZstdError as exc:
        target.close()
        raise BagError(f'{path}: not zstd-compressed data: {exc}') from None
    target.seek(0)
    return target


def _summary(stream: BinaryIO, reader: SeekingReader) -> Summary | None:
    """Return the file's summary if it has one with statistics, else None."""
    stream.seek(-len(MAGIC), io.SEEK_END)
    if stream.read(len(MAGIC)) != MAGIC:
        return None
    try:
        summary = reader.get_summary()
    except _MCAP_ERRORS:
        return None
    return summary if summary is not None and summary.statistics is not None else None


def _scan(stream: BinaryIO) -> _Scan:
    stream.seek(0, io.SEEK_END)
    size = stream.tell()
    stream.seek(0)
    scan = _Scan()
    records = StreamReader(_StrictStream(stream), record_size_limit=size).records
    try:
        for record in records:
            _collect(scan, record)
    except _MCAP_ERRORS:
        pass
    scan.messages.sort(key=operator.attrgetter('log_time_ns'))
    return scan


def _collect(scan: _Scan, record: object) -> None:
    if isinstance(record, Message):
        channel = scan.channels.get(record.channel_id)
        if channel is None:
            return
        scan.counts[channel.id] = scan.counts.get(channel.id, 0) + 1
        scan.messages.append(
            BagMessage(channel.topic, record.data, record.log_time, record.publish_time))
    elif isinstance(record, Schema):
        scan.schemas[record.id] = record
    elif isinstance(record, Channel):
        scan.channels[record.id] = record
    elif isinstance(record, Metadata) and record.name == 'rosbag2':
        scan.rosbag2_metadata = record.metadata.get('serialized_metadata', '')
    elif isinstance(record, Header):
        scan.header = True
    elif isinstance(record, Footer):
        scan.complete = True


def _span_of(messages: list[BagMessage]) -> Span:
    if not messages:
        return Span()
    return Span(len(messages), messages[0].log_time_ns, messages[-1].log_time_ns)


def _topic_info(channel: Channel, schema: Schema | None, count: int) -> TopicInfo:
    return TopicInfo(
        name=channel.topic,
        type=schema.name if schema is not None else '',
        message_count=count,
        serialization_format=channel.message_encoding,
        offered_qos_profiles=qos_profiles_from_bag(
            channel.metadata.get('offered_qos_profiles', '')),
        type_hash=channel.metadata.get('topic_type_hash', ''),
        definition=schema.data.decode(errors='replace') if schema is not None else '',
    )


def _sqlite3_topic_info(conn: Connection) -> TopicInfo:
    return TopicInfo(
        name=conn.topic,
        type=conn.msgtype,
        message_count=conn.msgcount,
        serialization_format=conn.ext.serialization_format,
        offered_qos_profiles=tuple(qos_profile_dict(q) for q in conn.ext.offered_qos_profiles),
        type_hash=conn.digest,
        definition=conn.msgdef.data,
    )


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split()) or type(exc).__name__
