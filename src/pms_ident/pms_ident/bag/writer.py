"""Write rosbag2 bags the way ``ros2 bag record -s mcap`` on Jazzy writes them.

A bag is a directory ``NAME/`` with ``NAME_0.mcap`` and ``metadata.yaml`` (version 9).
Like rosbag2's ``SequentialWriter``, the writer puts a ``rosbag2`` metadata record with
the initial (empty) metadata at the start of the MCAP file and one with the final metadata
at the end, and writes ``metadata.yaml`` on close.

Crash recovery: ``metadata.yaml`` is written when the bag is opened (naming the MCAP file)
and rewritten -- atomically, a temporary file renamed over it -- every time a chunk is
written, with the true counts of what is on disk. Each chunk is written to the file whole,
closed by size or, with ``chunk_duration``, once it spans that much log time. A recording
killed with SIGKILL therefore loses at most the open chunk; :class:`pms_ident.bag.reader.
BagReader` recovers the rest (with a :class:`~pms_ident.errors.BagRecoveryWarning`) and
``bag-repair`` (:mod:`pms_ident.bag.repair`) turns it into a complete bag.

Write errors: when a write fails (a full disk, a file size limit, an I/O error) the writer
closes what is on disk into a valid bag -- the file cut back to its last whole chunk, then
the summary, dropping the newest chunks only if the summary does not fit otherwise -- and
raises :class:`~pms_ident.errors.BagError` saying how many messages the bag keeps. Only
the open chunk is lost.

This module does not import rclpy: a recorder passes the serialized CDR bytes of a
``raw=True`` subscription, and the offered QoS and type hash it reads from
``get_publishers_info_by_topic``.
"""

from __future__ import annotations

import dataclasses
import os
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from pms_ident.bag import definitions
from pms_ident.bag.mcap_file import DEFAULT_CHUNK_SIZE, McapFileWriter
from pms_ident.bag.metadata import (
    INFINITE_NS, BagMetadata, FileInfo, TopicInfo, check_qos_profile, dump_yaml,
)
from pms_ident.errors import BagError

__all__ = ['LIBRARY', 'BagWriter']

#: MCAP header library string (rosbag2 writes ``libmcap 1.3.0``).
LIBRARY = 'pms_ident bag writer (rosbag2 jazzy layout, libmcap 1.3.0 options)'
_METADATA_NAME = 'rosbag2'


@dataclasses.dataclass
class _Topic:
    channel_id: int
    info: TopicInfo


class BagWriter:
    """Write a rosbag2 bag directory with MCAP storage.

    Parameters
    ----------
    path : str or os.PathLike
        The bag directory to create; it must not exist.
    custom_data : Mapping of str to str, optional
        Stored as ``custom_data`` in the metadata (e.g. the experiment program as YAML).
    chunk_size : int
        A chunk is closed once it holds this many bytes [bytes]; rosbag2's default is
        768 KiB. A smaller chunk loses less on a crash.
    chunk_duration : float, optional
        A chunk is also closed once its messages span this much log time [s], so a crash
        loses at most that much; None for size only (as rosbag2).
    prefixes : sequence of Path, optional
        Ament prefixes holding the interface files (``share/<pkg>/msg``); see
        :func:`pms_ident.bag.definitions.default_prefixes`.

    Raises
    ------
    BagError
        The directory exists or cannot be created, chunk_size or chunk_duration is not
        positive, or custom_data is not str to str.

    Examples
    --------
    >>> with BagWriter(tmp / 'run1') as bag:                       # doctest: +SKIP
    ...     bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
    ...                   offered_qos_profiles=[make_qos_profile()])
    ...     bag.write('/joint_states', cdr, log_time_ns=t_rx, publish_time_ns=t_tx)
    """

    def __init__(self, path: str | os.PathLike, *, custom_data: Mapping[str, str] | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, chunk_duration: float | None = None,
                 prefixes: Sequence[Path] | None = None) -> None:
        self._path = Path(path)
        if not (isinstance(chunk_size, int) and chunk_size > 0):
            raise BagError(f'chunk_size must be a positive int [bytes], got {chunk_size!r}')
        if chunk_duration is not None and not chunk_duration > 0:
            raise BagError(f'chunk_duration must be positive [s], got {chunk_duration!r}')
        self._custom_data = _checked_custom_data(custom_data or {})
        self._prefixes = prefixes
        self._file_name = f'{self._path.name}_0.mcap'
        self._topics: dict[str, _Topic] = {}
        self._schema_ids: dict[str, int] = {}
        self._received = 0
        try:
            self._path.mkdir(parents=True)
            stream = open(self._path / self._file_name, 'wb', buffering=0)
        except FileExistsError:
            raise BagError(f'{self._path}: exists already; a bag is never overwritten') from None
        except OSError as exc:
            raise BagError(f'{self._path}: cannot create the bag: {exc.strerror}') from None
        try:
            self._mcap: McapFileWriter | None = McapFileWriter(
                stream, profile='ros2', library=LIBRARY, chunk_size=chunk_size,
                chunk_duration_ns=None if chunk_duration is None
                else round(chunk_duration * 1e9))
            initial = self._metadata()
            self._write_record(initial)
            self._write_file(initial)
        except OSError as exc:
            stream.close()
            raise BagError(f'{self._path}: cannot create the bag: {exc.strerror}') from None

    @property
    def path(self) -> Path:
        """The bag directory."""
        return self._path

    @property
    def message_count(self) -> int:
        """Messages in the file's written chunks (the open chunk not counted)."""
        return self._mcap.span[0] if self._mcap is not None else self._closed_count

    def add_topic(self, name: str, type_name: str, *,
                  offered_qos_profiles: Sequence[Mapping[str, Any]],
                  type_hash: str | None = None, serialization_format: str = 'cdr',
                  definition: str | None = None) -> None:
        """Add a topic; its schema is the type's full .msg definition text.

        Parameters
        ----------
        name : str
            Topic name, e.g. ``/joint_states``.
        type_name : str
            Message type, e.g. ``sensor_msgs/msg/JointState``.
        offered_qos_profiles : sequence of Mapping
            One profile per publisher, see :func:`pms_ident.bag.metadata.make_qos_profile`.
        type_hash : str, optional
            Type description hash (``RIHS01_...``) as the publishers report it ('' for
            none); read from the type's ``share/<pkg>/msg/<Type>.json`` if omitted.
        serialization_format : str
            Message encoding.
        definition : str, optional
            The schema text (``ros2msg``); read from the installed interface files if
            omitted.

        Raises
        ------
        BagError
            The topic exists, a QoS profile is invalid, or the definition or hash of the
            type is not found.
        """
        mcap = self._open_mcap()
        if name in self._topics:
            raise BagError(f'{self._path}: topic {name} was added already')
        profiles = tuple(check_qos_profile(profile) for profile in offered_qos_profiles)
        digest = (type_hash if type_hash is not None
                  else definitions.type_hash(type_name, prefixes=self._prefixes))
        if type_name not in self._schema_ids:
            text = definition or definitions.message_definition(type_name,
                                                                prefixes=self._prefixes)
            self._schema_ids[type_name] = mcap.add_schema(
                name=type_name, encoding='ros2msg', data=text.encode())
        channel_id = mcap.add_channel(
            topic=name, message_encoding=serialization_format,
            schema_id=self._schema_ids[type_name],
            metadata={'offered_qos_profiles': dump_yaml(list(profiles)),
                      'topic_type_hash': digest})
        self._topics[name] = _Topic(channel_id, TopicInfo(
            name=name, type=type_name, message_count=0,
            serialization_format=serialization_format, offered_qos_profiles=profiles,
            type_hash=digest))
        self._write_file_or_fail(self._metadata())

    def write(self, topic: str, serialized: bytes, *, log_time_ns: int, publish_time_ns: int,
              sequence: int = 0) -> None:
        """Write one serialized message.

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        serialized : bytes
            The CDR bytes of the message.
        log_time_ns : int
            Receive time [ns since the epoch] (rosbag2's ``recv_timestamp``).
        publish_time_ns : int
            Source time [ns since the epoch] (``send_timestamp``).
        sequence : int
            MCAP message sequence number (uint32); Jazzy's recorder writes 0.

        Raises
        ------
        BagError
            The topic is unknown, the writer is closed, or a time is not a uint64; or
            writing failed, and the writer closed the bag (the message says what it holds).
        """
        mcap = self._open_mcap()
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f'{self._path}: topic {topic} was not added; call add_topic() first')
        self._received += 1
        try:
            written = mcap.write_message(entry.channel_id, serialized, log_time_ns,
                                         publish_time_ns, sequence)
        except (struct.error, TypeError) as exc:
            self._received -= 1
            raise BagError(f'{self._path}: message on {topic} not written: {exc}') from None
        except OSError as exc:
            raise self._failed(exc) from None
        if written:
            self._write_file_or_fail(self._metadata())

    def flush(self) -> None:
        """Write the open chunk and rewrite metadata.yaml (for a recorder's timer).

        Raises
        ------
        BagError
            The writer is closed, or writing failed and the writer closed the bag.
        """
        mcap = self._open_mcap()
        try:
            mcap.flush()
        except OSError as exc:
            raise self._failed(exc) from None
        self._write_file_or_fail(self._metadata())

    def close(self) -> None:
        """Write the final metadata record, the MCAP summary and metadata.yaml.

        Closing a closed writer does nothing.

        Raises
        ------
        BagError
            Writing failed; the writer closed what it could (the message says what).
        """
        if self._mcap is None:
            return
        try:
            self._mcap.flush()
            final = self._metadata()
            self._write_record(final)
            self._mcap.close()
        except OSError as exc:
            raise self._failed(exc) from None
        self._close_as(final)
        self._write_file_or_fail(final)

    def __enter__(self) -> BagWriter:
        """Return the writer."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Close the bag, also when the block raised: what was written is kept."""
        self.close()

    def _open_mcap(self) -> McapFileWriter:
        if self._mcap is None:
            raise BagError(f'{self._path}: the bag writer is closed')
        return self._mcap

    def _failed(self, error: OSError) -> BagError:
        """Close what is on disk after a failed write; return the error to raise."""
        mcap = self._mcap
        complete = False
        while not complete:
            try:
                final = self._metadata()
                self._write_record(final)
                mcap.close()
                complete = True
            except OSError:
                if not mcap.drop_last_chunk():
                    mcap.abandon()
                    break
        final = self._metadata()
        self._close_as(final)
        try:
            self._write_file(final)
        except OSError:
            complete = False
        state = ('closed as a complete bag' if complete else
                 'left incomplete (run bag-repair on it once there is space)')
        return BagError(
            f'{self._path}: writing failed ({error.strerror or error}): the bag is {state} '
            f'with {final.message_count} of the {self._received} messages received')

    def _close_as(self, final: BagMetadata) -> None:
        self._closed_count = final.message_count
        self._mcap = None

    def _metadata(self) -> BagMetadata:
        if self._mcap is None:
            raise BagError(f'{self._path}: the bag writer is closed')
        counts = self._mcap.channel_counts
        count, start, end = self._mcap.span
        start = start if count else INFINITE_NS
        duration = end - start if count else 0
        topics = tuple(
            dataclasses.replace(entry.info, message_count=counts.get(entry.channel_id, 0))
            for entry in self._topics.values())
        return BagMetadata(
            relative_file_paths=(self._file_name,),
            files=(FileInfo(self._file_name, start, duration, count),),
            topics=topics, starting_time_ns=start, duration_ns=duration,
            message_count=count, custom_data=self._custom_data)

    def _write_record(self, metadata: BagMetadata) -> None:
        self._open_mcap().write_metadata(
            _METADATA_NAME, {'serialized_metadata': metadata.to_record_text()})

    def _write_file_or_fail(self, metadata: BagMetadata) -> None:
        try:
            self._write_file(metadata)
        except OSError as exc:
            if self._mcap is None:
                raise BagError(f'{self._path}: metadata.yaml not written: '
                               f'{exc.strerror or exc}') from None
            raise self._failed(exc) from None

    def _write_file(self, metadata: BagMetadata) -> None:
        """Replace metadata.yaml atomically; a failed write leaves the previous one."""
        partial = self._path / 'metadata.yaml.partial'
        try:
            partial.write_text(metadata.to_file_text())
            os.replace(partial, self._path / 'metadata.yaml')
        except OSError:
            partial.unlink(missing_ok=True)
            raise


def _checked_custom_data(custom_data: Mapping[str, str]) -> dict[str, str]:
    bad = [key for key, value in custom_data.items()
           if not (isinstance(key, str) and isinstance(value, str))]
    if bad:
        raise BagError(f'custom_data must map str to str; bad entries: {bad}')
    return dict(custom_data)
