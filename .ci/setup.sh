#!/usr/bin/env bash
# One-time, idempotent set-up of a fresh clone: Debian GL libraries for headless MuJoCo,
# a Python 3.12 virtual environment in .venv, and the package with its dependencies at the exact
# versions of .ci/constraints.txt (the libraries behind dvc.lock's bytes).
# Re-running is cheap: it reinstalls only when pyproject.toml or .ci/constraints.txt changed.
set -euo pipefail
cd "$(dirname "$0")/.."

# 1. Headless OpenGL (EGL from Mesa; OSMesa as the fallback backend).
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || ! ldconfig -p 2>/dev/null | grep -q 'libOSMesa.so'; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    echo "setup: installing Debian GL libraries (libegl1 libgl1 libosmesa6)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1 libosmesa6 >/dev/null
  else
    echo "setup: warning: libEGL/libOSMesa not found and cannot apt-get install them; rendering may fail" >&2
  fi
fi

# 1b. Headless Chromium: the HTML report's test opens reports/index.html in it.
if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    echo "setup: installing chromium (headless browser for the HTML report's test)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "setup: warning: chromium not found and cannot apt-get install it; the HTML report test will fail" >&2
  fi
fi

# 2. Python >= 3.12 (lerobot 0.6 needs it). .python-version selects pyenv's 3.12.1 here.
PY=""
for cand in python3.12 python3 python; do
  if command -v "$cand" >/dev/null && "$cand" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 12) else 1)' 2>/dev/null; then
    PY="$cand"; break
  fi
done
if [ -z "$PY" ] && command -v pyenv >/dev/null; then
  PY="$(pyenv root)/versions/$(cat .python-version)/bin/python"
  [ -x "$PY" ] || PY=""
fi
if [ -z "$PY" ]; then
  echo "setup: error: Python 3.12 not found (install it, e.g. 'pyenv install $(cat .python-version)')" >&2
  exit 1
fi

# 3. The virtual environment, reinstalled only when the dependency list changes.
stamp=".venv/.installed-$(cat pyproject.toml .ci/constraints.txt | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "setup: creating .venv with $($PY --version) and installing dependencies (a few minutes; torch is ~6 GB)"
  [ -x .venv/bin/python ] || "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[dev]' -c .ci/constraints.txt
  rm -f .venv/.installed-*
  touch "$stamp"
fi
# DVC needs a git repository (a fresh clone is one) and records nothing outside the repo.
echo "setup: ready ($(.venv/bin/python --version))"
