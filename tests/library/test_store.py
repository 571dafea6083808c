"""The on-disk store: round trips, atomic writes, corrupt and foreign files, limits, archives."""

from __future__ import annotations

import os
from datetime import datetime
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from library_helpers import BODIES, demo_body, from_nd, primitive_body

from cdmp.errors import LibraryError
from library import archive as archive_mod
from library import envelope as envelope_mod
from library import store as store_mod
from library.store import ENTRY_MAGIC, KINDS, Library


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes (to prove nothing changed)."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _repack(path: Path, **changes: Any) -> None:
    """Rewrite an entry file with some envelope fields changed (checksum left as it was)."""
    env = msgpack.unpackb(path.read_bytes())
    env.update(changes)
    path.write_bytes(msgpack.packb(env))


# --- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_round_trip_each_kind_through_real_files(tmp_path: Path, kind: str) -> None:
    body = BODIES[kind]()
    info = Library(tmp_path).put(kind, "e1", body, label="Reach", description="taught 2026-05")
    assert info.path == tmp_path / f"{kind}s" / "e1.msgpack"
    assert info.path.is_file()

    entry = Library(tmp_path).get(kind, "e1")  # a fresh object: only the files are shared
    assert entry.body == body
    assert entry.info == info
    assert (entry.info.label, entry.info.description) == ("Reach", "taught 2026-05")
    created = datetime.fromisoformat(entry.info.created)
    assert created.utcoffset().total_seconds() == 0
    assert entry.info.checksum.startswith("sha256:")
    assert entry.info.version == store_mod.ENVELOPE_VERSION

    raw = msgpack.unpackb(info.path.read_bytes())
    assert raw["magic"] == ENTRY_MAGIC and raw["kind"] == kind and raw["name"] == "e1"
    assert msgpack.unpackb(raw["body"]) == body  # the body is stored as its own msgpack


def test_arrays_come_back_bit_exact(lib: Library) -> None:
    body = demo_body(n=500)
    lib.put("demo", "d", body)
    got = lib.get("demo", "d").body
    np.testing.assert_array_equal(from_nd(got["Y"]), from_nd(body["Y"]))
    assert from_nd(got["Y"]).shape == (500, 14)


def test_overwrite_replaces_and_overwrite_false_refuses(lib: Library) -> None:
    lib.put("primitive", "p", {"v": 1})
    lib.put("primitive", "p", {"v": 2})
    assert lib.get("primitive", "p").body == {"v": 2}
    with pytest.raises(LibraryError, match="already exists"):
        lib.put("primitive", "p", {"v": 3}, overwrite=False)
    assert lib.get("primitive", "p").body == {"v": 2}
    lib.put("primitive", "q", {"v": 1}, overwrite=False)
    assert lib.get("primitive", "q").body == {"v": 1}
    assert not [p for p in lib.root.rglob(".*")]  # no temp files left behind


def test_same_name_in_different_kinds_is_independent(lib: Library) -> None:
    for kind in KINDS:
        lib.put(kind, "burndy", BODIES[kind]())
    assert {(e.kind, e.name) for e in lib.list().entries} == {(k, "burndy") for k in KINDS}
    assert [e.kind for e in lib.list("demo").entries] == ["demo"]


def test_delete_and_unknown_names_list_close_or_available(lib: Library) -> None:
    with pytest.raises(LibraryError, match="no primitive entries"):
        lib.get("primitive", "reach")
    for name in ("reach-object-vicinity", "go-down-extended-pose", "turn-and-pull"):
        lib.put("primitive", name, {"x": 1})
    with pytest.raises(LibraryError) as err:
        lib.get("primitive", "reach-objekt-vicinity")
    assert err.value.allowed == ("reach-object-vicinity",)
    assert "did you mean 'reach-object-vicinity'" in err.value.message
    with pytest.raises(LibraryError) as err:
        lib.delete("primitive", "zzz")
    assert "available" in err.value.message
    assert set(err.value.allowed) == {
        "reach-object-vicinity",
        "go-down-extended-pose",
        "turn-and-pull",
    }
    lib.delete("primitive", "turn-and-pull")
    assert not (lib.root / "primitives" / "turn-and-pull.msgpack").exists()
    with pytest.raises(LibraryError, match="no primitive named 'turn-and-pull'"):
        lib.get("primitive", "turn-and-pull")


def test_constructor_does_no_io(tmp_path: Path) -> None:
    Library(tmp_path / "a" / "b")
    assert not (tmp_path / "a").exists()
    assert Library(tmp_path / "x").list() == ((), ())


# --- atomic writes -----------------------------------------------------------------------------


def test_write_sequence_is_temp_fsync_rename_fsync_dir(
    lib: Library, monkeypatch: pytest.MonkeyPatch
) -> None:
    lib.put("primitive", "p", {"v": 1})
    dest = lib.root / "primitives" / "p.msgpack"
    fds: dict[int, str] = {}
    ops: list[tuple[str, str]] = []
    real_open, real_write, real_fsync, real_replace = os.open, os.write, os.fsync, os.replace

    def spy_open(path: Any, flags: int, *args: Any, **kw: Any) -> int:
        fd = real_open(path, flags, *args, **kw)
        fds[fd] = str(path)
        return fd

    def spy_write(fd: int, data: Any) -> int:
        ops.append(("write", fds.get(fd, "?")))
        return real_write(fd, data)

    def spy_fsync(fd: int) -> None:
        ops.append(("fsync", fds.get(fd, "?")))
        real_fsync(fd)

    def spy_replace(src: Any, dst: Any) -> None:
        ops.append(("replace", f"{src} -> {dst}"))
        real_replace(src, dst)

    monkeypatch.setattr(os, "open", spy_open)
    monkeypatch.setattr(os, "write", spy_write)
    monkeypatch.setattr(os, "fsync", spy_fsync)
    monkeypatch.setattr(os, "replace", spy_replace)
    lib.put("primitive", "p", {"v": 2})
    monkeypatch.undo()

    tmp = ops[0][1]
    assert Path(tmp).parent == dest.parent and Path(tmp).name.startswith(".p.msgpack.")
    kinds = [op for op, _ in ops]
    first_fsync = kinds.index("fsync")
    assert set(kinds[:first_fsync]) == {"write"}
    assert all(target == tmp for _, target in ops[: first_fsync + 1])
    assert ops[first_fsync + 1] == ("replace", f"{tmp} -> {dest}")
    assert ops[first_fsync + 2] == ("fsync", str(dest.parent))
    assert lib.get("primitive", "p").body == {"v": 2}


@pytest.mark.parametrize("failing", ["write", "fsync", "replace", "link"])
def test_failed_write_keeps_old_version_and_leaves_no_temp(
    lib: Library, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    lib.put("primitive", "p", {"v": 1})
    before = _tree(lib.root)

    def boom(*args: Any, **kw: Any) -> Any:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, failing, boom)
    with pytest.raises(LibraryError, match="No space left"):
        lib.put("primitive", "p", primitive_body(), overwrite=failing != "link")
    with pytest.raises(LibraryError, match="No space left"):
        lib.put("primitive", "new", primitive_body(), overwrite=failing == "replace")
    monkeypatch.undo()
    assert _tree(lib.root) == before
    assert lib.get("primitive", "p").body == {"v": 1}


def test_create_only_falls_back_where_hard_links_are_unsupported(
    lib: Library, monkeypatch: pytest.MonkeyPatch
) -> None:
    lib.put("primitive", "p", {"v": 1})

    def no_links(*args: Any, **kw: Any) -> Any:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    with pytest.raises(LibraryError, match="already exists"):
        lib.put("primitive", "p", {"v": 2}, overwrite=False)
    lib.put("primitive", "q", {"v": 3}, overwrite=False)
    monkeypatch.undo()
    assert lib.get("primitive", "p").body == {"v": 1}
    assert lib.get("primitive", "q").body == {"v": 3}
    assert not [p for p in lib.root.rglob(".*")]


def test_stale_temp_files_are_ignored_and_cleaned(lib: Library) -> None:
    lib.put("demo", "d", {"v": 1})
    folder = lib.root / "demos"
    stale = folder / ".d.msgpack.0123456789ab.tmp"
    stale.write_bytes(b"half a write")
    os.utime(stale, (0, 0))
    fresh = folder / ".e.msgpack.ba9876543210.tmp"
    fresh.write_bytes(b"a write in progress")
    other_hidden = folder / ".notes"
    other_hidden.write_text("kept")

    listing = lib.list()
    assert [e.name for e in listing.entries] == ["d"] and listing.broken == ()
    assert lib.clean_temp() == (stale,)
    assert fresh.exists() and other_hidden.exists()
    assert lib.clean_temp(older_than=0) == (fresh,)
    assert other_hidden.exists()
    assert lib.get("demo", "d").body == {"v": 1}


# --- corrupt, foreign and newer files -----------------------------------------------------------


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip_body_byte(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[-100] ^= 0x01  # inside the body bin (the last field)
    p.write_bytes(bytes(data))


CORRUPTIONS = {
    "truncated": (_truncate, "truncated"),
    "empty": (lambda p: p.write_bytes(b""), "truncated"),
    # 0xc1 is the one byte msgpack never uses: the file is invalid from its first byte (random
    # bytes first could start a long container and read as a truncated file instead)
    "garbage": (lambda p: p.write_bytes(b"\xc1" + os.urandom(64)), "msgpack"),
    "text": (lambda p: p.write_text('{"json": "not msgpack"}'), "msgpack"),
    "flipped body byte": (_flip_body_byte, "checksum mismatch"),
    "trailing bytes": (lambda p: p.write_bytes(p.read_bytes() + b"\x00"), "trailing bytes"),
    "foreign msgpack map": (lambda p: p.write_bytes(msgpack.packb({"q": [1, 2]})), "foreign"),
    "foreign msgpack list": (lambda p: p.write_bytes(msgpack.packb([1, 2])), "foreign"),
    "newer version": (lambda p: _repack(p, version=2), "newer library format"),
    "version not int": (lambda p: _repack(p, version="1"), "not an integer"),
    "missing field": (lambda p: _repack(p, label=None, created=None), "must be a string"),
    "extra field": (lambda p: _repack(p, extra=1), "unexpected ['extra']"),
    "edited label": (lambda p: _repack(p, label="edited"), "checksum mismatch"),
    "renamed": (lambda p: _repack(p, name="other"), "checksum mismatch"),
    "body not a map": (lambda p: _repack(p, body=msgpack.packb([1])), "checksum mismatch"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupt_file_is_named_and_every_other_entry_still_loads(lib: Library, case: str) -> None:
    corrupt, reason = CORRUPTIONS[case]
    for kind in KINDS:
        lib.put(kind, "good", BODIES[kind]())
    lib.put("primitive", "good2", primitive_body(seed=2))
    victim = lib.put("primitive", "victim", primitive_body(seed=3)).path
    corrupt(victim)

    with pytest.raises(LibraryError) as err:
        lib.get("primitive", "victim")
    assert str(victim) in err.value.message
    assert reason in err.value.message

    listing = lib.list()
    assert [(b.path, b.kind, b.name) for b in listing.broken] == [(victim, "primitive", "victim")]
    assert reason in listing.broken[0].reason
    assert {(e.kind, e.name) for e in listing.entries} == {
        *((k, "good") for k in KINDS),
        ("primitive", "good2"),
    }
    for kind in KINDS:
        assert lib.get(kind, "good").body == BODIES[kind]()
    lib.delete("primitive", "victim")  # a broken entry can always be removed
    assert lib.list().broken == ()


def test_every_single_bit_flip_is_detected(lib: Library) -> None:
    small_task = {"name": "t", "steps": [{"kind": "wait", "seconds": 1.5}]}
    path = lib.put("task", "t", small_task, label="L", description="D").path
    original = path.read_bytes()
    undetected = []
    for i in range(len(original)):
        for bit in range(8):
            data = bytearray(original)
            data[i] ^= 1 << bit
            path.write_bytes(bytes(data))
            try:
                lib.get("task", "t")
            except LibraryError as exc:
                assert str(path) in exc.message
            else:
                undetected.append((i, bit))
    assert undetected == [], f"{len(undetected)} of {8 * len(original)} flips undetected"


def test_valid_checksum_but_bad_body_is_still_caught(lib: Library) -> None:
    """A foreign writer that knows the envelope but writes a non-map body."""
    path = lib.put("primitive", "p", {"v": 1}).path
    env = msgpack.unpackb(path.read_bytes())
    env["body"] = msgpack.packb([1, 2, 3])
    env["checksum"] = envelope_mod.entry_digest(
        env["kind"], env["name"], env["created"], env["label"], env["description"], env["body"]
    )
    path.write_bytes(msgpack.packb(env))
    with pytest.raises(LibraryError, match="body must be a map"):
        lib.get("primitive", "p")


def test_copied_file_with_other_name_is_refused(lib: Library) -> None:
    src = lib.put("primitive", "a", {"v": 1}).path
    (src.parent / "b.msgpack").write_bytes(src.read_bytes())
    with pytest.raises(LibraryError, match="holds primitive 'a' but the file is for primitive 'b'"):
        lib.get("primitive", "b")
    (lib.root / "demos").mkdir()
    (lib.root / "demos" / "a.msgpack").write_bytes(src.read_bytes())
    assert {b.path.name for b in lib.list().broken} == {"b.msgpack", "a.msgpack"}


def test_odd_files_in_the_folders_are_reported_not_fatal(lib: Library, tmp_path: Path) -> None:
    lib.put("primitive", "good", {"v": 1})
    folder = lib.root / "primitives"
    (folder / "README.txt").write_text("notes")
    (folder / "bad name.msgpack").write_bytes(b"")
    (folder / "sub.msgpack").mkdir()
    target = tmp_path / "elsewhere.msgpack"
    target.write_bytes((folder / "good.msgpack").read_bytes())
    (folder / "link.msgpack").symlink_to(target)
    os.mkfifo(folder / "fifo.msgpack")  # must not block the listing

    listing = lib.list("primitive")
    assert [e.name for e in listing.entries] == ["good"]
    reasons = {b.path.name: b.reason for b in listing.broken}
    assert "unexpected file" in reasons["README.txt"]
    assert "not an entry name" in reasons["bad name.msgpack"]
    assert "not a regular file" in reasons["sub.msgpack"]
    assert "symbolic link" in reasons["link.msgpack"]
    assert "not a regular file" in reasons["fifo.msgpack"]
    with pytest.raises(LibraryError, match="symbolic link"):
        lib.get("primitive", "link")


# --- limits and body validation ------------------------------------------------------------------


def test_body_size_limit_on_write_and_on_read(tmp_path: Path) -> None:
    big = Library(tmp_path)
    small = Library(tmp_path, max_body_bytes=10_000)
    with pytest.raises(LibraryError, match="more than max_body_bytes 10000") as err:
        small.put("demo", "d", {"blob": b"x" * 20_000})
    assert err.value.allowed == 10_000
    assert not (tmp_path / "demos" / "d.msgpack").exists()
    path = big.put("demo", "d", {"blob": b"x" * (2 << 20)}).path
    with pytest.raises(LibraryError, match="more than the limit") as err:
        small.get("demo", "d")
    assert str(path) in err.value.message
    assert "more than the limit" in small.list().broken[0].reason


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ([1, 2], "must be a dict"),
        ({"a": np.zeros(3)}, "not msgpack-able"),
        ({"a": 2**70}, "not msgpack-able"),
        ({"a": {1: 2}}, "map keys must be strings"),
        ({"a": object()}, "not msgpack-able"),
    ],
)
def test_bodies_that_cannot_be_stored_faithfully_are_refused(
    lib: Library, body: Any, words: str
) -> None:
    with pytest.raises(LibraryError, match=words):
        lib.put("primitive", "p", body)
    assert lib.list() == ((), ())


def test_label_and_limit_arguments_are_checked(tmp_path: Path) -> None:
    lib = Library(tmp_path)
    with pytest.raises(LibraryError, match="label must be a string"):
        lib.put("demo", "d", {}, label=5)  # type: ignore[arg-type]
    with pytest.raises(LibraryError, match="at most 256"):
        lib.put("demo", "d", {}, label="x" * 257)
    with pytest.raises(LibraryError, match="max_body_bytes must be a positive integer"):
        Library(tmp_path, max_body_bytes=0)


# --- export / import -----------------------------------------------------------------------------


def _filled(root: Path) -> Library:
    lib = Library(root)
    lib.put("primitive", "reach-object-vicinity", primitive_body(seed=1), label="reach")
    lib.put("primitive", "turn-and-pull", primitive_body(seed=2))
    lib.put("demo", "reach-demo", demo_body())
    lib.put("task", "burndy", BODIES["task"]())
    return lib


def test_export_import_round_trip_keeps_envelopes(tmp_path: Path) -> None:
    src = _filled(tmp_path / "src")
    archive = tmp_path / "backup.cdmplib"
    result = src.export(archive)
    assert result.path == archive and len(result.entries) == 4 and result.skipped == ()
    assert not [p for p in tmp_path.glob(".*")]  # the archive write left no temp file

    dst = Library(tmp_path / "dst")
    imported = dst.import_(archive)
    assert {(i.kind, i.name) for i in imported} == {(e.kind, e.name) for e in result.entries}
    for info in src.list().entries:
        a, b = src.get(info.kind, info.name), dst.get(info.kind, info.name)
        assert b.body == a.body
        assert (b.info.created, b.info.checksum, b.info.label) == (
            a.info.created,
            a.info.checksum,
            a.info.label,
        )
        assert b.info.path == dst.root / f"{info.kind}s" / f"{info.name}.msgpack"
        assert b.info.path.read_bytes() == a.info.path.read_bytes()


def test_export_selection_and_broken_entries(tmp_path: Path) -> None:
    src = _filled(tmp_path / "src")
    only = src.export(tmp_path / "p.arc", kinds=["primitive"])
    assert {e.name for e in only.entries} == {"reach-object-vicinity", "turn-and-pull"}
    two = src.export(tmp_path / "two.arc", entries=[("task", "burndy"), ("demo", "reach-demo")])
    assert [(e.kind, e.name) for e in two.entries] == [("task", "burndy"), ("demo", "reach-demo")]
    with pytest.raises(LibraryError, match="already exists"):
        src.export(tmp_path / "two.arc", kinds=["task"])
    src.export(tmp_path / "two.arc", kinds=["task"], overwrite=True)
    with pytest.raises(LibraryError, match="not both"):
        src.export(tmp_path / "x.arc", kinds=["task"], entries=[("task", "burndy")])
    with pytest.raises(LibraryError, match="did you mean 'burndy'"):
        src.export(tmp_path / "x.arc", entries=[("task", "burndi")])
    with pytest.raises(LibraryError, match="unknown library kind"):
        src.export(tmp_path / "x.arc", kinds=["primitives"])

    _truncate(src.root / "primitives" / "turn-and-pull.msgpack")
    everything = src.export(tmp_path / "all.arc")
    assert len(everything.entries) == 3
    assert [b.name for b in everything.skipped] == ["turn-and-pull"]
    with pytest.raises(LibraryError, match="cannot export .*turn-and-pull.msgpack: truncated"):
        src.export(tmp_path / "y.arc", entries=[("primitive", "turn-and-pull")])
    assert not (tmp_path / "y.arc").exists()


def _archive_with(blobs: list[bytes]) -> bytes:
    created = "2026-01-01T00:00:00.000+00:00"
    return msgpack.packb(
        {
            "magic": store_mod.ARCHIVE_MAGIC,
            "version": 1,
            "created": created,
            "checksum": archive_mod.archive_digest(created, blobs),
            "entries": blobs,
        }
    )


def _bad_entry_archive(src: Library, tmp_path: Path, case: str) -> Path:
    """An archive whose framing and checksum are right but one entry is not."""
    good = msgpack.unpackb((tmp_path / "good.arc").read_bytes())["entries"]
    if case == "flipped byte in entry":
        bad = bytearray(good[1])
        bad[-50] ^= 0x10
        blobs = [good[0], bytes(bad), *good[2:]]
    elif case == "duplicate entry":
        blobs = [*good, good[0]]
    elif case == "foreign entry":
        blobs = [*good, msgpack.packb({"hello": "world"})]
    elif case == "bad name in entry":
        blobs = [*good, _envelope("primitive", "../../etc/x")]
    elif case == "unknown kind":
        blobs = [*good, _envelope("skill", "x")]
    elif case == "invalid task body":
        blobs = [*good, _envelope("task", "t", {"name": "t", "steps": []})]
    else:
        raise AssertionError(case)
    path = tmp_path / f"{case}.arc"
    path.write_bytes(_archive_with(blobs))
    return path


def _envelope(kind: str, name: str, body: dict[str, Any] | None = None) -> bytes:
    created = "2026-01-01T00:00:00.000+00:00"
    raw = msgpack.packb(body or {"v": 1})
    return msgpack.packb(
        {
            "magic": ENTRY_MAGIC,
            "version": 1,
            "kind": kind,
            "name": name,
            "created": created,
            "label": None,
            "description": None,
            "checksum": envelope_mod.entry_digest(kind, name, created, None, None, raw),
            "body": raw,
        }
    )


ARCHIVE_CASES = [
    ("truncated archive", None, "truncated"),
    ("flipped archive byte", None, "checksum mismatch"),
    ("newer archive", None, "newer library format"),
    ("entry file as archive", None, "single library entry"),
    ("garbage", None, "msgpack"),
    ("flipped byte in entry", 1, "checksum mismatch"),
    ("duplicate entry", 4, "duplicate primitive"),
    ("foreign entry", 4, "foreign"),
    ("bad name in entry", 4, "path"),
    ("unknown kind", 4, "unknown kind 'skill'"),
    ("invalid task body", 4, "1-1000 steps"),
]


@pytest.mark.parametrize(("case", "index", "words"), ARCHIVE_CASES)
def test_import_refuses_a_bad_archive_without_writing_anything(
    tmp_path: Path, case: str, index: int | None, words: str
) -> None:
    src = _filled(tmp_path / "src")
    src.export(tmp_path / "good.arc")
    good_bytes = (tmp_path / "good.arc").read_bytes()
    if index is not None:
        path = _bad_entry_archive(src, tmp_path, case)
    else:
        path = tmp_path / "bad.arc"
        if case == "truncated archive":
            path.write_bytes(good_bytes[: len(good_bytes) * 2 // 3])
        elif case == "flipped archive byte":
            data = bytearray(good_bytes)
            data[len(data) // 2] ^= 0x04
            path.write_bytes(bytes(data))
        elif case == "newer archive":
            obj = msgpack.unpackb(good_bytes)
            obj["version"] = 9
            path.write_bytes(msgpack.packb(obj))
        elif case == "entry file as archive":
            path.write_bytes((src.root / "tasks" / "burndy.msgpack").read_bytes())
        elif case == "garbage":
            path.write_bytes(b"\xc1" * 100)

    dst = Library(tmp_path / "dst")
    dst.put("demo", "existing", {"v": 0})
    before = _tree(dst.root)
    with pytest.raises(LibraryError) as err:
        dst.import_(path)
    assert str(path) in err.value.message
    assert words in err.value.message
    if index is not None:
        assert f"entry {index}" in err.value.message and "nothing imported" in err.value.message
    assert _tree(dst.root) == before
    assert dst.import_(tmp_path / "good.arc")  # the good archive still imports


def test_import_conflicts_refuse_all_unless_overwrite(tmp_path: Path) -> None:
    src = _filled(tmp_path / "src")
    src.export(tmp_path / "all.arc")
    dst = Library(tmp_path / "dst")
    dst.put("task", "burndy", {"name": "burndy", "steps": [{"kind": "wait", "seconds": 1}]})
    before = _tree(dst.root)
    with pytest.raises(LibraryError, match="1 entry already exist: task 'burndy'; nothing"):
        dst.import_(tmp_path / "all.arc")
    assert _tree(dst.root) == before  # not even the three non-conflicting entries
    assert len(dst.import_(tmp_path / "all.arc", overwrite=True)) == 4
    assert dst.get("task", "burndy").body == src.get("task", "burndy").body
    with pytest.raises(LibraryError, match="no archive at"):
        dst.import_(tmp_path / "missing.arc")


def test_archive_size_limit(tmp_path: Path) -> None:
    src = Library(tmp_path / "src", max_archive_bytes=100_000)
    src.put("demo", "d", {"blob": b"x" * 200_000})
    with pytest.raises(LibraryError, match="more than max_archive_bytes"):
        src.export(tmp_path / "a.arc")
    assert not (tmp_path / "a.arc").exists()
    Library(tmp_path / "src").export(tmp_path / "a.arc")
    with pytest.raises(LibraryError, match="more than the limit 100000"):
        Library(tmp_path / "dst", max_archive_bytes=100_000).import_(tmp_path / "a.arc")
