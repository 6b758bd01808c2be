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
# The newest Python 3.12+ there is (CPython 3.11 before 3.11.8 can fail inside hypothesis with
# "AST constructor recursion depth mismatch"), else python3; $PYTHON overrides.
pick_python() {
  local root candidates=()
  root="$(pyenv root 2>/dev/null || true)"
  [[ -n "${PYTHON:-}" ]] && candidates+=("$PYTHON")
  candidates+=(python3.13 python3.12)
  if [[ -n "$root" ]]; then
    candidates+=($(ls -d "$root"/versions/3.13*/bin/python3 "$root"/versions/3.12*/bin/python3 2>/dev/null | sort -rV))
  fi
  candidates+=(python3)
  for candidate in "${candidates[@]}"; do
    if "$candidate" -c 'import sys, venv; sys.exit(sys.version_info < (3, 10))' >/dev/null 2>&1; then
      echo "$candidate"
      return
    fi
  done
  echo "scripts/pyenv.sh: no Python 3.10 or newer found" >&2
  exit 1
}
PYTHON="$(pick_python)"
key="$(printf '%s\n' "$("$PYTHON" --version 2>&1)" "${PINS[@]}" | sha256sum | cut -c1-16)"
venv="$PWD/target/pyenv/$key"

# One maker at a time (tests run in parallel); the others wait and then find it made.
mkdir -p "$PWD/target/pyenv"
exec 9>"$PWD/target/pyenv/.lock"
flock 9

if [[ -f "$venv/.complete" ]]; then
  echo "$venv"
  exit 0
fi

rm -rf "$venv"
"$PYTHON" -m venv "$venv" >&2
if ! "$venv/bin/pip" install --disable-pip-version-check --quiet "${PINS[@]}" >&2; then
  echo "scripts/pyenv.sh: pip could not install ${PINS[*]}; it needs PyPI (the package index) to be reachable" >&2
  rm -rf "$venv"
  exit 1
fi
touch "$venv/.complete"
echo "$venv"
