#!/usr/bin/env bash
# Install the Debian packages the Python stack needs at import/run time, only when missing.
#   libusb-1.0-0        open3d's wheel links against it and fails to import without it
#   mesa-vulkan-drivers headless rendering for `rerun --screenshot-to`
set -euo pipefail
need=()
for pkg in libusb-1.0-0 mesa-vulkan-drivers; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
if [ ${#need[@]} -eq 0 ]; then exit 0; fi
echo "setup: installing Debian packages: ${need[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
