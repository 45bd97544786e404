#!/usr/bin/env bash
# Install the Debian packages the Python stack needs at run time, only when missing.
#   libusb-1.0-0        required: open3d's wheel links against it and fails to import without it
#   libgomp1            wanted: numba's OpenMP threading layer (the planar ICP's parallel loop; without it numba's
#                       slower workqueue pool runs it)
#   mesa-vulkan-drivers optional: software Vulkan for headless `rerun --screenshot-to` checks
set -euo pipefail
missing() { ! dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
updated=0
install() {
  if [ $updated -eq 0 ]; then $SUDO apt-get update -qq && updated=1; fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}
if missing libusb-1.0-0; then
  echo "setup: installing Debian package libusb-1.0-0 (needed by open3d)"
  install libusb-1.0-0
fi
if missing libgomp1; then
  echo "setup: installing Debian package libgomp1 (numba's OpenMP threads)"
  install libgomp1 || echo "setup: warning: libgomp1 not installed; numba falls back to its workqueue threads"
fi
if missing mesa-vulkan-drivers; then
  echo "setup: installing Debian package mesa-vulkan-drivers (headless rerun screenshots)"
  install mesa-vulkan-drivers || echo "setup: warning: mesa-vulkan-drivers not installed; headless rerun screenshots will be skipped"
fi
