"""Repair a bag whose recording did not end cleanly: ``bag-repair`` (ROS-free core).

A recorder killed with SIGKILL, or stopped by a crash or a power cut, leaves an MCAP file
without summary, footer and end magic, possibly with a torn last chunk, and a
``metadata.yaml`` whose counts lag behind (or none). rosbags, mcap's seeking reader and
``ros2 bag info`` refuse such a bag. :func:`repair_bag` reads it with the project's own
recovery (:class:`pms_ident.bag.reader.BagReader`: every message of every complete chunk)
and writes those messages, with their topics, schemas, QoS profiles, type hashes, log and
publish times and the bag's custom data, into a complete bag with
:class:`pms_ident.bag.writer.BagWriter`.

The repair is in place, and nothing is deleted: the bag directory keeps its name, its
storage files and ``metadata.yaml`` are renamed to ``*.orig`` (a repair that finds one
refuses to run), and the repaired bag is one file ``NAME_0.mcap`` with a new
``metadata.yaml``. It is written first into ``NAME/.repair/`` and moved in only when
complete; a repair that fails (a full disk, say) removes that copy and leaves the bag as it
was. A bag that is complete and whose ``metadata.yaml`` agrees with its files is left
alone.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path

from pms_ident.bag.metadata import read_metadata_file
from pms_ident.bag.reader import BagInfo, BagReader
from pms_ident.bag.writer import BagWriter
from pms_ident.errors import BagError, BagRecoveryWarning

__all__ = ['BACKUP_SUFFIX', 'RepairResult', 'repair_bag']

#: Appended to the name of every original file a repair replaces.
BACKUP_SUFFIX = '.orig'
_METADATA = 'metadata.yaml'
_WORK = '.repair'


@dataclasses.dataclass(frozen=True)
class RepairResult:
    """What :func:`repair_bag` did.

    Parameters
    ----------
    path : Path
        The bag directory.
    repaired : bool
        False if the bag was complete already (nothing was changed).
    info : BagInfo
        The bag as it reads now.
    backups : tuple of Path
        The original files, renamed with ``BACKUP_SUFFIX``.
    """

    path: Path
    repaired: bool
    info: BagInfo
    backups: tuple[Path, ...] = ()


def repair_bag(path: str | os.PathLike, *,
               prefixes: Sequence[Path] | None = None) -> RepairResult:
    """Make a bag that was not closed cleanly readable by every rosbag2 reader, in place.

    Parameters
    ----------
    path : str or os.PathLike
        A bag directory with MCAP storage.
    prefixes : sequence of Path, optional
        Ament prefixes to find a message definition in, for a topic the bag lists
        without one (see :class:`~pms_ident.bag.writer.BagWriter`).

    Returns
    -------
    RepairResult
        The repaired bag and the backups of its original files.

    Raises
    ------
    BagError
        The path is not an MCAP bag directory, cannot be read at all, a backup or an
        interrupted repair's ``.repair`` directory exists, or writing the repaired copy
        failed (the bag is then unchanged).

    Examples
    --------
    >>> result = repair_bag('recordings/killed')                   # doctest: +SKIP
    >>> result.info.message_count, [p.name for p in result.backups]  # doctest: +SKIP
    (9825, ['killed_0.mcap.orig', 'metadata.yaml.orig'])
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f'{path}: not a bag directory (bag-repair works on the directory)')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', BagRecoveryWarning)
        reader = BagReader(path)
    with reader:
        info = reader.info
        if info.storage_identifier != 'mcap':
            raise BagError(f'{path}: {info.storage_identifier} storage; bag-repair repairs '
                           'MCAP bags')
        if info.complete and _metadata_agrees(path, info):
            return RepairResult(path, False, info)
        originals = [*info.files, *([path / _METADATA] if (path / _METADATA).exists() else [])]
        backups = [file.with_name(file.name + BACKUP_SUFFIX) for file in originals]
        if existing := [backup.name for backup in backups if backup.exists()]:
            raise BagError(f'{path}: {existing} exist already: a backup is never overwritten; '
                           'move them away first')
        work = path / _WORK
        if work.exists():
            raise BagError(f'{work}: exists (an interrupted repair?); remove it and retry')
        try:
            repaired = _rewrite(reader, work / path.name, prefixes)
        except BagError:
            shutil.rmtree(work, ignore_errors=True)
            raise
    for original, backup in zip(originals, backups):
        os.rename(original, backup)
    for name in (repaired.name, _METADATA):
        os.rename(work / path.name / name, path / name)
    shutil.rmtree(work)
    with BagReader(path) as bag:
        return RepairResult(path, True, bag.info, tuple(backups))


def _metadata_agrees(path: Path, info: BagInfo) -> bool:
    """Return whether metadata.yaml exists and counts what the storage files hold."""
    if not (path / _METADATA).is_file():
        return False
    metadata = read_metadata_file(path / _METADATA)
    counts = {topic.name: topic.message_count for topic in metadata.topics}
    return (metadata.message_count == info.message_count
            and all(counts.get(t.name) == t.message_count for t in info.topics))


def _rewrite(reader: BagReader, target: Path, prefixes: Sequence[Path] | None) -> Path:
    """Write every message ``reader`` yields into a new bag at ``target``; return its file."""
    info = reader.info
    with BagWriter(target, custom_data=info.custom_data, prefixes=prefixes) as bag:
        for topic in info.topics:
            bag.add_topic(topic.name, topic.type,
                          offered_qos_profiles=topic.offered_qos_profiles,
                          type_hash=topic.type_hash,
                          serialization_format=topic.serialization_format,
                          definition=topic.definition or None)
        for message in reader.messages():
            bag.write(message.topic, message.data, log_time_ns=message.log_time_ns,
                      publish_time_ns=message.publish_time_ns)
    return target / f'{target.name}_0.mcap'
