#!/usr/bin/env bash
# Create ./.venv (Python 3.12) and install ilflow-hub into it, with the test extras.
# Idempotent: does nothing when the installed project files are unchanged.
set -euo pipefail
cd "$(dirname "$0")"

find_python() {
    for candidate in python3.12 python3.13 python3; do
        if command -v "$candidate" >/dev/null 2>&1 &&
            PYENV_VERSION="${PYENV_VERSION:-}" "$candidate" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
            echo "$candidate"; return 0
        fi
    done
    # pyenv installs that are not on PATH as python3.12
    if command -v pyenv >/dev/null 2>&1; then
        for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.1[2-9]' | sort -rV); do
            echo "env PYENV_VERSION=$v python$(echo "$v" | cut -d. -f1,2)"; return 0
        done
    fi
    return 1
}

stamp=".venv/.ilflow-install-stamp"
want="$(cat pyproject.toml install.sh | sha256sum | cut -d' ' -f1)"
if [ -x .venv/bin/ilflow ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    exit 0
fi

if [ ! -x .venv/bin/python ]; then
    py="$(find_python)" || { echo "error: Python >= 3.12 not found (LeRobot 0.6 needs it)" >&2; exit 1; }
    echo "creating .venv with $py" >&2
    $py -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
echo "installing ilflow-hub into .venv (first time: several minutes, torch is large)" >&2
.venv/bin/python -m pip install --quiet --progress-bar off -e ".[test]"
echo "$want" > "$stamp"
