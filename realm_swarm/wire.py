"""Validated reading of decoded msgpack maps: every failure is a ``DecodeError`` naming the field."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import msgpack
import numpy as np

from realm_swarm.arraytypes import FloatArray

SCHEMA_VERSION = 1
"""Schema version ``v`` carried by every payload."""

MAX_PAYLOAD_BYTES = 1 << 20
"""Payloads larger than this are rejected before decoding."""


class DecodeError(ValueError):
    """A payload that is not a valid message; the text says which message and field."""


def pack(kind: str, body: dict[str, Any]) -> bytes:
    """Encode ``body`` with the schema version and message kind."""
    out: bytes = msgpack.packb({"v": SCHEMA_VERSION, "kind": kind, **body}, use_bin_type=True)
    return out


def unpack(kind: str, payload: bytes) -> dict[str, Any]:
    """Decode a msgpack map of message ``kind``, checking size, version and kind.

    Exact ``bytes`` (the common case) skip the type test and the conversion (measured: 0.35 of
    the 3.2 us this took for an estimator round, decoded 42 times a tick).
    """
    exact = type(payload) is bytes
    if not exact and not isinstance(payload, bytes | bytearray | memoryview):
        raise DecodeError(f"{kind}: payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"{kind}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        data = msgpack.unpackb(payload if exact else bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise DecodeError(f"{kind}: not valid msgpack ({type(exc).__name__}: {exc})") from None
    return check_header(kind, data)


def check_header(kind: str, data: Any) -> dict[str, Any]:
    """Check that ``data`` is a map with the current schema version and the expected kind."""
    if not isinstance(data, dict):
        raise DecodeError(f"{kind}: expected a map, got {type(data).__name__}")
    version = data.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise DecodeError(f"{kind}: schema version {version!r} is not supported (expected {SCHEMA_VERSION})")
    if data.get("kind") != kind:
        raise DecodeError(f"{kind}: message kind is {data.get('kind')!r}")
    return data


def get_int(kind: str, data: dict[str, Any], key: str, lo: int = 0, hi: int = 2**62) -> int:
    """An integer field in [lo, hi]."""
    value = data.get(key)
    if not isinstance(value, int) or isinstance(value, bool):
        raise DecodeError(f"{kind}.{key}: expected an integer, got {_describe(value)}")
    if not lo <= value <= hi:
        raise DecodeError(f"{kind}.{key}: {value} outside [{lo}, {hi}]")
    return value


def get_float(kind: str, data: dict[str, Any], key: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite number field in [lo, hi] (ints accepted)."""
    value = data.get(key)
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise DecodeError(f"{kind}.{key}: expected a number, got {_describe(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise DecodeError(f"{kind}.{key}: must be finite, got {x}")
    if not lo <= x <= hi:
        raise DecodeError(f"{kind}.{key}: {x} outside [{lo}, {hi}]")
    return x


def get_bool(kind: str, data: dict[str, Any], key: str) -> bool:
    """A boolean field."""
    value = data.get(key)
    if not isinstance(value, bool):
        raise DecodeError(f"{kind}.{key}: expected a boolean, got {_describe(value)}")
    return value


def get_str(kind: str, data: dict[str, Any], key: str, max_len: int = 256) -> str:
    """A text field of at most ``max_len`` characters."""
    value = data.get(key)
    if not isinstance(value, str) or len(value) > max_len:
        raise DecodeError(f"{kind}.{key}: expected text of at most {max_len} characters, got {_describe(value)}")
    return value


def get_f32_array(kind: str, data: dict[str, Any], key: str, max_len: int, lo: float = -math.inf) -> FloatArray:
    """A float32 little-endian array stored as bytes; finite, >= ``lo``, at most ``max_len`` long."""
    raw = data.get(key)
    if not isinstance(raw, bytes) or len(raw) % 4:
        raise DecodeError(f"{kind}.{key}: expected float32 bytes, got {_describe(raw)}")
    arr = np.frombuffer(raw, dtype="<f4").astype(np.float64)
    if arr.size > max_len:
        raise DecodeError(f"{kind}.{key}: {arr.size} values exceed the limit of {max_len}")
    if not np.all(np.isfinite(arr)):
        raise DecodeError(f"{kind}.{key}: contains NaN or inf")
    if arr.size and arr.min() < lo:
        raise DecodeError(f"{kind}.{key}: values must be >= {lo}")
    return arr


def get_bits(kind: str, data: dict[str, Any], key: str, count: int) -> np.ndarray:
    """A packed bit mask of exactly ``count`` flags."""
    raw = data.get(key)
    if not isinstance(raw, bytes) or len(raw) != (count + 7) // 8:
        raise DecodeError(f"{kind}.{key}: expected {(count + 7) // 8} bytes of packed flags, got {_describe(raw)}")
    bits: np.ndarray = np.unpackbits(np.frombuffer(raw, dtype=np.uint8), count=count).astype(bool)
    return bits


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
"""Each message class's field names (``dataclasses.fields`` was 0.8 ms of a 16-robot sim tick)."""


def field_map(msg: Any) -> dict[str, Any]:
    """A dataclass message's fields by name (ClassVars excluded), for ``pack``."""
    names = _FIELD_NAMES.get(type(msg))
    if names is None:
        names = _FIELD_NAMES[type(msg)] = tuple(f.name for f in dataclasses.fields(msg))
    return {name: getattr(msg, name) for name in names}


def f32_bytes(values: Any) -> bytes:
    """Encode values as float32 little-endian bytes."""
    return np.asarray(values, dtype="<f4").tobytes()


def bits_bytes(flags: Any) -> bytes:
    """Pack a boolean sequence into bytes."""
    return np.packbits(np.asarray(flags, dtype=bool)).tobytes()


def _describe(value: Any) -> str:
    if isinstance(value, bytes | str) and len(value) > 40:
        return f"{type(value).__name__} of length {len(value)}"
    return repr(value) if value is not None else "nothing (missing)"
