#!/bin/sh
# Bring up virtual CAN interfaces (and optionally the vivid V4L2 test camera) on a host whose
# kernel has them, as root. This is what tests/vm/guest does inside the test VM, so the same
# tests run without the VM:
#
#   sudo deploy/vcan-setup.sh --vivid
#   tests/vm/smoke.sh
#
# Usage: deploy/vcan-setup.sh [--vivid] [IFACE...]   (default interfaces: vcan0 vcan1)
# vivid parameters: $VIVID_PARAMS (default "n_devs=1 node_types=0x1": one capture node).
set -eu
vivid=0
if [ "${1:-}" = "--vivid" ]; then vivid=1; shift; fi
[ $# -gt 0 ] || set -- vcan0 vcan1

modprobe can-raw
modprobe vcan
for ifc in "$@"; do
    ip link show "$ifc" >/dev/null 2>&1 || ip link add dev "$ifc" type vcan
    ip link set up "$ifc"
    echo "vcan-setup: $ifc up"
done
if [ "$vivid" = 1 ]; then
    # shellcheck disable=SC2086
    modprobe vivid ${VIVID_PARAMS:-n_devs=1 node_types=0x1}
    echo "vcan-setup: vivid loaded"
fi
