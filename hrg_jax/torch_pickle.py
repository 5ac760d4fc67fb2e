"""Read PyTorch .pt/.pth files without torch and without running code from the file.

Both torch.save formats are read: the zip format (archive/data.pkl + archive/data/<key>) and
the legacy format (magic number, protocol, sys info, pickle, storage keys, raw storages).
The unpickler only rebuilds tensors (as numpy arrays) and plain containers; any other class
(torch.nn modules, the authors' own model classes, yacs configs) becomes an inert
`Placeholder` recording its state, so a whole pickled module can be walked for its
parameters without importing its code. References to the standard library (os.system,
builtins.eval, subprocess.Popen, ...) or to torch/numpy internals are refused.
"""
from __future__ import annotations

import _compat_pickle
import collections
import pickle
import struct
import sys
import zipfile
from pathlib import Path
from typing import Any

import ml_dtypes
import numpy as np

LEGACY_MAGIC = 0x1950A86A20F9469CFC6C

STORAGE_DTYPES: dict[str, Any] = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "BFloat16Storage": ml_dtypes.bfloat16, "LongStorage": np.int64, "IntStorage": np.int32,
    "ShortStorage": np.int16, "CharStorage": np.int8, "ByteStorage": np.uint8,
    "BoolStorage": np.bool_, "UntypedStorage": np.uint8,
}


class UnsafePickleError(pickle.UnpicklingError):
    """The file references a callable that the restricted unpickler refuses to rebuild."""


class Placeholder:
    """Inert stand-in for a pickled class instance: records args, state, items; runs nothing."""

    _qualname = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.__dict__["_args"] = args

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slot state)
            state = {**(state[0] or {}), **(state[1] or {})}
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state

    def __setitem__(self, key: Any, value: Any) -> None:
        self.__dict__.setdefault("_items", {})[key] = value

    def append(self, value: Any) -> None:
        """List-like classes: record appended items."""
        self.__dict__.setdefault("_list", []).append(value)

    def extend(self, values: Any) -> None:
        """List-like classes: record appended items."""
        self.__dict__.setdefault("_list", []).extend(values)

    def __repr__(self) -> str:
        return f"<Placeholder {self._qualname}>"


_PLACEHOLDERS: dict[str, type[Placeholder]] = {}


def placeholder_class(module: str, name: str) -> type[Placeholder]:
    """A Placeholder subclass standing for `module.name` (never imported)."""
    qual = f"{module}.{name}"
    if qual not in _PLACEHOLDERS:
        _PLACEHOLDERS[qual] = type(name, (Placeholder,), {"_qualname": qual, "__module__": __name__})
    return _PLACEHOLDERS[qual]


class _StorageType:
    """A torch storage class, reduced to its element dtype."""

    def __init__(self, name: str) -> None:
        self.name, self.dtype = name, np.dtype(STORAGE_DTYPES[name])


class _Storage:
    """A flat storage; `data` is filled immediately (zip) or after the pickle (legacy)."""

    def __init__(self, dtype: np.dtype, numel: int, data: np.ndarray | None = None) -> None:
        self.dtype, self.numel, self.data = dtype, numel, data


class _PendingTensor:
    """A tensor view of a storage, materialised once the storage bytes are known."""

    def __init__(self, storage: _Storage, offset: int, size: tuple[int, ...], stride: tuple[int, ...]) -> None:
        self.storage, self.offset, self.size, self.stride = storage, offset, tuple(size), tuple(stride)

    def materialise(self) -> np.ndarray:
        """Copy the strided view out of the storage, checking it stays in bounds."""
        data = self.storage.data
        if data is None:
            raise pickle.UnpicklingError("tensor refers to a storage that the file does not contain")
        if any(s < 0 for s in self.size) or any(s < 0 for s in self.stride) or self.offset < 0:
            raise pickle.UnpicklingError(f"invalid tensor size {self.size} / stride {self.stride}")
        if 0 in self.size:
            return np.zeros(self.size, data.dtype)
        last = self.offset + sum((n - 1) * s for n, s in zip(self.size, self.stride))
        if last >= data.size:
            raise pickle.UnpicklingError(
                f"tensor (offset {self.offset}, size {self.size}, stride {self.stride}) reads past its "
                f"storage of {data.size} elements"
            )
        item = data.itemsize
        view = np.lib.stride_tricks.as_strided(
            data[self.offset:], self.size, tuple(s * item for s in self.stride), writeable=False
        )
        return np.array(view)


def _rebuild_tensor_v2(storage: _Storage, offset: int, size: Any, stride: Any, *_: Any) -> Any:
    t = _PendingTensor(storage, offset, size, stride)
    return t.materialise() if storage.data is not None else t


def _rebuild_parameter(data: Any, *_: Any) -> Any:
    return data


def _reconstructor(cls: Any, base: Any, state: Any = None) -> Any:
    if not (isinstance(cls, type) and issubclass(cls, Placeholder)):
        raise UnsafePickleError(f"copyreg._reconstructor called on {cls!r}")
    return cls()


_SAFE: dict[tuple[str, str], Any] = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_tensor"): lambda s, o, size, stride: _rebuild_tensor_v2(s, o, size, stride),
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set, ("builtins", "frozenset"): frozenset,
    ("builtins", "list"): list, ("builtins", "tuple"): tuple, ("builtins", "dict"): dict,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("builtins", "object"): Placeholder,
    ("torch", "Size"): tuple,
}
# Plain value classes that torch modules carry as attributes: rebuilt as placeholders.
_INERT_TORCH = ("torch.nn.modules.", "torch.nn.parameter", "torch.nn.utils.", "torch.ao.nn.")
_INERT_TORCH_NAMES = {"device", "dtype", "float32", "float64", "float16", "bfloat16", "int64", "int32",
                      "uint8", "bool", "strided", "memory_format", "contiguous_format"}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that rebuilds tensors, containers and inert placeholders only."""

    def __init__(self, file: Any, source: str, load_storage: Any) -> None:
        super().__init__(file)
        self.source, self.load_storage = source, load_storage

    def find_class(self, module: str, name: str) -> Any:
        # Protocol 2 pickles name Python 2 modules (__builtin__, copy_reg): map them first.
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        if (module, name) in _SAFE:
            return _SAFE[(module, name)]
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(name)
        if module.startswith(_INERT_TORCH) or (module == "torch" and name in _INERT_TORCH_NAMES):
            return placeholder_class(module, name)
        top = module.split(".")[0]
        if top in sys.stdlib_module_names or top in ("torch", "numpy"):
            raise UnsafePickleError(
                f"refusing to load {self.source}: pickle references {module}.{name} (only tensors, "
                "plain containers and model classes, which are never imported, are allowed)"
            )
        return placeholder_class(module, name)  # the authors' classes, yacs configs, ...

    def persistent_load(self, pid: Any) -> Any:
        if isinstance(pid, tuple) and len(pid) == 4 and pid[0] == "module":
            return pid[1]  # legacy format: (module, class, source file, source); source never run
        if not (isinstance(pid, tuple) and pid and pid[0] == "storage" and len(pid) >= 5):
            raise UnsafePickleError(f"refusing to load {self.source}: unexpected persistent id {pid!r}")
        storage_type, key, _location, numel = pid[1:5]
        if not isinstance(storage_type, _StorageType):
            raise UnsafePickleError(f"refusing to load {self.source}: bad storage type {storage_type!r}")
        return self.load_storage(str(key), storage_type.dtype, int(numel))


def _load_zip(path: Path) -> Any:
    with zipfile.ZipFile(path) as zf:
        pkls = [n for n in zf.namelist() if n.endswith("/data.pkl") and n.count("/") == 1]
        if not pkls:
            raise pickle.UnpicklingError(f"{path}: zip file without <archive>/data.pkl; not a torch.save file")
        prefix = pkls[0][: -len("data.pkl")]
        storages: dict[str, _Storage] = {}

        def load_storage(key: str, dtype: np.dtype, numel: int) -> _Storage:
            if key not in storages:
                raw = zf.read(f"{prefix}data/{key}")
                storages[key] = _Storage(dtype, numel, np.frombuffer(raw, dtype=dtype.newbyteorder("<")))
            return storages[key]

        with zf.open(pkls[0]) as f:
            return RestrictedUnpickler(f, str(path), load_storage).load()


def _load_legacy(path: Path) -> Any:
    storages: dict[str, _Storage] = {}

    def load_storage(key: str, dtype: np.dtype, numel: int) -> _Storage:
        return storages.setdefault(key, _Storage(dtype, numel))

    with open(path, "rb") as f:
        def unpickle() -> Any:
            return RestrictedUnpickler(f, str(path), load_storage).load()

        if unpickle() != LEGACY_MAGIC:
            raise pickle.UnpicklingError(f"{path}: neither a torch zip file nor a legacy torch.save file")
        if unpickle() != 1001:
            raise pickle.UnpicklingError(f"{path}: unsupported legacy torch protocol version")
        unpickle()  # sys info (endianness, type sizes)
        obj = unpickle()
        keys = unpickle()
        for key in keys:
            st = storages[str(key)]
            (numel,) = struct.unpack("<q", f.read(8))
            raw = f.read(numel * st.dtype.itemsize)
            if numel != st.numel or len(raw) != numel * st.dtype.itemsize:
                raise pickle.UnpicklingError(f"{path}: truncated storage {key}")
            st.data = np.frombuffer(raw, dtype=st.dtype.newbyteorder("<"))
    return _resolve(obj, set())


def _resolve(obj: Any, seen: set[int]) -> Any:
    """Replace pending tensors (legacy format) by arrays throughout a loaded object."""
    if isinstance(obj, _PendingTensor):
        return obj.materialise()
    if id(obj) in seen:
        return obj
    seen.add(id(obj))
    if isinstance(obj, dict):
        for k, v in obj.items():
            obj[k] = _resolve(v, seen)
    elif isinstance(obj, list):
        obj[:] = [_resolve(v, seen) for v in obj]
    elif isinstance(obj, tuple):
        return tuple(_resolve(v, seen) for v in obj)
    elif isinstance(obj, Placeholder):
        for k, v in list(obj.__dict__.items()):
            obj.__dict__[k] = _resolve(v, seen)
    return obj


def load(path: str | Path) -> Any:
    """Load a torch.save file: tensors become numpy arrays, other classes Placeholders."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return _load_zip(path) if zipfile.is_zipfile(path) else _load_legacy(path)


def module_state_dict(obj: Placeholder, prefix: str = "") -> dict[str, np.ndarray]:
    """The state_dict of a pickled torch nn.Module placeholder (parameters and persistent buffers)."""
    out: dict[str, np.ndarray] = {}
    d = obj.__dict__
    skip = set(d.get("_non_persistent_buffers_set") or ())
    for group in ("_parameters", "_buffers"):
        for k, v in (d.get(group) or {}).items():
            if v is not None and k not in skip:
                out[prefix + k] = v
    for k, child in (d.get("_modules") or {}).items():
        if child is not None:
            out.update(module_state_dict(child, f"{prefix}{k}."))
    return out
