r"""Message definitions and type hashes from the installed interface packages.

rosbag2's MCAP plugin stores, as the ``ros2msg`` schema of a type, the type's .msg text
followed by every dependency, depth first in sorted order, each once, as ::

    \n================================================================================\n
    MSG: std_msgs/Header\n<text of Header.msg>

(``rosbag2_storage_mcap`` ``message_definition_cache.cpp``). The .msg files and the
``<Type>.json`` files holding the type description hashes are in
``<prefix>/share/<package>/msg/`` of an ament prefix.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from pms_ident.errors import BagError

__all__ = ['default_prefixes', 'message_definition', 'type_hash']

_SEPARATOR = '=' * 80
_TYPE_NAME = re.compile(r'([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)')
# The field-type pattern of message_definition_cache.cpp.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string',
})
_MAX_DEPTH = 50


def default_prefixes() -> tuple[Path, ...]:
    """Return the ament prefixes searched for interface files.

    Returns
    -------
    tuple of Path
        The entries of ``AMENT_PREFIX_PATH``, then ``sys.prefix`` (the venv the rclpy
        wheels are installed in), without duplicates.
    """
    entries = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) + [sys.prefix]
    return tuple(dict.fromkeys(Path(entry) for entry in entries if entry))


def message_definition(type_name: str, *, prefixes: Sequence[Path] | None = None) -> str:
    """Return the full ``ros2msg`` definition text rosbag2 writes for a message type.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``).
    prefixes : sequence of Path, optional
        Ament prefixes to search; :func:`default_prefixes` if omitted.

    Returns
    -------
    str
        The .msg text followed by its dependencies.

    Raises
    ------
    BagError
        A .msg file of the type or of a dependency is not found.
    """
    prefixes = tuple(prefixes or default_prefixes())
    seen: set[str] = set()

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'message definition of {type_name} nests deeper than {_MAX_DEPTH}')
        text = _find(name, '.msg', prefixes).read_text()
        result = text
        for dependency in _dependencies(text, _split(name)[0]):
            if dependency not in seen:
                seen.add(dependency)
                result += f'\n{_SEPARATOR}\nMSG: {dependency}\n'
                result += append_recursive(dependency, depth - 1)
        return result

    return append_recursive(type_name, _MAX_DEPTH)


def type_hash(type_name: str, *, prefixes: Sequence[Path] | None = None) -> str:
    """Return the type description hash (RIHS01) of a message type.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.
    prefixes : sequence of Path, optional
        Ament prefixes to search; :func:`default_prefixes` if omitted.

    Returns
    -------
    str
        ``RIHS01_`` followed by 64 hex digits, from ``share/pkg/msg/Type.json``.

    Raises
    ------
    BagError
        The .json file is missing or does not list the type.
    """
    path = _find(type_name, '.json', tuple(prefixes or default_prefixes()))
    package, name = _split(type_name)
    full_name = f'{package}/msg/{name}'
    try:
        hashes = json.loads(path.read_text())['type_hashes']
        return next(item['hash_string'] for item in hashes if item['type_name'] == full_name)
    except (ValueError, KeyError, TypeError, StopIteration):
        raise BagError(f'{path} lists no type hash of {full_name}') from None


def _find(type_name: str, suffix: str, prefixes: tuple[Path, ...]) -> Path:
    package, name = _split(type_name)
    for prefix in prefixes:
        path = prefix / 'share' / package / 'msg' / f'{name}{suffix}'
        if path.is_file():
            return path
    raise BagError(
        f'no {package}/msg/{name}{suffix} under {[str(p) for p in prefixes]}; '
        'source the workspace or pass prefixes=')


def _split(type_name: str) -> tuple[str, str]:
    match = _TYPE_NAME.fullmatch(type_name)
    if match is None:
        raise BagError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    return match.group(1), match.group(2)


def _dependencies(text: str, package: str) -> list[str]:
    names = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type not in _PRIMITIVES:
            names.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(names)
