"""Minimal ONNX protobuf surgery without the ``onnx`` package (not a runtime dependency).

onnxruntime enforces the fixed input shape that YuNet's file declares (1x3x640x640), while
the graph itself works at any multiple of 32 (its Reshapes use ``-1``). Dropping the declared
shapes of the graph's inputs and outputs, and its ``value_info``, makes the dims free. This
walks the protobuf wire format directly: only the few fields on the path are decoded.
"""

from __future__ import annotations

# Field numbers from onnx.proto3.
_MODEL_GRAPH = 7
_GRAPH_NODE = 1
_NODE_OP_TYPE = 4
_GRAPH_INPUT, _GRAPH_OUTPUT, _GRAPH_VALUE_INFO = 11, 12, 13
_VALUE_INFO_TYPE = 2
_TYPE_TENSOR = 1
_TENSOR_SHAPE = 2


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        if b < 0x80:
            return out, i
        shift += 7


def _encode_varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _fields(buf: bytes):
    """Yield ``(field_number, wire_type, raw_bytes_of_whole_field, payload)`` in order."""
    i, n = 0, len(buf)
    while i < n:
        start = i
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            _, i = _varint(buf, i)
            payload = b""
        elif wire == 1:
            i += 8
            payload = b""
        elif wire == 2:
            length, i = _varint(buf, i)
            payload = buf[i:i + length]
            i += length
        elif wire == 5:
            i += 4
            payload = b""
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        if i > n:
            raise ValueError("truncated protobuf")
        yield field, wire, buf[start:i], payload


def _ld(field: int, payload: bytes) -> bytes:
    return _encode_varint((field << 3) | 2) + _encode_varint(len(payload)) + payload


def _rewrite(buf: bytes, edits: dict[int, object]) -> bytes:
    """Copy a message; for a field in ``edits``: None drops it, a callable maps its payload."""
    out = bytearray()
    for field, wire, raw, payload in _fields(buf):
        if field in edits and wire == 2:
            fn = edits[field]
            if fn is not None:
                out += _ld(field, fn(payload))
        else:
            out += raw
    return bytes(out)


def _free_value_info(vi: bytes) -> bytes:
    def tensor(t: bytes) -> bytes:
        return _rewrite(t, {_TENSOR_SHAPE: None})

    def typ(t: bytes) -> bytes:
        return _rewrite(t, {_TYPE_TENSOR: tensor})

    return _rewrite(vi, {_VALUE_INFO_TYPE: typ})


def free_io_shapes(model_bytes: bytes) -> bytes:
    """Serialized ModelProto -> the same model with unknown input/output shapes."""
    def graph(g: bytes) -> bytes:
        return _rewrite(g, {_GRAPH_INPUT: _free_value_info, _GRAPH_OUTPUT: _free_value_info,
                            _GRAPH_VALUE_INFO: None})

    return _rewrite(model_bytes, {_MODEL_GRAPH: graph})


def op_types(model_bytes: bytes) -> set[str]:
    """The operator types of a serialized ModelProto's main graph (``Conv``, ``QLinearConv``,
    ...): how a model is quantised, without the ``onnx`` package. Subgraphs are not read."""
    out: set[str] = set()
    for field, wire, _, graph in _fields(model_bytes):
        if field != _MODEL_GRAPH or wire != 2:
            continue
        for gf, gw, _, node in _fields(graph):
            if gf != _GRAPH_NODE or gw != 2:
                continue
            for nf, nw, _, op in _fields(node):
                if nf == _NODE_OP_TYPE and nw == 2:
                    out.add(op.decode("utf-8", "replace"))
    return out
