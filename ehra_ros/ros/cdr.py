"""CDR (XCDR1, as rmw_fastrtps writes it) of the graph's message types, in pure Python.

One home for the wire format: the nodes publish these bytes directly (``publish`` takes a
serialized message) and decode their subscriptions' raw bytes with it, the recorder reads
stamps from it, and the bag analysis decodes bags with it, all without rclpy's Python to C
message conversion (about as costly as the rest of a callback at 1 kHz).  The encoders'
output equals ``rclpy.serialization.serialize_message`` byte for byte and the decoders
accept both byte orders (tested against rclpy on every type).

Layout rules: a 4-byte encapsulation header (``00 01`` little endian, ``00 00`` big), then
the fields in order, each primitive aligned to its size counted from the end of that
header; strings are a uint32 length including the NUL, the bytes and the NUL; sequences
a uint32 count and their elements.
"""
from __future__ import annotations

import math
import struct
from typing import NamedTuple

_HEADER_LE = b'\x00\x01\x00\x00'


class CdrError(ValueError):
    """The bytes are not a well-formed message of the expected type."""


class JointStateMsg(NamedTuple):
    stamp_ns: int
    frame_id: str
    name: tuple
    position: tuple
    velocity: tuple
    effort: tuple

    def value(self, joint: str, field: str) -> float:
        """``field`` ('position', 'velocity', 'effort') of ``joint``; NaN if absent or empty."""
        try:
            index = self.name.index(joint)
            return float(getattr(self, field)[index])
        except (ValueError, IndexError):
            return math.nan


class FluidPressureMsg(NamedTuple):
    stamp_ns: int
    frame_id: str
    fluid_pressure_Pa: float
    variance_Pa2: float


# ------------------------------------------------------------------------------ writer
class _Writer:
    __slots__ = ('buf',)

    def __init__(self):
        self.buf = bytearray(_HEADER_LE)

    def _align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf += bytes(pad)

    def u32(self, value: int) -> None:
        self._align(4)
        self.buf += struct.pack('<I', value)

    def stamp(self, stamp_ns: int) -> None:
        self._align(4)
        self.buf += struct.pack('<iI', *divmod(stamp_ns, 1_000_000_000))

    def string(self, text: str) -> None:
        data = text.encode('utf-8')
        self.u32(len(data) + 1)
        self.buf += data + b'\x00'

    def doubles(self, values) -> None:
        self.u32(len(values))
        if values:
            self._align(8)
            self.buf += struct.pack(f'<{len(values)}d', *values)

    def double(self, value: float) -> None:
        self._align(8)
        self.buf += struct.pack('<d', value)

    def finish(self) -> bytes:
        self._align(4)  # rmw_fastrtps pads the payload to a multiple of 4
        return bytes(self.buf)


def encode_joint_state(stamp_ns: int, frame_id: str, names, position=(), velocity=(), effort=()) -> bytes:
    out = _Writer()
    out.stamp(stamp_ns)
    out.string(frame_id)
    out.u32(len(names))
    for name in names:
        out.string(name)
    out.doubles(position)
    out.doubles(velocity)
    out.doubles(effort)
    return out.finish()


def encode_fluid_pressure(stamp_ns: int, frame_id: str, pressure_Pa: float, variance_Pa2: float) -> bytes:
    out = _Writer()
    out.stamp(stamp_ns)
    out.string(frame_id)
    out.double(pressure_Pa)
    out.double(variance_Pa2)
    return out.finish()


def encode_float64_array(label: str, values) -> bytes:
    """std_msgs/Float64MultiArray with one dimension labelled ``label`` (size = stride = n)."""
    out = _Writer()
    out.u32(1)
    out.string(label)
    out.u32(len(values))
    out.u32(len(values))
    out.u32(0)  # data_offset
    out.doubles(values)
    return out.finish()


def encode_float64(value: float) -> bytes:
    out = _Writer()
    out.double(value)
    return out.finish()


def encode_bool(value: bool) -> bytes:
    return _HEADER_LE + (b'\x01' if value else b'\x00') + b'\x00\x00\x00'


def encode_clock(stamp_ns: int) -> bytes:
    out = _Writer()
    out.stamp(stamp_ns)
    return out.finish()


class Float64ArrayEncoder:
    """Float64MultiArray of a fixed label and length: the constant prefix is built once."""

    def __init__(self, label: str, size: int):
        self.size = size
        full = encode_float64_array(label, [0.0] * size)
        self._prefix = full[:len(full) - 8 * size]
        self._packer = struct.Struct(f'<{size}d')

    def __call__(self, values) -> bytes:
        return self._prefix + self._packer.pack(*values)


# ------------------------------------------------------------------------------ reader
class _Reader:
    __slots__ = ('raw', 'pos', 'order')

    def __init__(self, raw: bytes):
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise CdrError('not a CDR message (bad encapsulation header)')
        self.raw = raw
        self.pos = 4
        self.order = '<' if raw[1] == 1 else '>'

    def _take(self, fmt: str, size: int, align: int):
        self.pos += -(self.pos - 4) % align
        end = self.pos + size
        if end > len(self.raw):
            raise CdrError('message truncated')
        values = struct.unpack_from(self.order + fmt, self.raw, self.pos)
        self.pos = end
        return values

    def u32(self) -> int:
        return self._take('I', 4, 4)[0]

    def stamp_ns(self) -> int:
        sec, nanosec = self._take('iI', 8, 4)
        if nanosec >= 1_000_000_000:
            raise CdrError(f'stamp nanosec {nanosec} out of range')
        return sec * 1_000_000_000 + nanosec

    def string(self) -> str:
        length = self.u32()
        end = self.pos + length
        if length == 0 or end > len(self.raw):
            raise CdrError('string length out of range')
        data = self.raw[self.pos:end - 1]
        self.pos = end
        try:
            return data.decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError('string is not UTF-8') from None

    def count(self, element_size: int) -> int:
        n = self.u32()
        if n * element_size > len(self.raw) - self.pos:
            raise CdrError(f'sequence of {n} elements longer than the message')
        return n

    def doubles(self) -> tuple:
        n = self.count(8)
        return self._take(f'{n}d', 8 * n, 8) if n else ()

    def double(self) -> float:
        return self._take('d', 8, 8)[0]


_STAMP_LE, _STAMP_BE = struct.Struct('<iI'), struct.Struct('>iI')


def leading_stamp_ns(raw: bytes) -> int:
    """header.stamp (or a Clock's clock) [ns] straight from the bytes, either byte order, without
    the checks of :func:`read_stamp_ns` (the per-message path of the recorder and `ehra topic hz`,
    on messages of a known type)."""
    seconds, nanoseconds = (_STAMP_LE if raw[1] == 1 else _STAMP_BE).unpack_from(raw, 4)
    return seconds * 1_000_000_000 + nanoseconds


def read_stamp_ns(raw: bytes) -> int:
    """header.stamp (or a Clock's clock) [ns]: the first field of every stamped type."""
    return _Reader(raw).stamp_ns()


def decode_joint_state(raw: bytes) -> JointStateMsg:
    r = _Reader(raw)
    stamp = r.stamp_ns()
    frame_id = r.string()
    names = tuple(r.string() for _ in range(r.count(5)))
    return JointStateMsg(stamp, frame_id, names, r.doubles(), r.doubles(), r.doubles())


def decode_fluid_pressure(raw: bytes) -> FluidPressureMsg:
    r = _Reader(raw)
    stamp = r.stamp_ns()
    frame_id = r.string()
    return FluidPressureMsg(stamp, frame_id, r.double(), r.double())


def decode_float64_array(raw: bytes) -> tuple[str, tuple]:
    """(label of the first dimension or '', data) of a Float64MultiArray."""
    r = _Reader(raw)
    labels = []
    for _ in range(r.count(12)):
        labels.append(r.string())
        r.u32()
        r.u32()
    r.u32()  # data_offset
    return (labels[0] if labels else ''), r.doubles()


def decode_float64(raw: bytes) -> float:
    return _Reader(raw).double()


def decode_bool(raw: bytes) -> bool:
    if len(raw) < 5:
        raise CdrError('message truncated')
    return raw[4] != 0


def decode_string(raw: bytes) -> str:
    return _Reader(raw).string()
