#!/usr/bin/env bash
# Installs the Debian packages the pipeline needs (offscreen OpenGL for MuJoCo, ffmpeg)
# when they are missing; `--test` adds what the tests use (docker-compose to validate
# docker-compose.yml; chromium and its driver for the browser tests). Without root it names what is missing and carries on.
set -euo pipefail
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 ffmpeg)
[ "${1:-}" = "--test" ] && packages+=(docker-compose chromium chromium-driver)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
    echo "system-deps: missing Debian packages: ${missing[*]}" >&2
    echo "system-deps: not root (or no apt-get); install them with: sudo apt-get install ${missing[*]}" >&2
    exit 0
fi
echo "system-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
