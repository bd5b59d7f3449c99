"""A file of tensors plus JSON, with no pickle: curio's checkpoints and loop states.

Layout: the 8 bytes ``CURIOTNS``, the header's length (8 bytes, little-endian),
the header (UTF-8 JSON), then the tensors' raw bytes, each at an offset that is
a multiple of 64. The header holds a ``kind`` (what the file is), the tensors'
dtypes, shapes and offsets, a SHA-256 of the kind, the tree, the tensor
descriptions and the tensor bytes (so a changed byte anywhere is found), and the ``tree``:
the saved object as JSON in which tensors are ``{"__tensor__": i}``, tuples
``{"__tuple__": [...]}``, dicts ``{"__dict__": [[key, value], ...]}`` (keys
str, int, float, bool or None) and TensorDicts ``{"__tensordict__": ...}``.

Loading parses JSON and copies bytes; nothing in a file can make it run code.
Every offset, size, dtype and shape is checked against the file before any
byte is read as a tensor, and the checksum is checked (``verify=True``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from curio._checks import is_int
from curio._io import atomic_write, parse_json

__all__ = ["MAGIC", "save_tensors", "load_tensors", "TensorFileError"]

MAGIC = b"CURIOTNS"
_VERSION = 1
_ALIGN = 64
_MAX_HEADER = 256 * 2**20
_MAX_DEPTH = 64  # nesting of the tree (dicts, lists, tuples, TensorDicts) a file may hold
_MAX_DIMS = 32  # dimensions of a stored tensor
_MAX_TENSORS = 2**20  # tensors in one file
_DTYPES: dict[str, torch.dtype] = {
    name: getattr(torch, name)
    for name in ("float16", "bfloat16", "float32", "float64", "complex64", "complex128", "uint8", "int8", "int16",
                 "int32", "int64", "bool")
}
_KEY_TYPES = (str, int, float, bool, type(None))


class TensorFileError(ValueError):
    """A tensor file that is missing parts, corrupt, or not what was asked for."""


def _dtype_name(dtype: torch.dtype) -> str:
    name = str(dtype).removeprefix("torch.")
    if name not in _DTYPES:
        raise TypeError(f"cannot store tensors of dtype {dtype}")
    return name


def _encode(obj: Any, tensors: list[torch.Tensor], where: str, depth: int = 0) -> Any:
    if depth > _MAX_DEPTH:
        raise ValueError(f"cannot store {where}: nested deeper than {_MAX_DEPTH} levels")
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else {"__float__": repr(obj)}
    if isinstance(obj, torch.Tensor):
        _dtype_name(obj.dtype)
        if obj.dim() > _MAX_DIMS:
            raise ValueError(f"cannot store {where}: a tensor of {obj.dim()} dimensions (at most {_MAX_DIMS})")
        tensors.append(obj.detach().to("cpu").contiguous())
        return {"__tensor__": len(tensors) - 1}
    if isinstance(obj, TensorDictBase):
        return {"__tensordict__": {
            "batch_size": list(obj.batch_size),
            "names": list(obj.names) if obj._has_names() else None,
            "items": _encode(obj.to_dict(), tensors, where, depth + 1),
        }}
    if isinstance(obj, (list, tuple)):
        items = [_encode(v, tensors, f"{where}[{i}]", depth + 1) for i, v in enumerate(obj)]
        return {"__tuple__": items} if isinstance(obj, tuple) else items
    if isinstance(obj, dict):
        pairs = []
        for k, v in obj.items():
            if not isinstance(k, _KEY_TYPES):
                raise TypeError(f"cannot store the dict key {k!r} at {where} (keys must be str, int, float, bool or None)")
            pairs.append([k, _encode(v, tensors, f"{where}[{k!r}]", depth + 1)])
        return {"__dict__": pairs}
    raise TypeError(f"cannot store {type(obj).__name__} at {where}: only tensors, TensorDicts, dicts, lists, tuples, "
                    "str, int, float, bool and None")


def save_tensors(path: str | os.PathLike, obj: Any, *, kind: str) -> Path:
    """Write ``obj`` (tensors in dicts, lists, tuples, TensorDicts and JSON values) to ``path`` atomically.

    Examples:
        >>> import tempfile, os
        >>> p = save_tensors(os.path.join(tempfile.mkdtemp(), "s.ct"), {"w": torch.ones(2), 3: (1.5, None)}, kind="demo")
        >>> load_tensors(p, kind="demo")
        {'w': tensor([1., 1.]), 3: (1.5, None)}
    """
    if not isinstance(kind, str) or not kind:
        raise ValueError(f"kind must be a non-empty string, got {kind!r}")
    tensors: list[torch.Tensor] = []
    tree = _encode(obj, tensors, "obj")
    specs, offset, digest = [], 0, hashlib.sha256()
    blob_digest = digest
    chunks: list[bytes | memoryview] = []
    for t in tensors:
        raw = t.reshape(-1).view(torch.uint8).numpy().data if t.numel() else memoryview(b"")
        pad = (-offset) % _ALIGN
        if pad:
            chunks.append(b"\0" * pad)
            digest.update(b"\0" * pad)
            offset += pad
        specs.append({"dtype": _dtype_name(t.dtype), "shape": list(t.shape), "offset": offset, "nbytes": raw.nbytes})
        chunks.append(raw)
        digest.update(raw)
        offset += raw.nbytes
    header = json.dumps({"format": "curio.tensors", "version": _VERSION, "kind": kind, "byteorder": "little",
                         "tensors": specs, "data_bytes": offset, "sha256": _digest(kind, tree, specs, blob_digest),
                         "tree": tree}, separators=(",", ":"), allow_nan=False).encode()

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(MAGIC + len(header).to_bytes(8, "little") + header)
            for c in chunks:
                f.write(c)

    if sys.byteorder != "little":
        raise RuntimeError("curio's tensor files are written on little-endian machines only")
    return atomic_write(path, write)


_HEADER_KEYS = {"format", "version", "kind", "byteorder", "tensors", "data_bytes", "sha256", "tree"}


def _digest(kind: str, tree: Any, specs: list, blob_digest: Any) -> str:
    """SHA-256 over the kind, the tree and tensor descriptions (canonical JSON) and the tensor bytes."""
    h = hashlib.sha256()
    for part in (kind, tree, specs):
        h.update(json.dumps(part, separators=(",", ":"), allow_nan=False).encode() + b"\0")
    h.update(blob_digest.digest())
    return h.hexdigest()


class _Reader:
    """Turns a file's tree back into objects, checking each node; errors name the file and the node's place."""

    def __init__(self, path: str, tensors: list[torch.Tensor], finite: bool) -> None:
        self.path, self.tensors, self.finite = path, tensors, finite

    def fail(self, what: str) -> TensorFileError:
        return TensorFileError(f"{self.path!r} is corrupt: {what}")

    def decode(self, node: Any, where: str = "", depth: int = 0) -> Any:
        if depth > _MAX_DEPTH:
            raise self.fail(f"its tree is nested deeper than {_MAX_DEPTH} levels (at {where or 'the top'})")
        if node is None or isinstance(node, (bool, int, float, str)):
            return node
        if isinstance(node, list):
            return [self.decode(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(node)]
        if not isinstance(node, dict) or len(node) != 1:
            raise self.fail(f"unexpected JSON node {str(node)[:80]}")
        (tag, value), = node.items()
        if tag == "__tensor__":
            if not is_int(value) or not 0 <= value < len(self.tensors):
                raise self.fail(f"tensor reference {value!r} out of range")
            t = self.tensors[value]
            if self.finite and (t.is_floating_point() or t.is_complex()) and t.numel() and not bool(torch.isfinite(t).all()):
                raise TensorFileError(f"{self.path!r} is corrupt: its entry {where or 'obj'} holds NaN or inf")
            return t
        if tag == "__float__":
            if value not in ("nan", "inf", "-inf"):
                raise self.fail(f"bad float {value!r}")
            if self.finite:
                raise TensorFileError(f"{self.path!r} is corrupt: its entry {where or 'obj'} is {value}")
            return float(value)
        if tag == "__tuple__" and isinstance(value, list):
            return tuple(self.decode(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
        if tag == "__dict__" and isinstance(value, list):
            out = {}
            for pair in value:
                if not (isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], _KEY_TYPES)):
                    raise self.fail(f"bad dict entry {str(pair)[:80]}")
                if pair[0] in out:
                    raise self.fail(f"the dict at {where or 'the top'} holds the key {pair[0]!r} twice")
                out[pair[0]] = self.decode(pair[1], f"{where}[{pair[0]!r}]", depth + 1)
            return out
        if tag == "__tensordict__" and isinstance(value, dict) and set(value) == {"batch_size", "names", "items"}:
            bs, names = value["batch_size"], value["names"]
            if not (isinstance(bs, list) and len(bs) <= _MAX_DIMS and all(is_int(b) and b >= 0 for b in bs)
                    and math.prod(max(b, 1) for b in bs) < 2**48):
                raise self.fail(f"bad TensorDict batch size {str(bs)[:80]}")
            if names is not None and not (isinstance(names, list) and len(names) == len(bs)
                                          and all(n is None or isinstance(n, str) for n in names)):
                raise self.fail(f"bad TensorDict names {str(names)[:80]}")
            items = self.decode(value["items"], where, depth + 1)
            if not isinstance(items, dict) or not all(isinstance(k, str) for k in items):
                raise self.fail("a TensorDict's items must be a dict with string keys")
            try:
                return TensorDict(items, batch_size=bs, names=names if names and any(names) else None)
            except (RuntimeError, ValueError, TypeError, IndexError) as e:
                raise self.fail(f"a TensorDict does not fit its batch size ({str(e)[:200]})") from None
        raise self.fail(f"unknown JSON node {str(tag)[:80]!r}")


def load_tensors(path: str | os.PathLike, *, kind: str, verify: bool = True, finite: bool = False) -> Any:
    """Read a file written by :func:`save_tensors` whose kind is ``kind``.

    What the file says is bounded before anything is allocated: the header
    must fit the file, each tensor's bytes must lie inside the file's data
    (so no tensor is larger than the file on disk), and a file holds at most
    2**20 tensors of at most 32 dimensions in a tree at most 64 levels deep.

    Args:
        path: the file.
        kind: the kind the caller expects; a file of another kind is refused.
        verify: check the SHA-256 of the tensor bytes.
        finite: refuse a file whose floating tensors or floats hold a NaN or an infinity (for states that
            must be finite: model weights, normalisation, statistics); the error names the entry.

    Raises:
        FileNotFoundError: no file at ``path``.
        TensorFileError: (a ``ValueError``) not a curio tensor file, another kind, truncated, grown or corrupt,
            or (``finite``) holding a non-finite value; the message names the file.

    Examples:
        >>> import tempfile, os
        >>> p = save_tensors(os.path.join(tempfile.mkdtemp(), "s.ct"), {"mean": torch.tensor([float("nan")])}, kind="demo")
        >>> load_tensors(p, kind="demo", finite=True)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        curio._tensorfile.TensorFileError: '...s.ct' is corrupt: its entry ['mean'] holds NaN or inf
    """
    if not isinstance(finite, bool) or not isinstance(verify, bool):
        raise TypeError(f"verify and finite must be bools, got {verify!r} and {finite!r}")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no file at path={str(path)!r}")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(16)
        if len(head) < 16 or head[:8] != MAGIC:
            raise TensorFileError(f"{str(path)!r} is not a curio tensor file (no {MAGIC.decode()} header): "
                                  "it may be a pickle, which curio never loads")
        n = int.from_bytes(head[8:], "little")
        if n > min(size - 16, _MAX_HEADER):
            raise TensorFileError(f"{str(path)!r} is truncated or corrupt: its header claims {n} bytes, the file has {size}")
        try:
            header = parse_json(f.read(n), "its header")
        except ValueError as e:
            raise TensorFileError(f"{str(path)!r} is corrupt: its header does not parse ({str(e).partition(': ')[2]})") from None
        if (not isinstance(header, dict) or header.get("format") != "curio.tensors" or header.get("version") != _VERSION
                or set(header) != _HEADER_KEYS):
            raise TensorFileError(f"{str(path)!r} is not a curio tensor file of version {_VERSION} (or its header is corrupt)")
        if header.get("kind") != kind:
            raise TensorFileError(f"{str(path)!r} holds a {header.get('kind')!r}, not a {kind!r}")
        if header.get("byteorder") != "little":
            raise TensorFileError(f"{str(path)!r} has byte order {header.get('byteorder')!r}; curio reads 'little'")
        data_bytes, specs = header.get("data_bytes"), header.get("tensors")
        if not is_int(data_bytes) or data_bytes != size - 16 - n or not isinstance(specs, list):
            raise TensorFileError(f"{str(path)!r} is truncated or grown: {size - 16 - n} data bytes, "
                                  f"its header says {str(data_bytes)[:40]}")
        if len(specs) > _MAX_TENSORS:
            raise TensorFileError(f"{str(path)!r} is corrupt: its header lists {len(specs)} tensors (at most {_MAX_TENSORS})")
        for i, s in enumerate(specs):
            ok = (isinstance(s, dict) and set(s) == {"dtype", "shape", "offset", "nbytes"} and isinstance(s["dtype"], str)
                  and s["dtype"] in _DTYPES and isinstance(s["shape"], list) and len(s["shape"]) <= _MAX_DIMS
                  and all(is_int(d) and d >= 0 for d in s["shape"]) and math.prod(max(d, 1) for d in s["shape"]) < 2**48
                  and is_int(s["offset"]) and is_int(s["nbytes"]))
            if not ok:
                raise TensorFileError(f"{str(path)!r} is corrupt: bad description of tensor {i}")
            itemsize = torch.empty((), dtype=_DTYPES[s["dtype"]]).element_size()
            if (s["nbytes"] != math.prod(s["shape"]) * itemsize or s["offset"] < 0 or s["offset"] % _ALIGN
                    or s["offset"] + s["nbytes"] > data_bytes):
                raise TensorFileError(f"{str(path)!r} is corrupt: tensor {i} does not fit the file")
        blob = bytearray(data_bytes)
        if f.readinto(blob) != data_bytes:
            raise TensorFileError(f"{str(path)!r} is truncated")
    try:
        expected = _digest(kind, header["tree"], specs, hashlib.sha256(blob)) if verify else None
    except (TypeError, ValueError, RecursionError):
        expected = ""
    if verify and expected != header.get("sha256"):
        raise TensorFileError(f"{str(path)!r} is corrupt: its checksum does not match its contents")
    tensors = []
    for s in specs:
        dtype, shape = _DTYPES[s["dtype"]], s["shape"]
        if s["nbytes"] == 0:
            tensors.append(torch.empty(shape, dtype=dtype))
        else:
            tensors.append(torch.frombuffer(blob, dtype=dtype, count=math.prod(shape), offset=s["offset"]).reshape(shape))
    return _Reader(str(path), tensors, finite).decode(header.get("tree"))
