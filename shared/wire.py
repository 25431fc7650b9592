"""Low-level wire format: versioned msgpack maps, arrays as raw little-endian bytes, validation.

Every message is a msgpack map `{"v": <version>, "kind": <name>, ...fields}`. An array field is a
map `{"dtype": "<f4", "shape": [33], "data": <bytes>}` holding the raw little-endian bytes, so a
64 KB frame costs one memcpy instead of packing thousands of floats.

Decoding never trusts its input: any malformed payload raises `DecodeError` (a `ValueError`) with a
message that names the field and what was wrong, and nothing else escapes.
"""
from __future__ import annotations

import math
import time
from typing import Any, Iterable

import msgpack
import numpy as np

MAX_PAYLOAD_BYTES = 64 * 1024 * 1024  # one hour of 16 kHz PCM16 is 115 MB: longer audio is chunked
_ARRAY_DTYPES = {"<f4", "<f8", "<i2", "<i4", "<i8", "|u1", "<u2", "<u4", "|b1"}


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected kind."""


def now_ns() -> int:
    return time.time_ns()


def pack_array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return {"dtype": le.dtype.str, "shape": list(le.shape), "data": le.tobytes()}


def packb(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpackb(payload: bytes | bytearray | memoryview, kind: str) -> dict:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise DecodeError(f"{kind}: payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"{kind}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True,
                              max_bin_len=MAX_PAYLOAD_BYTES, max_str_len=1 << 20,
                              max_array_len=1 << 16, max_map_len=1 << 12, max_ext_len=0)
    except Exception as e:  # msgpack raises many types (ExtraData, ValueError, TypeError, ...)
        raise DecodeError(f"{kind}: not a msgpack map ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise DecodeError(f"{kind}: expected a msgpack map, got {type(obj).__name__}")
    return obj


class Reader:
    """Typed, validating access to the fields of one decoded map."""

    def __init__(self, obj: dict, kind: str, versions: Iterable[int]):
        self.obj, self.kind = obj, kind
        got_kind = obj.get("kind")
        if got_kind != kind:
            raise DecodeError(f"{kind}: message kind is {got_kind!r}, expected {kind!r}")
        v = obj.get("v")
        versions = tuple(versions)
        if type(v) is not int or v not in versions:
            raise DecodeError(f"{kind}: unsupported version {v!r} (this build reads {versions})")
        self.version = v

    def _get(self, name: str, default: Any, required: bool) -> Any:
        if name not in self.obj:
            if required:
                raise DecodeError(f"{self.kind}: missing field {name!r}")
            return default
        return self.obj[name]

    def str(self, name: str, *, max_len: int = 256, choices: Iterable[str] | None = None,
            default: str | None = None) -> str:
        v = self._get(name, default, default is None)
        if not isinstance(v, str):
            raise DecodeError(f"{self.kind}.{name}: expected a string, got {type(v).__name__}")
        if len(v) > max_len:
            raise DecodeError(f"{self.kind}.{name}: string longer than {max_len}")
        if choices is not None:
            choices = tuple(choices)
            if v not in choices:
                raise DecodeError(f"{self.kind}.{name}: {v!r} is not one of {choices}")
        return v

    def int(self, name: str, *, lo: int | None = None, hi: int | None = None,
            default: int | None = None) -> int:
        v = self._get(name, default, default is None)
        if type(v) is not int:
            raise DecodeError(f"{self.kind}.{name}: expected an integer, got {type(v).__name__}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise DecodeError(f"{self.kind}.{name}: {v} outside [{lo}, {hi}]")
        return v

    def float(self, name: str, *, lo: float | None = None, hi: float | None = None,
              default: float | None = None) -> float:
        v = self._get(name, default, default is None)
        if type(v) not in (int, float):
            raise DecodeError(f"{self.kind}.{name}: expected a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise DecodeError(f"{self.kind}.{name}: not finite ({v})")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise DecodeError(f"{self.kind}.{name}: {v} outside [{lo}, {hi}]")
        return v

    def bool(self, name: str, *, default: bool | None = None) -> bool:
        v = self._get(name, default, default is None)
        if type(v) is not bool:
            raise DecodeError(f"{self.kind}.{name}: expected a boolean, got {type(v).__name__}")
        return v

    def bytes(self, name: str, *, max_len: int = MAX_PAYLOAD_BYTES) -> bytes:
        v = self._get(name, None, True)
        if not isinstance(v, bytes):
            raise DecodeError(f"{self.kind}.{name}: expected bytes, got {type(v).__name__}")
        if len(v) > max_len:
            raise DecodeError(f"{self.kind}.{name}: {len(v)} bytes exceeds {max_len}")
        return v

    def array(self, name: str, *, dtypes: Iterable[str], shape: tuple[int | None, ...],
              finite: bool = True, lo: float | None = None, hi: float | None = None,
              max_elems: int = 1 << 26) -> np.ndarray:
        """An array field; `None` in `shape` accepts any length on that axis."""
        v = self._get(name, None, True)
        where = f"{self.kind}.{name}"
        if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
            raise DecodeError(f"{where}: expected an array map with dtype, shape and data")
        dtype, shp, data = v["dtype"], v["shape"], v["data"]
        dtypes = tuple(dtypes)
        if dtype not in dtypes or dtype not in _ARRAY_DTYPES:
            raise DecodeError(f"{where}: dtype {dtype!r} not allowed here (allowed: {dtypes})")
        if (not isinstance(shp, list) or len(shp) != len(shape)
                or any(type(d) is not int or d < 0 for d in shp)):
            raise DecodeError(f"{where}: shape {shp!r} must be {len(shape)} non-negative ints")
        for got, want in zip(shp, shape):
            if want is not None and got != want:
                raise DecodeError(f"{where}: shape {shp} does not match {list(shape)}")
        n = math.prod(shp)
        if n > max_elems:
            raise DecodeError(f"{where}: {n} elements exceeds {max_elems}")
        if not isinstance(data, bytes):
            raise DecodeError(f"{where}: data must be bytes")
        dt = np.dtype(dtype)
        if len(data) != n * dt.itemsize:
            raise DecodeError(f"{where}: {len(data)} data bytes for shape {shp} of {dtype}")
        arr = np.frombuffer(data, dtype=dt).reshape(shp)
        if arr.dtype.kind == "f":
            if finite and not np.all(np.isfinite(arr)):
                raise DecodeError(f"{where}: contains NaN or infinity")
        if arr.size and lo is not None and float(arr.min()) < lo:
            raise DecodeError(f"{where}: value {float(arr.min())} below {lo}")
        if arr.size and hi is not None and float(arr.max()) > hi:
            raise DecodeError(f"{where}: value {float(arr.max())} above {hi}")
        return arr.astype(arr.dtype.newbyteorder("="), copy=False)
