"""Decode serialized (CDR) messages of any type with rosbags' type system."""

from __future__ import annotations

import functools

from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from pms_ident.errors import BagError

__all__ = ['decode']


def decode(type_name: str, payload: bytes, *, definition: str = '') -> object:
    """Decode one CDR message.

    Parameters
    ----------
    type_name : str
        Message type, e.g. ``std_msgs/msg/Float64``.
    payload : bytes
        The serialized message, with its 4-byte encapsulation header.
    definition : str, optional
        The type's ``ros2msg`` definition text (``TopicInfo.definition``), used to learn a
        type that ROS 2 Jazzy's standard interfaces do not contain.

    Returns
    -------
    object
        A rosbags message object with the type's fields as attributes.

    Raises
    ------
    BagError
        The type is unknown and no definition is given, or the payload does not decode.

    Examples
    --------
    >>> decode('std_msgs/msg/Float64', bytes.fromhex('00010000' '000000000000f83f')).data
    1.5
    """
    store = _typestore()
    try:
        if type_name not in store.types:
            if not definition:
                raise BagError(f'unknown message type {type_name}; pass its definition=')
            store.register(get_types_from_msg(definition, type_name))
        return store.deserialize_cdr(payload, type_name)
    except (SerdeError, TypesysError, KeyError) as exc:
        raise BagError(f'cannot decode a {type_name} message: {exc}') from None


@functools.cache
def _typestore() -> Typestore:
    """Return the Jazzy typestore, extended by the definitions decode() was given."""
    return get_typestore(Stores.ROS2_JAZZY)
