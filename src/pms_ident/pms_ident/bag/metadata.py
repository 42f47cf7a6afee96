"""rosbag2 bag metadata (``metadata.yaml`` version 9) and offered QoS profiles.

The text is emitted the way rosbag2 Jazzy's yaml-cpp writer does it (``rosbag2_storage``
``yaml.hpp`` and ``qos.cpp``): block style, two-space indentation, fields in the order of
``convert<BagMetadata>::encode``, an empty list as ``[]`` on its own line, an empty map as
``~``, no trailing newline. The same text without the ``rosbag2_bagfile_information`` root
goes into the MCAP ``rosbag2`` metadata record, and a profile list on its own is the
``offered_qos_profiles`` channel metadata.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import parse_qos

from pms_ident.errors import BagError

__all__ = [
    'METADATA_VERSION', 'INFINITE_NS', 'QOS_KEYS', 'TopicInfo', 'FileInfo', 'BagMetadata',
    'make_qos_profile', 'check_qos_profile', 'dump_yaml', 'read_metadata_file',
    'parse_metadata', 'qos_profiles_from_bag', 'qos_profile_dict',
]

#: The metadata.yaml version Jazzy writes.
METADATA_VERSION = 9
#: rmw's infinite duration (RMW_DURATION_INFINITE) [ns].
INFINITE_NS = 2**63 - 1
#: Keys of one offered QoS profile, in rosbag2's order.
QOS_KEYS = (
    'history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
    'liveliness_lease_duration', 'avoid_ros_namespace_conventions',
)
_POLICIES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': (
        'system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': (
        'system_default', 'automatic', 'manual_by_topic', 'unknown', 'best_available'),
}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_PLAIN = re.compile(r'[A-Za-z0-9_./][A-Za-z0-9_./-]*')
_ESCAPES = {'"': '\\"', '\\': '\\\\', '\n': '\\n', '\t': '\\t', '\r': '\\r'}
_ROOT = 'rosbag2_bagfile_information'


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    Parameters
    ----------
    name : str
        Topic name, e.g. ``/joint_states``.
    type : str
        Message type, e.g. ``sensor_msgs/msg/JointState``.
    message_count : int
        Number of messages on the topic.
    serialization_format : str
        Message encoding, ``cdr`` for ROS 2.
    offered_qos_profiles : tuple of dict
        The publishers' offered QoS profiles, as :func:`make_qos_profile` returns them.
    type_hash : str
        Type description hash (``RIHS01_...``), empty if the bag does not record it.
    definition : str
        Message definition text (``ros2msg``: the .msg with its dependencies), empty if the
        bag does not record it.
    """

    name: str
    type: str
    message_count: int
    serialization_format: str = 'cdr'
    offered_qos_profiles: tuple[dict[str, Any], ...] = ()
    type_hash: str = ''
    definition: str = ''

    def to_node(self) -> dict[str, Any]:
        """Return the ``topics_with_message_count`` entry of this topic."""
        return {
            'topic_metadata': {
                'name': self.name,
                'type': self.type,
                'serialization_format': self.serialization_format,
                'offered_qos_profiles': list(self.offered_qos_profiles),
                'type_description_hash': self.type_hash,
            },
            'message_count': self.message_count,
        }


@dataclasses.dataclass(frozen=True)
class FileInfo:
    """Per-file entry of ``metadata.yaml``.

    Parameters
    ----------
    path : str
        File name relative to the bag directory.
    starting_time_ns : int
        Log time of the file's first message [ns since the epoch]; ``INFINITE_NS`` when the
        file has no message.
    duration_ns : int
        Last minus first log time [ns].
    message_count : int
        Number of messages in the file.
    """

    path: str
    starting_time_ns: int = INFINITE_NS
    duration_ns: int = 0
    message_count: int = 0

    def to_node(self) -> dict[str, Any]:
        """Return the ``files`` entry of this file."""
        return {
            'path': self.path,
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'duration': {'nanoseconds': self.duration_ns},
            'message_count': self.message_count,
        }


@dataclasses.dataclass(frozen=True)
class BagMetadata:
    """The ``rosbag2_bagfile_information`` of a bag.

    Parameters
    ----------
    relative_file_paths : tuple of str
        Storage files relative to the bag directory.
    files : tuple of FileInfo
        Per-file information.
    topics : tuple of TopicInfo
        Topics with their message counts.
    storage_identifier : str
        Storage plugin, ``mcap`` or ``sqlite3``.
    starting_time_ns : int
        Log time of the first message [ns since the epoch]; ``INFINITE_NS`` if none.
    duration_ns : int
        Last minus first log time [ns].
    message_count : int
        Number of messages in the bag.
    compression_format : str
        ``zstd`` or empty.
    compression_mode : str
        ``FILE``, ``MESSAGE`` or empty.
    custom_data : dict
        Free string-to-string map (e.g. the experiment program as YAML text).
    ros_distro : str
        ROS distribution that wrote the bag.
    version : int
        metadata.yaml version.
    """

    relative_file_paths: tuple[str, ...]
    files: tuple[FileInfo, ...]
    topics: tuple[TopicInfo, ...] = ()
    storage_identifier: str = 'mcap'
    starting_time_ns: int = INFINITE_NS
    duration_ns: int = 0
    message_count: int = 0
    compression_format: str = ''
    compression_mode: str = ''
    custom_data: Mapping[str, str] = dataclasses.field(default_factory=dict)
    ros_distro: str = 'jazzy'
    version: int = METADATA_VERSION

    def to_node(self) -> dict[str, Any]:
        """Return the metadata as a mapping in rosbag2's field order."""
        return {
            'version': self.version,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [topic.to_node() for topic in self.topics],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': [file.to_node() for file in self.files],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }

    def to_record_text(self) -> str:
        """Return the ``serialized_metadata`` text of the MCAP ``rosbag2`` metadata record."""
        return dump_yaml(self.to_node())

    def to_file_text(self) -> str:
        """Return the text of ``metadata.yaml``."""
        return dump_yaml({_ROOT: self.to_node()})


def make_qos_profile(
    *,
    history: str = 'unknown',
    depth: int = 0,
    reliability: str = 'reliable',
    durability: str = 'volatile',
    deadline_ns: int = INFINITE_NS,
    lifespan_ns: int = INFINITE_NS,
    liveliness: str = 'automatic',
    liveliness_lease_duration_ns: int = INFINITE_NS,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """Build one offered QoS profile as rosbag2 records it.

    The defaults are what a default rclpy publisher offers as seen through
    ``get_publishers_info_by_topic`` (history is not visible to subscribers, hence
    ``unknown`` and depth 0). A recorder converts an rclpy ``QoSProfile`` ``p`` with
    ``history=p.history.name.lower()``, ``deadline_ns=p.deadline.nanoseconds`` etc.

    Parameters
    ----------
    history, reliability, durability, liveliness : str
        Policy names as rmw spells them (``keep_last``, ``best_effort``,
        ``transient_local``, ``manual_by_topic``, ``system_default``, ``unknown``, ...).
    depth : int
        History depth [messages].
    deadline_ns, lifespan_ns, liveliness_lease_duration_ns : int
        Durations [ns]; ``INFINITE_NS`` for infinite.
    avoid_ros_namespace_conventions : bool
        The rmw flag of the same name.

    Returns
    -------
    dict
        The profile with the keys of ``QOS_KEYS``; durations as ``{'sec': s, 'nsec': ns}``.

    Examples
    --------
    >>> make_qos_profile(reliability='best_effort')['reliability']
    'best_effort'
    """
    return check_qos_profile({
        'history': history,
        'depth': depth,
        'reliability': reliability,
        'durability': durability,
        'deadline': _duration(deadline_ns),
        'lifespan': _duration(lifespan_ns),
        'liveliness': liveliness,
        'liveliness_lease_duration': _duration(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': avoid_ros_namespace_conventions,
    })


def check_qos_profile(profile: Mapping[str, Any]) -> dict[str, Any]:
    """Validate one offered QoS profile and return it in rosbag2's key order.

    Parameters
    ----------
    profile : Mapping
        A profile with exactly the keys of ``QOS_KEYS`` (see :func:`make_qos_profile`).

    Returns
    -------
    dict
        A copy in key order.

    Raises
    ------
    BagError
        A key is missing or unknown, or a value is invalid; the message names it.
    """
    if not isinstance(profile, Mapping):
        raise BagError(f'a QoS profile must be a mapping (see make_qos_profile()), got '
                       f'{type(profile).__name__}')
    if set(profile) != set(QOS_KEYS):
        raise BagError(
            f'QoS profile keys {sorted(profile)} differ from {list(QOS_KEYS)}; '
            'build profiles with make_qos_profile()')
    for key, names in _POLICIES.items():
        if profile[key] not in names:
            raise BagError(f'QoS {key} {profile[key]!r} is not one of {names}')
    for key in _DURATIONS:
        value = profile[key]
        if not (isinstance(value, Mapping) and set(value) == {'sec', 'nsec'}):
            raise BagError(f'QoS {key} must be {{sec: ..., nsec: ...}}, got {value!r}')
    if not isinstance(profile['depth'], int) or profile['depth'] < 0:
        raise BagError(f'QoS depth must be a non-negative int, got {profile["depth"]!r}')
    return {key: _copy(profile[key]) for key in QOS_KEYS}


def qos_profiles_from_bag(profiles: str | Sequence[Mapping[str, Any]]) -> tuple[dict, ...]:
    """Normalise offered QoS profiles of any metadata version to the v9 form.

    Parameters
    ----------
    profiles : str or sequence of mapping
        A YAML list (v9, channel metadata), a YAML string with integer enums (v4-v8), or
        an empty string.

    Returns
    -------
    tuple of dict
        Profiles as :func:`make_qos_profile` returns them.

    Raises
    ------
    BagError
        The text is not a list of QoS profiles.
    """
    try:
        parsed = parse_qos(profiles)
    except (ReaderError, KeyError, TypeError) as exc:
        raise BagError(f'offered_qos_profiles cannot be read: {exc!r}') from None
    return tuple(qos_profile_dict(qos) for qos in parsed)


def qos_profile_dict(qos: Qos) -> dict[str, Any]:
    """Convert a :class:`rosbags.interfaces.Qos` to the form of :func:`make_qos_profile`.

    Parameters
    ----------
    qos : rosbags.interfaces.Qos
        A profile as rosbags parses it.

    Returns
    -------
    dict
        The profile with rmw policy names.
    """
    return {
        'history': qos.history.name.lower(),
        'depth': qos.depth,
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': qos.deadline._asdict(),
        'lifespan': qos.lifespan._asdict(),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': qos.liveliness_lease_duration._asdict(),
        'avoid_ros_namespace_conventions': qos.avoid_ros_namespace_conventions,
    }


def dump_yaml(node: Mapping[str, Any] | Sequence[Any]) -> str:
    """Emit a mapping or list in yaml-cpp's block style, without a trailing newline.

    Parameters
    ----------
    node : Mapping or Sequence
        Nested dicts, lists, str, int, bool and None.

    Returns
    -------
    str
        The YAML text.

    Examples
    --------
    >>> print(dump_yaml({'files': [{'path': 'a_0.mcap', 'message_count': 2}], 'x': None}))
    files:
      - path: a_0.mcap
        message_count: 2
    x: ~
    """
    if not node:
        return '{}' if isinstance(node, Mapping) else '[]'
    return '\n'.join(_lines(node, 0))


def read_metadata_file(path: Path) -> BagMetadata:
    """Read a bag's ``metadata.yaml`` (versions 4 to 9).

    Parameters
    ----------
    path : Path
        The metadata.yaml file.

    Returns
    -------
    BagMetadata
        Its content; topics carry the message counts written in the file.

    Raises
    ------
    BagError
        The file cannot be read, is not UTF-8 text, is not YAML, or lacks a field; the
        message names the file.
    """
    try:
        text = path.read_bytes().decode()
    except OSError as exc:
        raise BagError(f'{path}: cannot read metadata: {exc.strerror}') from None
    except UnicodeDecodeError as exc:
        raise BagError(f'{path}: not UTF-8 text (byte {exc.start} is '
                       f'{exc.object[exc.start:exc.start + 1]!r}); not rosbag2 metadata') from None
    return parse_metadata(text, root=_ROOT, source=str(path))


def parse_metadata(text: str, *, root: str | None = None, source: str) -> BagMetadata:
    """Parse rosbag2 metadata YAML (metadata.yaml, or an MCAP ``rosbag2`` record).

    Parameters
    ----------
    text : str
        The YAML text.
    root : str, optional
        The key the metadata is under (``rosbag2_bagfile_information`` in metadata.yaml).
    source : str
        Where the text comes from, for error messages.

    Returns
    -------
    BagMetadata
        The content.

    Raises
    ------
    BagError
        The text is not YAML or lacks a field.
    """
    try:
        info = yaml.safe_load(text)
        if root is not None:
            info = info[root]
        metadata = BagMetadata(
            relative_file_paths=tuple(Path(p).name for p in info['relative_file_paths']),
            files=tuple(_file_info(entry) for entry in info.get('files', ())),
            topics=tuple(_topic_info(entry) for entry in info['topics_with_message_count']),
            storage_identifier=info['storage_identifier'],
            starting_time_ns=info['starting_time']['nanoseconds_since_epoch'],
            duration_ns=info['duration']['nanoseconds'],
            message_count=info['message_count'],
            compression_format=info.get('compression_format') or '',
            compression_mode=info.get('compression_mode') or '',
            custom_data={str(k): str(v) for k, v in (info.get('custom_data') or {}).items()},
            ros_distro=info.get('ros_distro') or '',
            version=info['version'],
        )
        bad = [name for name, value in _integers(metadata) if not isinstance(value, int)]
        if bad:
            raise BagError(f'{source}: not rosbag2 metadata ({", ".join(bad)} not an integer)')
        return metadata
    except yaml.YAMLError as exc:
        raise BagError(f'{source}: metadata is not YAML: {_one_line(exc)}') from None
    except (KeyError, TypeError, AttributeError) as exc:
        raise BagError(f'{source}: not rosbag2 metadata (missing or bad {exc})') from None


def _integers(metadata: BagMetadata) -> Iterator[tuple[str, Any]]:
    """Yield the integer fields of the metadata, named as in the YAML."""
    yield 'version', metadata.version
    yield 'starting_time', metadata.starting_time_ns
    yield 'duration', metadata.duration_ns
    yield 'message_count', metadata.message_count
    for file in metadata.files:
        yield f'files {file.path} starting_time', file.starting_time_ns
        yield f'files {file.path} duration', file.duration_ns
        yield f'files {file.path} message_count', file.message_count
    for topic in metadata.topics:
        yield f'{topic.name} message_count', topic.message_count


def _topic_info(entry: Mapping[str, Any]) -> TopicInfo:
    meta = entry['topic_metadata']
    return TopicInfo(
        name=meta['name'],
        type=meta['type'],
        message_count=entry['message_count'],
        serialization_format=meta['serialization_format'],
        offered_qos_profiles=qos_profiles_from_bag(meta.get('offered_qos_profiles', '')),
        type_hash=meta.get('type_description_hash', ''),
    )


def _file_info(entry: Mapping[str, Any]) -> FileInfo:
    return FileInfo(
        path=entry['path'],
        starting_time_ns=entry['starting_time']['nanoseconds_since_epoch'],
        duration_ns=entry['duration']['nanoseconds'],
        message_count=entry['message_count'],
    )


def _duration(nanoseconds: int) -> dict[str, int]:
    if not isinstance(nanoseconds, int) or nanoseconds < 0:
        raise BagError(f'QoS duration must be a non-negative int [ns], got {nanoseconds!r}')
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def _copy(value: Any) -> Any:
    return dict(value) if isinstance(value, Mapping) else value


def _lines(node: Any, indent: int) -> Iterator[str]:
    pad = ' ' * indent
    if isinstance(node, Mapping):
        for key, value in node.items():
            if isinstance(value, (Mapping, list)) and value:
                yield f'{pad}{key}:'
                yield from _lines(value, indent + 2)
            elif isinstance(value, list):
                yield f'{pad}{key}:'
                yield f'{pad}  []'
            else:
                yield f'{pad}{key}: {_scalar(value)}'
        return
    for item in node:
        if isinstance(item, Mapping):
            first, *rest = _lines(item, indent + 2)
            yield f'{pad}- {first[indent + 2:]}'
            yield from rest
        else:
            yield f'{pad}- {_scalar(item)}'


def _scalar(value: Any) -> str:
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if _PLAIN.fullmatch(text) and yaml.safe_load(text) == text:
        return text
    return _double_quoted(text)


def _double_quoted(text: str) -> str:
    chars = (
        _ESCAPES.get(ch) or (ch if ch.isprintable() else _escape_code(ord(ch)))
        for ch in text
    )
    return '"' + ''.join(chars) + '"'


def _escape_code(code: int) -> str:
    return f'\\u{code:04x}' if code < 0x10000 else f'\\U{code:08x}'


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split())
