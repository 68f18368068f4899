"""Zenoh with mutual TLS between real processes: only holders of a certificate of the project's CA
get camera frames (the `[zenoh] config_file` path, docs/security.md)."""

import json
import shutil
import subprocess
import sys
import time

import pytest

from ibvs_common import topics
from ibvs_common.zenoh_session import open_session
from tests.processes import free_port, free_tcp_port, running

pytestmark = pytest.mark.process

FRAME_PEER = __import__("pathlib").Path(__file__).parents[1] / "peers" / "frame_subscriber.py"


def _certificates(folder):
    """A CA and, signed by it, one certificate per party (EC P-256, localhost and 127.0.0.1)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl not found: it makes the test's certificates")

    def openssl(*args):
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", "ca.key",
            "-out", "ca.pem", "-days", "2", "-subj", "/CN=ibvs-test-ca")
    (folder / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("plant", "companion"):
        openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{name}.key",
                "-out", f"{name}.csr", "-subj", "/CN=localhost")
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                "-out", f"{name}.pem", "-days", "2", "-extfile", "san.cnf")


def _zenoh_config(folder, name) -> str:
    path = folder / f"{name}.json5"
    tls = {"root_ca_certificate": str(folder / "ca.pem"), "enable_mtls": True,
           "listen_private_key": str(folder / f"{name}.key"), "listen_certificate": str(folder / f"{name}.pem"),
           "connect_private_key": str(folder / f"{name}.key"), "connect_certificate": str(folder / f"{name}.pem")}
    path.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
    return str(path)


def test_with_mutual_tls_a_certificate_holder_gets_frames_and_a_stranger_none(tmp_path):
    _certificates(tmp_path)
    port = free_tcp_port()
    plant_toml = tmp_path / "plant.toml"
    plant_toml.write_text(f'[zenoh]\nlisten = ["tls/127.0.0.1:{port}"]\nconfig_file = "{_zenoh_config(tmp_path, "plant")}"\n')
    args = [sys.executable, "-m", "sitl_plant.server", "--config", str(plant_toml), "--mavlink", f"udpin:127.0.0.1:{free_port()}",
            "--no-gcs"]
    with running(args) as plant:
        peer = subprocess.run([sys.executable, str(FRAME_PEER), f"tls/localhost:{port}", "ibvs", "raw", "1.0",
                               _zenoh_config(tmp_path, "companion")], capture_output=True, text=True, timeout=60)
        assert peer.returncode == 0, peer.stdout + peer.stderr + plant.output()
        assert json.loads(peer.stdout)["rate_hz"] > 10
        # a stranger: it trusts the CA (so it could verify the plant) but has no certificate of its own
        stranger = tmp_path / "stranger.json5"
        stranger.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(tmp_path / "ca.pem")}}}}))
        frames = []
        with open_session("peer", connect=[f"tls/localhost:{port}"], config_file=str(stranger)) as session:
            session.declare_subscriber(topics.camera_image("ibvs"), lambda sample: frames.append(1))
            time.sleep(3.0)
        assert frames == []
        plain = []  # and nobody gets in over plain TCP on that port
        with open_session("peer", connect=[f"tcp/127.0.0.1:{port}"]) as session:
            session.declare_subscriber(topics.camera_image("ibvs"), lambda sample: plain.append(1))
            time.sleep(1.0)
        assert plain == []
        assert plant.popen.poll() is None
