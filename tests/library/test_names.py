"""Entry-name rules: every path trick is refused with the rule it broke, at every entry point."""

from __future__ import annotations

from pathlib import Path

import pytest

from cdmp.errors import LibraryError
from library.names import MAX_NAME_LENGTH, validate_name
from library.store import Library

GOOD = [
    "a",
    "reach-object-vicinity",
    "go-down-extended-pose",
    "A1.b_c-d",
    "0start-with-digit",
    "v1.2.3",
    "x" * MAX_NAME_LENGTH,
    "console",  # only the bare device names are reserved
]

# (name, words that must appear in the error)
BAD = [
    ("", "empty"),
    ("../x", "path"),
    ("..", "'..'"),
    ("a..b", "'..'"),
    ("a/b", "path"),
    ("a\\b", "path"),
    ("/etc/passwd", "absolute path"),
    ("\\\\server\\share", "absolute path"),
    ("x" * (MAX_NAME_LENGTH + 1), "at most 64"),
    ("nul\x00byte", "NUL"),
    ("tab\there", "control"),
    ("line\nbreak", "control"),
    (".hidden", "start with"),
    ("-dash", "start with"),
    ("_under", "start with"),
    ("with space", "' '"),
    ("colon:name", "':'"),
    ("C:", "':'"),
    ("star*", "'*'"),
    ("café", "'é'"),
    ("ｆｕｌｌ", "start with"),
    ("trailing.", "end with '.'"),
    ("CON", "reserved"),
    ("nul", "reserved"),
    ("com1.backup", "reserved"),
    ("LPT9", "reserved"),
    (None, "string"),
    (42, "string"),
    (b"bytes", "string"),
]


@pytest.mark.parametrize("name", GOOD)
def test_good_names_are_accepted_unchanged(name: str) -> None:
    assert validate_name(name) == name


@pytest.mark.parametrize(("name", "rule"), BAD)
def test_bad_names_are_refused_naming_the_rule(name: object, rule: str) -> None:
    with pytest.raises(LibraryError) as err:
        validate_name(name, what="primitive name")
    assert rule in err.value.message
    assert "primitive name" in err.value.message
    assert err.value.value == name
    assert err.value.allowed  # the rule text, for the caller to show


@pytest.mark.parametrize(("name", "rule"), BAD)
def test_library_refuses_bad_names_everywhere_and_touches_nothing(
    tmp_path: Path, name: object, rule: str
) -> None:
    root = tmp_path / "root" / "lib"
    lib = Library(root)
    lib.put("primitive", "good", {"x": 1})
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for call in (
        lambda: lib.put("primitive", name, {"x": 1}),
        lambda: lib.get("primitive", name),
        lambda: lib.delete("primitive", name),
        lambda: lib.path("demo", name),
        lambda: lib.export(tmp_path / "out.msgpack", entries=[("task", name)]),
    ):
        with pytest.raises(LibraryError, match="invalid") as err:
            call()
        assert rule in err.value.message
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_unknown_kind_lists_the_kinds(lib: Library) -> None:
    with pytest.raises(LibraryError) as err:
        lib.put("primitives", "a", {})
    assert err.value.allowed == ("primitive", "demo", "task")
    assert "'demo'" in err.value.message
