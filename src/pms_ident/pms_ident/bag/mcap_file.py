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

Unlike libmcap 1.3.0 the file is flushed after every chunk, so a writer killed with SIGKILL
leaves every completed chunk readable (:mod:`pms_ident.bag.reader` recovers them).
Messages are packed with one ``struct`` call each; the other records use :mod:`mcap.records`.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from typing import BinaryIO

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


class McapFileWriter:
    """Write one chunked, uncompressed MCAP file.

    Parameters
    ----------
    stream : BinaryIO
        A file opened for binary writing, positioned at 0; closed by :meth:`close`.
    profile : str
        Header profile, ``ros2`` for rosbag2.
    library : str
        Header library string.
    chunk_size : int
        A chunk is closed once its records reach this size [bytes].
    """

    def __init__(self, stream: BinaryIO, *, profile: str, library: str,
                 chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._offset = 0
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_span = _Span()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._written_schemas: set[int] = set()
        self._counts: dict[int, int] = {}
        self._span = _Span()
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._put(MAGIC)
        self._put(_record_bytes(Header(profile=profile, library=library)))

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
                      sequence: int = 0) -> None:
        """Append a message to the open chunk, closing the chunk when it is full.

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
        """
        if channel_id not in self._counts:
            self._open_channel(channel_id)
        record = _MESSAGE_HEAD.pack(
            Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time,
            publish_time) + data
        chunk = self._chunk
        offset = len(chunk)
        chunk += record
        self._counts[channel_id] += 1
        self._chunk_index[channel_id].append((log_time, offset))
        self._chunk_span.add(log_time)
        self._span.add(log_time)
        if len(chunk) >= self._chunk_size:
            self._close_chunk()

    def write_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Close the open chunk and write a Metadata record."""
        self._close_chunk()
        offset = self._offset
        self._put(_record_bytes(Metadata(name=name, metadata=metadata)))
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._offset - offset, name=name))

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file."""
        self._close_chunk()
        self._put(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self._offset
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
        self._put(summary)
        self._put(_record_bytes(Footer(
            summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc)))
        self._put(MAGIC)
        self._stream.close()

    def _open_channel(self, channel_id: int) -> None:
        channel = self._channels[channel_id - 1]
        if channel.schema_id not in self._written_schemas:
            self._written_schemas.add(channel.schema_id)
            self._chunk += _record_bytes(self._schemas[channel.schema_id - 1])
        self._chunk += _record_bytes(channel)
        self._counts[channel_id] = 0
        self._chunk_index[channel_id] = []

    def _close_chunk(self) -> None:
        if not self._chunk:
            return
        data = bytes(self._chunk)
        start = self._offset
        self._put(_record_bytes(Chunk(
            compression='', data=data, message_start_time=self._chunk_span.start,
            message_end_time=self._chunk_span.end, uncompressed_crc=0,
            uncompressed_size=len(data))))
        chunk_length = self._offset - start
        index_start = self._offset
        index_offsets = {}
        for channel_id, records in sorted(self._chunk_index.items()):
            if records:
                index_offsets[channel_id] = self._offset
                self._put(_record_bytes(MessageIndex(channel_id=channel_id, records=records)))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_span.start, message_end_time=self._chunk_span.end,
            chunk_start_offset=start, chunk_length=chunk_length,
            message_index_offsets=index_offsets, message_index_length=self._offset - index_start,
            compression='', compressed_size=len(data), uncompressed_size=len(data)))
        self._chunk = bytearray()
        self._chunk_index = {channel_id: [] for channel_id in self._chunk_index}
        self._chunk_span = _Span()
        self._stream.flush()

    def _summary_groups(self) -> list[tuple[int, list[McapRecord]]]:
        statistics = Statistics(
            message_count=self._span.count, schema_count=len(self._written_schemas),
            channel_count=len(self._counts), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._span.start, message_end_time=self._span.end,
            channel_message_counts=dict(sorted(self._counts.items())))
        return [
            (Opcode.SCHEMA, [self._schemas[i - 1] for i in sorted(self._written_schemas)]),
            (Opcode.CHANNEL, [self._channels[i - 1] for i in sorted(self._counts)]),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]

    def _put(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)


def _record_bytes(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _group(builder: RecordBuilder, summary_start: int, opcode: int,
           records: list[McapRecord]) -> SummaryOffset:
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
