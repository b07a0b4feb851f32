#!/usr/bin/env bash
# Creates (once per machine) the virtual environment of the training package and prints
# its path. The environment is large (PyTorch with CUDA wheels, ~5.6 GB; ~2 minutes to
# install here), so it lives in a cache outside the clone, keyed by the pinned
# requirements: BENNUNET_VENV overrides the location.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# Keyed by the dependency pins only (other pyproject edits keep the environment).
key="$(sed -n '/^dependencies = \[/,/^\]/p; /^test = /p' "$here/pyproject.toml" | sha256sum | cut -c1-12)"
venv="${BENNUNET_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/bennunet/venv-$key}"
py="${PYTHON:-python3}"
# An environment named by BENNUNET_VENV that already has Python is used as it is.
if [ -n "${BENNUNET_VENV:-}" ] && [ -x "$venv/bin/python" ]; then
    echo "$venv"
    exit 0
fi
mkdir -p "$(dirname "$venv")"
# One creator at a time (CI and a training run may start together).
exec 9>"$venv.lock"
flock 9
if [ ! -x "$venv/bin/python" ] || [ ! -f "$venv/.complete" ]; then
    echo "creating $venv (PyTorch and friends, a few minutes)" >&2
    rm -rf "$venv"
    "$py" -m venv "$venv"
    "$venv/bin/pip" install -q --upgrade pip >&2
    # The pins of pyproject.toml, plus pytest.
    deps=$("$venv/bin/python" - "$here/pyproject.toml" <<'PY'
import sys, tomllib
p = tomllib.load(open(sys.argv[1], "rb"))["project"]
print(" ".join(p["dependencies"] + p["optional-dependencies"]["test"]))
PY
)
    # shellcheck disable=SC2086
    "$venv/bin/pip" install -q $deps >&2
    touch "$venv/.complete"
fi
echo "$venv"
