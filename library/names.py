"""Entry names: one rule set for primitives, demonstrations and tasks.

A name becomes a file name (``<root>/<kind>s/<name>.msgpack``) and travels over the bus, so it
is checked at every boundary. The rules are deliberately narrow: ASCII letters, digits, ``_``,
``.`` and ``-``; 1 to 64 characters; starting with a letter or digit. That alone rules out path
separators, absolute paths, hidden files and control characters; the extra checks below exist
so that the error names the rule that was broken instead of a regular expression.
"""

from __future__ import annotations

import re

from cdmp.errors import LibraryError

__all__ = ["MAX_NAME_LENGTH", "NAME_RULE", "validate_name"]

MAX_NAME_LENGTH = 64
NAME_RULE = (
    f"1-{MAX_NAME_LENGTH} characters from [A-Za-z0-9_.-], starting with a letter or digit, "
    "no '..', not ending in '.', not a reserved device name"
)

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
# Names that are device files on Windows whatever the extension ("con.msgpack" included).
_RESERVED = frozenset(
    {"con", "prn", "aux", "nul"} | {f"com{i}" for i in range(10)} | {f"lpt{i}" for i in range(10)}
)


def validate_name(name: object, *, what: str = "name") -> str:
    """Check an entry name and return it unchanged.

    Args:
        name: the candidate name.
        what: how to call it in the message (``"primitive name"``, ``"task name"``...).

    Returns:
        ``name``, known to be a safe single path component.

    Raises:
        LibraryError: naming the broken rule; ``value`` is the name, ``allowed`` the rule text.
    """

    def fail(rule: str) -> LibraryError:
        return LibraryError(f"invalid {what} {name!r}: {rule}", value=name, allowed=NAME_RULE)

    if not isinstance(name, str):
        raise fail(f"must be a string, got {type(name).__name__}")
    if not name:
        raise fail("must not be empty")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise fail("must not contain NUL or other control characters")
    if "/" in name or "\\" in name:
        kind = "an absolute path" if name[0] in "/\\" else "a path"
        raise fail(f"must be a plain name, not {kind} (no '/' or '\\')")
    if ".." in name:
        raise fail("must not contain '..'")
    if len(name) > MAX_NAME_LENGTH:
        raise fail(f"must be at most {MAX_NAME_LENGTH} characters, got {len(name)}")
    if not (name[0].isascii() and name[0].isalnum()):
        raise fail("must start with an ASCII letter or digit")
    if _NAME_RE.fullmatch(name) is None:
        bad = sorted({c for c in name if not (c.isascii() and (c.isalnum() or c in "_.-"))})
        raise fail(f"may only contain A-Z a-z 0-9 '_' '.' '-', found {''.join(bad)!r}")
    if name.endswith("."):
        raise fail("must not end with '.'")
    if name.split(".", 1)[0].lower() in _RESERVED:
        raise fail("is a reserved device name (CON, PRN, AUX, NUL, COM0-9, LPT0-9)")
    return name
