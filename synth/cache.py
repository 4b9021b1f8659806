"""Explicit on-disk caches keyed by content hash, written atomically.

The cache root is ``$AUDIBLE_SHAPES_CACHE`` if set, else ``~/.cache/audible-shapes``.
Every entry is one ``.npz`` file named by the SHA-256 of everything that
determines it, written to a temporary name in the same folder and renamed, so a
reader never sees a half-written entry.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["cache_root", "content_hash", "atomic_write", "atomic_save_npz", "load_npz", "atomic_write_bytes", "MemoryCache",
           "save_npz_reproducible", "temporary_sibling", "temporary_sibling_dir"]

# the process's umask, read once (os.umask can only be read by setting it)
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def temporary_sibling(path: str | Path, suffix: str = ".tmp") -> str:
    """A new empty temporary file next to ``path`` (same folder, so a rename is atomic), with the
    permissions a plain ``open(path, 'w')`` would give (``mkstemp`` makes it owner-only, 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)
    return tmp


def temporary_sibling_dir(path: str | Path) -> Path:
    """A new empty temporary folder next to ``path``, with the permissions of a plain ``mkdir``
    (``mkdtemp`` makes it owner-only, 0700, and a folder renamed into place keeps them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    os.chmod(scratch, 0o777 & ~_UMASK)
    return scratch


def cache_root(cache_dir: str | Path | None = None) -> Path:
    """The cache folder: ``cache_dir`` if given, else ``$AUDIBLE_SHAPES_CACHE`` or ``~/.cache/audible-shapes``."""
    if cache_dir is not None:
        root = Path(cache_dir)
    elif os.environ.get("AUDIBLE_SHAPES_CACHE"):
        root = Path(os.environ["AUDIBLE_SHAPES_CACHE"])
    else:
        root = Path.home() / ".cache" / "audible-shapes"
    return root


def content_hash(*parts: Any) -> str:
    """SHA-256 hex digest of arrays (dtype, shape and bytes), strings and numbers, in order."""
    digest = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            array = np.ascontiguousarray(part)
            digest.update(f"ndarray:{array.dtype.str}:{array.shape}:".encode())
            digest.update(array.tobytes())
        elif isinstance(part, float):
            digest.update(f"float:{part!r};".encode())
        else:
            digest.update(f"{type(part).__name__}:{part!r};".encode())
    return digest.hexdigest()


@contextlib.contextmanager
def atomic_write(path: str | Path, suffix: str = ".tmp") -> Iterator[str]:
    """Yield a temporary file name next to ``path`` to write to; on success it is renamed to ``path``, on any
    error it is removed, so ``path`` is either the complete new file or what it was before.

    >>> with atomic_write("out/clip.wav", ".wav") as tmp:   # doctest: +SKIP
    ...     soundfile.write(tmp, samples, 44100)
    """
    path = Path(path)
    tmp = temporary_sibling(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    with atomic_write(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)
    return Path(path)


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    """Save arrays to ``path`` (.npz) atomically."""
    with atomic_write(path, ".tmp.npz") as tmp:
        np.savez(tmp, **arrays)
    return Path(path)


def load_npz(path: str | Path, *, mmap: bool = False) -> dict[str, np.ndarray] | None:
    """Load a cache entry, or return None if it is missing or unreadable (then it is recomputed).

    With ``mmap=True`` the arrays stored uncompressed (``np.savez`` stores them so) are read-only
    memory maps of the file instead of copies: loading costs nothing, only the pages a caller
    touches are read, and the page cache is shared by every process that maps the same entry.
    Entries are never rewritten in place (a new one replaces the file by a rename), so a map
    stays valid.
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        if mmap:
            return _map_npz(path)
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None


def _map_npz(path: Path) -> dict[str, np.ndarray]:
    arrays = {}
    with zipfile.ZipFile(path) as archive, open(path, "rb") as handle:
        for info in archive.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if info.compress_type != zipfile.ZIP_STORED or info.file_size < 4096:
                with archive.open(info) as member:  # small or compressed members: read them
                    arrays[name] = np.lib.format.read_array(member, allow_pickle=False)
                continue
            # the member's bytes start after its local header (30 bytes, the name and an extra field)
            handle.seek(info.header_offset)
            local = handle.read(30)
            if local[:4] != b"PK\x03\x04":
                raise ValueError(f"{path}: bad local header for {info.filename}")
            start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + int.from_bytes(local[28:30], "little")
            handle.seek(start)
            version = np.lib.format.read_magic(handle)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, fortran_order, dtype = read_header(handle)
            if dtype.hasobject:
                raise ValueError(f"{path}: object arrays are not cache entries")
            offset = handle.tell()
            if offset - start + int(np.prod(shape)) * dtype.itemsize != info.file_size:
                raise ValueError(f"{path}: member {info.filename} has the wrong size")
            arrays[name] = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape,
                                     order="F" if fortran_order else "C").view(np.ndarray)
    return arrays


class MemoryCache:
    """A small in-process LRU in front of the disk cache (a generation worker reuses its models)."""

    def __init__(self, max_entries: int) -> None:
        from collections import OrderedDict

        self.max_entries = int(max_entries)
        self._data: "OrderedDict[str, Any]" = OrderedDict()

    def get(self, key: str) -> Any:
        value = self._data.get(key)
        if value is not None:
            self._data.move_to_end(key)
        return value

    def put(self, key: str, value: Any) -> None:
        self._data[key] = value
        self._data.move_to_end(key)
        while len(self._data) > self.max_entries:
            self._data.popitem(last=False)

    def clear(self) -> None:
        self._data.clear()


def save_npz_reproducible(path: str | Path, *, compress: bool = True, **arrays: np.ndarray) -> Path:
    """Write an ``.npz`` whose bytes depend only on the arrays (numpy's own stamps the write time), atomically."""
    import io
    import zipfile

    buffer = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buffer, "w", compression=method) as archive:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            payload = io.BytesIO()
            np.lib.format.write_array(payload, np.asanyarray(arrays[name]), allow_pickle=False)
            archive.writestr(info, payload.getvalue())
    return atomic_write_bytes(path, buffer.getvalue())
