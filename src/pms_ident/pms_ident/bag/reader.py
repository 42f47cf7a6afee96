"""Read rosbag2 bags: ours, and those Jazzy's ``ros2 bag record`` writes.

Supported: MCAP storage (plain, and with ``zstd`` ``FILE`` compression: ``*.mcap.zstd``),
sqlite3 storage (through rosbags), a bag directory or a single storage file, split bags.

A bag whose writer was killed is read as far as it is complete: a directory without
``metadata.yaml`` is read from the storage files it holds, and an MCAP file without a
summary is scanned; every message of every complete chunk is returned. Each such repair is
reported with a :class:`~pms_ident.errors.BagRecoveryWarning`, and ``BagInfo.complete`` is
False when messages may be missing. Whatever is wrong with a path is raised as a
:class:`~pms_ident.errors.BagError` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import operator
import os
import re
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType

import numpy as np

from pms_ident.bag.metadata import BagMetadata, TopicInfo, parse_metadata, read_metadata_file
from pms_ident.bag.storage import BagMessage, McapStorage, Span, Sqlite3Storage, open_storage
from pms_ident.errors import BagError, BagRecoveryWarning

__all__ = ['BagInfo', 'BagMessage', 'BagReader']

_SPLIT_INDEX = re.compile(r'_(\d+)\.(?:mcap|db3)')


@dataclasses.dataclass(frozen=True)
class BagInfo:
    """Summary of a bag, as ``ros2 bag info`` prints it.

    Parameters
    ----------
    path : Path
        The bag directory or file.
    files : tuple of Path
        Its storage files.
    size_bytes : int
        Total size of the storage files on disk [bytes].
    storage_identifier : str
        ``mcap`` or ``sqlite3``.
    ros_distro : str
        ROS distribution that wrote the bag ('' if unknown).
    start_ns, end_ns : int
        First and last log time [ns since the epoch]; 0 without messages.
    message_count : int
        Number of messages.
    topics : tuple of TopicInfo
        Topics with counts, type, QoS, hash and definition.
    compression_format, compression_mode : str
        rosbag2 compression (``zstd``, ``FILE``) or empty.
    custom_data : Mapping of str to str
        The bag's custom data.
    complete : bool
        False if a storage file was not closed cleanly (messages may be missing).
    """

    path: Path
    files: tuple[Path, ...]
    size_bytes: int
    storage_identifier: str
    ros_distro: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: tuple[TopicInfo, ...]
    compression_format: str = ''
    compression_mode: str = ''
    custom_data: Mapping[str, str] = dataclasses.field(default_factory=dict)
    complete: bool = True

    @property
    def duration_ns(self) -> int:
        """Last minus first log time [ns]."""
        return self.end_ns - self.start_ns


@dataclasses.dataclass(frozen=True)
class _Layout:
    storage_identifier: str
    files: tuple[Path, ...]
    storages: tuple[Path, ...]
    metadata: BagMetadata | None


class BagReader:
    """Open a bag for reading.

    Parameters
    ----------
    path : str or os.PathLike
        A bag directory, or a ``.mcap``, ``.mcap.zstd`` or ``.db3`` file.

    Raises
    ------
    BagError
        The path is missing, empty, not a bag, or cannot be read.

    Warns
    -----
    BagRecoveryWarning
        The bag was not closed cleanly and is read as far as it is complete.

    Examples
    --------
    >>> with BagReader('run1') as bag:                              # doctest: +SKIP
    ...     for topic, data, log_time_ns, publish_time_ns in bag.messages():
    ...         ...
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self._path = Path(path)
        layout = _layout(self._path)
        self._storages: list[McapStorage | Sqlite3Storage] = []
        try:
            for storage_path in layout.storages:
                self._storages.append(open_storage(storage_path, layout.storage_identifier))
            self._info = self._summarise(layout)
        except BagError:
            self.close()
            raise
        for storage in self._storages:
            if not storage.complete:
                warnings.warn(
                    f'{storage.path}: not closed cleanly (no MCAP summary); recovered '
                    f'{storage.span.count} messages from its complete chunks',
                    BagRecoveryWarning, stacklevel=2)

    @property
    def info(self) -> BagInfo:
        """The bag's summary."""
        return self._info

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """The bag's topics by name."""
        return {topic.name: topic for topic in self._info.topics}

    def messages(self, *, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Iterate over messages in log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Topics to read; all if omitted.

        Returns
        -------
        iterator of BagMessage
            ``(topic, data, log_time_ns, publish_time_ns)`` tuples; ``data`` is the
            serialized (CDR) message.

        Raises
        ------
        BagError
            A selected topic is not in the bag.
        """
        selected = None if topics is None else frozenset(topics)
        if selected is not None and (unknown := selected - set(self.topics)):
            raise BagError(f'{self._path}: no topic {sorted(unknown)} in the bag; '
                           f'it has {sorted(self.topics)}')
        streams = [storage.messages(selected) for storage in self._storages]
        if len(streams) == 1:
            return streams[0]
        return heapq.merge(*streams, key=operator.attrgetter('log_time_ns'))

    def payload_columns(self, topic: str,
                        columns: Callable[[np.ndarray], dict[str, np.ndarray] | None]
                        ) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        """Return (log times [ns], columns) of a topic read in bulk, in log-time order.

        Each chunk's messages of the topic (:meth:`McapStorage.payload_chunks`) are given
        to ``columns`` as payload rows (a 2-D uint8 array, one row per message), which
        returns them as 1-D arrays by name, or None when it cannot; the chunks' arrays are
        joined.

        Returns
        -------
        tuple or None
            None -- read the topic message by message instead -- when a storage cannot
            be read in bulk (no MCAP summary, sqlite3), the topic has no message, a
            chunk's messages differ in size, or ``columns`` returned None.
        """
        times, parts = [], []
        for storage in self._storages:
            chunks = getattr(storage, 'payload_chunks', lambda _topic: None)(topic)
            if chunks is None:
                return None
            for chunk in chunks:
                part = None if chunk is None else columns(chunk[1])
                if part is None:
                    return None
                times.append(chunk[0])
                parts.append(part)
        if not parts:
            return None
        log_time_ns = np.concatenate(times)
        joined = {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}
        if not bool((log_time_ns[1:] >= log_time_ns[:-1]).all()):  # split bags overlap
            order = np.argsort(log_time_ns, kind='stable')
            log_time_ns = log_time_ns[order]
            joined = {name: column[order] for name, column in joined.items()}
        return log_time_ns, joined

    def close(self) -> None:
        """Close the storage files."""
        for storage in self._storages:
            storage.close()
        self._storages = []

    def __enter__(self) -> BagReader:
        """Return the reader."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Close the reader."""
        self.close()

    def _summarise(self, layout: _Layout) -> BagInfo:
        metadata = layout.metadata or self._record_metadata()
        span = functools.reduce(Span.merge, (s.span for s in self._storages), Span())
        return BagInfo(
            path=self._path,
            files=layout.files,
            size_bytes=sum(path.stat().st_size for path in layout.files),
            storage_identifier=layout.storage_identifier,
            ros_distro=metadata.ros_distro if metadata else '',
            start_ns=span.start_ns,
            end_ns=span.end_ns,
            message_count=span.count,
            topics=self._merged_topics(layout.metadata),
            compression_format=metadata.compression_format if metadata else '',
            compression_mode=metadata.compression_mode if metadata else '',
            custom_data=dict(metadata.custom_data) if metadata else {},
            complete=all(storage.complete for storage in self._storages),
        )

    def _record_metadata(self) -> BagMetadata | None:
        """Return the metadata of the last MCAP ``rosbag2`` record, if any."""
        texts = [storage.rosbag2_metadata for storage in self._storages]
        if not any(texts):
            return None
        return parse_metadata([text for text in texts if text][-1],
                              source=f'{self._path} (rosbag2 metadata record)')

    def _merged_topics(self, metadata: BagMetadata | None) -> tuple[TopicInfo, ...]:
        merged: dict[str, TopicInfo] = {}
        for storage in self._storages:
            for name, topic in storage.topics.items():
                if name in merged:
                    count = merged[name].message_count + topic.message_count
                    topic = dataclasses.replace(merged[name], message_count=count)
                merged[name] = topic
        for topic in metadata.topics if metadata else ():
            merged.setdefault(topic.name, dataclasses.replace(topic, message_count=0))
        return tuple(merged.values())


def _layout(path: Path) -> _Layout:
    if path.is_dir():
        return _directory_layout(path)
    if path.is_file():
        storage = _storage_of(path)
        if storage is None:
            raise BagError(f'{path}: not a bag (expected a bag directory or a .mcap, '
                           '.mcap.zstd or .db3 file)')
        return _Layout(storage, (path,), (path,), None)
    raise BagError(f'{path}: no such file or directory')


def _directory_layout(path: Path) -> _Layout:
    metadata_file = path / 'metadata.yaml'
    if metadata_file.is_file():
        metadata = read_metadata_file(metadata_file)
        files = tuple(path / name for name in metadata.relative_file_paths)
        if missing := [file.name for file in files if not file.is_file()]:
            raise BagError(f'{path}: storage files {missing} listed in metadata.yaml are missing')
        storages = (path,) if metadata.storage_identifier == 'sqlite3' else files
        return _Layout(metadata.storage_identifier, files, storages, metadata)
    files = tuple(sorted((p for p in path.iterdir() if _storage_of(p)), key=_split_order))
    kinds = {_storage_of(file) for file in files}
    if len(kinds) != 1:
        raise BagError(f'{path}: not a bag (no metadata.yaml, and no .mcap or .db3 files'
                       f'{" of one kind" if files else ""})')
    warnings.warn(f'{path}: no metadata.yaml (recording not closed?); reading '
                  f'{[file.name for file in files]}', BagRecoveryWarning, stacklevel=4)
    return _Layout(kinds.pop(), files, files, None)


def _storage_of(path: Path) -> str | None:
    if path.name.endswith(('.mcap', '.mcap.zstd')):
        return 'mcap'
    if path.name.endswith('.db3'):
        return 'sqlite3'
    return None


def _split_order(path: Path) -> tuple[int, str]:
    match = _SPLIT_INDEX.search(path.name)
    return (int(match.group(1)) if match else -1, path.name)
