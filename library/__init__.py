"""The primitive library: labelled primitives, demonstrations and task files on disk.

``Library`` (in :mod:`library.store`) is the atomic, checksummed, versioned store;
:mod:`library.task` parses task files; :mod:`library.names` holds the entry-name rules.
"""

from .names import validate_name
from .store import BrokenEntry, Entry, EntryInfo, ExportResult, Library, ListResult, default_root
from .task import GripperStep, PrimitiveStep, Task, TaskFileError, WaitStep, load_task

__all__ = [
    "BrokenEntry",
    "Entry",
    "EntryInfo",
    "ExportResult",
    "GripperStep",
    "Library",
    "ListResult",
    "PrimitiveStep",
    "Task",
    "TaskFileError",
    "WaitStep",
    "default_root",
    "load_task",
    "validate_name",
]
