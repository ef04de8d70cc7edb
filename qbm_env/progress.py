"""A dependency-free progress bar on standard error, for long runs and ensembles."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress on ``stream``: a redrawn line on a terminal, a line every ``every`` s elsewhere.

    Parameters
    ----------
    total : int or None
        Expected count (``None``: unknown, the bar shows the count and the rate only).
    label : str
        Text before the bar.
    enabled : bool
        False makes every call a no-op.
    """

    def __init__(
        self,
        total: int | None,
        label: str = "",
        enabled: bool = True,
        stream: TextIO | None = None,
        every: float = 10.0,
    ) -> None:
        self.total = total
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = every if not self.tty else 0.1
        self.start = time.perf_counter()
        self._last = -float("inf")
        self.count = 0
        self.note = ""

    def update(self, count: int, note: str = "") -> None:
        """Set the count (and a short note) and redraw if due."""
        self.count, self.note = count, note
        now = time.perf_counter()
        if self.enabled and now - self._last >= self.every:
            self._last = now
            self._draw(now)

    def close(self) -> None:
        """Draw the final state and end the line."""
        if self.enabled:
            self._draw(time.perf_counter())
            if self.tty:
                self.stream.write("\n")
            self.stream.flush()

    def _draw(self, now: float) -> None:
        elapsed = now - self.start
        rate = self.count / elapsed if elapsed > 0 else 0.0
        if self.total:
            frac = min(self.count / self.total, 1.0)
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            eta = (self.total - self.count) / rate if rate > 0 else float("inf")
            text = f"{self.label} [{bar}] {self.count}/{self.total} {elapsed:.0f}s<{eta:.0f}s"
        else:
            text = f"{self.label} {self.count} ({rate:.1f}/s, {elapsed:.1f}s)"
        if self.note:
            text += f" {self.note}"
        self.stream.write(("\r" + text) if self.tty else (text + "\n"))
        self.stream.flush()
