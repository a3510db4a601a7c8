#!/bin/busybox sh
# Initramfs /init of the mirrorview test VM (built by tests/vm/run; busybox only).
# Loads the 9p modules, mounts the host root read-only over 9p and switch_roots into the guest
# script named on the kernel command line (mirrorview.guest=PATH).
bb=/bin/busybox
$bb mkdir -p /proc /sys /dev /newroot
$bb mount -t proc proc /proc
$bb mount -t sysfs sys /sys
$bb mount -t devtmpfs dev /dev
for m in virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci \
         9pnet 9pnet_virtio netfs fscache 9p; do
    $bb insmod /lib/modules/$m.ko 2>/dev/null || echo "mirrorview-vm: insmod $m failed (built in?)"
done
if ! $bb mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144,cache=loose,ro hostroot /newroot; then
    echo "mirrorview-vm: BOOT FAILED: cannot mount the host root over 9p"
    $bb poweroff -f
fi
guest=$($bb sed -n 's/.*mirrorview\.guest=\([^ ]*\).*/\1/p' /proc/cmdline)
$bb mount --move /proc /newroot/proc
$bb mount --move /sys /newroot/sys
$bb mount --move /dev /newroot/dev
echo "mirrorview-vm: switching root to the host filesystem, running $guest"
exec $bb switch_root /newroot /bin/sh "$guest"
