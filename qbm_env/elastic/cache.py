"""The on-disk cache of realization-independent solver data (the lattice Green's function).

An entry is a pair of files in the cache folder: ``<name>.npy`` (one array, written with
``allow_pickle=False``) and ``<name>.json`` (format version, the key the array depends on,
shape, dtype and the SHA-256 of the array's data bytes). Entries are

- keyed by everything they depend on (the name carries a hash of the key, and the key is
  compared in full when read);
- written atomically: built into a temporary file in the same folder, flushed, then moved
  into place with ``os.replace`` (data first, then the sidecar that vouches for it);
- verified on every read: a missing, truncated or corrupt file, a wrong shape or dtype, or a
  checksum that does not match is detected and the entry rebuilt, never trusted;
- safe under concurrent use: builders serialise on an ``fcntl`` lock file, and a reader
  that catches a half-replaced pair retries under the lock.

The array is memory-mapped read-only, so processes that use the same entry share the pages
of the operating system's file cache.

The folder is, in this order: the ``cache_dir`` option of the config, ``$QBM_CACHE_DIR``,
``$XDG_CACHE_HOME/qbm_env``, ``~/.cache/qbm_env``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

CACHE_FORMAT = 1
ENV_VAR = "QBM_CACHE_DIR"


class CacheError(RuntimeError):
    """A cache entry could not be built or written."""


def cache_dir(configured: str | None = None) -> Path:
    """The cache folder: ``configured`` (the config's ``cache_dir``), else the environment.

    Parameters
    ----------
    configured : str or None
        The config option ``cache_dir``; it wins over ``$QBM_CACHE_DIR``.
    """
    if configured:
        return Path(configured).expanduser()
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "qbm_env"


def entry_name(prefix: str, key: Mapping[str, Any]) -> str:
    """File stem of the entry for ``key``: readable prefix plus a hash of the whole key."""
    digest = hashlib.sha256(_canonical(key).encode()).hexdigest()[:20]
    return f"{prefix}-{digest}"


def entry_paths(directory: Path, name: str) -> tuple[Path, Path, Path]:
    """``(data .npy, sidecar .json, lock)`` paths of an entry."""
    return directory / f"{name}.npy", directory / f"{name}.json", directory / f"{name}.lock"


def load_entry(
    directory: Path, name: str, key: Mapping[str, Any], shape: tuple[int, ...], dtype: str
) -> np.ndarray | None:
    """The verified, read-only memory-mapped array of an entry, or None if it is not valid."""
    data_path, meta_path, _ = entry_paths(directory, name)
    try:
        meta = json.loads(meta_path.read_text())
        if not isinstance(meta, dict) or meta.get("format") != CACHE_FORMAT:
            return None
        if meta.get("key") != json.loads(_canonical(key)):
            return None
        if tuple(meta.get("shape", ())) != tuple(shape) or meta.get("dtype") != dtype:
            return None
        arr = np.load(data_path, mmap_mode="r", allow_pickle=False)
        if arr.shape != tuple(shape) or arr.dtype != np.dtype(dtype):
            return None
        if data_digest(arr) != meta.get("sha256"):
            return None
    except (OSError, EOFError, ValueError, TypeError, KeyError):
        # missing, truncated (mmap longer than the file), unparsable header or sidecar
        return None
    return arr


def load_or_build(
    directory: Path,
    name: str,
    key: Mapping[str, Any],
    shape: tuple[int, ...],
    dtype: str,
    build: Callable[[np.ndarray], None],
) -> tuple[np.ndarray, bool]:
    """Load an entry, building it first if it is missing or not valid.

    Parameters
    ----------
    directory, name : the entry's folder and file stem (see :func:`entry_name`).
    key : mapping
        Everything the array depends on (JSON-serialisable); stored and compared on read.
    shape, dtype : the array's shape and dtype.
    build : callable
        ``build(out)`` fills the writable array ``out`` (a memory map of the temporary file).

    Returns
    -------
    array, built : the read-only array and whether this call built it.
    """
    arr = load_entry(directory, name, key, shape, dtype)
    if arr is not None:
        return arr, False
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CacheError(f"cannot create the cache folder {directory}: {exc}") from exc
    with _locked(entry_paths(directory, name)[2]):
        # Another process may have finished building while this one waited for the lock.
        arr = load_entry(directory, name, key, shape, dtype)
        if arr is not None:
            return arr, False
        # Every writer of this entry holds the lock, so a temporary file of it seen now was
        # left by a builder that was killed: remove it.
        for stale in directory.glob(f".{name}.*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
        _write_entry(directory, name, key, shape, dtype, build)
        arr = load_entry(directory, name, key, shape, dtype)
    if arr is None:
        raise CacheError(f"the cache entry {directory / name} did not verify after writing it")
    return arr, True


def data_digest(arr: np.ndarray) -> str:
    """SHA-256 of an array's data bytes (C order)."""
    h = hashlib.sha256()
    flat = arr.reshape(-1)
    step = max(1, (64 << 20) // max(1, arr.itemsize))
    for start in range(0, flat.size, step):
        h.update(np.ascontiguousarray(flat[start : start + step]).data)
    return h.hexdigest()


def _write_entry(
    directory: Path,
    name: str,
    key: Mapping[str, Any],
    shape: tuple[int, ...],
    dtype: str,
    build: Callable[[np.ndarray], None],
) -> None:
    data_path, meta_path, _ = entry_paths(directory, name)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".npy.tmp", dir=directory)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.dtype(dtype), shape=shape)
        build(out)
        out.flush()
        digest = data_digest(out)
        del out
        _fsync(tmp)
        meta = {
            "format": CACHE_FORMAT,
            "key": json.loads(_canonical(key)),
            "shape": list(shape),
            "dtype": dtype,
            "sha256": digest,
        }
        fd, meta_tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".json.tmp", dir=directory)
        with os.fdopen(fd, "w") as fh:
            json.dump(meta, fh, indent=1, sort_keys=True)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, data_path)
        os.replace(meta_tmp_name, meta_path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    with open(path, "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _canonical(key: Mapping[str, Any]) -> str:
    return json.dumps(dict(key), sort_keys=True, separators=(",", ":"))
