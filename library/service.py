"""The library service (``<ns>/library/{list,get,put,delete}``) and ``cdmp library``.

``cdmp library serve`` runs the Zenoh queryables over a :class:`~library.store.Library`;
``cdmp library list|show|rm|export|import`` manage the same store on disk directly (the store's
writes are atomic, so the two can run side by side). Every request is validated; every error is
answered with a clear message and counted; a corrupt file never stops the others loading.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from cdmp.bus import Bus
from cdmp.errors import CdmpError, LibraryError
from cdmp.protocol import LibraryRequest, ProcessStats, encode, to_plain
from cdmp.rt import install_stop_signals
from generator import Primitive
from library.store import KINDS, EntryInfo, Library, default_root

__all__ = ["LibraryService", "info_dict", "main"]


def info_dict(info: EntryInfo) -> dict[str, Any]:
    return {
        "kind": info.kind, "name": info.name, "path": str(info.path), "created": info.created,
        "label": info.label or "", "description": info.description or "",
        "checksum": info.checksum, "body_bytes": info.body_bytes, "version": info.version,
    }


class LibraryService:
    """Answers LibraryRequests against one store. Thread-safe (one lock around the store)."""

    OPS = ("list", "get", "put", "delete")

    def __init__(self, library: Library) -> None:
        self.library = library
        self._lock = threading.Lock()
        self.counters: dict[str, int] = {}

    def handle(self, req: LibraryRequest, queryable: str | None = None) -> dict[str, Any]:
        """Answer one request; ``queryable`` is the operation of the key it arrived on (a
        request whose ``op`` names another operation is refused)."""
        op = req.op
        if queryable is not None and op != queryable:
            raise LibraryError(f"a {op!r} request sent to the library {queryable!r} queryable",
                               value=op, allowed=[queryable])
        if op not in self.OPS:
            raise LibraryError(f"unknown library operation {op!r}", value=op,
                               allowed=list(self.OPS))
        if req.kind and req.kind not in KINDS:
            raise LibraryError(f"unknown entry kind {req.kind!r}", value=req.kind,
                               allowed=list(KINDS))
        with self._lock:
            self.counters[op] = self.counters.get(op, 0) + 1
            if op == "list":
                result = self.library.list(req.kind or None)
                return {
                    "entries": [info_dict(e) for e in result.entries],
                    "broken": [{"path": str(b.path), "kind": b.kind, "name": b.name or "",
                                "reason": b.reason} for b in result.broken],
                }
            if not req.kind or not req.name:
                raise LibraryError(f"{op} needs a kind and a name")
            if op == "get":
                entry = self.library.get(req.kind, req.name)
                return {"info": info_dict(entry.info), "body": entry.body}
            if op == "put":
                if req.body is None:
                    raise LibraryError("put needs a body")
                if req.kind == "primitive":
                    self.library.path(req.kind, req.name)  # a bad name is named first
                    _check_primitive(req.name, req.body)
                body = to_plain(req.body, what="library body")
                info = self.library.put(req.kind, req.name, body,
                                        label=req.label or None)
                return {"info": info_dict(info)}
            self.library.delete(req.kind, req.name)
            return {"deleted": f"{req.kind}/{req.name}"}


def _check_primitive(name: str, body: dict[str, Any]) -> None:
    """A primitive body must load (its ``meta`` aside), so the library never hands out one
    that the generator would refuse."""
    try:
        Primitive.from_dict({k: v for k, v in body.items() if k != "meta"})
    except (CdmpError, TypeError, ValueError) as e:
        raise LibraryError(f"primitive {name!r} does not load: {e}", value=name) from None



def serve(root: Path, *, ns: str = "iiwa", config=None, stop: threading.Event) -> None:
    service = LibraryService(Library(root))
    with Bus("library", ns=ns, config=config) as bus:
        svc_counters: dict[str, int] = {}
        for op in LibraryService.OPS:
            bus.serve(bus.keys.library(op), LibraryRequest,
                      lambda req, op=op: service.handle(req, op), svc_counters)
        stats_pub = bus.telemetry_publisher(bus.keys.telemetry("library"))
        bus.declare_alive("library")
        seq = 0
        while not stop.wait(1.0):
            seq += 1
            stats_pub.put(encode(ProcessStats(
                seq=seq, stamp=time.time(), process="library",
                counters={**service.counters, **svc_counters})))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp library", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="CMD")

    def add(name: str, text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=text)
        p.add_argument("--root", type=Path, default=None,
                       help="library folder (default $CDMP_LIBRARY or ~/.local/share/cdmp)")
        return p

    p = add("serve", "serve the library over Zenoh")
    p.add_argument("--ns", default="iiwa")
    p.add_argument("--zenoh-config", default=None)
    p = add("list", "list entries (and broken files)")
    p.add_argument("--kind", choices=KINDS, default=None)
    p.add_argument("--json", action="store_true")
    p = add("show", "print one entry")
    p.add_argument("kind", choices=KINDS)
    p.add_argument("name")
    p = add("rm", "delete one entry")
    p.add_argument("kind", choices=KINDS)
    p.add_argument("name")
    p = add("export", "write entries to one archive file")
    p.add_argument("file", type=Path)
    p.add_argument("--kind", choices=KINDS, action="append", default=None)
    p.add_argument("--overwrite", action="store_true")
    p = add("import", "read entries from an archive (validates all before writing)")
    p.add_argument("file", type=Path)
    p.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    root = args.root or default_root()

    if args.cmd == "serve":
        stop = threading.Event()
        install_stop_signals(stop)
        serve(root, ns=args.ns, config=args.zenoh_config, stop=stop)
        return 0
    lib = Library(root)
    if args.cmd == "list":
        result = lib.list(args.kind)
        if args.json:
            print(json.dumps({"entries": [info_dict(e) for e in result.entries],
                              "broken": [{"path": str(b.path), "reason": b.reason}
                                         for b in result.broken]}))
        else:
            for e in result.entries:
                label = f"  {e.label}" if e.label else ""
                print(f"{e.kind:<10}{e.name:<32}{e.created}  {e.body_bytes:>9} B{label}")
            for b in result.broken:
                print(f"BROKEN    {b.path}: {b.reason}", file=sys.stderr)
            if not result.entries and not result.broken:
                print(f"(empty library at {root})")
        return 1 if result.broken else 0
    if args.cmd == "show":
        entry = lib.get(args.kind, args.name)
        print(json.dumps({"info": info_dict(entry.info), "body": _summary(entry.body)},
                         indent=2))
        return 0
    if args.cmd == "rm":
        lib.delete(args.kind, args.name)
        print(f"deleted {args.kind}/{args.name}")
        return 0
    if args.cmd == "export":
        res = lib.export(args.file, kinds=args.kind, overwrite=args.overwrite)
        print(f"exported {len(res.entries)} entries to {res.path}"
              + (f" ({len(res.skipped)} broken skipped)" if res.skipped else ""))
        return 0
    infos = lib.import_(args.file, overwrite=args.overwrite)
    print(f"imported {len(infos)} entries into {root}")
    return 0


def _summary(value: Any, depth: int = 0) -> Any:
    """A printable view of a body: arrays and bytes as their shape and size."""
    if isinstance(value, dict):
        nd = value.get("__nd__")
        if nd is not None and len(value) == 1:
            return f"<array {tuple(nd[0])}>"
        return {k: _summary(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        if len(value) > 20:
            return f"<list of {len(value)}>"
        return [_summary(v, depth + 1) for v in value]
    if isinstance(value, bytes):
        return f"<{len(value)} bytes>"
    return value
