"""The results file of an experiment: one JSON line per finished realization, crash-safe.

A line is appended whole, with one ``write`` followed by ``flush`` and ``fsync``, only after
its realization has finished, so a run that is killed loses at most the realizations that
were still being computed. On opening, a last line without its newline (a write cut short by
the kill) is cut off the file, and the ``(point key, seed)`` pairs already present are
returned so that a resumed run skips them: nothing is lost, duplicated or half-written.
"""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

RESULTS_NAME = "realizations.jsonl"
LOCK_NAME = ".qbm-experiment.lock"
LINE_FORMAT = "qbm_env.experiment/1"


class ResultsFileError(RuntimeError):
    """The results file is damaged other than by a cut-off last line, or is in use."""


def read_lines(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every complete line of a results file (a cut-off last line is ignored).

    Raises
    ------
    ResultsFileError
        If a line other than the last one is not a JSON object of this format.
    """
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    lines, _ = _parse(data, path)
    return lines


def _parse(data: bytes, path: Path) -> tuple[list[dict[str, Any]], int]:
    """Complete lines of ``data`` and the byte length they take (the rest is a cut-off line)."""
    end = data.rfind(b"\n") + 1
    lines = []
    for number, raw in enumerate(data[:end].splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            line = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ResultsFileError(
                f"{path}: line {number} is not valid JSON ({exc.msg}); the file was changed "
                "by something other than the experiment runner"
            ) from None
        if not isinstance(line, dict) or line.get("format") != LINE_FORMAT:
            raise ResultsFileError(f"{path}: line {number} is not a {LINE_FORMAT} record")
        lines.append(line)
    return lines, end


class ResultStore:
    """Append-only JSON-lines file of finished realizations in an output folder.

    Opening takes an exclusive lock on the folder (released when the process ends, even
    when it is killed), repairs a cut-off last line and reads what is already done.

    Parameters
    ----------
    out : path
        Output folder (created if missing).
    resume : bool
        Keep the lines already in the file (the default). ``False`` moves an existing
        file aside to ``realizations.jsonl.<k>.old`` and starts an empty one.
    """

    def __init__(self, out: str | os.PathLike[str], resume: bool = True) -> None:
        self.folder = Path(out)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / RESULTS_NAME
        self._lock_fd = _lock(self.folder / LOCK_NAME)
        if not resume and self.path.exists():
            k = 1
            while (self.folder / f"{RESULTS_NAME}.{k}.old").exists():
                k += 1
            self.path.rename(self.folder / f"{RESULTS_NAME}.{k}.old")
        self.lines: list[dict[str, Any]] = []
        self.truncated_bytes = 0
        if self.path.exists():
            data = self.path.read_bytes()
            self.lines, end = _parse(data, self.path)
            self.truncated_bytes = len(data) - end
            if self.truncated_bytes:
                # A write cut short by a kill: drop it so the next line starts cleanly.
                with open(self.path, "r+b") as fh:
                    fh.truncate(end)
                    fh.flush()
                    os.fsync(fh.fileno())
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self.done: set[tuple[str, int]] = {(ln["key"], int(ln["seed"])) for ln in self.lines}

    def append(self, line: dict[str, Any]) -> None:
        """Write one finished realization as a whole line and make it durable."""
        if line.get("format") != LINE_FORMAT:
            raise ValueError(f"not a {LINE_FORMAT} record: format={line.get('format')!r}")
        data = (json.dumps(line, allow_nan=False, separators=(",", ":")) + "\n").encode()
        written = 0
        while written < len(data):
            written += os.write(self._fd, data[written:])
        os.fsync(self._fd)
        self.lines.append(line)
        self.done.add((line["key"], int(line["seed"])))

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.lines)

    def close(self) -> None:
        """Close the file and release the folder lock."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        if self._lock_fd >= 0:
            os.close(self._lock_fd)
            self._lock_fd = -1

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _lock(path: Path) -> int:
    """An exclusive, non-blocking ``flock`` on ``path`` (POSIX); the fd holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, one runner per folder is then up to the user
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise ResultsFileError(
                f"{path.parent}: another qbm experiment is writing to this folder"
            ) from None
        raise
    return fd
