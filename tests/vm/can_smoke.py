"""CAN smoke test, run inside the test VM: python-can's can.player replays a candump log onto
vcan0 while a python-can socketcan receiver checks that every frame arrived, in order, with the
log's spacing.

Usage: python can_smoke.py LOG [CHANNEL]

Schedule tolerance: each frame within ±50 ms of the log's time since the first frame (after the
median offset: the first frame's own delay), and the whole replay spanning at least 80 % of the
log's. The guest runs under TCG, whose scheduling jitter is the limit (docs/DESIGN.md §5 saw ±2 ms;
a CI run saw one gap 25.4 ms short where the player caught up after a late frame — why single gaps
are not checked). What is tested is behaviour — every frame, in order, paced on the log's
schedule rather than dumped at once — not timing accuracy.
"""

import subprocess
import sys
import threading

import can

SCHEDULE_TOL_S = 0.050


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
    # The schedule, not each gap: can.player sends each frame at its time since the first, so a
    # frame the guest delayed is followed by a shorter gap (it catches up). Each frame's time
    # since the first, against the log's, less the median of those errors (the first frame's
    # own lateness), must be within the tolerance.
    n = min(len(expected), len(received))
    errors = [(received[i].timestamp - received[0].timestamp) - (expected[i].timestamp - expected[0].timestamp)
              for i in range(n)]
    median = sorted(errors)[n // 2] if n else 0.0
    worst = max((abs(e - median) for e in errors), default=0.0)
    for i, e in enumerate(errors):
        if abs(e - median) > SCHEDULE_TOL_S:
            failures.append(f"frame {i}: {(e - median) * 1e3:+.1f} ms off the log's schedule")
    want_span = expected[n - 1].timestamp - expected[0].timestamp if n else 0.0
    span = received[-1].timestamp - received[0].timestamp if received else 0.0
    if n > 1 and span < 0.8 * want_span:
        failures.append(f"span {span:.3f} s for the log's {want_span:.3f} s: not paced")
    print(
        f"can_smoke: {len(received)}/{len(expected)} frames on {channel}, in order; "
        f"span {span:.3f} s (the log's {want_span:.3f} s); worst schedule error {worst * 1e3:.2f} ms "
        f"(tolerance {SCHEDULE_TOL_S * 1e3:.0f} ms)"
    )
    for f in failures:
        print(f"can_smoke: FAIL {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
