"""The metadata of an ONNX file (ModelProto.metadata_props, field 14: key/value strings), read and
written on the protobuf wire format directly: the runtime (OpenCV's DNN module) does not expose
it, and the few lines here spare the nodes and the exporter the `onnx` package.

Wire format (protobuf): each field is a varint tag (field number << 3 | wire type) and a payload:
type 0 a varint, 1 eight bytes, 2 a varint length and that many bytes, 5 four bytes. A repeated
message field may appear anywhere in a message, so an entry appended at the end is read as one
more element.
"""

from __future__ import annotations

from radar_lidar_loc.errors import BadWeightsError

_METADATA_FIELD = 14  # ModelProto.metadata_props (repeated StringStringEntryProto)


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(buf) or shift > 63:
            raise BadWeightsError("ONNX file is truncated or not protobuf (a varint runs off its end)")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def _fields(buf: bytes):
    """(field number, wire type, value) of a message: ints for types 0, 1, 5; bytes for type 2."""
    i = 0
    while i < len(buf):
        tag, i = _varint(buf, i)
        field, wire = tag >> 3, tag & 7
        if field == 0:
            raise BadWeightsError("ONNX file is not protobuf (field number 0)")
        if wire == 0:
            value, i = _varint(buf, i)
            yield field, wire, value
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            if i + size > len(buf):
                raise BadWeightsError("ONNX file is truncated (a fixed-size field runs off its end)")
            yield field, wire, int.from_bytes(buf[i:i + size], "little")
            i += size
        elif wire == 2:
            size, i = _varint(buf, i)
            if i + size > len(buf):
                raise BadWeightsError("ONNX file is truncated (a field runs off its end)")
            yield field, wire, buf[i:i + size]
            i += size
        else:
            raise BadWeightsError(f"ONNX file is not protobuf (wire type {wire} of field {field})")


def read_metadata(model: bytes) -> dict[str, str]:
    """The metadata_props of a serialized ONNX ModelProto as a dict (later entries win)."""
    out: dict[str, str] = {}
    for field, wire, value in _fields(model):
        if field == _METADATA_FIELD and wire == 2:
            entry = {f: v for f, w, v in _fields(value) if w == 2}
            try:
                out[entry.get(1, b"").decode()] = entry.get(2, b"").decode()
            except UnicodeDecodeError:
                raise BadWeightsError("ONNX file metadata is not UTF-8 text") from None
    return out


def _length_delimited(field: int, payload: bytes) -> bytes:
    out = bytearray([(field << 3) | 2])  # field numbers < 16: a one-byte tag
    n = len(payload)
    while True:
        out.append((n & 0x7F) | (0x80 if n > 0x7F else 0))
        n >>= 7
        if not n:
            break
    return bytes(out) + payload


def with_metadata(model: bytes, key: str, value: str) -> bytes:
    """`model` (a serialized ONNX ModelProto) with one metadata entry key: value appended."""
    entry = _length_delimited(1, key.encode()) + _length_delimited(2, value.encode())
    return model + _length_delimited(_METADATA_FIELD, entry)
