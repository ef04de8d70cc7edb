"""Plain-JSON records of finished cracks (``crack.json``), and the way every output is written.

The record is self-contained: geometry (``bonds``, ``node_pos``), the break order, the load
history and, for the acceptance profile, the thresholds of every bond that was on the
interface at a step where a bond was chosen. See the README for the field list.

Every file the commands write whole (records, pictures, summaries, plots, the command log)
goes through :func:`atomic_write`: a temporary file in the same folder renamed over the
target, so a reader sees the old file or the new one, never half of one, and a symbolic
link planted at the target is replaced, never followed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from qbm_env.dynamics import Simulation

FORMAT = "qbm_env.crack/1"


class OutputFolderError(ValueError):
    """An output folder cannot be made or written into; the message says why."""


def crack_record(sim: Simulation, geometry: bool = True) -> dict[str, Any]:
    """The JSON-ready record of a simulation (``geometry=False`` leaves out bonds and nodes)."""
    lat = sim.lattice
    rec: dict[str, Any] = {
        "format": FORMAT,
        "config": sim.config.to_dict(),
        "seed": sim.seed,
        "width": lat.width,
        "height": lat.height,
        "boundary": lat.boundary,
        "n_bonds": lat.n_bonds,
        "seed_bond": lat.seed_bond,
        "broken": [int(b) for b in sim.order],
        "n_broken": sim.n_broken,
        "stop_reason": sim.stop_reason,
        "logy_min": [_finite_or_none(v) for v in sim.history.logy_min],
        "energy": [_finite_or_none(v) for v in sim.history.energy],
        "interface_size": list(sim.history.interface_size),
        "z_broken": [float(v) for v in sim.z[sim.order]],
    }
    if sim.ever_on_interface is not None:
        visited = np.flatnonzero(sim.ever_on_interface)
        rec["ever_interface"] = [int(b) for b in visited]
        rec["z_ever_interface"] = [float(v) for v in sim.z[visited]]
    if geometry:
        rec["bonds"] = lat.bonds.tolist()
        rec["node_pos"] = lat.node_pos.tolist()
    return rec


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Permissions of a file made by ``open``: ``0o666`` less the umask (read once, at import:
#: setting and restoring the umask per call would race with other threads).
FILE_MODE = 0o666 & ~_process_umask()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a file that replaces ``path`` whole once the ``with`` block ends without error.

    The data go to a hidden temporary file in the same folder, which is flushed to disk and
    renamed over ``path``: readers see the old file or the new one, never half of one; a
    symbolic link at ``path`` is replaced by the file, its target is not touched; an error
    (or Ctrl-C) leaves ``path`` as it was. The file gets the permissions of one made by
    ``open`` (``0o666`` less the umask), not the owner-only ones of the temporary file.

    Parameters
    ----------
    path : path
        The file to write; its folder must exist.
    mode : {"w", "wb"}
        Text or binary.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_json(obj: Any, path: str | os.PathLike[str]) -> Path:
    """Write JSON with :func:`atomic_write` (creating the folder if needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # json.dumps encodes in C; json.dump streams through the pure-Python encoder (the record
    # of a 128 x 128 crack: 0.11 s against 0.03 s, the same text)
    text = json.dumps(obj, allow_nan=False)
    with atomic_write(path) as fh:
        fh.write(text)
    return path


def fill_marked_block(
    page: str | os.PathLike[str], start_mark: str, end_mark: str, text: str
) -> Path:
    """Replace what stands between ``start_mark`` and ``end_mark`` in ``page`` by ``text``.

    The marks stay; the page is rewritten with :func:`atomic_write`. Raises ``ValueError``
    if the page has no such block.
    """
    page = Path(page)
    old = page.read_text()
    start, end = old.find(start_mark), old.find(end_mark)
    if start < 0 or end < start:
        raise ValueError(f"{page} has no {start_mark} ... {end_mark} block to fill")
    with atomic_write(page) as fh:
        fh.write(old[: start + len(start_mark)] + "\n" + text + "\n" + old[end:])
    return page


def output_folder(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """Create the folder ``path`` if needed and check that files can be made in it.

    Writing is tried (a file made and removed) rather than inferred from permission bits,
    which the superuser ignores: a read-only file system or an immutable folder is caught
    too, before any computation.

    Raises
    ------
    OutputFolderError
        If ``path`` or one of its parents is a file, or the folder cannot be made or
        written into.
    """
    path = Path(path)
    for part in [*reversed(path.parents), path]:
        if part.exists() and not part.is_dir():
            where = "is a file" if part == path else f"{part} is a file"
            raise OutputFolderError(f"{what} {path}: {where}, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".qbm-write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputFolderError(
            f"{what} {path}: cannot write into it ({exc.strerror or exc})"
        ) from None
    return path


def load_crack(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a ``crack.json`` record (checks its format tag)."""
    with open(path) as fh:
        rec = json.load(fh)
    if rec.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} record (format={rec.get('format')!r})")
    return rec


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None
