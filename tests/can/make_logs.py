#!/usr/bin/env python3
"""Generates the CAN logs of the tests and the demo from deploy/can/body.dbc (cantools encodes,
python-can writes candump `-L` .log and Vector .asc files).

Usage: .venv/bin/python tests/can/make_logs.py   (rewrites tests/can/timeline.{log,asc},
       tests/can/reverse.asc and deploy/can/demo-drive.log; deterministic)

Bus traffic as the example vehicle sends it: BODY_LIGHTS (0x3E8) every 100 ms, GEAR_STATUS
(0x3E9) every 50 ms. Lamps blink at 1.5 Hz (333 ms on, 333 ms off). tests/can/timeline.txt lists
the scenario with the (view, reason) a display must show.
"""

import os

import can
import cantools

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DB = cantools.database.load_file(os.path.join(ROOT, "deploy", "can", "body.dbc"))
BODY = DB.get_message_by_name("BODY_LIGHTS")
GEAR = DB.get_message_by_name("GEAR_STATUS")
T0 = 1_765_000_000.0  # the logs' clock (the players re-time them)


def blink(t, start):
    """Lamp state of a 1.5 Hz blinker started at `start`."""
    return int(((t - start) * 1000) % 666 < 333)


def frames(duration, state, silent=lambda t: False, extra=lambda t: []):
    """Frames of `duration` s; state(t) -> dict of body/gear signal values."""
    out = []
    for k in range(int(duration * 1000) // 50):
        t = k * 0.05
        if silent(t):
            continue
        s = state(t)
        if k % 2 == 0:
            data = BODY.encode({"TURN_LAMP_LEFT": s.get("left", 0), "TURN_LAMP_RIGHT": s.get("right", 0),
                                "HAZARD_SWITCH": s.get("hazard", 0), "TURN_STALK": s.get("stalk", 0),
                                "LIGHTS_COUNTER": (k // 2) % 256})
            out.append(can.Message(timestamp=T0 + t, arbitration_id=BODY.frame_id, is_extended_id=False,
                                   data=data, channel="vcan0"))
        data = GEAR.encode({"GEAR_POS": s.get("gear", 3), "VEHICLE_SPEED": s.get("speed", 50.0),
                            "LAT_ACCEL": 0.0, "ENGINE_TEMP": 90.0})
        out.append(can.Message(timestamp=T0 + t + 0.001, arbitration_id=GEAR.frame_id, is_extended_id=False,
                               data=data, channel="vcan0"))
        out.extend(extra(t))
    return out


def timeline_state(t):
    s = {}
    if 2.0 <= t < 5.0:
        s.update(left=blink(t, 2.0), stalk=1)
    if 6.5 <= t < 9.5:
        s.update(right=blink(t, 6.5), stalk=2)
    if 11.0 <= t < 14.0:
        s.update(hazard=1, left=blink(t, 11.0), right=blink(t, 11.0))
    if 15.5 <= t < 19.5:
        s.update(left=blink(t, 15.5), stalk=1)
    if 16.5 <= t < 18.5:
        s.update(gear=1, speed=3.0)
    if 23.0 <= t:
        s.update(left=1, stalk=1)  # a lamp stuck on, then the bus goes silent
    return s


def wrong_dlc(t):
    # 21–23 s: BODY_LIGHTS frames claiming "left on" with 8 and 1 data bytes (the DBC says 2).
    if 21.0 <= t < 23.0 and round(t * 1000) % 100 == 50:
        n = 8 if round(t * 1000) % 200 == 50 else 1
        return [can.Message(timestamp=T0 + t + 0.002, arbitration_id=BODY.frame_id, is_extended_id=False,
                            data=bytes([0x01] + [0] * (n - 1)), channel="vcan0")]
    return []


TIMELINE = """\
# t (s, log time)  view  reason  -- what the bus says. Hold = 800 ms after the last on frame.
0     panorama         default          cruising, lamps off, gear D
2.0   blindspot-left   turn_left        left lamp blinks 1.5 Hz (held through its off phases)
5.7   panorama         default          hold over (last on frame 4.9 s)
6.5   blindspot-right  turn_right       right lamp blinks
10.2  panorama         default          hold over (last on frame 9.4 s)
11.0  panorama         hazard           hazard switch on, both lamps blink
14.7  panorama         default          switch off at 14.0; both lamps held until 14.7
15.5  blindspot-left   turn_left        left lamp blinks
16.5  reverse          reverse          reverse gear while signalling
18.5  blindspot-left   turn_left        back to D, still signalling
20.2  panorama         default          hold over (last on frame 19.4 s)
23.0  blindspot-left   turn_left        21-23 s: 20 BODY_LIGHTS frames with a wrong DLC claim left: ignored, counted; 23 s: left lamp on (steady)
24.9  panorama         signal_timeout   the bus went silent at 24.0 (the lamp's last word was "on"); nothing heard for 1000 ms
"""


def write(path, msgs):
    with can.Logger(path) as log:
        for m in msgs:
            log.on_message_received(m)


def main():
    tl = frames(27.0, timeline_state, silent=lambda t: t >= 24.0, extra=wrong_dlc)
    tl.sort(key=lambda m: m.timestamp)
    d = os.path.join(ROOT, "tests", "can")
    write(os.path.join(d, "timeline.log"), tl)
    write(os.path.join(d, "timeline.asc"), tl)
    with open(os.path.join(d, "timeline.txt"), "w") as f:
        f.write(TIMELINE)
    # A short ASC scenario: right turn, then reverse while signalling.
    rev = frames(5.0, lambda t: {**({"right": blink(t, 0.5)} if 0.5 <= t < 4.0 else {}),
                                  **({"gear": 1} if 2.0 <= t < 3.0 else {})})
    write(os.path.join(d, "reverse.asc"), rev)
    # The demo's drive (looped): cruise, left, cruise, right, reverse; 4 s each.
    def drive(t):
        phase = int(t // 4)
        return {1: {"left": blink(t, 4.0)}, 3: {"right": blink(t, 12.0)}, 4: {"gear": 1, "speed": 4.0}}.get(phase, {})
    write(os.path.join(ROOT, "deploy", "can", "demo-drive.log"), frames(20.0, drive))


if __name__ == "__main__":
    main()
