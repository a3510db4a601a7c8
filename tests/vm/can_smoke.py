"""CAN smoke test, run inside the test VM: python-can's can.player replays a candump log onto
vcan0 while a python-can socketcan receiver checks that every frame arrived, in order, with the
log's spacing.

Usage: python can_smoke.py LOG [CHANNEL]

Spacing tolerance: ±25 ms per gap. The guest runs under TCG, whose scheduling jitter is the limit
(docs/DESIGN.md §5 saw ±2 ms; the tolerance leaves room for a loaded CI machine). What is tested is
behaviour — every frame, in order, paced rather than dumped at once — not timing accuracy.
"""

import subprocess
import sys
import threading

import can

GAP_TOL_S = 0.025


def main() -> int:
    log = sys.argv[1]
    channel = sys.argv[2] if len(sys.argv) > 2 else "vcan0"
    expected = list(can.LogReader(log))
    if not expected:
        print(f"can_smoke: {log} holds no frames", file=sys.stderr)
        return 2

    bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False)
    received = []
    done = threading.Event()

    def receive() -> None:
        # The player is a second Python under TCG: allow it a minute to start sending, then
        # 10 s between frames.
        while len(received) < len(expected):
            msg = bus.recv(timeout=60.0 if not received else 10.0)
            if msg is None:
                break
            received.append(msg)
        done.set()

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    player = subprocess.run(
        [sys.executable, "-m", "can.player", "-i", "socketcan", "-c", channel, log],
        capture_output=True,
        text=True,
        timeout=120,
    )
    done.wait(timeout=75)
    bus.shutdown()
    if player.returncode != 0:
        print(f"can_smoke: can.player failed ({player.returncode}):\n{player.stderr}", file=sys.stderr)
        return 1

    failures = []
    if len(received) != len(expected):
        failures.append(f"received {len(received)} of {len(expected)} frames")
    for i, (want, got) in enumerate(zip(expected, received)):
        if (want.arbitration_id, want.is_extended_id, bytes(want.data)) != (
            got.arbitration_id,
            got.is_extended_id,
            bytes(got.data),
        ):
            failures.append(f"frame {i}: want {want} got {got}")
    worst = 0.0
    for i in range(1, min(len(expected), len(received))):
        want_gap = expected[i].timestamp - expected[i - 1].timestamp
        got_gap = received[i].timestamp - received[i - 1].timestamp
        worst = max(worst, abs(got_gap - want_gap))
        if abs(got_gap - want_gap) > GAP_TOL_S:
            failures.append(f"gap {i}: want {want_gap * 1e3:.1f} ms, got {got_gap * 1e3:.1f} ms")
    span = received[-1].timestamp - received[0].timestamp if received else 0.0
    print(
        f"can_smoke: {len(received)}/{len(expected)} frames on {channel}, in order; "
        f"span {span:.3f} s; worst gap error {worst * 1e3:.2f} ms (tolerance {GAP_TOL_S * 1e3:.0f} ms)"
    )
    for f in failures:
        print(f"can_smoke: FAIL {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
