#!/bin/sh
# Smoke tests of the test bed, run inside the VM (tests/vm/run -- tests/vm/smoke.sh) or on any
# host whose kernel has vcan and vivid (after deploy/vcan-setup.sh): SocketCAN replay with
# python-can, and V4L2 capture from vivid with v4l2-ctl.
set -eu
cd "$(dirname "$0")/../.."
PY=${MIRRORVIEW_PYTHON:-$PWD/.venv/bin/python}
OUT=${MIRRORVIEW_VM_RESULTS:-${TMPDIR:-/tmp}}
DEV=${MIRRORVIEW_VIDEO:-/dev/video0}

echo "== CAN: can.player replays tests/can/smoke.log onto vcan0"
"$PY" tests/vm/can_smoke.py tests/can/smoke.log vcan0

echo "== V4L2: vivid is listed"
v4l2-ctl --list-devices > "$OUT/devices.txt" 2>&1 || true
cat "$OUT/devices.txt"
grep -qi vivid "$OUT/devices.txt" || { echo "smoke: FAIL vivid not listed"; exit 1; }

echo "== V4L2: 10 frames of 640x480 YUYV from $DEV"
v4l2-ctl -d "$DEV" --set-fmt-video=width=640,height=480,pixelformat=YUYV
v4l2-ctl -d "$DEV" --stream-mmap=4 --stream-count=10 --stream-to="$OUT/frames.yuyv"
size=$(wc -c < "$OUT/frames.yuyv")
want=$((10 * 640 * 480 * 2))
if [ "$size" -ne "$want" ]; then
    echo "smoke: FAIL captured $size bytes, want $want (10 frames)"; exit 1
fi
echo "smoke: captured 10 frames ($size bytes)"
rm -f "$OUT/frames.yuyv"
echo "smoke: all passed"
