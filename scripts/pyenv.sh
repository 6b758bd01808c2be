#!/usr/bin/env bash
# Makes (once) and prints the path of a Python venv with the pinned contract tools:
# openapi-spec-validator, openapi-python-client (and python-dateutil, which its generated code
# imports) and schemathesis. The venv lives under
# target/pyenv/<key>, the key being a hash of the pinned versions, so a rerun with the same pins is
# instant and a change of pins builds a fresh one. Prints only the venv's path on stdout.
# Fails with a clear message when pip cannot reach PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."

PINS=(
  "openapi-spec-validator==0.7.2"
  "openapi-python-client==0.29.1"
  "schemathesis==4.32.5"
  "python-dateutil==2.9.0.post0"
)
PYTHON="${PYTHON:-python3}"
key="$(printf '%s\n' "$("$PYTHON" --version 2>&1)" "${PINS[@]}" | sha256sum | cut -c1-16)"
venv="$PWD/target/pyenv/$key"

if [[ -f "$venv/.complete" ]]; then
  echo "$venv"
  exit 0
fi

rm -rf "$venv"
mkdir -p "$(dirname "$venv")"
"$PYTHON" -m venv "$venv" >&2
if ! "$venv/bin/pip" install --disable-pip-version-check --quiet "${PINS[@]}" >&2; then
  echo "scripts/pyenv.sh: pip could not install ${PINS[*]}; it needs PyPI (the package index) to be reachable" >&2
  rm -rf "$venv"
  exit 1
fi
touch "$venv/.complete"
echo "$venv"
