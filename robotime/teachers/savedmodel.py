"""A small reader of TensorFlow SavedModel graphs, without TensorFlow.

It decodes the protobuf wire format of ``saved_model.pb`` far enough to list the graph
functions (``FunctionDef``) of the first MetaGraphDef: their arguments and nodes (name,
op, inputs, attributes, with ``Const`` tensors as numpy arrays). Field numbers
follow TensorFlow's public ``.proto`` schemas (saved_model, meta_graph, graph,
function, op_def, node_def, attr_value, tensor, tensor_shape, types).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np


class SavedModelError(ValueError):
    """The file is not a SavedModel this reader understands."""


# TensorFlow DataType enum -> numpy dtype (the types a Const may plausibly hold).
DTYPES: dict[int, np.dtype] = {
    1: np.dtype(np.float32), 2: np.dtype(np.float64), 3: np.dtype(np.int32), 4: np.dtype(np.uint8),
    5: np.dtype(np.int16), 6: np.dtype(np.int8), 9: np.dtype(np.int64), 10: np.dtype(np.bool_),
    17: np.dtype(np.uint16), 19: np.dtype(np.float16), 22: np.dtype(np.uint32), 23: np.dtype(np.uint64),
}
DT_STRING = 7
MAX_CONST_VALUES = 1 << 28
# TensorProto's repeated field of each wide integer type (the narrower ones use int_val = 7).
VARINT_VALUE_FIELDS = {np.dtype(np.int64): 10, np.dtype(np.bool_): 11, np.dtype(np.uint32): 16,
                       np.dtype(np.uint64): 17}

Fields = dict[int, list[Any]]


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise SavedModelError("truncated or malformed varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7


def fields(buf: bytes) -> Fields:
    """Decode one message into {field number: [raw values]}: ints for varints, bytes
    for fixed-width (little-endian) and length-delimited fields."""
    out: Fields = {}
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire in (1, 5):
            width = 8 if wire == 1 else 4
            if pos + width > len(buf):
                raise SavedModelError("truncated fixed-width field")
            value, pos = buf[pos:pos + width], pos + width
        elif wire == 2:
            length, pos = _varint(buf, pos)
            if pos + length > len(buf):
                raise SavedModelError("length-delimited field runs past the end of its message")
            value, pos = buf[pos:pos + length], pos + length
        else:
            raise SavedModelError(f"unsupported wire type {wire} (field {number})")
        if number == 0:
            raise SavedModelError("field number 0 is not valid protobuf")
        out.setdefault(number, []).append(value)
    return out


def _str(f: Fields, number: int, default: str = "") -> str:
    return f[number][-1].decode() if number in f else default


def _int(f: Fields, number: int, default: int = 0) -> int:
    return int(f[number][-1]) if number in f else default


def _packed_varints(values: list[Any]) -> list[int]:
    """A repeated varint field, packed (bytes) or not (ints)."""
    out: list[int] = []
    for v in values:
        if isinstance(v, int):
            out.append(v)
            continue
        pos = 0
        while pos < len(v):
            x, pos = _varint(v, pos)
            out.append(x)
    return out


def _signed(x: int) -> int:
    return x - (1 << 64) if x >= 1 << 63 else x


def _map(f: Fields, number: int) -> Iterator[tuple[str, bytes]]:
    """A ``map<string, message>`` field as (key, value bytes) pairs."""
    for entry in f.get(number, []):
        e = fields(entry)
        yield _str(e, 1), e.get(2, [b""])[-1]


def shape(buf: bytes) -> tuple[int, ...] | None:
    """A TensorShapeProto: dims (-1 unknown), or None for unknown rank."""
    f = fields(buf)
    if _int(f, 3):
        return None
    return tuple(_signed(_int(fields(d), 1)) for d in f.get(2, []))


def tensor(buf: bytes) -> np.ndarray:
    """A TensorProto as a numpy array (tensor_content or the typed repeated fields)."""
    f = fields(buf)
    dtype_code = _int(f, 1)
    dims = shape(f[2][-1]) if 2 in f else ()
    if dims is None or any(d < 0 for d in dims):
        raise SavedModelError(f"constant tensor with an unknown shape {dims}")
    if dtype_code == DT_STRING:
        return np.array(f.get(8, []), dtype=object).reshape(dims) if f.get(8) else np.empty(dims, object)
    if dtype_code not in DTYPES:
        raise SavedModelError(f"constant tensor of unsupported TensorFlow dtype {dtype_code}")
    dtype = DTYPES[dtype_code]
    count = int(np.prod(dims, dtype=np.int64))
    if count > MAX_CONST_VALUES:
        raise SavedModelError(f"constant tensor of implausible shape {dims}")
    if 4 in f:
        flat = np.frombuffer(f[4][-1], dtype=dtype.newbyteorder("<"))
    elif dtype == np.float32:
        flat = np.frombuffer(b"".join(f.get(5, [])), "<f4")
    elif dtype == np.float64:
        flat = np.frombuffer(b"".join(f.get(6, [])), "<f8")
    elif dtype.kind in "iub":
        number = VARINT_VALUE_FIELDS.get(dtype, 7)  # int_val holds the narrow integer types
        flat = np.array([_signed(v) for v in _packed_varints(f.get(number, []))], np.int64)
    else:
        raise SavedModelError(f"constant tensor of dtype {dtype} stored without tensor_content")
    flat = flat.astype(dtype)
    if flat.size == count:
        return flat.reshape(dims)
    if flat.size == 1:  # TensorFlow stores a splat (all entries equal) as one value
        return np.full(dims, flat[0], dtype)
    if flat.size == 0:
        return np.zeros(dims, dtype)
    raise SavedModelError(f"constant tensor holds {flat.size} values for shape {dims}")


def attr(buf: bytes) -> Any:
    """An AttrValue, decoded to a Python value (lists as lists; dtypes as numpy dtypes
    or the raw TF code when numpy has no match)."""
    f = fields(buf)
    if 1 in f:
        lv = fields(f[1][-1])
        if 3 in lv:
            return [_signed(v) for v in _packed_varints(lv[3])]
        if 4 in lv:
            return list(np.frombuffer(b"".join(lv[4]), "<f4").astype(float))
        if 6 in lv:
            return [DTYPES.get(v, v) for v in _packed_varints(lv[6])]
        if 2 in lv:
            return [s.decode(errors="replace") for s in lv[2]]
        if 7 in lv:
            return [shape(s) for s in lv[7]]
        return []
    if 2 in f:
        return f[2][-1]
    if 3 in f:
        return _signed(f[3][-1])
    if 4 in f:
        return float(np.frombuffer(f[4][-1], "<f4")[0])
    if 5 in f:
        return bool(f[5][-1])
    if 6 in f:
        return DTYPES.get(f[6][-1], f[6][-1])
    if 7 in f:
        return shape(f[7][-1])
    if 8 in f:
        return tensor(f[8][-1])
    if 10 in f:
        return _str(fields(f[10][-1]), 1)  # a function reference: its name
    return None


@dataclass(frozen=True)
class Node:
    """A NodeDef: inputs as written in the function body (``node:output_arg:index``,
    a bare argument name, or ``^node`` for a control input)."""

    name: str
    op: str
    inputs: tuple[str, ...]
    attrs: dict[str, Any]


@dataclass(frozen=True)
class Function:
    """A FunctionDef: ordered input and output argument names, the attributes of each
    input argument (e.g. ``_output_shapes``, ``_user_specified_name``), nodes, and the
    map from output argument to the tensor that feeds it."""

    name: str
    input_args: tuple[str, ...]
    output_args: tuple[str, ...]
    arg_attrs: tuple[dict[str, Any], ...]
    nodes: dict[str, Node]
    returns: dict[str, str]


def _node(buf: bytes) -> Node:
    f = fields(buf)
    attrs = {k: attr(v) for k, v in _map(f, 5)}
    return Node(_str(f, 1), _str(f, 2), tuple(s.decode() for s in f.get(3, [])), attrs)


def _arg_names(op_def: Fields, number: int) -> tuple[str, ...]:
    return tuple(_str(fields(a), 1) for a in op_def.get(number, []))


def _function(buf: bytes) -> Function:
    f = fields(buf)
    sig = fields(f[1][-1]) if 1 in f else {}
    inputs = _arg_names(sig, 2)
    arg_attrs: list[dict[str, Any]] = [{} for _ in inputs]
    for entry in f.get(7, []):  # map<uint32, ArgAttrs{map<string, AttrValue> attr = 1}>
        e = fields(entry)
        index = _int(e, 1)
        if index < len(inputs):
            arg_attrs[index] = {k: attr(v) for k, v in _map(fields(e.get(2, [b""])[-1]), 1)}
    nodes = [_node(n) for n in f.get(3, [])]
    returns = {k: v.decode() for k, v in _map(f, 4)}
    return Function(_str(sig, 1), inputs, _arg_names(sig, 3), tuple(arg_attrs), {n.name: n for n in nodes}, returns)


def read_functions(path: str | Path) -> dict[str, Function]:
    """Parse ``saved_model.pb``: the graph functions of its first MetaGraphDef, by name."""
    data = Path(path).read_bytes()
    try:
        top = fields(data)
        if 2 not in top:
            raise SavedModelError("no MetaGraphDef (field 2)")
        meta = fields(top[2][0])
        if 2 not in meta:
            raise SavedModelError("the MetaGraphDef has no GraphDef")
        graph = fields(meta[2][-1])
        library = fields(graph[2][-1]) if 2 in graph else {}
        functions = [_function(fn) for fn in library.get(1, [])]
    except (SavedModelError, UnicodeDecodeError, KeyError, IndexError, TypeError, ValueError) as err:
        raise SavedModelError(f"{path} is not a readable TensorFlow SavedModel: {err}") from err
    return {fn.name: fn for fn in functions}
