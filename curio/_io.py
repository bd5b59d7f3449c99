"""Atomic writes of files and folders, and the clean-up of what a killed write left.

Every file and folder curio writes goes through here: it is written under a
temporary name beside its target and renamed into place, so that a reader
never sees it half-written and a kill at any point leaves either the old
version or the new one at the target, never a mix and never nothing.

Temporary names are ``.{target}.tmp-{pid}-{token}`` (and, while a folder is
swapped on a file system without an atomic exchange, ``.{target}.old-{pid}-{token}``).
The pid says which process wrote it: :func:`clean_leftovers`, which every write
calls first, removes the temporaries of processes that are no longer running
(and puts back an ``.old-`` folder whose swap a kill interrupted), so the next
run in a place cleans what a killed one left there.
"""

from __future__ import annotations

import ctypes
import errno
import json
import math
import os
import re
import secrets
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from curio._checks import first_non_finite

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "strict_json",
    "json_safe",
    "read_json_marker",
    "parse_json",
    "temp_path",
    "replace_dir",
    "clean_leftovers",
    "fresh_dir",
    "check_file_path",
    "child_path",
    "check_closed",
]

_LEFTOVER = re.compile(r"^\.(?P<target>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)-[0-9a-f]{8}(?:\..*)?$")


def temp_path(path: str | os.PathLike, kind: str = "tmp", suffix: str = "") -> Path:
    """A fresh temporary name beside ``path`` that names this process (nothing is created).

    Examples:
        >>> temp_path("/data/pushes").name.startswith(".pushes.tmp-")
        True
    """
    path = Path(path)
    return path.parent / f".{path.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}{suffix}"


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def clean_leftovers(path: str | os.PathLike) -> list[Path]:
    """Remove what killed writes of ``path`` left beside it; returns what was removed or restored.

    Temporaries of processes that still run (a concurrent write) are left
    alone. An ``.old-`` folder of a dead process is moved back to ``path``
    when ``path`` is missing (its swap was cut between the two renames), and
    removed otherwise.

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / ".x.json.tmp-999999999-0123abcd.json").write_text("half")
        >>> [p.name for p in clean_leftovers(d / "x.json")]
        ['.x.json.tmp-999999999-0123abcd.json']
    """
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        return []
    done: list[Path] = []
    try:
        entries = sorted(parent.iterdir())
    except OSError:
        return []
    for entry in entries:
        m = _LEFTOVER.match(entry.name)
        if m is None or m.group("target") != path.name or _alive(int(m.group("pid"))):
            continue
        if m.group("kind") == "old" and not os.path.lexists(path):
            try:
                os.rename(entry, path)
                done.append(entry)
                continue
            except OSError:
                pass
        _remove(entry)
        done.append(entry)
    return done


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it to ``path``.

    Examples:
        >>> import tempfile, pathlib
        >>> target = pathlib.Path(tempfile.mkdtemp()) / "a" / "x.txt"
        >>> atomic_write_text(target, "hi").read_text()
        'hi'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(path)
    tmp = temp_path(path, suffix=path.suffix)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
    try:
        write(str(tmp))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes | bytearray | memoryview) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def strict_json(obj: Any, where: str | os.PathLike) -> str:
    """``obj`` as indented, strict JSON (no NaN or infinity); a non-finite number is refused naming ``where`` and its place.

    Examples:
        >>> json.loads(strict_json({"a": [1.5, None]}, "t.json"))
        {'a': [1.5, None]}
        >>> strict_json({"a": {"sse": float("nan")}}, "t.json")
        Traceback (most recent call last):
        ...
        ValueError: 't.json' would hold the non-finite number nan at ['a']['sse']; strict JSON holds finite numbers only
    """
    bad = first_non_finite(obj)
    if bad is not None:
        place, value = bad
        if value == "too deep":
            raise ValueError(f"{str(where)!r} would nest deeper than JSON is read back, at {place}")
        raise ValueError(f"{str(where)!r} would hold the non-finite number {value!r} at {place or 'its top'}; "
                         "strict JSON holds finite numbers only")
    return json.dumps(obj, indent=1, allow_nan=False)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented, strict JSON to ``path`` atomically (:func:`strict_json`: a NaN or inf is refused).

    Raises:
        ValueError: ``obj`` holds a non-finite number (the error names the file and where); nothing is written.
    """
    return atomic_write_text(path, strict_json(obj, path))


def json_safe(x: Any) -> Any:
    """``x`` with every non-finite float (in nested dicts, lists and tuples) replaced by None, for strict JSON."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"an object holds the key {key!r} twice")
        out[key] = value
    return out


def parse_json(text: str | bytes, where: str | os.PathLike) -> Any:
    """The JSON value in ``text``, refusing an object that holds a key twice (which value would count is a guess).

    Raises:
        ValueError: ``text`` is not JSON, nests too deep, or repeats a key; the message names ``where``.

    Examples:
        >>> parse_json('{"n": 4}', "metadata.json")
        {'n': 4}
        >>> parse_json('{"n": 4, "n": 40}', "metadata.json")
        Traceback (most recent call last):
        ...
        ValueError: 'metadata.json' does not parse as JSON: an object holds the key 'n' twice
    """
    try:
        if isinstance(text, (bytes, bytearray)):
            text = text.decode("utf-8")
        return json.loads(text, object_pairs_hook=_unique_pairs)
    except RecursionError:
        raise ValueError(f"{str(where)!r} does not parse as JSON: nested too deep") from None
    except (ValueError, UnicodeDecodeError) as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{str(where)!r} does not parse as JSON: {e}") from None


def read_json_marker(path: str | os.PathLike, fmt: str, *, max_bytes: int | None = 2**20) -> dict[str, Any] | None:
    """The JSON object in ``path`` if it is one whose ``"format"`` is ``fmt``, else None (never raises on bad files).

    A file that is missing, not a regular file, larger than ``max_bytes``
    (None: any size), unreadable or not JSON (or JSON that repeats a key) gives None: this says whether
    curio wrote a folder, it does not validate the rest of it.
    """
    path = Path(path)
    try:
        if not path.is_file() or (max_bytes is not None and path.stat().st_size > max_bytes):
            return None
        d = parse_json(path.read_bytes(), path)
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) and d.get("format") == fmt else None


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def replace_dir(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Move the finished folder ``src`` to ``dst``, replacing what is there, safe against a kill.

    ``src`` should be a :func:`temp_path` of ``dst``. Where the file system
    swaps atomically (Linux), ``dst`` holds the old folder until the swap
    and the new one after it; the old one is then removed. Elsewhere the old
    folder is first renamed to an ``.old-`` name, which :func:`clean_leftovers`
    puts back if a kill comes before the new folder is in place.

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> (d / "out").mkdir(); _ = (d / "out" / "v").write_text("old")
        >>> new = temp_path(d / "out"); new.mkdir(); _ = (new / "v").write_text("new")
        >>> (replace_dir(new, d / "out") / "v").read_text(), sorted(p.name for p in d.iterdir())
        ('new', ['out'])
    """
    src, dst = Path(src), Path(dst)
    if not os.path.lexists(dst):
        os.rename(src, dst)
        return dst
    if _exchange(src, dst):
        _remove(src)  # now the old folder
        return dst
    old = temp_path(dst, kind="old")
    os.rename(dst, old)
    os.rename(src, dst)
    _remove(old)
    return dst


def fresh_dir(
    out: str | os.PathLike,
    marker: str,
    content: Any,
    *,
    overwrite: bool,
    ours: Callable[[Path], bool],
    what: str,
    hint: str = "",
) -> Path:
    """Make ``out`` an empty run folder holding only the JSON file ``marker``, replacing one of ours with ``overwrite``.

    ``out`` may be missing or empty. A folder that ``ours(out)`` says curio
    wrote is replaced only with ``overwrite``, by :func:`replace_dir` (at any
    moment ``out`` holds the old run or the new one); any other folder or file
    is never touched.

    Raises:
        FileExistsError: ``out`` holds a run (and not ``overwrite``) or something curio did not write.

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp()) / "run"
        >>> ours = lambda p: (p / "run.json").is_file()
        >>> sorted(p.name for p in fresh_dir(d, "run.json", {}, overwrite=False, ours=ours, what="run").iterdir())
        ['run.json']
        >>> fresh_dir(d, "run.json", {}, overwrite=False, ours=ours, what="run")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        FileExistsError: out='...' holds a run; pass --overwrite (overwrite=True) to replace it
    """
    out = Path(out)
    clean_leftovers(out)
    text = strict_json(content, out / marker)
    empty = out.is_dir() and not out.is_symlink() and not any(out.iterdir())
    if os.path.lexists(out) and not empty:
        if not (out.is_dir() and not out.is_symlink() and ours(out)):
            raise FileExistsError(f"out={str(out)!r} exists and is not a {what} folder that curio wrote; curio never "
                                  "removes it: choose another out")
        if not overwrite:
            raise FileExistsError(f"out={str(out)!r} holds a {what}; {hint or 'pass --overwrite (overwrite=True) to replace it'}")
        tmp = temp_path(out)
        tmp.mkdir()
        try:
            atomic_write_text(tmp / marker, text)
            replace_dir(tmp, out)
        except BaseException:
            _remove(tmp)
            raise
        return out
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / marker, text)
    return out


def check_file_path(path: Any, name: str) -> Path:
    """``path`` as a :class:`~pathlib.Path` if a file can be written there: not a folder, not under a file.

    For an output a script checks before it starts work; ``name`` (a flag or argument) leads the error.

    Examples:
        >>> import tempfile
        >>> check_file_path(tempfile.gettempdir(), "--out")
        Traceback (most recent call last):
        ...
        ValueError: --out must be a file, got the folder '...'
    """
    if not isinstance(path, (str, os.PathLike)) or isinstance(os.fspath(path), bytes):
        raise TypeError(f"{name} must be a file path (str or os.PathLike), got {type(path).__name__}")
    path = Path(path)
    if str(path) in ("", ".") or path.is_dir():
        raise ValueError(f"{name} must be a file, got the folder {str(path)!r}")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{name}: {str(path)!r} lies under {str(parent)!r}, which is a file, not a folder")
            break
    return path


def _plain_name(part: Any, what: str) -> str:
    if not isinstance(part, str) or part in ("", ".", "..") or "/" in part or "\\" in part or "\0" in part:
        raise ValueError(f"{what}: {part!r} is not a plain file or folder name (no '/', '..', '.' or empty names)")
    return part


def child_path(root: str | os.PathLike, *parts: str, what: str = "folder") -> Path:
    """``root / parts...``, refused when a part is not a plain name or an existing step below ``root`` is a symlink.

    The rule of curio's folders (datasets, run folders): a path read or written
    inside one never leaves it, neither by ``..`` nor by a symlink. ``root``
    itself is the caller's choice and may be reached through links; nothing
    below it is. Missing steps are fine (they are about to be written).

    Raises:
        ValueError: a part is not a plain name, or a step below ``root`` is a symlink (named).

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> child_path(d, "seed_0", "active", "result.pt").relative_to(d).as_posix()
        'seed_0/active/result.pt'
        >>> (d / "link").symlink_to(tempfile.gettempdir())
        >>> child_path(d, "link", "result.pt", what="run folder")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: run folder '...': 'link' is a symlink; curio never follows one inside its folders
    """
    root = Path(root)
    path = root
    for part in parts:
        path = path / _plain_name(part, f"{what} {str(root)!r}")
        if path.is_symlink():
            raise ValueError(f"{what} {str(root)!r}: {path.relative_to(root).as_posix()!r} is a symlink; "
                             "curio never follows one inside its folders")
    return path


def check_closed(root: str | os.PathLike, *, what: str = "folder") -> Path:
    """``root`` if nothing below it is a symlink (files and folders, at any depth); else a ValueError naming the first.

    A folder whose entries are links could be made to read, write or delete
    files elsewhere (a loop's folder replaced by a link to another place, say):
    curio refuses such a folder before it reads or writes anything in it.
    A missing ``root`` passes (it is about to be made).

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp()); (d / "seed_0").mkdir()
        >>> check_closed(d) == d
        True
        >>> (d / "seed_0" / "active").symlink_to(tempfile.gettempdir())
        >>> check_closed(d, what="run folder")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: run folder '...': 'seed_0/active' is a symlink; curio never follows one inside its folders
    """
    root = Path(root)
    if not root.is_dir():
        return root
    for here, dirs, files in os.walk(root, followlinks=False, onerror=None):
        for name in sorted(dirs + files):
            p = Path(here, name)
            if p.is_symlink():
                raise ValueError(f"{what} {str(root)!r}: {p.relative_to(root).as_posix()!r} is a symlink; "
                                 "curio never follows one inside its folders")
    return root
