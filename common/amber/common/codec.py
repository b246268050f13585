"""MessagePack codec that validates on decode.

``encode`` turns any :class:`~amber.common.messages.Message` into a MessagePack map;
``decode`` parses bytes into the expected type and raises :class:`CodecError` on
anything malformed: bad MessagePack, wrong types, NaN/inf where finite values are
required, out-of-range values, oversized arrays, unknown fields, unknown versions.
Encoders/decoders are cached per type (msgspec builds a specialised decoder once).
"""

from __future__ import annotations

from functools import cache
from typing import Any, TypeVar

import msgspec

from amber.common.errors import CodecError

T = TypeVar("T")

#: Largest payload any decoder accepts, bytes (a 25 M-cell map plus headroom).
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024

_encoder = msgspec.msgpack.Encoder()


@cache
def _decoder(message_type: type[Any]) -> msgspec.msgpack.Decoder[Any]:
    return msgspec.msgpack.Decoder(message_type)


def encode(message: msgspec.Struct) -> bytes:
    """Encode a message as a MessagePack map with field names.

    Raises:
        CodecError: if the message holds a value MessagePack cannot carry.
    """
    try:
        return _encoder.encode(message)
    except (TypeError, OverflowError) as exc:
        raise CodecError(f"cannot encode {type(message).__name__}: {exc}") from exc


def decode(data: bytes | bytearray | memoryview, message_type: type[T]) -> T:
    """Decode and validate ``data`` as ``message_type``.

    Raises:
        CodecError: naming the message type and the offending field path.
    """
    if len(data) > MAX_PAYLOAD_BYTES:
        raise CodecError(
            f"{message_type.__name__}: payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}"
        )
    try:
        return _decoder(message_type).decode(data)  # type: ignore[no-any-return,arg-type]
    except msgspec.ValidationError as exc:
        raise CodecError(f"{message_type.__name__}: {exc}") from exc
    except msgspec.DecodeError as exc:
        raise CodecError(f"{message_type.__name__}: malformed MessagePack: {exc}") from exc


def validate(message: T) -> T:
    """Round-trip a locally built message through the codec to apply decode-time checks."""
    return decode(encode(message), type(message))  # type: ignore[arg-type]
