"""Message decoding, a factory keyed by encoding (the mcap library's ``DecoderFactory``).

* ``cdr`` messages with ``ros2msg`` schemas: mcap-ros2-support-fast, which generates a decoder
  from the schema the file itself carries (so a log from another ROS 2 distribution decodes with
  its own definitions) and decodes ~8x faster than mcap-ros2-support and ~3x faster than
  rosbags (``python -m tools.bench_io decoders``, ``docs/BENCHMARKS.md``);
  :class:`Ros2DecoderFactory` (rosbags) stays available as the
  fallback and for comparison;
* ``protobuf`` messages: mcap-protobuf-support, from the file descriptor set in the schema.

A new encoding is one more factory in :data:`FACTORIES`; the reader does not change.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2_support_fast.decoder import DecoderFactory as FastRos2DecoderFactory
from rosbags.serde import SerdeError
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
        msgdef = store.get_msgdef(typename)
        little, big = msgdef.deserialize_cdr_le, msgdef.deserialize_cdr_be
        cls = msgdef.cls

        def decode(data: bytes) -> Any:
            # Typestore.deserialize_cdr's checks, with the generated functions looked up once
            head = bytes(data[:2])
            if head == b"\x00\x01":
                func = little
            elif head == b"\x00\x00":
                func = big
            else:
                raise SerdeError(f"invalid or unsupported CDR encapsulation for {typename!r}")
            try:
                message, pos = func(data[4:], 0, cls, store)
            except (struct.error, UnicodeDecodeError, ValueError) as exc:
                raise SerdeError(f"could not deserialize {typename!r}: {exc}") from exc
            if pos + 4 + 3 < len(data):
                raise SerdeError(f"CDR message size mismatch for {typename!r}")
            return message

        return decode


#: Factories tried in order for each channel.
FACTORIES: tuple[type[DecoderFactory], ...] = (FastRos2DecoderFactory, Ros2DecoderFactory,
                                               ProtobufDecoderFactory)


def make_factories() -> list[DecoderFactory]:
    return [f() for f in FACTORIES]
