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


def test_client_decodes_h264_with_pyav(server, tmp_path):
    """--encoding h264: every access unit decodes (PyAV, FFmpeg's decoder) to one picture of the
    view's size, the first is an IDR, and the stream file it keeps is read back by FFmpeg's
    H.264 demuxer frame for frame, close to the view's JPEG (PSNR-Y ≥ 30 dB on this still
    scene; measured ~40 dB at the default 1 Mbit/s)."""
    import av
    import cv2
    import numpy as np

    out = tmp_path / "h264"
    r = run_client("--server", server, "--view", "blindspot-right", "--encoding", "h264",
                   "--frames", "20", "--out", str(out))
    assert r.returncode == 0, r.stderr
    lines = [l for l in r.stdout.splitlines() if l.startswith("frame ")]
    assert len(lines) == 20
    assert "keyframe=True" in lines[0], lines[0]
    assert all("decoded=480x360" in l for l in lines), lines
    assert os.listdir(out) == ["stream.h264"]
    with av.open(str(out / "stream.h264"), format="h264") as c:
        pictures = [f.to_ndarray(format="gray") for f in c.decode(video=0)]
    assert len(pictures) == 20
    jpeg = tmp_path / "jpeg"
    r = run_client("--server", server, "--view", "blindspot-right", "--frames", "1", "--quality", "95",
                   "--out", str(jpeg))
    assert r.returncode == 0, r.stderr
    ref = cv2.imread(str(jpeg / "frame_00000.jpg"))
    # Y as the server's planes have it: BT.601 full range (JFIF), which cv2's YCrCb is.
    ref_y = cv2.cvtColor(ref, cv2.COLOR_BGR2YCrCb)[:, :, 0].astype(np.float64)
    for k, p in enumerate(pictures):
        mse = np.mean((p.astype(np.float64) - ref_y) ** 2)
        psnr = 10 * np.log10(255 ** 2 / max(mse, 1e-12))
        assert psnr >= 30, f"picture {k}: {psnr:.1f} dB"


def test_view_command_writes_a_stream_ffmpeg_reads(server, tmp_path):
    """`mirrorview view --encoding h264 --out FILE.h264` writes a raw Annex B stream that FFmpeg
    (through PyAV) demuxes and decodes: as many pictures as frames, of the view's size."""
    import av

    out = tmp_path / "view.h264"
    r = subprocess.run([BIN, "view", "--server", f"http://{server}", "--view", "panorama", "--encoding", "h264",
                        "--frames", "15", "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = [l for l in r.stdout.splitlines() if l.startswith("frame ")]
    assert len(lines) == 15 and "keyframe=true" in lines[0], lines[:2]
    with av.open(str(out), format="h264") as c:
        sizes = [(f.width, f.height) for f in c.decode(video=0)]
    assert sizes == [(640, 360)] * 15
    # --quality is JPEG's; a directory is no stream file.
    r = subprocess.run([BIN, "view", "--server", f"http://{server}", "--encoding", "h264", "--quality", "80",
                        "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "--quality 80: only for jpeg" in r.stderr, r.stderr
    r = subprocess.run([BIN, "view", "--server", f"http://{server}", "--encoding", "h264", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "a directory" in r.stderr, r.stderr
