#!/usr/bin/env bash
# Installs the Debian packages physflow needs, only those that are missing (idempotent).
#   libusb-1.0-0      open3d's shared library dependency
#   mesa >= 24 vulkan CPU rendering for SAPIEN/ManiSkill (lavapipe), from bookworm-backports,
#                     only when no Vulkan driver with SAPIEN's features is present
#   chromium          headless browser for the viewer test (PHYSFLOW_WITH_BROWSER=1)
set -euo pipefail
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
need=()
dpkg -s libusb-1.0-0 >/dev/null 2>&1 || need+=(libusb-1.0-0)

mesa_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | cut -d. -f1 | sed 's/^[0-9]*://'; }
have_gpu_vulkan() { ls /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json >/dev/null 2>&1; }
backports=0
if ! have_gpu_vulkan; then
  v=$(mesa_version || true)
  if [ -z "$v" ] || [ "$v" -lt 24 ]; then backports=1; fi
fi
browser=0
if [ "${PHYSFLOW_WITH_BROWSER:-0}" = "1" ] && { ! command -v chromium >/dev/null 2>&1 || ! dpkg -s fonts-liberation >/dev/null 2>&1; }; then browser=1; fi

if [ ${#need[@]} -eq 0 ] && [ $backports -eq 0 ] && [ $browser -eq 0 ]; then
  echo "system packages: all present"; exit 0
fi
if [ $backports -eq 1 ] && [ -f /etc/os-release ] && grep -q 'VERSION_CODENAME=bookworm' /etc/os-release; then
  list=/etc/apt/sources.list.d/physflow-backports.sources
  if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
    mirror=$(grep -rhoE '^URIs: *http[^ ]*debian/?$' /etc/apt/sources.list.d/ 2>/dev/null | head -1 | awk '{print $2}')
    [ -n "$mirror" ] || mirror=$(grep -hoE '^deb +http[^ ]*debian/? ' /etc/apt/sources.list 2>/dev/null | head -1 | awk '{print $2}')
    [ -n "$mirror" ] || mirror=http://deb.debian.org/debian
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' "$mirror" | $SUDO tee $list >/dev/null
  fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
[ ${#need[@]} -eq 0 ] || $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
if [ $backports -eq 1 ]; then
  if grep -q 'VERSION_CODENAME=bookworm' /etc/os-release 2>/dev/null; then
    $SUDO apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers libvulkan1
  else
    $SUDO apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1
  fi
fi
[ $browser -eq 0 ] || $SUDO apt-get install -y -qq --no-install-recommends chromium fonts-liberation
echo "system packages: installed"
