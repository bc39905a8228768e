#!/usr/bin/env bash
# Installs what MuJoCo needs to render camera frames on a CPU (the pixel tasks):
# Debian's EGL with Mesa's software rasteriser. Returns at once when they are there.
# MUJOCO_GL defaults to egl when libEGL loads (common/quiet.py); set MUJOCO_GL=osmesa
# (Debian's libosmesa6) to render through OSMesa instead.
set -euo pipefail
have_egl() {
  ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so.0' &&
    ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1
}
if have_egl; then exit 0; fi
packages="libegl1 libegl-mesa0 libgl1-mesa-dri"
if [[ $(id -u) != 0 ]] || ! command -v apt-get >/dev/null 2>&1; then
  echo "install_render_libs: MuJoCo cannot render here; install Debian's $packages (apt-get install $packages) for the pixel tasks, or set MUJOCO_GL=osmesa with libosmesa6. State tasks run without them." >&2
  exit 0
fi
echo "install_render_libs: installing Debian's $packages so MuJoCo renders on the CPU"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends $packages >/dev/null
