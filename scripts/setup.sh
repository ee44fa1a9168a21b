#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian machine with the Rust toolchain: installs the system
# packages the renderer needs (Mesa's software Vulkan/GL drivers, so wgpu runs without a GPU).
# Safe to run again: it installs only what is missing.
set -euo pipefail

need_pkgs=()
for p in mesa-vulkan-drivers libvulkan1 libegl1 libegl-mesa0 libgl1-mesa-dri; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need_pkgs+=("$p")
done
if [ ${#need_pkgs[@]} -gt 0 ]; then
  echo "setup: installing ${need_pkgs[*]}"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}" >/dev/null
fi

command -v cargo >/dev/null || { echo "setup: cargo not found; install Rust from rustup first" >&2; exit 1; }
echo "setup: ok"
