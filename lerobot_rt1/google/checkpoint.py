"""Read a TensorFlow ``tf.train.Checkpoint`` bundle without TensorFlow.

A bundle is ``<prefix>.index``, an SSTable (LevelDB's table format; its blocks uncompressed or
snappy-compressed) mapping each tensor's name to a ``BundleEntryProto`` (dtype, shape, shard, offset,
size), and ``<prefix>.data-NNNNN-of-MMMMM`` shards holding the tensors' raw little-endian bytes.
``read_index`` lists the tensors, ``TFCheckpoint`` reads them as numpy arrays. Snappy blocks are
decompressed with pyarrow (already installed with LeRobot's datasets).

Names are the checkpoint's object paths with the ``/.ATTRIBUTES/VARIABLE_VALUE`` suffix dropped, e.g.
``agent/_actor_network/_transformer/_output_tokens/kernel``.

A TF SavedModel keeps its variables in such a bundle too (``<folder>/variables/variables``), under the
keys of the exported object (a tf_agents policy: ``model_variables/0``, ...); the bundle's object graph
(``_CHECKPOINTABLE_OBJECT_GRAPH``, a ``TrackableObjectGraph``) still holds every object's children, so
``object_paths`` names each variable by its path below any object of the graph.
"""

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_MAGIC = 0xDB4775248B80FB57
_FOOTER = 48
_SUFFIX = "/.ATTRIBUTES/VARIABLE_VALUE"
# tensorflow/core/framework/types.proto -> numpy (strings, resources and variants are not tensors of numbers)
_DTYPES = {1: np.float32, 2: np.float64, 3: np.int32, 4: np.uint8, 5: np.int16, 6: np.int8, 9: np.int64,
           10: np.bool_, 17: np.uint16, 19: np.float16, 22: np.uint32, 23: np.uint64}
_DT_STRING, _DT_BFLOAT16 = 7, 14


@dataclass(frozen=True)
class Entry:
    """One tensor of the bundle: numpy dtype name (``"string"`` / ``"bfloat16"`` for those), shape, where it lies."""

    dtype: str
    shape: tuple[int, ...]
    shard: int
    offset: int
    size: int


class BundleError(ValueError):
    """The file is not a readable ``tf.train.Checkpoint`` bundle (the message names the file and what)."""


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if i >= len(buf):
            raise IndexError("varint runs past the end")
        byte = buf[i]
        i += 1
        result |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return result, i


def _fields(buf: bytes):
    """(field number, wire type, value) of a protobuf message: ints for varints and fixed, bytes for
    length-delimited fields."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = struct.unpack_from("<Q", buf, i)[0], i + 8
        elif wire == 2:
            length, i = _varint(buf, i)
            value, i = buf[i : i + length], i + length
        elif wire == 5:
            value, i = struct.unpack_from("<I", buf, i)[0], i + 4
        else:
            raise ValueError(f"protobuf wire type {wire}")
        yield number, wire, value


def _entry(value: bytes) -> Entry:
    """A ``BundleEntryProto``: dtype (1), shape (2: repeated dim (2) with size (1)), shard_id (3),
    offset (4), size (5); crc32c (6) and slices (7) are not used."""
    dtype, shape, shard, offset, size = 0, [], 0, 0, 0
    for number, _, field in _fields(value):
        if number == 1:
            dtype = field
        elif number == 2:
            for dim_number, _, dim in _fields(field):
                if dim_number == 2:
                    shape.append(next((v for n, _, v in _fields(dim) if n == 1), 0))
        elif number == 3:
            shard = field
        elif number == 4:
            offset = field
        elif number == 5:
            size = field
        elif number == 7:
            raise ValueError("a partitioned (sliced) variable")
    name = {_DT_STRING: "string", _DT_BFLOAT16: "bfloat16"}.get(dtype) or np.dtype(_DTYPES.get(dtype, "V")).name
    if dtype not in _DTYPES and dtype not in (_DT_STRING, _DT_BFLOAT16):
        name = f"dtype-{dtype}"
    return Entry(name, tuple(shape), shard, offset, size)


def _block(data: bytes, offset: int, size: int) -> bytes:
    """An SSTable block's contents: ``size`` bytes at ``offset``, then a type byte (0 raw, 1 snappy) and a CRC."""
    contents, kind = data[offset : offset + size], data[offset + size]
    if kind == 0:
        return contents
    if kind == 1:
        import pyarrow

        length, _ = _varint(contents, 0)  # snappy's raw format starts with the uncompressed length
        return pyarrow.decompress(contents, decompressed_size=length, codec="snappy").to_pybytes()
    raise ValueError(f"block compression type {kind}")


def _block_entries(block: bytes):
    """(key, value) pairs of a block (keys prefix-compressed against the previous one)."""
    restarts = struct.unpack_from("<I", block, len(block) - 4)[0]
    end, i, key = len(block) - 4 - 4 * restarts, 0, b""
    while i < end:
        shared, i = _varint(block, i)
        unshared, i = _varint(block, i)
        length, i = _varint(block, i)
        key = key[:shared] + block[i : i + unshared]
        i += unshared
        yield key, block[i : i + length]
        i += length


def read_index(index: str | Path) -> dict[str, Entry]:
    """Every tensor of the bundle whose index file is ``index`` (``<prefix>.index``), by name, in the
    index's (sorted) order; the bundle's header (the empty key) is left out."""
    index = Path(index)
    try:
        data = index.read_bytes()
    except OSError as error:
        raise BundleError(f"{index}: cannot read the checkpoint index ({error.strerror})") from None
    if len(data) < _FOOTER or struct.unpack_from("<Q", data, len(data) - 8)[0] != _MAGIC:
        raise BundleError(f"{index}: not a TensorFlow checkpoint index (no SSTable footer)")
    try:
        _, i = _varint(data, len(data) - _FOOTER)  # the metaindex handle (unused)
        _, i = _varint(data, i)
        index_offset, i = _varint(data, i)
        index_size, _ = _varint(data, i)
        entries = {}
        for _, handle in _block_entries(_block(data, index_offset, index_size)):
            block_offset, j = _varint(handle, 0)
            block_size, _ = _varint(handle, j)
            for key, value in _block_entries(_block(data, block_offset, block_size)):
                if key:
                    name = key.decode()
                    entries[name.removesuffix(_SUFFIX)] = _entry(value)
    except (IndexError, ValueError, struct.error, UnicodeDecodeError) as error:
        raise BundleError(f"{index}: unreadable checkpoint index ({error})") from None
    return entries


class TFCheckpoint:
    """A ``tf.train.Checkpoint`` bundle: ``prefix`` (``.../ckpt-424760``), or its ``.index`` file, or a
    folder holding one ``*.index``.

    >>> ckpt = TFCheckpoint("trained_checkpoints/rt1main")
    >>> ckpt.entries["agent/_actor_network/_transformer/_output_tokens/kernel"].shape
    (512, 256)
    >>> ckpt.read("agent/_actor_network/_transformer/_output_tokens/kernel")  # np.ndarray (512, 256) float32
    """

    def __init__(self, source: str | Path):
        source = Path(source)
        if source.is_dir():
            indexes = sorted(source.glob("*.index"))
            if len(indexes) != 1:
                found = ", ".join(p.name for p in indexes) or "none"
                raise BundleError(f"{source}: expected one *.index checkpoint file in the folder, found {found}")
            source = indexes[0]
        self.prefix = source.with_suffix("") if source.suffix == ".index" else source
        self.entries = read_index(self.prefix.with_name(self.prefix.name + ".index"))
        self.num_shards = 1 + max((e.shard for e in self.entries.values()), default=0)

    def shard_path(self, shard: int) -> Path:
        return self.prefix.with_name(f"{self.prefix.name}.data-{shard:05d}-of-{self.num_shards:05d}")

    def variables(self) -> dict[str, Entry]:
        """The numeric tensors (variables; not the object graph, strings or save counters' bookkeeping)."""
        return {n: e for n, e in self.entries.items() if e.dtype in {np.dtype(d).name for d in _DTYPES.values()}}

    def _raw(self, name: str) -> bytes:
        if name not in self.entries:
            raise KeyError(f"{name!r} is not in {self.prefix}.index ({len(self.entries)} tensors)")
        entry = self.entries[name]
        path = self.shard_path(entry.shard)
        try:
            with open(path, "rb") as f:
                f.seek(entry.offset)
                raw = f.read(entry.size)
        except OSError as error:
            raise BundleError(f"{path}: cannot read the checkpoint's data ({error.strerror})") from None
        if len(raw) != entry.size:
            hint = " (a Git LFS pointer? fetch the file with `git lfs pull`)" if path.stat().st_size < 1024 else ""
            raise BundleError(f"{path}: {name} lies at bytes {entry.offset}-{entry.offset + entry.size}, "
                              f"the file has {path.stat().st_size}{hint}")
        return raw

    def read(self, name: str) -> np.ndarray:
        """The tensor ``name`` as a numpy array of its shape (a copy, not a view of the file)."""
        entry = self.entries.get(name)
        if entry is not None and entry.dtype not in {np.dtype(d).name for d in _DTYPES.values()}:
            raise BundleError(f"{name}: a {entry.dtype} tensor; only numeric tensors are read")
        raw = self._raw(name)
        dtype = np.dtype(entry.dtype).newbyteorder("<")
        if int(np.prod(entry.shape, dtype=np.int64)) * dtype.itemsize != entry.size:
            raise BundleError(f"{name}: {entry.size} bytes in the index for shape {entry.shape} {entry.dtype}")
        return np.frombuffer(raw, dtype=dtype).reshape(entry.shape).astype(dtype.newbyteorder("="))

    def read_strings(self, name: str) -> list[bytes]:
        """A string tensor's elements, flattened: the bundle stores each element's length (varint), a
        4-byte checksum of the lengths, then the bytes."""
        entry = self.entries.get(name)
        if entry is not None and entry.dtype != "string":
            raise BundleError(f"{name}: a {entry.dtype} tensor, not strings")
        raw = self._raw(name)
        try:
            lengths, i = [], 0
            for _ in range(int(np.prod(entry.shape, dtype=np.int64))):
                length, i = _varint(raw, i)
                lengths.append(length)
            i += 4
            out = []
            for length in lengths:
                out.append(raw[i : i + length])
                i += length
        except IndexError:
            raise BundleError(f"{name}: string tensor runs past its {entry.size} bytes") from None
        if i != len(raw):
            raise BundleError(f"{name}: string tensor of {len(raw)} bytes holds {i}")
        return out

    def object_paths(self, is_root, skip=lambda name: False) -> dict[str, str]:
        """{path below the object: tensor name} for every variable under the first object of the bundle's
        object graph for which ``is_root(children)`` is true (``children``: the set of its children's names),
        each variable named by its first path breadth-first, as ``tf.train.Checkpoint`` names them, through
        no child for which ``skip(name)`` is true (a SavedModel adds aliases such as Keras' ``variables``)."""
        if GRAPH not in self.entries:
            raise BundleError(f"{self.prefix}.index has no object graph ({GRAPH})")
        nodes = _object_graph(self.read_strings(GRAPH)[0])
        start = next((i for i, (children, _) in enumerate(nodes) if is_root({n for _, n in children})), None)
        if start is None:
            raise BundleError(f"{self.prefix}: no object of the sought kind in its object graph ({len(nodes)} objects)")
        paths, seen, queue = {}, {start}, [(start, "")]
        for node, path in queue:
            children, key = nodes[node]
            if key is not None and path:
                paths[path] = key.removesuffix(_SUFFIX)
            for child, name in children:
                if child not in seen and not skip(name):
                    seen.add(child)
                    queue.append((child, f"{path}/{name}" if path else name))
        return paths


GRAPH = "_CHECKPOINTABLE_OBJECT_GRAPH"


def _object_graph(data: bytes) -> list[tuple[list[tuple[int, str]], str | None]]:
    """A ``TrackableObjectGraph``: per object (field 1), its children (field 1: ``ObjectReference`` node_id 1,
    local_name 2) and the checkpoint key (3) of its ``VARIABLE_VALUE`` attribute (field 2), if any."""
    nodes = []
    try:
        for number, _, node in _fields(data):
            if number != 1:
                continue
            children, key = [], None
            for field, _, value in _fields(node):
                if field == 1:
                    ref = dict((n, v) for n, _, v in _fields(value))
                    children.append((ref.get(1, 0), ref.get(2, b"").decode()))
                elif field == 2:
                    attribute = dict((n, v) for n, _, v in _fields(value))
                    if attribute.get(1, b"") == b"VARIABLE_VALUE":
                        key = attribute.get(3, b"").decode()
            nodes.append((children, key))
    except (IndexError, ValueError, struct.error, UnicodeDecodeError) as error:
        raise BundleError(f"unreadable object graph ({error})") from None
    return nodes
