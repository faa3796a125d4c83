"""Write numpy arrays as a ``tf.train.Checkpoint`` bundle (``<prefix>.index`` + one data shard) without
TensorFlow, for tests that need a checkpoint too large to commit (the released RT-1 layout, 141 MB).

The layout is TensorFlow's: an SSTable index (one uncompressed data block of ``BundleEntryProto`` values
under ``<name>/.ATTRIBUTES/VARIABLE_VALUE`` keys, sorted, after the empty header key; an index block; an empty
metaindex block; the 48-byte footer) and the raw little-endian tensors in ``<prefix>.data-00000-of-00001``.
Block checksums are written as zero (``lerobot_rt1.tf_checkpoint`` does not read them; TensorFlow would).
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


def write_bundle(prefix: str | Path, tensors: dict[str, np.ndarray]) -> Path:
    """Write ``tensors`` (name -> array) as the bundle ``prefix``; returns ``prefix``."""
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    entries, offset = [(b"", _field(1, 1) + _field(3, _field(1, 1)))], 0  # header: one shard, version 1
    with open(f"{prefix}.data-00000-of-00001", "wb") as data:
        for name in sorted(tensors, key=lambda n: f"{n}/.ATTRIBUTES/VARIABLE_VALUE".encode()):
            array = np.array(tensors[name], order="C")
            raw = array.astype(array.dtype.newbyteorder("<")).tobytes()
            data.write(raw)
            key = f"{name}/.ATTRIBUTES/VARIABLE_VALUE".encode()
            entries.append((key, _entry(_DTYPES[array.dtype], array.shape, offset, len(raw))))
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
