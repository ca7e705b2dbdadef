"""--zenoh-config: a planner served over TLS with user/password authentication admits the
bridge configured with the CA and its credentials, and refuses the others with one line;
the file's settings are kept under ours (mode and endpoints come from the flags); a broken
file is one line, exit 2. Certificates are made here, on loopback."""
from __future__ import annotations

import datetime
import ipaddress
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fixtures import ROOT
from planner_service import transport

x509 = pytest.importorskip("cryptography.x509")
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import NameOID  # noqa: E402


def _cert(subject: str, key, issuer_name, issuer_key, ca: bool):
    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
         .issuer_name(issuer_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(hours=1)).not_valid_after(now + datetime.timedelta(days=1))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
    if not ca:
        b = b.add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                                                         x509.DNSName("localhost")]), critical=False)
    return b.sign(issuer_key, hashes.SHA256())


def _pki(folder: Path) -> dict[str, str]:
    """A CA and a server certificate for 127.0.0.1, as PEM files."""
    ca_key, srv_key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "p2dbm test CA")])
    ca = _cert("p2dbm test CA", ca_key, ca_name, ca_key, ca=True)
    srv = _cert("localhost", srv_key, ca_name, ca_key, ca=False)
    files = {"ca": folder / "ca.pem", "cert": folder / "server.pem", "key": folder / "server.key"}
    files["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files["cert"].write_bytes(srv.public_bytes(serialization.Encoding.PEM))
    files["key"].write_bytes(srv_key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                   serialization.NoEncryption()))
    return {k: str(v) for k, v in files.items()}


def _p2dbm(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "p2dbm_cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))


@pytest.mark.integration
def test_tls_and_password_admit_the_configured_bridge_and_refuse_the_others(tmp_path):
    pytest.importorskip("libsumo")
    pem = _pki(tmp_path)
    (tmp_path / "users.txt").write_text("bridge:s3cret\n")
    tls_client = {"root_ca_certificate": pem["ca"]}
    configs = {
        "planner": {"transport": {"link": {"tls": {"listen_certificate": pem["cert"], "listen_private_key": pem["key"]}},
                                  "auth": {"usrpwd": {"dictionary_file": str(tmp_path / "users.txt")}}}},
        "bridge": {"transport": {"link": {"tls": tls_client}, "auth": {"usrpwd": {"user": "bridge", "password": "s3cret"}}}},
        "no_password": {"transport": {"link": {"tls": tls_client}}},
    }
    for name, conf in configs.items():
        (tmp_path / f"{name}.json5").write_text(json.dumps(conf))
    port = transport.free_port()
    ep, ns = f"tls/127.0.0.1:{port}", f"s{port}"
    serve = _p2dbm("serve", "--planner", "autopilot", "--listen", ep, "--namespace", ns,
                   "--zenoh-config", str(tmp_path / "planner.json5"))
    try:
        line = serve.stderr.readline()  # its first line says it serves (or why not)
        assert "p2dbm serve: autopilot as" in line, line + serve.stderr.read() if serve.poll() is not None else line

        def run(name: str, *conf: str) -> subprocess.Popen:
            return _p2dbm("run", "--scenario", "onramp_short", "--planner", "autopilot", "--no-spawn", "--time-limit",
                          "3", "--connect", ep, "--namespace", ns, "--out", str(tmp_path / name), *conf)

        good = run("good", "--zenoh-config", str(tmp_path / "bridge.json5"))
        no_password = run("no_password", "--zenoh-config", str(tmp_path / "no_password.json5"))
        plain = run("plain")  # no CA, no credentials
        for proc in (no_password, plain):
            _, err = proc.communicate(timeout=120)
            lines = err.strip().splitlines()
            assert proc.returncode == 2 and len(lines) == 1, err
            assert "cannot open a Zenoh session" in lines[0] and "--zenoh-config" in lines[0], err
        out, err = good.communicate(timeout=120)
        assert good.returncode == 0, err
        episode = json.loads((tmp_path / "good" / "episode.json").read_text())
        assert episode["ticks"] > 0 and episode["wall"]["planner_stats"]["requests"] == episode["ticks"]
        assert not (tmp_path / "no_password" / "episode.json").exists()
    finally:
        serve.terminate()
        serve.communicate(timeout=30)


def test_the_file_keeps_its_settings_but_not_mode_and_endpoints(tmp_path, monkeypatch):
    (tmp_path / "z.json5").write_text('{mode: "router", connect: {endpoints: ["tcp/10.9.9.9:7447"]},\n'
                                      ' transport: {link: {tx: {lease: 4321}}}, /* JSON5 */ }')
    monkeypatch.setenv(transport.ZENOH_CONFIG_ENV, str(tmp_path / "z.json5"))
    conf = transport.make_config(transport.Endpoints("client", (), ("tcp/127.0.0.1:7999",)))
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 4321  # the file's
    assert json.loads(conf.get_json("mode")) == "client"  # the flags'
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False  # ours, where the file says nothing


@pytest.mark.parametrize("text, says", [("{transport: {auth: ", "expected"), ("{transprot: {}}", "unknown field")])
def test_a_broken_config_file_is_one_line_exit_2(tmp_path, text, says):
    (tmp_path / "bad.json5").write_text(text)
    proc = _p2dbm("planners", "--zenoh-config", str(tmp_path / "bad.json5"))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and says in err, err
    assert "Traceback" not in err
