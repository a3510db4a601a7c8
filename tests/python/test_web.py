"""The web display (`[service.web]`) in a real browser: Debian's headless Chromium driven over the
DevTools protocol (tests/python/cdp.py) against `mirrorview serve` with a simulated scene and a
candump replay; and a throttled HTTP client (latest frame wins for a slow tab)."""

import base64
import http.client
import json
import os
import subprocess
import sys
import threading
import time
import urllib.request

import cv2
import grpc
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cdp  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.environ.get("MIRRORVIEW_BIN", os.path.join(ROOT, "target", "debug", "mirrorview"))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))
import mirrorview_client  # noqa: E402

pytestmark = pytest.mark.skipif(cdp.chromium_path() is None, reason="no chromium (scripts/deps installs it)")

# The drive the CAN test replays (the example DBC, deploy/can/body.dbc): cruise, then the left
# lamp blinking from LEFT_AT for 4 s, cruise, reverse from REVERSE_AT for 4 s, cruise.
LEFT_AT, REVERSE_AT, END = 6.0, 13.0, 20.0


def drive_log(path):
    t0 = 1765000000.0
    lines = []
    for k in range(int(END / 0.05)):
        t = k * 0.05
        reverse = REVERSE_AT <= t < REVERSE_AT + 4
        gear = "1000019000006400" if reverse else "3000138800006400"
        lines.append(f"({t0 + t:.6f}) vcan0 3E9#{gear} R")
        if k % 2 == 0:
            left = LEFT_AT <= t < LEFT_AT + 4 and (t - LEFT_AT) % 0.8 < 0.4
            lines.append(f"({t0 + t + 0.001:.6f}) vcan0 3E8#{0x01 if left else 0:02X}{k // 2 % 256:02X} R")
    path.write_text("\n".join(lines) + "\n")


class Server:
    def __init__(self, d, source, extra="", ports=None, pre=""):
        self.web_port, self.grpc_port = ports or (cdp.free_port(), cdp.free_port())
        optics = open(os.path.join(ROOT, "deploy", "paper-table1.toml")).read()
        cfg = d / "serve.toml"
        cfg.write_text(optics + pre + f'\n[service]\nsource = "{source}"\n\n[service.web]\nlisten = "127.0.0.1:{self.web_port}"\n{extra}')
        self.log_path = d / "serve.log"
        log = open(self.log_path, "w")
        self.proc = subprocess.Popen([BIN, "serve", "--config", str(cfg), "--listen", f"127.0.0.1:{self.grpc_port}"],
                                     stderr=log)
        self.url = f"http://127.0.0.1:{self.web_port}/"
        deadline = time.time() + 60
        while True:
            try:
                with urllib.request.urlopen(self.url + "api/views", timeout=1) as r:
                    self.views = json.load(r)
                break
            except OSError:
                assert self.proc.poll() is None, self.log_path.read_text()
                assert time.time() < deadline, "the web display did not come up: " + self.log_path.read_text()
                time.sleep(0.1)

    def status(self):
        pb2, pb2_grpc = STUBS
        stub = pb2_grpc.MirrorviewStub(grpc.insecure_channel(f"127.0.0.1:{self.grpc_port}"))
        return stub.GetStatus(pb2.GetStatusRequest(), timeout=10)

    def stop(self):
        self.proc.terminate()
        assert self.proc.wait(timeout=20) == 0, "graceful shutdown on SIGTERM exits 0"


STUBS = mirrorview_client.load_stubs()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    b = cdp.Browser(str(tmp_path_factory.mktemp("chromium")))
    yield b
    b.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The highway scene as the camera, the view following a replayed drive."""
    d = tmp_path_factory.mktemp("web")
    (d / "can").mkdir()
    (d / "can" / "body.dbc").write_text(open(os.path.join(ROOT, "deploy", "can", "body.dbc")).read())
    drive_log(d / "can" / "drive.log")
    mapping = open(os.path.join(ROOT, "deploy", "can", "mapping.toml")).read()
    mapping = mapping[mapping.index("\n[can]\n") + 1:].replace('source = "socketcan:vcan0"', 'source = "candump:can/drive.log"')
    # The highway scene rendered once (10 frames, 1/30 s apart) and looped at 30 fps: the images
    # change from frame to frame, and the capture costs the same on a debug build as on release.
    scene = os.path.join(ROOT, "deploy", "scenes", "highway-blindspot.toml")
    subprocess.run([BIN, "sim", "--scene", scene, "--frames", "10", "--out-dir", str(d / "frames")],
                   check=True, capture_output=True)
    (d / "frames" / "truth.json").unlink(missing_ok=True)
    s = Server(d, f"dir:{d / 'frames'}@30", "\n" + mapping)
    s.started = time.time()
    yield s
    s.stop()


def png_rgb(data_url):
    raw = base64.b64decode(data_url.split(",", 1)[1])
    bgr = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 99.0 if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def test_the_page_shows_the_live_view_and_follows_the_drive(live, browser, tmp_path):
    tab = browser.new_tab()
    tab.navigate(live.url)
    tab.wait_for("window.mirrorview && window.mirrorview.frames > 5", what="frames shown")
    # Live: the frames shown move on (sequence numbers from the capture), and the image changes.
    a = tab.eval("window.mirrorview.snapshot()")
    tab.wait_for(f"window.mirrorview.last.sequence > {a['meta']['sequence']} + 3", what="newer frames")
    b = tab.eval("window.mirrorview.snapshot()")
    assert a["meta"]["signal"] == "live" and b["meta"]["signal"] == "live"
    assert not np.array_equal(png_rgb(a["png"]), png_rgb(b["png"])), "the simulated scene moves"
    # The left turn: the page switches to the left blind-spot view with the reason shown,
    # within 0.5 s of the CAN frame that decided it (the vehicle state's changed_unix_ns).
    for view, reason in (("blindspot-left", "turn_left"), ("reverse", "reverse")):
        shown = tab.wait_for(
            f"window.mirrorview.changes.find(c => c.view === '{view}' && c.reason === '{reason}')",
            timeout=END + 30, what=f"{view} shown for {reason}")
        decided = tab.wait_for(
            f"window.mirrorview.vehicleLog.find(v => v.reason === '{reason}')", what=f"vehicle state {reason}")
        lag_ms = shown["at"] - decided["changed_unix_ns"] / 1e6
        print(f"{reason}: shown {lag_ms:.0f} ms after the CAN frame")
        assert 0 <= lag_ms <= 500, f"{reason}: {lag_ms:.0f} ms"
        text = tab.eval("document.getElementById('reason').textContent + ' | ' + document.getElementById('view-name').textContent")
        assert reason in text or "default" in text, text
    tab.screenshot(str(tmp_path / "page.png"))
    tab.close()


@pytest.mark.parametrize("query,encoding", [("", "h264"), ("?encoding=jpeg", "jpeg")])
def test_the_shown_frame_is_the_grpc_frame_of_the_same_capture(live, browser, query, encoding):
    """The picture the page shows (H.264 through WebCodecs, its default here, and JPEG when
    asked for) is the gRPC RGB8 frame of the same capture."""
    pb2, pb2_grpc = STUBS
    stub = pb2_grpc.MirrorviewStub(grpc.insecure_channel(f"127.0.0.1:{live.grpc_port}",
                                                         options=[("grpc.max_receive_message_length", 64 << 20)]))
    frames, stop = {}, threading.Event()

    def collect():
        req = pb2.StreamFramesRequest(view="panorama", encoding=pb2.ENCODING_RGB8)
        for f in stub.StreamFrames(req):
            frames[f.sequence] = np.frombuffer(f.data, np.uint8).reshape(f.height, f.width, 3)
            if stop.is_set():
                return

    t = threading.Thread(target=collect, daemon=True)
    t.start()
    tab = browser.new_tab()
    tab.navigate(live.url + query + "#panorama")
    tab.wait_for("window.mirrorview && window.mirrorview.frames > 5 && window.mirrorview.last.view === 'panorama'")
    assert tab.eval("window.mirrorview.encoding") == encoding
    assert tab.eval("window.mirrorview.last.encoding") == encoding
    matched = []
    for _ in range(5):
        snap = tab.eval("window.mirrorview.snapshot()")
        seq = snap["meta"]["sequence"]
        deadline = time.time() + 5
        while seq not in frames and time.time() < deadline:
            time.sleep(0.05)
        assert seq in frames, f"frame {seq} not seen over gRPC (have {sorted(frames)[-5:]})"
        matched.append(psnr(png_rgb(snap["png"]), frames[seq]))
        time.sleep(0.2)
    stop.set()
    tab.close()
    print(f"page ({encoding}) vs gRPC RGB8 of the same capture, PSNR dB:", [round(p, 1) for p in matched])
    # Measured on this content (2026-12-25): JPEG at the server's default quality 80, 42.2 dB;
    # H.264 at the default 1 Mbit/s, 41.6 dB; a different frame (the scene moves) or a wrong
    # view scores far lower.
    assert min(matched) >= 30.0, matched


def test_the_page_decodes_h264_and_falls_back_to_jpeg_without_webcodecs(live, browser):
    """Headless Chromium decodes the H.264 stream with WebCodecs: the codec string read from
    the stream's SPS is Constrained Baseline (avc1.42C0..), no decoder error, every frame shown
    an H.264 one, and the page says which it shows. A browser without VideoDecoder (removed
    before the page's script runs) gets JPEG and the page says why."""
    tab = browser.new_tab()
    tab.navigate(live.url + "#panorama")
    tab.wait_for("window.mirrorview && window.mirrorview.frames > 30")
    mv = tab.eval("({e: mirrorview.encoding, c: mirrorview.codec, err: mirrorview.decodeErrors,"
                  " last: mirrorview.last, text: document.getElementById('codec').textContent})")
    assert mv["e"] == "h264" and mv["err"] == 0, mv
    assert mv["c"].startswith("avc1.42c0") or mv["c"].startswith("avc1.42e0"), mv
    assert mv["last"]["encoding"] == "h264" and mv["text"].startswith("H.264 1000 kbit/s"), mv
    tab.close()
    tab = browser.new_tab()
    tab.call("Page.enable")
    tab.call("Page.addScriptToEvaluateOnNewDocument", source="delete window.VideoDecoder;")
    tab.navigate(live.url + "#panorama")
    tab.wait_for("window.mirrorview && window.mirrorview.frames > 5")
    mv = tab.eval("({e: mirrorview.encoding, why: mirrorview.fallback, last: mirrorview.last.encoding,"
                  " text: document.getElementById('codec').textContent})")
    assert mv["e"] == "jpeg" and mv["last"] == "jpeg" and "VideoDecoder" in mv["why"], mv
    assert mv["text"].startswith("JPEG (this browser has no WebCodecs"), mv
    tab.close()


def test_a_second_tab_and_a_grpc_client_stream_at_full_rate(live, browser, tmp_path):
    tabs = [browser.new_tab(), browser.new_tab()]
    tabs[0].navigate(live.url + "#blindspot-right")
    tabs[1].navigate(live.url + "#panorama")
    for t in tabs:
        t.wait_for("window.mirrorview && window.mirrorview.frames > 3")
    seq0 = [t.eval("window.mirrorview.last.sequence") for t in tabs]
    shown0 = [t.eval("window.mirrorview.frames") for t in tabs]
    captured0 = live.status().units[0].frames_captured
    out = tmp_path / "view"
    r = subprocess.run([BIN, "view", "--server", f"http://127.0.0.1:{live.grpc_port}", "--view", "auto",
                        "--frames", "60", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    captured = live.status().units[0].frames_captured - captured0
    lines = [l for l in r.stdout.splitlines() if l.startswith("frame ")]
    missed = [int(l.split("missed=")[1].split()[0]) for l in lines]
    for t, s0, n0 in zip(tabs, seq0, shown0):
        shown = t.eval("window.mirrorview.frames") - n0
        span = t.eval("window.mirrorview.last.sequence") - s0
        # Full rate: the tab showed (nearly) every frame the camera captured meanwhile, counted
        # from the capture sequence numbers, not from wall-clock time.
        assert shown >= 0.8 * span and span >= 0.8 * (captured - 5), (shown, span, captured)
        t.close()
    assert len(lines) == 60 and sum(missed) <= 6, (missed, r.stdout[-500:])


def test_a_stalled_source_shows_no_signal_within_the_stall_time(browser, tmp_path):
    """The camera stops after 60 frames (a file source's `stall_after`) and reports a stall every
    `stall_ms` = 500: the page shows NO SIGNAL (stalled) with the capture's detail, within the
    stall time (+ 0.5 s) of the last live frame's capture."""
    scene = os.path.join(ROOT, "deploy", "scenes", "highway-blindspot.toml")
    subprocess.run([BIN, "sim", "--scene", scene, "--time", "1", "--output", str(tmp_path / "cam.png")],
                   check=True, capture_output=True)
    s = Server(tmp_path, f"still:{tmp_path / 'cam.png'}@30,stall_after=60,stall_ms=500")
    try:
        tab = browser.new_tab()
        tab.navigate(s.url + "#panorama")
        stalled = tab.wait_for(
            "window.mirrorview && window.mirrorview.changes.find(c => c.signal === 'stalled')", what="NO SIGNAL shown")
        live = [c for c in tab.eval("window.mirrorview.changes") if c["signal"] == "live"]
        assert live, "live frames first"
        last_live_ns = tab.eval("window.mirrorview.lastLiveCaptureNs")
        lag_ms = stalled["at"] - last_live_ns / 1e6
        print(f"NO SIGNAL shown {lag_ms:.0f} ms after the last live frame's capture (stall_ms 500)")
        assert 500 <= lag_ms <= 1000, lag_ms
        text = tab.wait_for("document.getElementById('signal').textContent.includes('no frame for 500 ms') && document.getElementById('signal').textContent")
        assert text.startswith("NO SIGNAL (stalled)"), text
        tab.close()
    finally:
        s.stop()


def test_keys_pick_the_views(live, browser):
    tab = browser.new_tab()
    tab.navigate(live.url)
    tab.wait_for("window.mirrorview && window.mirrorview.frames > 2 && window.mirrorview.views.length > 2")
    names = tab.eval("window.mirrorview.views.map(v => v.name)")
    for key, view in (("2", names[1]), ("1", names[0])):
        tab.key(key)
        tab.wait_for(f"window.mirrorview.last.view === '{view}' && window.mirrorview.last.reason === 'fixed'",
                     what=f"key {key} → {view}")
        pressed = tab.eval(f"document.querySelector('button[data-view=\"{view}\"]').getAttribute('aria-pressed')")
        assert pressed == "true"
    tab.key("a")
    tab.wait_for("window.mirrorview.view === 'auto' && window.mirrorview.last.reason !== 'fixed'", what="a → auto")
    tab.close()


def test_a_missing_camera_shows_no_signal(browser, tmp_path):
    s = Server(tmp_path, "v4l2:/dev/mirrorview-test-no-such-camera")
    try:
        tab = browser.new_tab()
        tab.navigate(s.url + "#panorama")
        text = tab.wait_for(
            "window.mirrorview && window.mirrorview.last && document.getElementById('signal').textContent.startsWith('NO SIGNAL') && document.getElementById('signal').textContent",
            what="NO SIGNAL shown")
        assert "no camera" in text and "does not exist" in text, text
        assert tab.eval("window.mirrorview.last.signal") == "no_camera"
        tab.close()
    finally:
        s.stop()


def test_the_page_fits_a_phone_screen(live, browser, tmp_path):
    """On a 390×844 phone screen the page needs no sideways scrolling, the image fits the width,
    and the view, the reason and the signal state are on screen as text."""
    tab = browser.new_tab()
    tab.call("Emulation.setDeviceMetricsOverride", width=390, height=844, deviceScaleFactor=2, mobile=True)
    tab.navigate(live.url)
    tab.wait_for("window.mirrorview && window.mirrorview.frames > 3")
    layout = tab.eval("""(() => {
        const box = (id) => document.getElementById(id).getBoundingClientRect();
        return { scroll: document.documentElement.scrollWidth, inner: window.innerWidth,
                 canvas: box('frame').width, reason: box('reason').right, signal: box('signal').right,
                 text: document.getElementById('view-name').textContent + ' ' + document.getElementById('reason').textContent };
    })()""")
    assert layout["inner"] == 390, layout
    assert layout["scroll"] <= 390 and layout["canvas"] <= 390, layout
    assert layout["reason"] <= 390 and layout["signal"] <= 390, layout
    assert layout["text"].split()[0] in [v["name"] for v in live.views["views"]], layout
    tab.screenshot(str(tmp_path / "phone.png"))
    tab.close()


def test_a_throttled_client_gets_the_newest_frame_and_the_server_queues_nothing(live):
    """A page that asks slowly (here, every 0.5 s) gets the frame published last, not one queued
    since its previous request, and the frames in between count as missed: told apart by the
    capture sequence numbers (a queue would hand out consecutive frames), not by timing."""
    conn = http.client.HTTPConnection("127.0.0.1", live.web_port, timeout=10)
    conn.request("POST", "/api/session")
    r = conn.getresponse()
    assert r.status == 201, r.read()
    session = json.loads(r.read())["session"]
    after, seqs, missed, ages = "", [], [], []
    for _ in range(8):
        conn.request("GET", f"/api/frame?session={session}&view=panorama&after={after}")
        r = conn.getresponse()
        body = r.read()
        assert r.status == 200 and body[:2] == b"\xff\xd8", (r.status, body[:200])
        meta = json.loads(r.getheader("X-Mirrorview-Frame"))
        ages.append((time.time_ns() - meta["capture_unix_ns"]) / 1e6)
        seqs.append(meta["sequence"])
        missed.append(meta["missed"])
        after = meta["token"]
        time.sleep(0.5)
    conn.close()
    print("sequence:", seqs, "missed:", missed, "age at arrival (ms):", [round(a) for a in ages])
    for k in range(1, len(seqs)):
        gap = seqs[k] - seqs[k - 1]
        # The camera captured several frames during each 0.5 s pause; the client got the last.
        assert gap > 1, seqs
        # Every capture in between was published on the view's channel and counted as missed.
        assert missed[k] - missed[k - 1] == gap - 1, (seqs, missed)


def test_a_page_survives_a_restart_and_never_shows_the_old_frame_as_live(browser, tmp_path):
    """The service restarts behind an open page (same ports, a new process): the page marks its
    image STALE within stale_ms + 100 ms of the last frame it drew, keeps the mark while the
    server is away and after it is back until a frame captured after the restart is drawn, then
    shows live frames again — its old session and frame token are not the new server's, and do
    not make it wait (before, a page that had watched for an hour waited about an hour)."""
    scene = os.path.join(ROOT, "deploy", "scenes", "highway-blindspot.toml")
    subprocess.run([BIN, "sim", "--scene", scene, "--frames", "4", "--out-dir", str(tmp_path / "frames")],
                   check=True, capture_output=True)
    (tmp_path / "frames" / "truth.json").unlink(missing_ok=True)
    source = f"dir:{tmp_path / 'frames'}@30"
    first = Server(tmp_path, source)
    ports = (first.web_port, first.grpc_port)
    tab = browser.new_tab()
    try:
        tab.navigate(first.url + "#panorama")
        tab.wait_for("window.mirrorview && window.mirrorview.frames > 20 && !window.mirrorview.stale", what="live frames")
        stale_ms = tab.eval("window.mirrorview.staleMs")
        assert stale_ms == 300, stale_ms
        before = tab.eval("window.mirrorview.frames")
        first.stop()
        stopped_at = time.time() * 1000
        # Marked STALE, in text over the image, within stale_ms + 100 ms of the last frame drawn.
        mark = tab.wait_for("(() => { const m = window.mirrorview;"
                            " const e = m.staleLog.filter(x => x.stale && x.at > m.lastFrameAt).pop();"
                            " return e && {at: e.at, last: m.lastFrameAt}; })()", what="STALE shown")
        last_drawn = mark["last"]
        assert mark["at"] - last_drawn <= stale_ms + 100, (mark["at"] - last_drawn, stale_ms)
        text = tab.eval("document.getElementById('stale').className + ' ' + document.getElementById('stale').textContent")
        assert text.startswith("on STALE"), text
        # While the server is away: still marked, the old image under the mark.
        time.sleep(1.0)
        assert tab.eval("window.mirrorview.stale") is True
        again = Server(tmp_path, source, ports=ports)
        try:
            restarted_at = time.time() * 1000
            # Every sample until the page is live again: marked, or showing a new capture.
            deadline = time.time() + 30
            while True:
                st = tab.eval("({stale: window.mirrorview.stale, capture: window.mirrorview.last.capture_unix_ns / 1e6,"
                              " frames: window.mirrorview.frames})")
                if not st["stale"]:
                    assert st["capture"] > stopped_at, f"an old frame shown unmarked: {st}"
                    break
                assert time.time() < deadline, "no live frame after the restart"
                time.sleep(0.02)
            tab.wait_for(f"window.mirrorview.frames > {before} + 20", what="live frames after the restart")
            cleared = [e for e in tab.eval("window.mirrorview.staleLog") if not e["stale"]][-1]
            assert cleared["at"] >= restarted_at, (cleared, restarted_at)
            print(f"STALE {mark['at'] - last_drawn:.0f} ms after the last frame; live again "
                  f"{cleared['at'] - restarted_at:.0f} ms after the new server started")
        finally:
            again.stop()
    finally:
        tab.close()


def test_the_page_shows_each_sides_blind_spot_state_and_outlines_the_car(browser, tmp_path):
    """The camera's blind-spot monitor on the page: a car holding in the left blind spot
    (deploy/scenes/monitor/hold-left.toml, rendered live) is OCCUPIED in words and outlined on the
    view; the right side, which this unit does not see, says UNAVAILABLE (not covered); when the
    service goes away the page stops claiming anything (NO DATA) instead of keeping the warning."""
    scene = os.path.join(ROOT, "deploy", "scenes", "monitor", "hold-left.toml")
    # The unit mounted as the scene renders it (the monitor reads the road through it).
    mount = "\n[mount]\nposition_m = [2.0, 1.0, 1.0]\nyaw_deg = 180.0\n"
    s = Server(tmp_path, f"sim:{scene}", "\n[monitor]\n", pre=mount)
    try:
        tab = browser.new_tab()
        tab.navigate(s.url)
        tab.wait_for("window.mirrorview && window.mirrorview.frames > 2", what="frames shown")
        tab.wait_for("window.mirrorview.shownBlindSpot.left === 'occupied'", timeout=90, what="left occupied")
        left = tab.eval("document.getElementById('bsm-left').textContent")
        right = tab.eval("document.getElementById('bsm-right').textContent")
        assert "OCCUPIED" in left, left
        assert "UNAVAILABLE" in right and "not covered" in right, right
        # Never CLEAR on the left while the car is there (it is from the first frame).
        log = tab.eval("window.mirrorview.blindSpotLog.filter(e => e.side === 'left').map(e => e.state)")
        assert "clear" not in log, log
        # The outline: the server's box for the shown view, drawn in the page's canvas — the box
        # and the pixels from one snapshot (the frame and the outlines drawn on it: a box read
        # from the status before a later frame is drawn may have moved by then).
        snap = tab.wait_for(
            "(() => { const s = window.mirrorview.snapshot();"
            " return s.outlines.some(o => o.side === 'left') ? s : null; })()",
            timeout=30, what="a frame drawn with the left car's outline")
        o = next(o for o in snap["outlines"] if o["side"] == "left")
        assert o["color"] in ("#ffcc00", "#ff0000", "#fc0", "#f00"), o
        x0, y0, x1, y1 = o["box"]
        assert 0 <= x0 < x1 and 0 <= y0 < y1, o
        img = png_rgb(snap["png"])
        # The outline's top edge, in the warning colour (#fc0, or #f00 for an alert): some of
        # its pixels along the rectangle's top.
        row = img[int(round(y0)) if y0 >= 1 else 1, int(x0):int(x1)]
        if o["color"] in ("#ff0000", "#f00"):
            warn = np.sum((row[:, 0] > 200) & (row[:, 1] < 80) & (row[:, 2] < 80))
        else:
            warn = np.sum((row[:, 0] > 200) & (row[:, 1] > 150) & (row[:, 2] < 80))
        assert warn >= 0.3 * len(row), f"{warn} of {len(row)} pixels of the outline's top edge are {o['color']}"
        s.proc.kill()
        s.proc.wait(timeout=10)
        tab.wait_for("document.getElementById('bsm-left').textContent.includes('NO DATA')", timeout=10,
                     what="the page drops the warning when the monitor goes silent")
        tab.close()
    finally:
        if s.proc.poll() is None:
            s.stop()
