"""Write numpy arrays as a ``tf.train.Checkpoint`` bundle (``<prefix>.index`` + one data shard) without
TensorFlow, for tests that need a checkpoint too large to commit (the released RT-1 layout, 141 MB).

The layout is TensorFlow's: an SSTable index (one uncompressed data block of ``BundleEntryProto`` values
under ``<name>/.ATTRIBUTES/VARIABLE_VALUE`` keys, sorted, after the empty header key; an index block; an empty
metaindex block; the 48-byte footer) and the raw little-endian tensors in ``<prefix>.data-00000-of-00001``.
Block checksums are written as zero (``lerobot_rt1.google.checkpoint`` does not read them; TensorFlow would).
The reader is checked against a bundle TensorFlow wrote itself in ``tests/fixtures/tf_bundle/``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_DTYPES = {np.dtype(np.float32): 1, np.dtype(np.float64): 2, np.dtype(np.int32): 3, np.dtype(np.int64): 9}
_MAGIC = 0xDB4775248B80FB57


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, value: int | bytes) -> bytes:
    if isinstance(value, bytes):
        return _varint(number << 3 | 2) + _varint(len(value)) + value
    return _varint(number << 3) + _varint(value)


def _entry(dtype: int, shape: tuple[int, ...], offset: int, size: int) -> bytes:
    dims = b"".join(_field(2, _field(1, d)) for d in shape)
    return _field(1, dtype) + _field(2, dims) + _field(3, 0) + _field(4, offset) + _field(5, size)


def _block(entries: list[tuple[bytes, bytes]]) -> bytes:
    """An SSTable block of full (not prefix-shared) keys, one restart point, then type byte 0 and a zero CRC."""
    body = b"".join(_varint(0) + _varint(len(k)) + _varint(len(v)) + k + v for k, v in entries)
    return body + struct.pack("<II", 0, 1) + b"\x00" + b"\x00" * 4


GRAPH = "_CHECKPOINTABLE_OBJECT_GRAPH"
_DT_STRING = 7


def write_bundle(prefix: str | Path, tensors: dict[str, np.ndarray], object_graph: bytes | None = None) -> Path:
    """Write ``tensors`` (name -> array) as the bundle ``prefix``, with ``object_graph`` (a serialized
    ``TrackableObjectGraph``) as its scalar string tensor ``_CHECKPOINTABLE_OBJECT_GRAPH``; returns ``prefix``."""
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    entries, offset = [(b"", _field(1, 1) + _field(3, _field(1, 1)))], 0  # header: one shard, version 1
    keys = {f"{n}/.ATTRIBUTES/VARIABLE_VALUE".encode(): n for n in tensors}
    if object_graph is not None:
        keys[GRAPH.encode()] = GRAPH
    with open(f"{prefix}.data-00000-of-00001", "wb") as data:
        for key in sorted(keys):
            if keys[key] == GRAPH:  # a string tensor: each element's length, a 4-byte checksum, the bytes
                raw, dtype, shape = _varint(len(object_graph)) + b"\x00" * 4 + object_graph, _DT_STRING, ()
            else:
                array = np.array(tensors[keys[key]], order="C")
                raw = array.astype(array.dtype.newbyteorder("<")).tobytes()
                dtype, shape = _DTYPES[array.dtype], array.shape
            data.write(raw)
            entries.append((key, _entry(dtype, shape, offset, len(raw))))
            offset += len(raw)
    data_block = _block(entries)
    size = len(data_block) - 5
    index_block = _block([(entries[-1][0], _varint(0) + _varint(size))])
    meta_block = _block([])
    meta_at, index_at = len(data_block), len(data_block) + len(meta_block)
    handles = _varint(meta_at) + _varint(len(meta_block) - 5) + _varint(index_at) + _varint(len(index_block) - 5)
    footer = handles.ljust(40, b"\x00") + struct.pack("<Q", _MAGIC)
    Path(f"{prefix}.index").write_bytes(data_block + meta_block + index_block + footer)
    return prefix


def policy_saver_layout(tensors: dict[str, np.ndarray], network: str = "agent/_actor_network/"):
    """``tensors`` named as in a ``tf.train.Checkpoint`` (under ``network``) rearranged as tf_agents'
    ``PolicySaver`` keeps them in a SavedModel's variables: keys ``model_variables/N`` and ``train_step``, and an
    object graph in which the network sits at ``_all_assets/0/ref`` (a TrackableReference) with its own paths,
    and, first among its children, the alias Keras adds in a SavedModel: ``variables/N``.
    Returns (tensors by key, the serialized ``TrackableObjectGraph``)."""
    names = sorted(n for n in tensors if n.startswith(network))
    nodes: list[dict] = [{"children": []} for _ in range(5)]  # root, model_variables, train_step, _all_assets, ref
    nodes[0]["children"] = [(1, "model_variables"), (2, "train_step"), (3, "_all_assets")]
    nodes[2]["key"] = "train_step"
    nodes[3]["children"] = [(4, "0")]
    net, aliases = len(nodes), len(nodes) + 1
    nodes += [{"children": [(aliases, "variables")]}, {"children": []}]  # Keras' list of a layer's variables
    nodes[4]["children"] = [(net, "ref"), (net, "1")]
    by_path: dict[str, int] = {"": net}
    out = {"train_step": np.array(0, dtype=np.int64)}
    for i, name in enumerate(names):
        parent, path = net, ""
        parts = name.removeprefix(network).split("/")
        for part in parts:
            path = f"{path}/{part}" if path else part
            if path not in by_path:
                by_path[path] = len(nodes)
                nodes.append({"children": []})
                nodes[parent]["children"].append((by_path[path], part))
            parent = by_path[path]
        nodes[parent]["key"] = f"model_variables/{i}"
        nodes[1]["children"].append((parent, str(i)))
        nodes[aliases]["children"].append((parent, str(i)))
        out[f"model_variables/{i}"] = tensors[name]
    graph = b""
    for node in nodes:
        body = b"".join(_field(1, _field(1, child) + _field(2, local.encode())) for child, local in node["children"])
        if "key" in node:
            key = f"{node['key']}/.ATTRIBUTES/VARIABLE_VALUE".encode()
            body += _field(2, _field(1, b"VARIABLE_VALUE") + _field(2, b"Variable") + _field(3, key))
        graph += _field(1, body)
    return out, graph
