#!/usr/bin/env bash
# Installs robotime into .venv: the Debian libraries MuJoCo needs to render headless
# (EGL/Mesa, when missing) and the pinned Python packages. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

need_gl=0
for lib in libEGL.so.1 libEGL_mesa.so.0 libGL.so.1 libOpenGL.so.0; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || need_gl=1
done
ls /usr/lib/*/dri/*_dri.so >/dev/null 2>&1 || need_gl=1
if [ "$need_gl" = 1 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing the EGL/Mesa libraries MuJoCo renders with" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1 libopengl0 libgl1-mesa-dri >/dev/null
  else
    echo "setup: MuJoCo rendering needs EGL/Mesa: run 'sudo apt-get install libegl1 libegl-mesa0 libgl1 libopengl0 libgl1-mesa-dri' (state-only tasks work without it)" >&2
  fi
fi

python3.11 -m venv .venv 2>/dev/null || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test,examples]"
echo "setup: robotime installed in .venv" >&2
