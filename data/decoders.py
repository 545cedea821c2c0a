"""Message decoding, a factory keyed by encoding (the mcap library's ``DecoderFactory``).

* ``cdr`` messages with ``ros2msg`` schemas: rosbags' generated CDR deserializer, the types taken
  from the schema the file itself carries (so a log from another ROS 2 distribution decodes with
  its own definitions);
* ``protobuf`` messages: mcap-protobuf-support, from the file descriptor set in the schema.

A new encoding is one more factory in :data:`FACTORIES`; the reader does not change.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def normalize_ros_type(name: str) -> str:
    """'sensor_msgs/Imu' or 'sensor_msgs/msg/Imu' -> 'sensor_msgs/msg/Imu'."""
    parts = name.split("/")
    return "/".join([parts[0], "msg", parts[1]]) if len(parts) == 2 else name


class Ros2DecoderFactory(DecoderFactory):
    """CDR decoding with the rosbags type store, types registered from each file's schemas."""

    def __init__(self) -> None:
        self._store = get_typestore(Stores.EMPTY)

    def decoder_for(self, message_encoding: str, schema: Schema | None
                    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
            return None
        typename = normalize_ros_type(schema.name)
        types = get_types_from_msg(schema.data.decode(), typename)
        # the file's own definitions win over anything registered before
        self._store.register({k: v for k, v in types.items() if k not in self._store.types
                              or k == typename})
        store = self._store

        def decode(data: bytes) -> Any:
            return store.deserialize_cdr(data, typename)

        return decode


#: Factories tried in order for each channel.
FACTORIES: tuple[type[DecoderFactory], ...] = (Ros2DecoderFactory, ProtobufDecoderFactory)


def make_factories() -> list[DecoderFactory]:
    return [f() for f in FACTORIES]
