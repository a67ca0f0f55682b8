#!/usr/bin/env bash
# Bring up a virtual CAN interface on a Linux host whose kernel has vcan
# (most distribution kernels; on Ubuntu CI runners install linux-modules-extra-$(uname -r)).
# Needs root or CAP_NET_ADMIN. Usage: deploy/vcan-setup.sh [IFNAME]   (default vcan0)
set -euo pipefail
ifname="${1:-vcan0}"

if ! ip link show "$ifname" >/dev/null 2>&1; then
    if ! modprobe vcan 2>/dev/null && ! grep -qw vcan /proc/modules 2>/dev/null; then
        echo "error: this kernel has no vcan module (see README: SocketCAN on hosts without CAN)" >&2
        exit 1
    fi
    ip link add dev "$ifname" type vcan
fi
# mtu 72 admits CAN FD frames too, so foreign FD traffic reaches the gateway's counters.
ip link set "$ifname" mtu 72
ip link set up "$ifname"
ip -details link show "$ifname"
