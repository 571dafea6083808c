"""``cdmp router``: a Zenoh router in a Python session, for hosts without ``zenohd``.

A session opened in ``router`` mode routes publications, queries and liveliness between the
clients connected to it (see ``shared/reference/zenoh.md``), so the processes of a multi-host
cell can run as clients of this command exactly as they would of ``zenohd``. It reads the same
config files: ``cdmp/profiles/router.json5`` (plain TCP, the default) or a rendered
``secure-router.json5`` (mutual TLS and access control).

Example::

    cdmp router --listen tcp/0.0.0.0:7447
    cdmp driver --zenoh-config cdmp/profiles/client.json5 sim     # on any host

It declares the liveliness token ``<ns>/alive/router`` (``--no-alive`` to skip), prints one
``ready`` line once it listens, and stops on SIGINT / SIGTERM with its session closed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import zenoh

from cdmp.bus import profile_path
from cdmp.errors import BusError
from cdmp.protocol import Keys
from cdmp.rt import install_stop_signals

__all__ = ["RouterOptions", "router_config", "Router", "main"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RouterOptions:
    """What ``cdmp router`` runs with.

    Attributes:
        config: Zenoh JSON5 file (default ``cdmp/profiles/router.json5``).
        listen: endpoints to listen on instead of the file's (``tcp/0.0.0.0:7447``...).
        connect: endpoints of other routers to connect to instead of the file's.
        ns: robot namespace of the liveliness token.
        alive: declare ``<ns>/alive/router``.
    """

    config: str | Path | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    ns: str = "iiwa"
    alive: bool = True


def router_config(options: RouterOptions) -> zenoh.Config:
    """The router's Zenoh config: the file, in router mode, with the endpoint overrides.

    Raises:
        BusError: the file cannot be read, says another mode, or ends with nothing to
            listen on.
    """
    path = Path(options.config) if options.config is not None else profile_path("router")
    try:
        cfg = zenoh.Config.from_file(str(path))
    except Exception as e:
        raise BusError(f"cannot load Zenoh config {str(path)!r}: {e}", value=str(path)) from None
    mode = json.loads(cfg.get_json("mode") or "null")
    if mode not in (None, "router"):
        raise BusError(f"{str(path)!r} is a {mode!r} config; cdmp router needs mode 'router'",
                       value=mode, allowed=["router"])
    cfg.insert_json5("mode", json.dumps("router"))
    try:
        if options.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
        if options.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    except Exception as e:
        raise BusError(f"invalid endpoint in {list(options.listen + options.connect)}: {e}",
                       value=list(options.listen + options.connect)) from None
    if not _listen_endpoints(cfg):
        raise BusError(f"{str(path)!r} listens nowhere: give --listen tcp/HOST:PORT",
                       value=str(path))
    return cfg


def _listen_endpoints(cfg: zenoh.Config) -> list[str]:
    value = json.loads(cfg.get_json("listen/endpoints") or "[]")
    if isinstance(value, dict):  # per-mode form {"router": [...], "peer": [...]}
        value = value.get("router") or []
    return list(value or [])


class Router:
    """A router-mode session: ``open()`` listens, ``close()`` leaves; a context manager.

    Args:
        options: see :class:`RouterOptions`. The constructor does no I/O.
    """

    def __init__(self, options: RouterOptions) -> None:
        self.options = options
        self.keys = Keys(options.ns)
        self.session: zenoh.Session | None = None
        self._token = None

    @property
    def endpoints(self) -> list[str]:
        """The endpoints this router listens on (as configured)."""
        return _listen_endpoints(router_config(self.options))

    def open(self) -> Router:
        """Open the session (listening) and declare the liveliness token.

        Raises:
            BusError: bad config, or Zenoh cannot listen (port in use, missing certificate).
        """
        cfg = router_config(self.options)
        try:
            self.session = zenoh.open(cfg)
        except Exception as e:
            raise BusError(f"cannot open the router session: {e}") from None
        if self.options.alive:
            try:
                self._token = self.session.liveliness().declare_token(self.keys.alive("router"))
            except Exception as e:
                self.close()
                raise BusError(f"cannot declare {self.keys.alive('router')!r}: {e}") from None
        return self

    def close(self) -> None:
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
            self._token = None
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None

    def __enter__(self) -> Router:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def clients(self) -> int:
        """Number of sessions (clients, peers, routers) connected now."""
        return len(self.sessions())

    def sessions(self) -> dict[str, str]:
        """Connected sessions now: zid -> ``"client"``/``"peer"``/``"router"``, followed by
        the certificate identity the link authenticated with (secure profile), if any."""
        if self.session is None:
            return {}
        info = self.session.info
        auth = {}
        with contextlib.suppress(Exception):
            for link in info.links():
                if link.auth_identifier:
                    auth[str(link.zid)] = str(link.auth_identifier)
        out = {}
        for tr in info.transports():
            zid = str(tr.zid)
            kind = str(tr.whatami).rsplit(".", 1)[-1].lower()
            out[zid] = f"{kind} {auth[zid]}" if zid in auth else kind
        return out

    def serve(self, stop: threading.Event, *, report_every: float = 1.0) -> None:
        """Keep routing until ``stop`` is set; logs sessions as they come and go."""
        seen: dict[str, str] = {}
        while not stop.wait(report_every):
            now = self.sessions()
            for zid in now.keys() - seen.keys():
                log.info("session %s connected (%s)", zid, now[zid])
            for zid in seen.keys() - now.keys():
                log.info("session %s left (%s)", zid, seen[zid])
            seen = now


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp router", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=None,
                    help="Zenoh JSON5 router config (default cdmp/profiles/router.json5; "
                         "secure: a copy of secure-router.json5 rendered by cdmp certs)")
    ap.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="listen here instead of the config's endpoints (repeatable), "
                         "e.g. tcp/127.0.0.1:7447 or tls/0.0.0.0:7447")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help="another router to connect to (repeatable)")
    ap.add_argument("--ns", default="iiwa", help="robot namespace of the liveliness token")
    ap.add_argument("--no-alive", action="store_true",
                    help="do not declare the liveliness token <ns>/alive/router")
    args = ap.parse_args(argv)
    options = RouterOptions(config=args.config, listen=tuple(args.listen),
                            connect=tuple(args.connect), ns=args.ns, alive=not args.no_alive)
    stop = threading.Event()
    install_stop_signals(stop)
    router = Router(options)
    try:
        router.open()
        zid = router.session.zid() if router.session is not None else "?"
        print(f"cdmp router: ready, listening on {', '.join(router.endpoints)} (zid {zid})",
              flush=True)
        router.serve(stop)
    finally:
        router.close()
    print("cdmp router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
