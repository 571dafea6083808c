"""Reusable scratch arrays for the learning pipeline (per thread).

Fitting a thesis-size primitive touches a few megabytes of temporaries. Fresh memory costs a
page fault per 4 KiB on first touch, which on some virtual machines is several microseconds
per page and dominated the fit time. Scratch arrays are therefore kept per thread and reused:
:meth:`Workspace.array` hands out a C-contiguous view of a buffer that only grows. Nothing
returned to a caller may be such a view; results are copied out.
"""

from __future__ import annotations

import threading

import numpy as np

__all__ = ["Workspace"]


class Workspace(threading.local):
    """Named scratch buffers, one set per thread."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def array(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        """An uninitialised float64 array of ``shape``, reused across calls with ``name``."""
        size = 1
        for n in shape:
            size *= n
        buf = self._buffers.get(name)
        if buf is None or buf.size < size:
            buf = np.empty(max(size, 1))
            self._buffers[name] = buf
        return buf[:size].reshape(shape)

    def clear(self) -> None:
        """Release every buffer of the calling thread."""
        self._buffers.clear()
