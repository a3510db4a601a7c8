"""CAN in the test bed (tests/vm/run -- .venv/bin/python -m pytest tests/vm/test_can.py): `mirrorview
serve` listens on vcan0 (real SocketCAN, kernel filters) while python-can's `can.player` replays
logs onto it, and a gRPC client checks the timeline of active views and reasons.

- tests/can/timeline.log (candump -L, 27 s): a left signal blinking with realistic off phases, a
  right one, hazard, reverse while signalling, 20 frames with a wrong DLC (ignored and counted),
  a steady lamp and then bus silence (signal_timeout). The expected timeline is
  tests/can/timeline.txt (log time; make_logs.py writes both).
- tests/can/reverse.asc (Vector ASC): a right turn with reverse in the middle.
- CAN FD frames decoded like classic ones; vcan0 taken down (reported) and up (reconnected).

Timing tolerance: each change within 0.35 s of the log's time, measured from the first change the
log causes. The instants are the data's own: each state's `changed_unix_ns`, when the change became
due (the CAN frame's arrival, or the instant a blink hold or the time-out ran out), not when this
client received it, so a capture that notices an expiry late, or a machine loaded by other work,
does not move them. What remains is the player's own timing: the guest runs under TCG and
python's player shares two emulated cores with the server; the hold (800 ms) and time-out (1 s)
are far larger than that jitter, so no change can be missed or reordered by it.
"""

import os
import socket
import subprocess
import sys
import threading
import time

import grpc
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.environ.get("MIRRORVIEW_BIN", os.path.join(ROOT, "target", "debug", "mirrorview"))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))
from mirrorview_client import load_stubs  # noqa: E402

pb2, pb2_grpc = load_stubs()
TOL_S = 0.35


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def expected_timeline():
    rows = []
    for line in open(os.path.join(ROOT, "tests", "can", "timeline.txt")):
        if line.startswith("#") or not line.strip():
            continue
        t, view, reason = line.split()[:3]
        rows.append((float(t), view, reason))
    return rows


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("serve")
    cam = d / "cam.png"
    subprocess.run([BIN, "sim", "--scene", os.path.join(ROOT, "deploy", "scenes", "highway-blindspot.toml"),
                    "--time", "4", "--output", str(cam)], check=True, capture_output=True)
    cfg_text = open(os.path.join(ROOT, "deploy", "serve-can.toml")).read()
    cfg_text = cfg_text.replace('source = "sim:scenes/highway-blindspot.toml"', f'source = "still:{cam}@10"')
    cfg_text = cfg_text.replace('dbc = "can/body.dbc"', f'dbc = "{os.path.join(ROOT, "deploy", "can", "body.dbc")}"')
    assert "socketcan:vcan0" in cfg_text and "still:" in cfg_text
    cfg = d / "serve.toml"
    cfg.write_text(cfg_text)
    port = free_port()
    # Its log goes to a file: a pipe nobody reads would fill and block the server.
    log = open(d / "serve.log", "w")
    proc = subprocess.Popen([BIN, "serve", "--config", str(cfg), "--listen", f"127.0.0.1:{port}"],
                            stderr=log, text=True)
    addr = f"127.0.0.1:{port}"
    channel = grpc.insecure_channel(addr)
    grpc.channel_ready_future(channel).result(timeout=120)
    stub = pb2_grpc.MirrorviewStub(channel)
    stub.proc = proc  # the flood test reads the server's memory
    yield stub
    proc.terminate()
    proc.wait(timeout=30)


def record(stub, play, settle_s):
    """Replays `play` (a log) with can.player while recording vehicle states and `auto` frames."""
    states, frames = [], []
    stop = threading.Event()

    def watch_states():
        for v in stub.StreamVehicleState(pb2.StreamVehicleStateRequest()):
            states.append((time.time(), v))
            if stop.is_set():
                return

    def watch_frames():
        req = pb2.StreamFramesRequest(view="auto", encoding=pb2.ENCODING_JPEG)
        for f in stub.StreamFrames(req):
            frames.append(f)
            if stop.is_set():
                return

    threads = [threading.Thread(target=watch_states, daemon=True), threading.Thread(target=watch_frames, daemon=True)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    subprocess.run([sys.executable, "-m", "can.player", "-i", "socketcan", "-c", "vcan0", play], check=True,
                   capture_output=True)
    time.sleep(settle_s)
    stop.set()
    time.sleep(0.5)
    return states, frames


def changes(states):
    """(when it changed by the data, s since the epoch; view; reason) at each change."""
    out = []
    for _, v in states:
        key = (v.active_view, v.reason)
        if not out or out[-1][1:] != key:
            assert v.changed_unix_ns > 0, v
            out.append((v.changed_unix_ns * 1e-9, *key))
    return out


def test_timeline_on_vcan0_with_can_player(server):
    log = os.path.join(ROOT, "tests", "can", "timeline.log")
    status0 = server.GetStatus(pb2.GetStatusRequest())
    assert status0.can_state == "up", status0
    states, frames = record(server, log, settle_s=2.0)
    everything = changes(states)
    want = expected_timeline()
    # Before the log: nothing heard yet (signal_timeout); the log starts with the default state.
    first = next(i for i, g in enumerate(everything) if g[2] == "turn_left")
    assert everything[first - 1][1:] == ("panorama", "default"), everything[:first]
    assert all(g[1:] in (("panorama", "default"), ("panorama", "signal_timeout")) for g in everything[:first])
    got = everything[first:]
    assert [g[1:] for g in got] == [w[1:] for w in want[1:]], "\n".join(f"{g[1]} {g[2]}" for g in got)
    t0 = got[0][0] - want[1][0]
    for (t, view, reason), (wt, _, _) in zip(got, want[1:]):
        assert abs((t - t0) - wt) <= TOL_S, f"{view}/{reason} at {t - t0:.2f} s, the log says {wt} s"
    status = server.GetStatus(pb2.GetStatusRequest())
    n = sum(1 for line in open(log) if line.strip())
    assert status.can_bus.frames - status0.can_bus.frames == n, status.can_bus
    assert status.can_bus.wrong_length - status0.can_bus.wrong_length == 20, status.can_bus
    assert status.can_bus.source == "socketcan:vcan0"
    # The frames shown agree with the states: the same views and reasons, in the same order
    # (short phases may fall between two 10 fps frames).
    shown = []
    for f in frames:
        if not shown or shown[-1] != (f.view, f.reason):
            shown.append((f.view, f.reason))
    it = iter([g[1:] for g in everything])
    assert all(s in it for s in shown), f"frames show {shown}"
    assert ("reverse", "reverse") in shown and ("blindspot-right", "turn_right") in shown
    last = states[-1][1]
    assert last.reason == "signal_timeout" and last.turn_left_state == pb2.SIGNAL_STATE_UNKNOWN
    assert "not heard for 1000 ms" in last.reason_detail


def test_asc_log_right_turn_with_reverse(server):
    states, _ = record(server, os.path.join(ROOT, "tests", "can", "reverse.asc"), settle_s=1.5)
    got = [g[1:] for g in changes(states)]
    # (The previous test left the bus silent: signal_timeout until this log's first frame.)
    want = [("panorama", "default"), ("blindspot-right", "turn_right"), ("reverse", "reverse"),
            ("blindspot-right", "turn_right"), ("panorama", "default"), ("panorama", "signal_timeout")]
    assert got[-len(want):] == want, got
    rev = next(v for _, v in states if v.reason == "reverse")
    assert rev.gear == pb2.GEAR_REVERSE and rev.reverse_state == pb2.SIGNAL_STATE_ON
    assert rev.decided_by.startswith("0x3E9 GEAR_STATUS GEAR_POS=R"), rev.decided_by


def current_state(stub):
    return next(iter(stub.StreamVehicleState(pb2.StreamVehicleStateRequest())))


def wait_for(what, cond, secs=10.0):
    deadline = time.time() + secs
    while time.time() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {secs} s")


def test_fd_frames_count_and_the_interface_going_down_and_up(server):
    import can

    bus = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    try:
        # BODY_LIGHTS as CAN FD frames (2 bytes, bit-rate switch): left lamp on.
        for _ in range(5):
            bus.send(can.Message(arbitration_id=0x3E8, is_extended_id=False, is_fd=True, bitrate_switch=True,
                                 data=b"\x01\x00"))
            time.sleep(0.05)
        v = wait_for("left from FD frames", lambda: (s := current_state(server)).reason == "turn_left" and s)
        assert v.turn_left_state == pb2.SIGNAL_STATE_ON
        before = server.GetStatus(pb2.GetStatusRequest()).can_bus
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
        st = wait_for("reported down", lambda: (s := server.GetStatus(pb2.GetStatusRequest())).can_state.startswith("down") and s)
        assert "vcan0" in st.can_state, st.can_state
        subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        st = wait_for("up again", lambda: (s := server.GetStatus(pb2.GetStatusRequest())).can_state == "up" and s)
        assert st.can_bus.reconnects == before.reconnects + 1, st.can_bus
    finally:
        bus.shutdown()
    # Frames flow again after the reconnect.
    bus = can.Bus(interface="socketcan", channel="vcan0")
    try:
        for _ in range(3):
            bus.send(can.Message(arbitration_id=0x3E8, is_extended_id=False, data=b"\x02\x00"))
            time.sleep(0.05)
    finally:
        bus.shutdown()
    wait_for("right after the reconnect", lambda: current_state(server).reason == "turn_right")


def rss_kib(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


# A flood may raise the server's RSS by this much, at most: the decoder's queue is bounded (1024
# frames of ~100 bytes), the trackers' queues too (4096 observations each), and the rest is the
# allocator's arenas and tokio's buffers settling under load (seen: +1–3 MiB). The unbounded queue
# this replaced grew by ~28 MB in 30 s under a flood of the same rate.
FLOOD_RSS_BOUND_KIB = 8 * 1024
# The flood is sampled this many times, this far apart (RSS and the server's status).
FLOOD_WINDOWS = 6
FLOOD_WINDOW_S = 5.0
BODY_LIGHTS = 0x3E8
# The server's kernel filter for an 11-bit ID: the ID's 11 bits and the EFF flag (11-bit only).
SFF_FILTER_MASK = 0x800007FF


def filter_matches(iface, can_id, mask):
    """The kernel's count of frames delivered to each receive filter (iface, can_id, mask), from
    /proc/net/can/rcvlist_fil: af_can's per-receiver `matches`, counted when the frame is handed to
    the socket, so frames the socket then drops because its queue is full are in it."""
    out = []
    for line in open("/proc/net/can/rcvlist_fil"):
        f = line.split()
        if len(f) == 7 and f[0] == iface and f[1] == f"{can_id:03x}" and f[2] == f"{mask:08x}":
            out.append(int(f[5]))
    return out


def test_a_can_flood_stays_bounded_and_a_turn_signal_right_after_it_switches_on_time(server):
    """`cangen vcan0 -g 0 -I 3E8 -L 2 -D i`: BODY_LIGHTS as fast as the guest can send, its payload
    counting up, so the lamp bits change every frame, for FLOOD_WINDOWS windows of RSS and status
    samples. What makes it a flood is counted, not timed: the kernel's own count of the frames it
    offered the server's socket against the frames the server read (the socket's queue drops the
    rest; the decoder's queue drops its oldest, `frames_overflowed`) — not a frame rate, which
    would depend on how fast the machine runs."""
    import can

    pid = server.proc.pid
    before = filter_matches("vcan0", BODY_LIGHTS, SFF_FILTER_MASK)
    assert len(before) == 1, f"expected the server's one filter for 0x3E8 on vcan0: {before}"
    st0 = server.GetStatus(pb2.GetStatusRequest())
    base = rss_kib(pid)
    gen = subprocess.Popen(["cangen", "vcan0", "-g", "0", "-I", "3E8", "-L", "2", "-D", "i"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    samples = [(base, st0)]
    try:
        for _ in range(FLOOD_WINDOWS):
            time.sleep(FLOOD_WINDOW_S)
            samples.append((rss_kib(pid), server.GetStatus(pb2.GetStatusRequest())))
    finally:
        gen.terminate()
        gen.wait(timeout=10)
    # Final once cangen is gone: the kernel counts a frame as it delivers it, in the sender's call.
    offered = filter_matches("vcan0", BODY_LIGHTS, SFF_FILTER_MASK)[0] - before[0]
    peak = max(r for r, _ in samples)
    assert peak - base <= FLOOD_RSS_BOUND_KIB, f"RSS {base} → {[r for r, _ in samples]} KiB"
    # Decisions went on during the flood: every window decoded frames and captured camera frames,
    # and the view was decided from what the flood says: its counting payload blinks both lamps
    # (bits 0 and 1 of the first byte, each on every other frame, held through the off frames),
    # which is hazard.
    for (_, a), (_, b) in zip(samples, samples[1:]):
        assert b.can_bus.decoded > a.can_bus.decoded, (a.can_bus, b.can_bus)
        assert b.frames_captured > a.frames_captured
        v = b.vehicle
        assert (v.reason, v.turn_left_state, v.turn_right_state) == (
            "hazard", pb2.SIGNAL_STATE_ON, pb2.SIGNAL_STATE_ON), v
    # Right after it: lamps off, then the left lamp; the view follows within the usual tolerance,
    # with no backlog of flood frames in front of it.
    states = []
    stop = threading.Event()

    def watch():
        for v in server.StreamVehicleState(pb2.StreamVehicleStateRequest()):
            states.append((time.time(), v))
            if stop.is_set():
                return

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    bus = can.Bus(interface="socketcan", channel="vcan0")
    sent_after = 0
    try:
        t_off = time.time()
        while time.time() - t_off < 1.5:  # past the 800 ms blink hold
            bus.send(can.Message(arbitration_id=BODY_LIGHTS, is_extended_id=False, data=b"\x00\x00"))
            sent_after += 1
            time.sleep(0.1)
        t_left = time.time()
        while time.time() - t_left < 1.0:
            bus.send(can.Message(arbitration_id=BODY_LIGHTS, is_extended_id=False, data=b"\x01\x00"))
            sent_after += 1
            time.sleep(0.1)
        time.sleep(0.5)
    finally:
        bus.shutdown()
        stop.set()
    # The stream sends a state when it changes: the last one before the left frames is the lamps'
    # "off" taking effect (the flood's hazard gone) — a decoder still working through a backlog
    # of flood frames would still say hazard here.
    before_left = [v for ts, v in states if ts < t_left]
    assert before_left and before_left[-1].active_view == "panorama" and before_left[-1].reason != "hazard", \
        [(round(ts - t_off, 2), v.reason) for ts, v in states]
    left = next((ts for ts, v in states if ts >= t_left and v.reason == "turn_left"), None)
    assert left is not None, [(round(ts - t_left, 2), v.reason) for ts, v in states]
    assert left - t_left <= TOL_S, f"turn_left {left - t_left:.2f} s after the first left frame"
    # The accounting, now that the server has taken the left frames (so nothing of the flood is
    # still queued): every frame it counted was offered by the kernel, and it was a flood — more
    # was offered than read (the socket's queue dropped frames) or the decoder's queue overflowed.
    last = server.GetStatus(pb2.GetStatusRequest()).can_bus
    read = last.frames - st0.can_bus.frames - sent_after
    overflowed = last.frames_overflowed - st0.can_bus.frames_overflowed
    print(f"flood: offered {offered}, read {read} (socket queue dropped {offered - read}), decoder queue "
          f"dropped {overflowed}; RSS KiB {[r for r, _ in samples]}")
    assert 0 < read <= offered, (read, offered)
    assert 0 <= overflowed <= read, (overflowed, read)
    assert read < offered or overflowed > 0, \
        f"no flood: the server read all {offered} frames cangen sent and its queue never overflowed"
