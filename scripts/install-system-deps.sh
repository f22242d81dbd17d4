#!/usr/bin/env bash
# System packages the renderer (vesph render) needs on Debian/Ubuntu: headless OpenGL
# through EGL. Mesa's llvmpipe software rasteriser serves CPU machines; on a GPU machine
# the NVIDIA driver's EGL library is used instead (it comes with the driver, not from here).
#   libegl1          libEGL.so.1, the vendor-neutral EGL loader (glvnd)
#   libgl1           libGL.so.1, which moderngl's EGL backend loads for GL entry points
#   libegl-mesa0     Mesa's EGL vendor library (surfaceless / device platforms)
#   libgl1-mesa-dri  Mesa's drivers, including llvmpipe (swrast_dri.so)
# ffmpeg for the MP4 comes inside the imageio-ffmpeg wheel; nothing else is needed.
# Idempotent and quiet: installs only what is missing; does nothing (exit 0) when not root.
set -euo pipefail

packages=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri)

missing=()
for pkg in "${packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done

if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-system-deps: no apt-get; install EGL + Mesa (${missing[*]}) by hand" >&2
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "install-system-deps: not root, skipping; run as root or: sudo apt-get install ${missing[*]}" >&2
    exit 0
fi

export DEBIAN_FRONTEND=noninteractive
if ! apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null 2>&1; then
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
echo "install-system-deps: installed ${missing[*]}"
