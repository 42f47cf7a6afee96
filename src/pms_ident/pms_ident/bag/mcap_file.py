"""A chunked MCAP file writer laid out like libmcap 1.3.0 as rosbag2 Jazzy configures it.

rosbag2's MCAP plugin opens ``mcap::McapWriter`` with profile ``ros2``, no chunk
compression, no chunk CRC and the default 768 KiB chunk size (``mcap_storage.cpp``). The
writer then:

- writes a Schema and a Channel record into the open chunk just before the first message
  of that channel;
- closes a chunk once its uncompressed size reaches the chunk size (after the message that
  crossed it), and before any Metadata record; each Chunk is followed by its MessageIndex
  records;
- ends with DataEnd (no data CRC), the summary (schemas, channels, statistics, chunk and
  metadata indexes, summary offsets of the non-empty groups) and a Footer with the summary
  CRC.

Unlike libmcap 1.3.0:

- a chunk is also closed once it spans ``chunk_duration_ns`` of log time, and each chunk is
  written with one unbuffered write, so a writer killed with SIGKILL loses at most the
  open chunk (:mod:`pms_ident.bag.reader` recovers every complete one);
- a failed write (ENOSPC, EFBIG, EIO) is rolled back: the file is cut back to the end of
  the last record group written whole, the statistics count only what is on disk, and the
  caller can still :meth:`McapFileWriter.close` the file -- dropping the newest chunks with
  :meth:`McapFileWriter.drop_last_chunk` when even the summary does not fit.

Messages are packed with one ``struct`` call each; the other records use :mod:`mcap.records`.
"""

from __future__ import annotations

import dataclasses
import itertools
import struct
import zlib
from typing import BinaryIO, Sequence

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, McapRecord, MessageIndex, Metadata,
    MetadataIndex, Schema, Statistics, SummaryOffset,
)

__all__ = ['MAGIC', 'DEFAULT_CHUNK_SIZE', 'McapFileWriter']

#: The MCAP magic at both ends of a file.
MAGIC = b'\x89MCAP0\r\n'
#: libmcap's default chunk size [bytes of uncompressed records].
DEFAULT_CHUNK_SIZE = 768 * 1024

# opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS = _MESSAGE_HEAD.size - 9
_FOOTER_HEAD = struct.Struct('<BQQQ')
# opcode, record length, data section CRC
_DATA_END_SIZE = 1 + 8 + 4
# a chunk deadline no log time reaches [ns]
_NEVER = 2**64


class McapFileWriter:
    """Write one chunked, uncompressed MCAP file.

    Parameters
    ----------
    stream : BinaryIO
        A file opened for unbuffered binary writing (``open(path, 'wb', buffering=0)``),
        positioned at 0; closed by :meth:`close` or :meth:`abandon`. Unbuffered, so that a
        failed write leaves nothing behind in a buffer and the file can be cut back.
    profile : str
        Header profile, ``ros2`` for rosbag2.
    library : str
        Header library string.
    chunk_size : int
        A chunk is closed once its records reach this size [bytes].
    chunk_duration_ns : int, optional
        A chunk is also closed once its messages span this much log time [ns] (after the
        message that reached it); None for size only, as libmcap.

    Raises
    ------
    OSError
        The magic and header cannot be written.
    """

    def __init__(self, stream: BinaryIO, *, profile: str, library: str,
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_duration_ns: int | None = None) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._chunk_duration = _NEVER if chunk_duration_ns is None else chunk_duration_ns
        self._offset = 0  # end of the last record group written whole [bytes]
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        # on disk: the chunks, and what they hold
        self._chunks: list[_ChunkRecord] = []
        self._counts: dict[int, int] = {}
        self._written_schemas: set[int] = set()
        self._span = _Span()
        self._metadata_indexes: list[MetadataIndex] = []
        self._new_chunk()
        self._put(MAGIC + _record_bytes(Header(profile=profile, library=library)))

    @property
    def channel_counts(self) -> dict[int, int]:
        """Messages per channel id in the chunks on disk (not the open chunk)."""
        return dict(self._counts)

    @property
    def span(self) -> tuple[int, int, int]:
        """(count, first, last log time [ns]) of the messages on disk; (0, 0, 0) if none."""
        return self._span.count, self._span.start, self._span.end

    def add_schema(self, *, name: str, encoding: str, data: bytes) -> int:
        """Register a schema; it is written before the first message that uses it.

        Returns
        -------
        int
            The schema id.
        """
        schema_id = len(self._schemas) + 1
        self._schemas.append(Schema(id=schema_id, name=name, encoding=encoding, data=data))
        return schema_id

    def add_channel(self, *, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str]) -> int:
        """Register a channel; it is written before its first message.

        Returns
        -------
        int
            The channel id.
        """
        channel_id = len(self._channels) + 1
        self._channels.append(Channel(
            id=channel_id, topic=topic, message_encoding=message_encoding,
            schema_id=schema_id, metadata=metadata))
        return channel_id

    def write_message(self, channel_id: int, data: bytes, log_time: int, publish_time: int,
                      sequence: int = 0) -> bool:
        """Append a message to the open chunk; write the chunk when it is full or long.

        Parameters
        ----------
        channel_id : int
            A registered channel.
        data : bytes
            Serialized message.
        log_time, publish_time : int
            Receive and publish time [ns since the epoch].
        sequence : int
            Message sequence number (uint32).

        Returns
        -------
        bool
            True if the chunk was written to the file with this message.

        Raises
        ------
        OSError
            The chunk could not be written; the open chunk (this message included) is
            dropped and the file is back at the end of the previous chunk.
        """
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._open_channel(channel_id)
        record = _MESSAGE_HEAD.pack(
            Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time,
            publish_time) + data
        chunk = self._chunk
        if not self._chunk_span.count:
            self._chunk_deadline = log_time + self._chunk_duration
        index.append((log_time, len(chunk)))
        chunk += record
        self._chunk_span.add(log_time)
        if len(chunk) >= self._chunk_size or log_time >= self._chunk_deadline:
            self._close_chunk()
            return True
        return False

    def flush(self) -> None:
        """Write the open chunk now (nothing if it is empty).

        Raises
        ------
        OSError
            As :meth:`write_message`.
        """
        self._close_chunk()

    def write_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Write the open chunk, then a Metadata record.

        Raises
        ------
        OSError
            Nothing of the record is left in the file (the chunk may have been written).
        """
        self._close_chunk()
        offset = self._offset
        self._put(_record_bytes(Metadata(name=name, metadata=metadata)))
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._offset - offset, name=name))

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file.

        Raises
        ------
        OSError
            The file stays open, cut back to the last record group written whole: call
            :meth:`drop_last_chunk` and try again, or :meth:`abandon`.
        """
        self._close_chunk()
        summary_start = self._offset + _DATA_END_SIZE
        builder = RecordBuilder()
        offsets = [
            _group(builder, summary_start, opcode, records)
            for opcode, records in self._summary_groups()
        ]
        offset_start = summary_start + builder.count
        for summary_offset in offsets:
            if summary_offset.group_length:
                summary_offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(_FOOTER_HEAD.pack(Opcode.FOOTER, 20, summary_start, offset_start),
                         zlib.crc32(summary))
        self._put(b''.join((
            _record_bytes(DataEnd(data_section_crc=0)), summary,
            _record_bytes(Footer(summary_start=summary_start,
                                 summary_offset_start=offset_start, summary_crc=crc)),
            MAGIC)))
        self._stream.close()

    def drop_last_chunk(self) -> bool:
        """Cut the newest chunk (and any record after it) off the file.

        For a full disk: after a failed :meth:`close`, makes room for the summary. The
        statistics then count the remaining chunks.

        Returns
        -------
        bool
            False if there was no chunk to drop.
        """
        if not self._chunks:
            return False
        dropped = self._chunks.pop()
        self._truncate(dropped.start_offset)
        self._metadata_indexes = [m for m in self._metadata_indexes
                                  if m.offset < dropped.start_offset]
        for channel_id, count in dropped.counts:
            self._counts[channel_id] -= count
            if not self._counts[channel_id]:
                del self._counts[channel_id]
        self._written_schemas -= dropped.new_schemas
        self._span = _Span()
        for chunk in self._chunks:
            self._span.merge(chunk.start_time, chunk.end_time, chunk.message_count)
        return True

    def abandon(self) -> None:
        """Close the file as it is: no summary, every chunk written whole (recoverable)."""
        self._new_chunk()
        self._stream.close()

    def _open_channel(self, channel_id: int) -> list[tuple[int, int]]:
        channel = self._channels[channel_id - 1]
        if (channel.schema_id not in self._written_schemas
                and channel.schema_id not in self._chunk_schemas):
            self._chunk_schemas.add(channel.schema_id)
            self._chunk += _record_bytes(self._schemas[channel.schema_id - 1])
        if channel_id not in self._counts:
            self._chunk += _record_bytes(channel)
        index = self._chunk_index[channel_id] = []
        return index

    def _new_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_schemas: set[int] = set()
        self._chunk_span = _Span()
        self._chunk_deadline = _NEVER

    def _close_chunk(self) -> None:
        if not self._chunk:
            return
        data = bytes(self._chunk)
        span, start = self._chunk_span, self._offset
        chunk = _record_bytes(Chunk(
            compression='', data=data, message_start_time=span.start,
            message_end_time=span.end, uncompressed_crc=0, uncompressed_size=len(data)))
        group = [chunk]
        index_offsets = {}
        counts = {}
        position = start + len(chunk)
        for channel_id, records in sorted(self._chunk_index.items()):
            if records:
                index_offsets[channel_id] = position
                counts[channel_id] = len(records)
                group.append(_record_bytes(MessageIndex(channel_id=channel_id,
                                                        records=records)))
                position += len(group[-1])
        index = ChunkIndex(
            message_start_time=span.start, message_end_time=span.end,
            chunk_start_offset=start, chunk_length=len(chunk),
            message_index_offsets=index_offsets,
            message_index_length=position - start - len(chunk),
            compression='', compressed_size=len(data), uncompressed_size=len(data))
        new_schemas = self._chunk_schemas - self._written_schemas
        self._new_chunk()  # written or not, the open chunk is gone
        self._put(b''.join(group))
        self._chunks.append(_ChunkRecord(index, counts, new_schemas))
        for channel_id, count in counts.items():
            self._counts[channel_id] = self._counts.get(channel_id, 0) + count
        self._written_schemas |= new_schemas
        self._span.merge(span.start, span.end, sum(counts.values()))

    def _summary_groups(self) -> list[tuple[int, Sequence[McapRecord | _ChunkRecord]]]:
        statistics = Statistics(
            message_count=self._span.count, schema_count=len(self._written_schemas),
            channel_count=len(self._counts), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunks),
            message_start_time=self._span.start, message_end_time=self._span.end,
            channel_message_counts=dict(sorted(self._counts.items())))
        return [
            (Opcode.SCHEMA, [self._schemas[i - 1] for i in sorted(self._written_schemas)]),
            (Opcode.CHANNEL, [self._channels[i - 1] for i in sorted(self._counts)]),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunks),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]

    def _put(self, data: bytes) -> None:
        """Write a whole record group, or cut the file back to where it was and raise."""
        view = memoryview(data)
        try:
            while view:
                view = view[self._stream.write(view):]
        except OSError:
            self._truncate(self._offset)
            raise
        self._offset += len(data)

    def _truncate(self, offset: int) -> None:
        self._stream.truncate(offset)
        self._stream.seek(offset)
        self._offset = offset


def _record_bytes(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _group(builder: RecordBuilder, summary_start: int, opcode: int,
           records: Sequence[McapRecord | _ChunkRecord]) -> SummaryOffset:
    start = builder.count
    for record in records:
        record.write(builder)
    return SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                         group_length=builder.count - start)


@dataclasses.dataclass
class _Span:
    """First and last log time [ns] and number of the messages of a chunk or a file."""

    start: int = 0
    end: int = 0
    count: int = 0

    def add(self, time: int) -> None:
        if not self.count:
            self.start = self.end = time
        elif time < self.start:
            self.start = time
        elif time > self.end:
            self.end = time
        self.count += 1

    def merge(self, start: int, end: int, count: int) -> None:
        """Add the ``count`` messages of a written chunk, logged from ``start`` to ``end``."""
        if not self.count:
            self.start, self.end = start, end
        else:
            self.start = min(self.start, start)
            self.end = max(self.end, end)
        self.count += count


class _ChunkRecord:
    """A chunk written to the file, kept small: a long recording keeps one per 0.2 s.

    Its ChunkIndex record serialized (written as is into the summary), where it starts,
    its log time span [ns], messages per channel and the schemas it added.
    """

    __slots__ = ('index_record', 'start_offset', 'start_time', 'end_time', '_counts',
                 'new_schemas')

    def __init__(self, index: ChunkIndex, counts: dict[int, int], new_schemas: set[int]):
        self.index_record = _record_bytes(index)
        self.start_offset = index.chunk_start_offset
        self.start_time, self.end_time = index.message_start_time, index.message_end_time
        self._counts = struct.pack(f'<{2 * len(counts)}Q', *itertools.chain(*counts.items()))
        self.new_schemas = frozenset(new_schemas) if new_schemas else _NO_SCHEMAS

    @property
    def counts(self) -> list[tuple[int, int]]:
        """(channel id, messages) of each channel in the chunk."""
        return list(struct.iter_unpack('<QQ', self._counts))

    @property
    def message_count(self) -> int:
        """Messages in the chunk."""
        return sum(count for _, count in self.counts)

    def write(self, builder: RecordBuilder) -> None:
        """Write the ChunkIndex record (as a summary group writes its records)."""
        builder.write(self.index_record)


_NO_SCHEMAS: frozenset[int] = frozenset()
