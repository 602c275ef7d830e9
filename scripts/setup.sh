#!/usr/bin/env bash
# Set up mixline on a fresh machine: OSMesa and chromium, a virtual environment, torch (CPU),
# the package with all its extras, and the PyOpenGL that pyrender needs headless.
# Idempotent: a second run returns at once unless pyproject.toml or this script changed.
#
#   scripts/setup.sh            # venv in .venv
#   MIXLINE_VENV=/path scripts/setup.sh
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${MIXLINE_VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_VERSION=2.13.0      # a local CPU wheel on our machines; the package accepts any torch 2.x
PYOPENGL_VERSION=3.1.10   # pyrender pins 3.1.0, whose OSMesa binding fails

stamp="$VENV/.mixline-setup"
want=$(cat pyproject.toml "$0" | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    exit 0
fi

say() { printf '[setup] %s\n' "$*" >&2; }

# 1. Debian packages: OSMesa, for rendering without a screen (needed); chromium and its
#    driver, for the operator page's test in a real headless browser (the test is
#    skipped without them, so a failed install of those two only warns).
apt_install() {
    local sudo_cmd=""
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null || { say "$* missing and this user cannot install them (no root, no sudo)"; return 1; }
        sudo_cmd="sudo"
    fi
    say "installing Debian's $*"
    $sudo_cmd apt-get update -qq && \
        DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "$@" >/dev/null
}
if ! ldconfig -p | grep -q 'libOSMesa\.so'; then
    apt_install libosmesa6 || exit 1
fi
browser=()
command -v chromium >/dev/null || browser+=(chromium)
command -v chromedriver >/dev/null || browser+=(chromium-driver)
if [ ${#browser[@]} -gt 0 ]; then
    apt_install "${browser[@]}" || say "warning: no ${browser[*]}: the operator page's browser test will be skipped"
fi

# 2. The virtual environment.
if [ ! -x "$VENV/bin/python" ]; then
    say "creating the virtual environment $VENV"
    "$PYTHON" -m venv "$VENV"
fi
# pip, without the lines that say nothing to act on: this machine's extra local indexes
# that lack a package, and the resolver's note that pyrender pins another PyOpenGL
# (replacing it is the point of step 5).
pip() {
    "$VENV/bin/python" -m pip --disable-pip-version-check -q "$@" 2>&1 | {
        grep -v -e "^WARNING: Location 'file:" -e "pyrender .* requires PyOpenGL==" \
            -e "dependency resolver does not currently take into account" || true
    }
}

# 3. torch first, pinned here: an unpinned torch would pull a CUDA build of several GB.
say "installing torch==$TORCH_VERSION (CPU)"
pip install "torch==$TORCH_VERSION"

# 4. The package and all its extras (editable, so that configs/ is found beside it).
say "installing mixline with its extras"
pip install -e ".[ml,render,serve,dev]"

# 5. PyOpenGL after pyrender, which pins an older one.
say "installing PyOpenGL==$PYOPENGL_VERSION over pyrender's pin"
pip install "PyOpenGL==$PYOPENGL_VERSION"

echo "$want" > "$stamp"
say "done: $VENV"
