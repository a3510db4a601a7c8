"""The Python client (clients/python) against a live `mirrorview serve` on loopback."""

import os
import socket
import subprocess
import sys
import time

import grpc
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.environ.get("MIRRORVIEW_BIN", os.path.join(ROOT, "target", "debug", "mirrorview"))
CLIENT = os.path.join(ROOT, "clients", "python", "mirrorview_client.py")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("serve")
    cam = d / "cam.png"
    subprocess.run([BIN, "sim", "--scene", os.path.join(ROOT, "deploy", "scenes", "highway-blindspot.toml"),
                    "--time", "4", "--output", str(cam)], check=True)
    optics = open(os.path.join(ROOT, "deploy", "paper-table1.toml")).read()
    cfg = d / "serve.toml"
    cfg.write_text(optics + f'\n[service]\nsource = "still:{cam}@30"\n')
    port = free_port()
    # Its log goes to a file: a pipe nobody reads would fill and block the server.
    log = open(d / "serve.log", "w")
    proc = subprocess.Popen([BIN, "serve", "--config", str(cfg), "--listen", f"127.0.0.1:{port}"],
                            stderr=log, text=True)
    addr = f"127.0.0.1:{port}"
    deadline = time.time() + 30
    while time.time() < deadline:
        try:
            grpc.channel_ready_future(grpc.insecure_channel(addr)).result(timeout=1)
            break
        except grpc.FutureTimeoutError:
            assert proc.poll() is None, (d / "serve.log").read_text()
    yield addr
    proc.terminate()
    assert proc.wait(timeout=15) == 0, "graceful shutdown on SIGTERM exits 0"


def run_client(*args):
    return subprocess.run([sys.executable, CLIENT, *args], capture_output=True, text=True, timeout=60)


def test_client_saves_frames(server, tmp_path):
    out = tmp_path / "frames"
    r = run_client("--server", server, "--view", "blindspot-right", "--frames", "5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "views: panorama (mercator 640x360)" in r.stdout
    lines = [l for l in r.stdout.splitlines() if l.startswith("frame ")]
    assert len(lines) == 5
    assert all("view=blindspot-right" in l and "480x360" in l for l in lines)
    files = sorted(os.listdir(out))
    assert files == [f"frame_{k:05d}.jpg" for k in range(5)]
    assert open(out / files[0], "rb").read(2) == b"\xff\xd8"  # JPEG


def test_client_follows_auto(server, tmp_path):
    r = run_client("--server", server, "--view", "auto", "--frames", "3", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "view=panorama reason=default signal=live" in r.stdout


def test_unknown_view_is_not_found(server, tmp_path):
    r = run_client("--server", server, "--view", "nope", "--frames", "1", "--out", str(tmp_path))
    assert r.returncode == 2
    assert "NOT_FOUND" in r.stderr and "nope" in r.stderr
