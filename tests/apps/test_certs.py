"""cdmp certs: a throwaway CA and per-process certificates that rustls (Zenoh) accepts,
and secure configs rendered from the templates."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

x509 = pytest.importorskip("cryptography.x509", reason="cdmp certs needs cryptography")
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402

from cdmp.apps import certs  # noqa: E402

CLI = [sys.executable, "-m", "cdmp.apps.cli", "certs"]


def _cert(path: Path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_generate_writes_a_ca_a_router_and_one_certificate_per_role(tmp_path):
    made = certs.generate(tmp_path, hosts=("localhost", "127.0.0.1", "robot-pc"))
    assert set(made) == {"ca", "router", *certs.ROLES}
    assert made["ca"].key is None and not (tmp_path / "ca.key").exists()
    ca = _cert(made["ca"].cert)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for who in ("router", *certs.ROLES):
        c = _cert(made[who].cert)
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == who
        assert c.issuer == ca.subject
        ca.public_key().verify(c.signature, c.tbs_certificate_bytes,
                               ec.ECDSA(c.signature_hash_algorithm))
        assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert stat.S_IMODE(made[who].key.stat().st_mode) == 0o600
        assert b"BEGIN PRIVATE KEY" in made[who].key.read_bytes()  # PKCS#8
        eku = c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
    san = _cert(made["router"].cert).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "robot-pc"]
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    eku = _cert(made["router"].cert).extensions.get_extension_for_class(x509.ExtendedKeyUsage)
    assert ExtendedKeyUsageOID.SERVER_AUTH in eku.value


def test_generate_refuses_bad_names(tmp_path):
    for names in (("router",), ("a", "a"), ("",), ("x/y",)):
        with pytest.raises(ValueError, match="client names"):
            certs.generate(tmp_path, names=names)
    with pytest.raises(ValueError, match="host"):
        certs.generate(tmp_path, hosts=())


def test_render_cell_writes_configs_with_this_cells_paths_and_endpoints(tmp_path):
    tls = tmp_path / "tls"
    certs.generate(tls, names=("generator",), keep_ca_key=True)
    assert stat.S_IMODE((tls / "ca.key").stat().st_mode) == 0o600
    files = certs.render_cell(tmp_path / "zenoh", tls_dir=tls, endpoint="tls/robot-pc:7450",
                              names=("generator",))
    router = zenoh.Config.from_file(str(files["router"]))
    assert json.loads(router.get_json("listen/endpoints")) == ["tls/0.0.0.0:7450"]
    rtls = json.loads(router.get_json("transport/link/tls"))
    assert rtls["listen_certificate"] == str(tls.resolve() / "router.pem")
    assert rtls["root_ca_certificate"] == str(tls.resolve() / "ca.pem")
    gen = zenoh.Config.from_file(str(files["generator"]))
    assert json.loads(gen.get_json("connect/endpoints")) == ["tls/robot-pc:7450"]
    gtls = json.loads(gen.get_json("transport/link/tls"))
    assert gtls["connect_certificate"] == str(tls.resolve() / "generator.pem")
    assert gtls["connect_private_key"] == str(tls.resolve() / "generator.key")
    for path in files.values():
        for key in ("root_ca_certificate", "listen_certificate", "listen_private_key",
                    "connect_certificate", "connect_private_key"):
            value = json.loads(zenoh.Config.from_file(str(path)).get_json(
                f"transport/link/tls/{key}"))
            assert value is None or Path(value).is_file(), (path, key, value)
    # the comments still describe the template
    assert "/etc/cdmp/tls" in files["router"].read_text()


def test_render_refuses_what_it_cannot_render(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text('{mode: "client"}')
    with pytest.raises(ValueError, match="/etc/cdmp/tls"):
        certs.render(bad, tmp_path / "out.json5", tls_dir=tmp_path)
    with pytest.raises(ValueError, match="tls/ endpoint"):
        certs.render(certs.PROFILES / "secure-client.json5", tmp_path / "out.json5",
                     tls_dir=tmp_path, name="operator", endpoint="tcp/robot-pc:7447")


def test_the_rendered_secure_router_opens(tmp_path):
    from cdmp.apps.router import Router, RouterOptions
    from cdmp.bus import ROLE_PORT_OFFSET, free_base_port

    port = free_base_port() + ROLE_PORT_OFFSET["router"]
    certs.generate(tmp_path / "tls")
    files = certs.render_cell(tmp_path / "zenoh", tls_dir=tmp_path / "tls",
                              endpoint=f"tls/localhost:{port}", listen=f"tls/127.0.0.1:{port}")
    with Router(RouterOptions(config=files["router"])) as router:
        assert router.session is not None and router.endpoints == [f"tls/127.0.0.1:{port}"]


def test_script_runs_from_the_command_line(tmp_path):
    out = subprocess.run([*CLI, str(tmp_path / "tls"),
                          "--name", "operator", "--configs", str(tmp_path / "zenoh")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "tls" / "operator.pem").is_file()
    assert (tmp_path / "zenoh" / "operator.json5").is_file()
    assert not (tmp_path / "tls" / "driver.pem").exists()
    bad = subprocess.run([*CLI, str(tmp_path / "x"),
                          "--name", "router"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "client names" in bad.stderr
