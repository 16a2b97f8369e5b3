"""Protobuf messages of an episode log decoded with the descriptor set their channel registered.

The log carries its own descriptors (foxglove's), so a reader needs no generated classes
and reads logs of any foxglove-sdk version.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from maple_agent.episode.mcap_format import Schema
from maple_agent.errors import MapleAgentError


@lru_cache(maxsize=64)
def _proto_class(name: str, data: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = list(descriptor_pb2.FileDescriptorSet.FromString(data).file)
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()
    while files:  # add in dependency order, whatever order the set lists them
        ready = [f for f in files if all(d in added for d in f.dependency)]
        if not ready:
            raise MapleAgentError(f"the descriptor set of {name} has unresolved imports")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            files.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def unknown_fields(message) -> int:
    try:
        from google.protobuf.unknown_fields import UnknownFieldSet

        return len(UnknownFieldSet(message))
    except (ImportError, NotImplementedError):
        return 0


def decode_protobuf(schema: Schema, data: bytes):
    """A protobuf message decoded with the descriptor set its channel registered."""
    return _proto_class(schema.name, schema.data).FromString(data)


def raw_image_array(message) -> np.ndarray:
    """A foxglove.RawImage's pixels as an array of the encoding's dtype."""
    dtypes = {"32FC1": ("<f4", 1), "mono8": ("u1", 1), "8UC1": ("u1", 1), "16UC1": ("<u2", 1), "mono16": ("<u2", 1),
              "rgb8": ("u1", 3), "bgr8": ("u1", 3)}
    if message.encoding not in dtypes:
        raise MapleAgentError(f"raw image encoding {message.encoding!r} is not supported here")
    dtype, channels = dtypes[message.encoding]
    itemsize = np.dtype(dtype).itemsize
    rows = np.frombuffer(message.data, dtype=dtype).reshape(message.height, message.step // itemsize)
    pixels = rows[:, : message.width * channels]
    return pixels.reshape(message.height, message.width, channels) if channels > 1 else pixels
