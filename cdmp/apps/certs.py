"""Throwaway certificates and secure-profile configs for a compliant-dmp cell.

One CA, one server certificate for the Zenoh router (CN ``router``, subjectAltNames for each
``--host``) and one client certificate per process (CN = the process name: ``driver``,
``generator``, ``supervisor``, ``library``, ``operator``). The router's access control matches
those common names (``cdmp/profiles/secure-router.json5``), so the CN *is* the permission.

With ``--configs DIR`` it also renders the secure templates for this cell: ``DIR/router.json5``
and ``DIR/<name>.json5`` (one per process, with that process's certificate and the router's
``--endpoint``). Example, for a router on ``robot-pc``::

    cdmp certs /etc/cdmp/tls --host robot-pc --host 10.0.0.2 \\
        --configs /etc/cdmp/zenoh --endpoint tls/robot-pc:7447

Keys are written 0600. The CA key stays in ``OUT/ca.key`` only with ``--keep-ca-key`` (keep it
off the robot PC: whoever holds it can mint a ``generator`` certificate). Needs the
``cryptography`` package (``pip install cryptography``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from cdmp.bus import PROFILES

__all__ = ["ROLES", "CertPaths", "generate", "render", "render_cell", "main"]

ROLES = ("driver", "generator", "supervisor", "library", "operator")
"""Client certificate common names the secure router's access control knows."""
_TEMPLATES = PROFILES
"""The secure templates: the packaged profiles."""
_TEMPLATE_TLS_DIR = "/etc/cdmp/tls"
"""The certificate folder the templates name; :func:`render` replaces it."""
_TEMPLATE_CLIENT = "client"
"""The certificate file stem in ``secure-client.json5`` (``client.pem``, ``client.key``)."""
_TEMPLATE_ENDPOINT = "tls/localhost:7447"
"""The router endpoint ``secure-client.json5`` connects to; :func:`render` replaces it."""
_TEMPLATE_LISTEN = "tls/0.0.0.0:7447"
"""The endpoint ``secure-router.json5`` listens on; :func:`render` replaces it."""


@dataclass(frozen=True)
class CertPaths:
    """One certificate and its private key (PEM files)."""

    cert: Path
    key: Path


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:  # pragma: no cover - the message is the point
        raise SystemExit("cdmp certs needs the 'cryptography' package: "
                         "pip install cryptography") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _write(path: Path, data: bytes, *, private: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if private:
        os.chmod(path, 0o600)


def generate(
    out_dir: str | Path,
    *,
    names: tuple[str, ...] = ROLES,
    hosts: tuple[str, ...] = ("localhost", "127.0.0.1"),
    days: int = 365,
    keep_ca_key: bool = False,
) -> dict[str, CertPaths]:
    """Write a fresh CA, a router certificate and one client certificate per name.

    Args:
        out_dir: folder for ``ca.pem``, ``router.pem``/``router.key`` and
            ``<name>.pem``/``<name>.key``.
        names: client common names (the access-control subjects).
        hosts: DNS names or IP addresses the router is reached by (its subjectAltNames; a
            client checks the name it connects to against them).
        days: validity [days].
        keep_ca_key: also write ``ca.key`` (needed to add certificates later).

    Returns:
        ``{"ca": ..., "router": ..., name: ...}``; the CA entry's ``key`` is ``None`` unless
        kept.

    Raises:
        ValueError: a name is empty, repeated, or ``router``/``ca``; no host; ``days`` < 1.
    """
    x509, hashes, serialization, ec, eku, oid = _crypto()
    if days < 1:
        raise ValueError(f"days must be >= 1, got {days!r}")
    if not hosts:
        raise ValueError("at least one router host name or address is needed")
    bad = [n for n in names if not n or n in ("ca", "router") or "/" in n]
    if bad or len(set(names)) != len(names):
        raise ValueError(f"client names must be unique, non-empty, not 'ca'/'router': {names!r}")
    out = Path(out_dir)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    until = now + dt.timedelta(days=days)

    def pem_key(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM,
                                 serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def name(cn: str):
        return x509.Name([x509.NameAttribute(oid.ORGANIZATION_NAME, "compliant-dmp cell"),
                          x509.NameAttribute(oid.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("compliant-dmp cell CA")
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name).issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now).not_valid_after(until)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=False,
                                     encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    ca_pem = out / "ca.pem"
    _write(ca_pem, ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
    result = {"ca": CertPaths(ca_pem, out / "ca.key" if keep_ca_key else None)}
    if keep_ca_key:
        _write(out / "ca.key", pem_key(ca_key), private=True)

    def leaf(cn: str, usages: list, sans: list) -> CertPaths:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (
            x509.CertificateBuilder()
            .subject_name(name(cn)).issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                         crl_sign=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
        )
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        paths = CertPaths(out / f"{cn}.pem", out / f"{cn}.key")
        _write(paths.cert, cert.public_bytes(serialization.Encoding.PEM), private=False)
        _write(paths.key, pem_key(key), private=True)
        return paths

    sans = []
    for host in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    # the router serves TLS and, bridged to another router, is a client too
    result["router"] = leaf("router", [eku.SERVER_AUTH, eku.CLIENT_AUTH], sans)
    for n in names:
        result[n] = leaf(n, [eku.CLIENT_AUTH], [])
    return result


def render(template: str | Path, out: str | Path, *, tls_dir: str | Path,
           name: str | None = None, endpoint: str | None = None) -> Path:
    """Write a copy of a secure template with this cell's certificate folder and endpoint.

    Args:
        template: ``cdmp/profiles/secure-router.json5`` or ``secure-client.json5``.
        out: the file to write.
        tls_dir: the folder :func:`generate` wrote to (absolute paths are written).
        name: client templates: the process whose certificate the copy uses.
        endpoint: the router's endpoint (``tls/host:port``) to listen on or connect to.

    Raises:
        ValueError: the template does not contain what is to be replaced.
    """
    text = Path(template).read_text()
    tls = str(Path(tls_dir).resolve())
    # only quoted strings (config values) change, never the comments
    if f'"{_TEMPLATE_TLS_DIR}/' not in text:
        raise ValueError(f"{template}: no {_TEMPLATE_TLS_DIR!r} to replace")
    if name is not None:
        stem = f'"{_TEMPLATE_TLS_DIR}/{_TEMPLATE_CLIENT}.'
        if stem not in text:
            raise ValueError(f"{template}: no {stem[1:]!r}* certificate to replace")
        text = text.replace(stem, f'"{tls}/{name}.')
    text = text.replace(f'"{_TEMPLATE_TLS_DIR}/', f'"{tls}/')
    if endpoint is not None:
        if not endpoint.startswith("tls/"):
            raise ValueError(f"the secure profile needs a tls/ endpoint, got {endpoint!r}")
        known = [e for e in (_TEMPLATE_ENDPOINT, _TEMPLATE_LISTEN) if f'"{e}"' in text]
        if not known:
            raise ValueError(f"{template}: no {_TEMPLATE_ENDPOINT!r} or {_TEMPLATE_LISTEN!r} "
                             "endpoint to replace")
        for e in known:
            text = text.replace(f'"{e}"', f'"{endpoint}"')
    header = (f"// generated by cdmp certs from {Path(template).name}"
              + (f" for {name!r}" if name else "") + "\n")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(header + text)
    return out


def render_cell(configs_dir: str | Path, *, tls_dir: str | Path, endpoint: str,
                names: tuple[str, ...] = ROLES, listen: str | None = None,
                templates: str | Path = _TEMPLATES) -> dict[str, Path]:
    """Render ``router.json5`` and one ``<name>.json5`` client config per name.

    Args:
        configs_dir: where the configs go.
        tls_dir: the certificate folder (:func:`generate`).
        endpoint: the router as the clients reach it (``tls/robot-pc:7447``).
        names: the client configs to write.
        listen: the router's listen endpoint (default: every IPv4 interface, the port of
            ``endpoint``).
        templates: the folder of ``secure-router.json5`` and ``secure-client.json5``.
    """
    if listen is None:
        listen = "tls/0.0.0.0:" + endpoint.rsplit(":", 1)[-1]
    templates = Path(templates)
    configs = Path(configs_dir)
    files = {"router": render(templates / "secure-router.json5", configs / "router.json5",
                              tls_dir=tls_dir, endpoint=listen)}
    for n in names:
        files[n] = render(templates / "secure-client.json5", configs / f"{n}.json5",
                          tls_dir=tls_dir, name=n, endpoint=endpoint)
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp certs", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("out", help="folder for the CA, router and client certificates")
    ap.add_argument("--name", action="append", dest="names", metavar="CN",
                    help=f"client common name (repeatable; default: {', '.join(ROLES)})")
    ap.add_argument("--host", action="append", dest="hosts", metavar="HOST",
                    help="router DNS name or IP (repeatable; default: localhost, 127.0.0.1)")
    ap.add_argument("--days", type=int, default=365, help="validity [days] (default 365)")
    ap.add_argument("--keep-ca-key", action="store_true", help="also write OUT/ca.key")
    ap.add_argument("--configs", metavar="DIR", help="render the secure configs into DIR")
    ap.add_argument("--endpoint", default=_TEMPLATE_ENDPOINT,
                    help=f"router endpoint for --configs (default {_TEMPLATE_ENDPOINT})")
    ap.add_argument("--listen", default=None,
                    help="router listen endpoint for --configs (default: tls/0.0.0.0:<port>)")
    args = ap.parse_args(argv)
    names = tuple(args.names or ROLES)
    try:
        made = generate(args.out, names=names, hosts=tuple(args.hosts or ("localhost",
                                                                          "127.0.0.1")),
                        days=args.days, keep_ca_key=args.keep_ca_key)
        rendered = (render_cell(args.configs, tls_dir=args.out, endpoint=args.endpoint,
                                names=names, listen=args.listen) if args.configs else {})
    except ValueError as e:
        print(f"cdmp certs: error: {e}", file=sys.stderr)
        return 2
    for who, paths in made.items():
        print(f"{who:<11} {paths.cert}" + (f"  {paths.key}" if paths.key else ""))
    for who, path in rendered.items():
        print(f"{who:<11} config {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
