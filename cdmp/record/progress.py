"""Progress lines for long operations (writing a recording's backlog, reading a big file)."""

from __future__ import annotations

import sys
import time
from typing import IO

__all__ = ["Progress"]

class Progress:
    """Progress of a long operation on a stream (stderr by default).

    Silent for operations shorter than ``after`` seconds, then at most one update every
    ``every`` seconds: a line rewritten in place on a terminal, plain lines otherwise. Call it
    as ``progress(done, total)``; ``finish()`` ends the line.
    """

    def __init__(self, what: str, *, unit: str = "", stream: IO[str] | None = None,
                 after: float = 1.0, every: float = 0.5) -> None:
        self.what = what
        self.unit = unit
        self._stream = stream if stream is not None else sys.stderr
        self._tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._t0 = time.monotonic()
        self._after = after
        self._every = every
        self._last = 0.0
        self._shown = False
        self._state: tuple[float, float | None] | None = None

    def __call__(self, done: float, total: float | None = None) -> None:
        now = time.monotonic()
        if now - self._t0 < self._after or now - self._last < self._every:
            return
        self._last = now
        self._write(done, total)

    def _write(self, done: float, total: float | None) -> None:
        unit = f" {self.unit}" if self.unit else ""
        if total:
            pct = 100.0 * min(done / total, 1.0)
            text = f"{self.what}: {_human(done)}/{_human(total)}{unit} ({pct:.0f} %)"
        else:
            text = f"{self.what}: {_human(done)}{unit}"
        text += f" [{time.monotonic() - self._t0:.1f} s]"
        self._stream.write(f"\r{text}\x1b[K" if self._tty else text + "\n")
        self._stream.flush()
        self._shown = True
        self._state = (done, total)

    def finish(self, done: float | None = None, total: float | None = None) -> None:
        """Final state (only if progress was shown at all)."""
        if not self._shown:
            return
        if done is not None and self._state != (done, total):
            self._write(done, total)
        if self._tty:
            self._stream.write("\n")
            self._stream.flush()


def _human(n: float) -> str:
    n = float(n)
    for suffix, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.1f}{suffix}"
    return f"{n:.0f}"


