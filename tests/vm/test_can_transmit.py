"""The camera's blind-spot warning on the bus, in the test bed (tests/vm/run -- .venv/bin/python -m
pytest tests/vm/test_can_transmit.py): `mirrorview serve` watches a car holding in the left blind
spot (deploy/scenes/monitor/hold-left.toml, rendered live) and sends CAMERA_BSM (deploy/can/body.dbc)
every 100 ms on vcan0 ([can.transmit]); `candump` (can-utils) records what is on the bus and
cantools decodes it — neither shares code with the sender.

Checked, from the recorded frames themselves:
- before the monitor has reported, both sides go out `unavailable` (never `clear`);
- each frame's states are ones the service reported on StreamBlindSpot around that instant;
- the left side goes out `occupied`, and `alert` while the left lamp is on (BODY_LIGHTS sent on the
  same bus by python-can): the warning follows the turn signal it reads;
- the counter steps by one per cycle (modulo 16), and the cycle holds on average;
- vcan0 taken down: the missed cycles are counted in GetStatus (and candump ends, "Network is
  down"); up again: sending resumes (a new candump sees it);
- the service stopped: nothing more on the bus (a receiver's time-out, not a frozen `clear`).

Tolerances: the guest runs under TCG on two emulated cores shared with the renderer, so a cycle
can be late; the sender then skips it rather than bursting (tokio's Skip), so the count over the
run is between 60 % and 105 % of span / cycle. A frame's states are matched against what the
service published within 1 s before it to 0.5 s after it: a frame carries the state as of its
cycle, the stream publishes on each camera frame (about one per 0.3–1 s here) and on a 100 ms
watchdog.
"""

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import cantools
import grpc
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.environ.get("MIRRORVIEW_BIN", os.path.join(ROOT, "target", "debug", "mirrorview"))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))
from mirrorview_client import load_stubs  # noqa: E402

pb2, pb2_grpc = load_stubs()
DB = cantools.database.load_file(os.path.join(ROOT, "deploy", "can", "body.dbc"))
MSG = DB.get_message_by_name("CAMERA_BSM")
CYCLE_S = 0.1
NAMES = {pb2.MONITOR_STATE_CLEAR: "clear", pb2.MONITOR_STATE_OCCUPIED: "occupied",
         pb2.MONITOR_STATE_CLOSING: "closing", pb2.MONITOR_STATE_ALERT: "alert",
         pb2.MONITOR_STATE_UNAVAILABLE: "unavailable"}


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config_text():
    optics = open(os.path.join(ROOT, "deploy", "paper-table1.toml")).read()
    scene = os.path.join(ROOT, "deploy", "scenes", "monitor", "hold-left.toml")
    dbc = os.path.join(ROOT, "deploy", "can", "body.dbc")
    return f"""{optics}
[mount]
position_m = [2.0, 1.0, 1.0]
yaw_deg = 180.0

[service]
source = "sim:{scene}"

[monitor]
# Frames render live under TCG, several hundred ms each: a side is stale only when its camera
# has not reported for 5 s (the default 300 ms is for a camera at its rate).
stale_ms = 5000

[can]
source = "socketcan:vcan0"
dbc = "{dbc}"

[can.signals]
turn_left = {{ message = "BODY_LIGHTS", signal = "TURN_LAMP_LEFT", on = [1], kind = "lamp" }}
turn_right = {{ message = "BODY_LIGHTS", signal = "TURN_LAMP_RIGHT", on = [1], kind = "lamp" }}

[can.transmit]
message = "CAMERA_BSM"
left_signal = "CAM_BSM_LEFT"
right_signal = "CAM_BSM_RIGHT"
counter_signal = "CAM_BSM_COUNTER"
cycle_ms = 100
"""


def parse_candump(path):
    """[(t s since the epoch, left, right, counter)] of CAMERA_BSM, decoded by cantools."""
    out = []
    for line in open(path):
        if not line.endswith("\n"):
            continue  # still being written
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        ident, data = parts[2].split("#", 1)
        assert int(ident, 16) == MSG.frame_id, line
        d = MSG.decode(bytes.fromhex(data))
        out.append((float(parts[0].strip("()")), str(d["CAM_BSM_LEFT"]), str(d["CAM_BSM_RIGHT"]),
                    int(d["CAM_BSM_COUNTER"])))
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("transmit")
    cfg = d / "serve.toml"
    cfg.write_text(config_text())
    dump_path = d / "candump.log"
    dump = subprocess.Popen(["candump", "-L", f"vcan0,{MSG.frame_id:03X}:7FF"], stdout=open(dump_path, "w"))
    time.sleep(0.5)
    port = free_port()
    log = open(d / "serve.log", "w")
    proc = subprocess.Popen([BIN, "serve", "--config", str(cfg), "--listen", f"127.0.0.1:{port}"],
                            stderr=log, text=True)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    grpc.channel_ready_future(channel).result(timeout=120)
    stub = pb2_grpc.MirrorviewStub(channel)
    published = []  # (unix s, left name, right name)
    stop = threading.Event()

    def follow():
        for m in stub.StreamBlindSpot(pb2.StreamBlindSpotRequest()):
            published.append((m.unix_ns * 1e-9, NAMES.get(m.left.state, "?"), NAMES.get(m.right.state, "?")))
            if stop.is_set():
                return

    threading.Thread(target=follow, daemon=True).start()
    yield {"stub": stub, "proc": proc, "dump": dump, "dump_path": dump_path, "published": published,
           "log": d / "serve.log"}
    stop.set()
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=30)
    if dump.poll() is None:
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=10)


def wait_for(what, cond, secs):
    deadline = time.time() + secs
    while time.time() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {secs} s")


def left_state(stub):
    return NAMES.get(stub.GetStatus(pb2.GetStatusRequest()).blind_spot.left.state, "?")


def test_the_warning_follows_the_monitor_and_the_turn_signal_at_its_cycle(run):
    import can

    stub = run["stub"]
    # Rendering live under TCG, the monitor needs some frames before it says anything.
    wait_for("left occupied", lambda: left_state(stub) == "occupied", secs=300)
    time.sleep(1.0)
    bus = can.Bus(interface="socketcan", channel="vcan0")
    try:
        lamp = DB.get_message_by_name("BODY_LIGHTS")
        on = lamp.encode({"TURN_LAMP_LEFT": 1, "TURN_LAMP_RIGHT": 0, "HAZARD_SWITCH": 0, "TURN_STALK": 1,
                          "LIGHTS_COUNTER": 0})
        t_end = time.time() + 4.0
        while time.time() < t_end:
            bus.send(can.Message(arbitration_id=lamp.frame_id, is_extended_id=False, data=on))
            time.sleep(0.1)
    finally:
        bus.shutdown()
    # The lamp's hold (800 ms) ends the alert: back to occupied.
    wait_for("back to occupied", lambda: left_state(stub) == "occupied", secs=60)
    time.sleep(1.0)
    status = stub.GetStatus(pb2.GetStatusRequest()).can_transmit
    assert (status.interface, status.message, status.cycle_ms, status.state) == \
        ("socketcan:vcan0", "CAMERA_BSM", 100, "sending"), status
    assert status.frames_sent > 0 and status.cycles_failed == 0, status

    # vcan0 down: nothing sent, counted (candump ends: "Network is down"); up: sending again.
    subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
    st = wait_for("down reported",
                  lambda: (s := stub.GetStatus(pb2.GetStatusRequest()).can_transmit).state.startswith("down") and s,
                  secs=10)
    # Missed cycles counted while it is down (about 10 a second; waited for, not assumed).
    wait_for("missed cycles counted",
             lambda: stub.GetStatus(pb2.GetStatusRequest()).can_transmit.cycles_failed >= 5, secs=30)
    if run["dump"].poll() is None:
        run["dump"].send_signal(signal.SIGINT)
    run["dump"].wait(timeout=10)
    after_path = run["dump_path"].with_name("candump-after.log")
    subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
    # Line-buffered, so the test can count what candump has seen rather than guess how long it
    # takes to start under TCG (a fixed count of the sender's frames once left candump 14).
    after = subprocess.Popen(["stdbuf", "-oL", "candump", "-L", f"vcan0,{MSG.frame_id:03X}:7FF"],
                             stdout=open(after_path, "w"))
    st = wait_for("sending again",
                  lambda: (s := stub.GetStatus(pb2.GetStatusRequest()).can_transmit).state == "sending"
                  and s.frames_sent > status.frames_sent + 20 and s, secs=30)
    wait_for("candump sees 20 frames after the interface came back",
             lambda: len(parse_candump(after_path)) >= 20, secs=60)
    assert st.cycles_failed >= 5, st

    # Stopped: nothing more goes out.
    run["proc"].terminate()
    run["proc"].wait(timeout=30)
    t_stopped = time.time()
    time.sleep(1.0)
    after.send_signal(signal.SIGINT)
    after.wait(timeout=10)

    before_down = parse_candump(run["dump_path"])
    up_again = parse_candump(after_path)
    assert len(up_again) >= 20, f"{len(up_again)} frames after the interface came back"
    assert all(t <= t_stopped + 0.05 for t, *_ in up_again), "frames after the service stopped"
    frames = before_down + up_again
    published = list(run["published"])
    assert before_down and published, (len(before_down), len(published))
    # Before the monitor's first report: unavailable on both sides, never clear.
    first_seen = next(t for t, left, right in published if left != "unavailable" or right != "unavailable")
    early = [f for f in frames if f[0] < first_seen - 0.5]
    assert early, "no frame before the monitor's first report"
    assert all(f[1:3] == ("unavailable", "unavailable") for f in early), early[:5]
    # Every frame says what the service said around then (the stream sends changes: the state at
    # an instant is the last one published before it).
    def said_between(a, b):
        before = [(lft, rgt) for pt, lft, rgt in published if pt <= a]
        inside = {(lft, rgt) for pt, lft, rgt in published if a < pt <= b}
        return inside | set(before[-1:])

    bad = [(round(t, 2), left, right, sorted(said_between(t - 1.0, t + 0.5)))
           for t, left, right, _ in frames
           if t >= published[0][0] and (left, right) not in said_between(t - 1.0, t + 0.5)]
    assert not bad, f"{len(bad)} frames disagree with the service, first: {bad[:3]}"
    lefts = [f[1] for f in frames]
    runs = [lefts[0]] + [b for a, b in zip(lefts, lefts[1:]) if a != b]
    assert "occupied" in lefts and "alert" in lefts, sorted(set(lefts))
    i_alert = lefts.index("alert")
    assert "occupied" in lefts[:i_alert] and "occupied" in lefts[i_alert + lefts[i_alert:].index("occupied"):]
    assert "clear" not in lefts[lefts.index("occupied"):], "a car holds in the zone the whole scene"
    # The counter: +1 per frame, modulo 16, within each recording (each without a gap in sending).
    for rec in (before_down, up_again):
        jumps = [(round(a[0], 2), (b[3] - a[3]) % 16) for a, b in zip(rec, rec[1:]) if (b[3] - a[3]) % 16 != 1]
        assert not jumps, f"counter steps other than 1: {jumps[:5]}"
    # The cycle on average (see the module's note on TCG), over each recording.
    for rec in (before_down, up_again):
        span = rec[-1][0] - rec[0][0]
        assert 0.6 * span / CYCLE_S <= len(rec) <= 1.05 * span / CYCLE_S + 1, (len(rec), span)
    print(f"{len(before_down)} + {len(up_again)} frames; left: {' -> '.join(runs)}; {st.cycles_failed} cycles failed")
