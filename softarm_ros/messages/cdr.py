"""CDR (the ROS 2 wire format) encoding and decoding of messages as plain dicts, without ROS.

Built on ``mcap_ros2``'s dynamic (de)serializer, driven by the vendored ``.msg`` definitions
(:mod:`softarm_ros.messages.definitions`), so the one-process runner and the ROS nodes write the same
bytes. Missing fields take their ``.msg`` defaults (zero, empty, or the stated default value).
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Mapping
from functools import lru_cache
from typing import Any

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from ..errors import MessageDefinitionError
from .definitions import normalize_type, schema_text

__all__ = ["decode", "encode", "to_dict"]


@lru_cache(maxsize=128)
def _encoder(type_name: str) -> Callable[[Any], bytes]:
    full = normalize_type(type_name)
    try:
        return serialize_dynamic(full, schema_text(full))[full]
    except MessageDefinitionError:
        raise
    except Exception as exc:  # the parser's own errors are untyped
        raise MessageDefinitionError(f"cannot build a CDR encoder for {full}: {exc}") from None


@lru_cache(maxsize=128)
def _decoder(type_name: str, text: str | None) -> Callable[[bytes], Any]:
    full = normalize_type(type_name)
    try:
        # the vendored .msg parser prints a line to stderr before it raises on a bad definition (a recording's
        # schema is input): the error below says it in one line
        with contextlib.redirect_stderr(io.StringIO()):
            return generate_dynamic(full, text if text is not None else schema_text(full))[full]
    except MessageDefinitionError:
        raise
    except Exception as exc:
        raise MessageDefinitionError(f"cannot build a CDR decoder for {full}: {exc}") from None


def encode(type_name: str, message: Mapping[str, Any]) -> bytes:
    """Return the CDR bytes (with the 4-byte encapsulation header) of a message given as a dict."""
    try:
        return _encoder(type_name)(message)
    except MessageDefinitionError:
        raise
    except (TypeError, ValueError, KeyError, OverflowError, AttributeError) as exc:
        raise MessageDefinitionError(f"message does not fit {normalize_type(type_name)}: {exc}") from None


def to_dict(value: Any) -> Any:
    """Return a decoded message object (and any nested ones) as plain dicts and lists."""
    if hasattr(value, "__slots__") and hasattr(value, "_type"):
        return {name: to_dict(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, list):
        return [to_dict(v) for v in value]
    return value


def decode(type_name: str, data: bytes, schema: str | None = None) -> dict[str, Any]:
    """Return the message in CDR ``data`` as a dict (``schema``: a concatenated definition, e.g. from a file)."""
    try:
        return to_dict(_decoder(type_name, schema)(bytes(data)))
    except MessageDefinitionError:
        raise
    except Exception as exc:
        raise MessageDefinitionError(f"cannot decode {len(data)} bytes as {normalize_type(type_name)}: {exc}") from None
