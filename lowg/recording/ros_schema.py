"""ROS 2 message schemas (``ros2msg``, ``ros2idl``): their definitions by type name through
rosbags' type system, a type's one name, and the mcap decoder factory of ``ros2idl``
messages (rosbags' deserializer: the mcap project's ROS 2 factory reads ``ros2msg`` only).
Read by the bulk CDR decoder (:mod:`.cdr`) and the generic path (:mod:`.generic`) alike.
"""

import functools
from collections.abc import Callable

from mcap.decoder import DecoderFactory
from mcap.records import Schema
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

__all__ = ["Ros2IdlDecoderFactory", "normalise_type", "ros_types"]

_SEPARATOR = "=" * 80 + "\n"


@functools.lru_cache(maxsize=64)
def ros_types(name: str, encoding: str, text: str) -> dict:
    """The message definitions of a ``ros2msg`` or ``ros2idl`` schema, by type name
    (rosbags' Typesdict: name -> (constants, fields)); ValueError if unparsable."""
    try:
        if encoding == "ros2msg":
            return dict(get_types_from_msg(text, name))
        types: dict = {}
        if text.startswith(_SEPARATOR + "IDL: "):
            for part in text.split(_SEPARATOR)[1:]:
                types.update(get_types_from_idl(part.split("\n", 1)[1]))
        else:
            types.update(get_types_from_idl(text))
        return types
    except Exception as exc:  # rosbags raises its own TypesysError, or others on odd text
        raise ValueError(f"its {encoding} schema cannot be parsed ({exc})") from None


def normalise_type(name: str) -> str:
    """pkg/Type and pkg/msg/Type name the same ROS 2 message type."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


class Ros2IdlDecoderFactory(DecoderFactory):
    """mcap decoder factory for CDR messages with ``ros2idl`` schemas, through rosbags."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        if message_encoding != "cdr" or schema is None or schema.encoding != "ros2idl":
            return None
        return _rosbags_decoder(schema.name, schema.encoding, schema.data.decode())


@functools.lru_cache(maxsize=64)
def _rosbags_decoder(name: str, encoding: str, text: str) -> Callable[[bytes], object]:
    store = get_typestore(Stores.EMPTY)
    store.register(ros_types(name, encoding, text))
    typename = normalise_type(name)
    return lambda data: store.deserialize_cdr(data, typename)
