"""Read a legacy (pre-zip, torch < 1.6) ``torch.save`` file without torch.

The legacy format is a concatenation of pickles followed by raw storages:
magic number, protocol version, system info, the object pickle (storages are
referenced through persistent ids), the list of storage keys, and then for each
key an int64 element count and the little-endian storage bytes.

The unpickler is restricted: it only resolves the handful of globals a state
dict needs, so a malicious or unexpected file fails instead of running code.
"""

from __future__ import annotations

import collections
import io
import pickle
import struct
from pathlib import Path

import numpy as np

LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
LEGACY_PROTOCOL = 1001

_STORAGE_DTYPES = {
    "FloatStorage": np.float32,
    "DoubleStorage": np.float64,
    "HalfStorage": np.float16,
    "LongStorage": np.int64,
    "IntStorage": np.int32,
    "ShortStorage": np.int16,
    "CharStorage": np.int8,
    "ByteStorage": np.uint8,
    "BoolStorage": np.bool_,
}


class TorchLegacyError(ValueError):
    """The file is not a legacy torch pickle we can read safely."""


class _StorageType:
    def __init__(self, name: str):
        self.name = name
        self.dtype = np.dtype(_STORAGE_DTYPES[name])


class _Storage:
    def __init__(self, dtype: np.dtype, numel: int):
        self.dtype = dtype
        self.numel = numel
        self.data: np.ndarray | None = None


class _PendingTensor:
    """A tensor whose storage bytes come after the object pickle."""

    def __init__(self, storage: _Storage, offset: int, size: tuple, stride: tuple):
        self.storage = storage
        self.offset = offset
        self.size = tuple(size)
        self.stride = tuple(stride)

    def materialise(self) -> np.ndarray:
        if self.storage.data is None:
            raise TorchLegacyError("tensor storage was never read from the file")
        base = self.storage.data
        itemsize = base.dtype.itemsize
        if len(self.size) == 0:
            return base[self.offset : self.offset + 1].reshape(()).copy()
        needed = self.offset + sum((s - 1) * st for s, st in zip(self.size, self.stride)) + 1
        if needed > base.size:
            raise TorchLegacyError(f"tensor of size {self.size} stride {self.stride} overruns its storage of {base.size}")
        view = np.lib.stride_tricks.as_strided(
            base[self.offset :], shape=self.size, strides=tuple(s * itemsize for s in self.stride)
        )
        return np.ascontiguousarray(view)


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None, metadata=None):
    return _PendingTensor(storage, storage_offset, size, stride)


def _rebuild_tensor(storage, storage_offset, size, stride):
    return _PendingTensor(storage, storage_offset, size, stride)


def _rebuild_parameter(data, requires_grad, backward_hooks):
    return data


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, storages: dict):
        super().__init__(file)
        self._storages = storages

    def find_class(self, module, name):
        if module == "collections" and name == "OrderedDict":
            return collections.OrderedDict
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return _rebuild_tensor_v2
        if module == "torch._utils" and name == "_rebuild_tensor":
            return _rebuild_tensor
        if module == "torch._utils" and name == "_rebuild_parameter":
            return _rebuild_parameter
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name)
        raise TorchLegacyError(f"refusing to load global {module}.{name} from a weight file")

    def persistent_load(self, saved_id):
        if not isinstance(saved_id, tuple) or not saved_id:
            raise TorchLegacyError(f"unexpected persistent id {saved_id!r}")
        kind = saved_id[0]
        if kind == "module":
            return None
        if kind != "storage":
            raise TorchLegacyError(f"unexpected persistent id kind {kind!r}")
        storage_type, root_key, _location, numel, view_metadata = saved_id[1:]
        if not isinstance(storage_type, _StorageType):
            raise TorchLegacyError(f"unexpected storage type {storage_type!r}")
        if view_metadata is not None:
            raise TorchLegacyError("storage views are not supported")
        if root_key not in self._storages:
            self._storages[root_key] = _Storage(storage_type.dtype, numel)
        return self._storages[root_key]


def _load_plain(stream):
    # The header pickles hold only ints and dicts; still use the restricted loader.
    return _RestrictedUnpickler(stream, {}).load()


def load_state_dict(path: Path) -> "collections.OrderedDict[str, np.ndarray]":
    """Load a legacy torch state dict as name -> numpy array (copies, little-endian)."""
    raw = Path(path).read_bytes()
    stream = io.BytesIO(raw)
    magic = _load_plain(stream)
    if magic != LEGACY_MAGIC:
        raise TorchLegacyError(f"{path}: not a legacy torch file (magic {magic!r}); zip-format files are not handled here")
    protocol = _load_plain(stream)
    if protocol != LEGACY_PROTOCOL:
        raise TorchLegacyError(f"{path}: legacy protocol {protocol!r}, expected {LEGACY_PROTOCOL}")
    sys_info = _load_plain(stream)
    if not sys_info.get("little_endian", False):
        raise TorchLegacyError(f"{path}: big-endian files are not supported")
    storages: dict = {}
    objects = _RestrictedUnpickler(stream, storages).load()
    keys = _load_plain(stream)
    for key in keys:
        storage = storages[key]
        (count,) = struct.unpack("<q", stream.read(8))
        if count != storage.numel:
            raise TorchLegacyError(f"{path}: storage {key} holds {count} elements, header said {storage.numel}")
        nbytes = count * storage.dtype.itemsize
        chunk = stream.read(nbytes)
        if len(chunk) != nbytes:
            raise TorchLegacyError(f"{path}: storage {key} truncated ({len(chunk)} of {nbytes} bytes)")
        storage.data = np.frombuffer(chunk, dtype=storage.dtype.newbyteorder("<")).copy()
    if not isinstance(objects, collections.OrderedDict) and not isinstance(objects, dict):
        raise TorchLegacyError(f"{path}: top-level object is {type(objects).__name__}, expected a state dict")
    result = collections.OrderedDict()
    for name, value in objects.items():
        if not isinstance(value, _PendingTensor):
            raise TorchLegacyError(f"{path}: entry {name!r} is {type(value).__name__}, expected a tensor")
        result[name] = value.materialise()
    return result
