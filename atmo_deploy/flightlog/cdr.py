"""ROS 2 CDR (XCDR1, little endian) encoding and decoding driven by parsed ``.msg`` types.

Alignment follows plain CDR as used by ROS 2: every primitive is aligned to its own size
(at most 8) relative to the first byte after the 4-byte encapsulation header; strings are a
uint32 length (including the terminating NUL) followed by the bytes; sequences a uint32 count.
Messages without strings or sequences have a fixed layout and decode in bulk with numpy.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from atmo_deploy.errors import AtmoError
from atmo_deploy.flightlog.msgdef import PRIMITIVES, Field, MessageType

ENCAPSULATION_LE = b"\x00\x01\x00\x00"

_NUMPY_TYPES = {"?": "?", "B": "u1", "b": "i1", "h": "<i2", "H": "<u2", "i": "<i4",
                "I": "<u4", "q": "<i8", "Q": "<u8", "f": "<f4", "d": "<f8"}


class _Packer:
    """Collects a struct format and its values while tracking the CDR offset."""

    def __init__(self) -> None:
        self.fmt: list[str] = []
        self.values: list[Any] = []
        self.offset = 0

    def align(self, size: int) -> None:
        pad = -self.offset % size
        if pad:
            self.fmt.append(f"{pad}x")
            self.offset += pad

    def primitives(self, char: str, size: int, values: Sequence[Any]) -> None:
        self.align(size)
        self.fmt.append(f"{len(values)}{char}")
        self.values.extend(values)
        self.offset += size * len(values)

    def string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.primitives("I", 4, (len(data),))
        self.fmt.append(f"{len(data)}s")
        self.values.append(data)
        self.offset += len(data)

    def pack(self) -> bytes:
        return ENCAPSULATION_LE + struct.pack("<" + "".join(self.fmt), *self.values)


class CdrCodec:
    """Encoder/decoder for one top-level type and its dependencies."""

    def __init__(self, types: Mapping[str, MessageType], root: str):
        if root not in types:
            raise AtmoError(f"schema does not define its own type {root}")
        self.types = dict(types)
        self.root = root
        self.layout = fixed_layout(self.types, root)
        self._fixed = _compile_fixed(self.types, root) if self.layout is not None else None

    # -- encoding -----------------------------------------------------------------------------
    def encode(self, fields: Mapping[str, Any]) -> bytes:
        """Serialise a dict of field values (missing fields become 0 / "" / empty)."""
        if self._fixed is not None:
            packer_struct, flatten = self._fixed
            values: list[Any] = []
            try:
                flatten(fields, values, self.root)
                return ENCAPSULATION_LE + packer_struct.pack(*values)
            except (struct.error, TypeError, ValueError, OverflowError) as error:
                raise AtmoError(f"cannot encode {self.root}: {error}") from None
        packer = _Packer()
        try:
            self._encode_struct(self.types[self.root], fields, packer, self.root)
            return packer.pack()
        except (struct.error, TypeError, ValueError, OverflowError) as error:
            raise AtmoError(f"cannot encode {self.root}: {error}") from None

    def _encode_struct(self, mtype: MessageType, value: Mapping[str, Any] | None,
                       packer: _Packer, path: str) -> None:
        value = value or {}
        unknown = set(value) - {f.name for f in mtype.fields}
        if unknown:
            raise AtmoError(f"{path} has no field(s) {', '.join(sorted(unknown))}; fields are "
                            f"{', '.join(f.name for f in mtype.fields)}")
        for field in mtype.fields:
            self._encode_field(field, value.get(field.name), packer, f"{path}.{field.name}")

    def _encode_field(self, field: Field, value: Any, packer: _Packer, path: str) -> None:
        if field.array_length is None:
            self._encode_items(field, [value], packer, path)
            return
        items = [] if value is None else list(value)
        if field.array_length >= 0:
            if value is None:
                items = [None] * field.array_length
            elif len(items) != field.array_length:
                raise AtmoError(f"{path} needs {field.array_length} values, got {len(items)}")
        else:
            packer.primitives("I", 4, (len(items),))
        self._encode_items(field, items, packer, path)

    def _encode_items(self, field: Field, items: list[Any], packer: _Packer, path: str) -> None:
        if field.is_primitive:
            char, size = PRIMITIVES[field.base]
            if not items:
                return
            packer.primitives(char, size, [_number(field.base, v, path) for v in items])
        elif field.is_string:
            for item in items:
                packer.string("" if item is None else str(item))
        else:
            for item in items:
                self._encode_struct(self.types[field.base], item, packer, path)

    # -- decoding -----------------------------------------------------------------------------
    def decode(self, data: bytes) -> dict[str, Any]:
        """Deserialise one CDR message into a dict (arrays become lists, nested types dicts)."""
        if len(data) < 4 or data[1] != 1:
            raise AtmoError(f"{self.root}: message is not little-endian CDR")
        try:
            value, _ = self._decode_struct(self.types[self.root], memoryview(data)[4:], 0)
        except struct.error as error:
            raise AtmoError(f"{self.root}: message is shorter than its schema ({error})") from None
        return value

    def _decode_struct(self, mtype: MessageType, buf: memoryview,
                       offset: int) -> tuple[dict[str, Any], int]:
        out: dict[str, Any] = {}
        for field in mtype.fields:
            count = 1 if field.array_length is None else field.array_length
            if count < 0:
                offset += -offset % 4
                (count,) = struct.unpack_from("<I", buf, offset)
                offset += 4
            items, offset = self._decode_items(field, count, buf, offset)
            out[field.name] = items[0] if field.array_length is None else items
        return out, offset

    def _decode_items(self, field: Field, count: int, buf: memoryview,
                      offset: int) -> tuple[list[Any], int]:
        if field.is_primitive:
            char, size = PRIMITIVES[field.base]
            if count == 0:
                return [], offset
            offset += -offset % size
            items = list(struct.unpack_from(f"<{count}{char}", buf, offset))
            return items, offset + size * count
        items = []
        for _ in range(count):
            if field.is_string:
                offset += -offset % 4
                (length,) = struct.unpack_from("<I", buf, offset)
                raw = bytes(buf[offset + 4: offset + 4 + length])
                if len(raw) != length:
                    raise struct.error("string runs past the end of the message")
                items.append(raw.rstrip(b"\x00").decode("utf-8", errors="replace"))
                offset += 4 + length
            else:
                item, offset = self._decode_struct(self.types[field.base], buf, offset)
                items.append(item)
        return items, offset


Flatten = Callable[[Mapping[str, Any] | None, list[Any], str], None]


def _compile_fixed(types: Mapping[str, MessageType], root: str) -> tuple[struct.Struct, Flatten]:
    """A precompiled struct and value flattener for a fixed-layout type (fast encoding)."""
    fmt: list[str] = []
    offset = 0

    def compile_struct(mtype: MessageType) -> Flatten:
        nonlocal offset
        names = frozenset(f.name for f in mtype.fields)
        steps: list[Callable[[Any, list[Any], str], None]] = []
        for field in mtype.fields:
            count = 1 if field.array_length is None else field.array_length
            if field.is_primitive:
                char, size = PRIMITIVES[field.base]
                pad = -offset % size
                if pad:
                    fmt.append(f"{pad}x")
                fmt.append(f"{count}{char}")
                offset += pad + size * count
                steps.append(_primitive_step(field, count, char))
            else:
                inner = [compile_struct(types[field.base]) for _ in range(count)]
                steps.append(_nested_step(field, inner))

        def flatten(value: Mapping[str, Any] | None, out: list[Any], path: str) -> None:
            value = value or {}
            if not names.issuperset(value):
                unknown = sorted(set(value) - names)
                raise AtmoError(f"{path} has no field(s) {', '.join(unknown)}; fields are "
                                f"{', '.join(f.name for f in mtype.fields)}")
            for step in steps:
                step(value, out, path)

        return flatten

    flatten = compile_struct(types[root])
    return struct.Struct("<" + "".join(fmt)), flatten


def _primitive_step(field: Field, count: int,
                    char: str) -> Callable[[Mapping[str, Any], list[Any], str], None]:
    default = False if field.base == "bool" else (0.0 if char in "fd" else 0)
    name, scalar = field.name, field.array_length is None

    def step(value: Mapping[str, Any], out: list[Any], path: str) -> None:
        item = value.get(name)
        if scalar:
            out.append(default if item is None else item)
        elif item is None:
            out.extend([default] * count)
        else:
            items = list(item)
            if len(items) != count:
                raise AtmoError(f"{path}.{name} needs {count} values, got {len(items)}")
            out.extend(items)

    return step


def _nested_step(field: Field,
                 inner: list[Flatten]) -> Callable[[Mapping[str, Any], list[Any], str], None]:
    name, scalar = field.name, field.array_length is None

    def step(value: Mapping[str, Any], out: list[Any], path: str) -> None:
        item = value.get(name)
        items = [item] if scalar else ([None] * len(inner) if item is None else list(item))
        if len(items) != len(inner):
            raise AtmoError(f"{path}.{name} needs {len(inner)} values, got {len(items)}")
        for flatten, element in zip(inner, items, strict=True):
            flatten(element, out, f"{path}.{name}")

    return step


def _number(base: str, value: Any, path: str) -> Any:
    if value is None:
        return False if base == "bool" else 0
    if base in ("float32", "float64"):
        return float(value)
    if base == "bool":
        return bool(value)
    if isinstance(value, float) and not value.is_integer():
        raise AtmoError(f"{path} is an integer field ({base}), got {value}")
    return int(value)


@dataclass(frozen=True)
class Leaf:
    """A primitive inside a fixed-layout message: numpy dtype and byte offsets (after header)."""

    dtype: str
    offsets: np.ndarray


@dataclass(frozen=True)
class FixedLayout:
    """Byte layout of a message type without strings or sequences."""

    size: int
    leaves: dict[str, Leaf]

    def extract(self, raw: np.ndarray, path: str) -> np.ndarray:
        """Return field ``path`` (``a.b`` for nested) from ``raw`` (n x bytes, uint8 rows)."""
        leaf = self.leaves.get(path)
        if leaf is None:
            raise AtmoError(f"no field {path!r}; fields are {', '.join(self.leaves)}")
        width = np.dtype(leaf.dtype).itemsize
        index = 4 + leaf.offsets[..., None] + np.arange(width)
        picked = np.ascontiguousarray(raw[:, index])
        values = picked.view(leaf.dtype).reshape(raw.shape[0], *leaf.offsets.shape)
        return values.astype(values.dtype.newbyteorder("="))


def fixed_layout(types: Mapping[str, MessageType], root: str) -> FixedLayout | None:
    """Compute the layout of ``root`` or None when it holds strings or sequences."""
    leaves: dict[str, list[Any]] = {}
    try:
        end = _walk(types, types[root], 0, "", leaves)
    except _VariableLayoutError:
        return None
    return FixedLayout(end, {path: Leaf(dtype, np.asarray(offsets))
                             for path, (dtype, offsets) in leaves.items()})


class _VariableLayoutError(Exception):
    pass


def _walk(types: Mapping[str, MessageType], mtype: MessageType, offset: int, prefix: str,
          leaves: dict[str, list[Any]]) -> int:
    for field in mtype.fields:
        if field.is_string or (field.array_length is not None and field.array_length < 0):
            raise _VariableLayoutError
        path = prefix + field.name
        count = 1 if field.array_length is None else field.array_length
        if field.is_primitive:
            char, size = PRIMITIVES[field.base]
            offset += -offset % size
            positions = offset + size * np.arange(count)
            leaves[path] = [_NUMPY_TYPES[char],
                            positions[0] if field.array_length is None else positions]
            offset += size * count
            continue
        element_leaves: list[dict[str, list[Any]]] = []
        for _ in range(count):
            inner: dict[str, list[Any]] = {}
            offset = _walk(types, types[field.base], offset, path + ".", inner)
            element_leaves.append(inner)
        for name in element_leaves[0]:
            stacked = np.stack([np.asarray(el[name][1]) for el in element_leaves])
            leaves[name] = [element_leaves[0][name][0],
                            stacked[0] if field.array_length is None else stacked]
    return offset
