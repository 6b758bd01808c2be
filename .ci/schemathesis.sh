#!/usr/bin/env bash
# Property-based contract test: schemathesis (pinned by scripts/pyenv.sh) against a real
# `phenoplan serve` on 127.0.0.1 with a temporary SQLite file, running the examples, coverage,
# fuzzing and stateful phases (the stateful phase follows the document's links from
# create-field) for a bounded time. Exits non-zero on any failure schemathesis reports.
#   bash .ci/schemathesis.sh [SECONDS]      (default 180; PHENOPLAN_SCHEMATHESIS_SECONDS too)
# The seed is fixed (PHENOPLAN_SCHEMATHESIS_SEED overrides it), so a CI run is reproducible.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds="${1:-${PHENOPLAN_SCHEMATHESIS_SECONDS:-180}}"
venv="$(bash scripts/pyenv.sh)"
cargo build --locked --quiet --bin phenoplan
bin="${CARGO_TARGET_DIR:-target}/debug/phenoplan"

work="$(mktemp -d)"
server_pid=""
cleanup() {
  if [[ -n "$server_pid" ]] && kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid" 2>/dev/null || true
    for _ in $(seq 1 50); do kill -0 "$server_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$server_pid" 2>/dev/null || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

# A free loopback port, then the server on it (no token: the default).
port="$("$venv/bin/python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
base="http://127.0.0.1:$port"
env -u PHENOPLAN_AUTH_TOKEN RUST_LOG=warn "$bin" serve --listen "127.0.0.1:$port" \
  --database "$work/schemathesis.db" >"$work/server.log" 2>&1 &
server_pid=$!
for _ in $(seq 1 300); do
  if curl -fsS "$base/healthz" >/dev/null 2>&1; then break; fi
  if ! kill -0 "$server_pid" 2>/dev/null; then cat "$work/server.log" >&2; exit 1; fi
  sleep 0.1
done
curl -fsS "$base/healthz" >/dev/null

# Run from the temporary directory: schemathesis keeps a cache (.schemathesis/) where it runs.
status=0
config="$PWD/.ci/schemathesis.toml"
(cd "$work" && "$venv/bin/st" --config-file "$config" run "$base/openapi.json" \
  --phases examples,coverage,fuzzing,stateful \
  --max-time "$seconds" \
  --seed "${PHENOPLAN_SCHEMATHESIS_SEED:-20261215}" \
  --request-timeout 30 \
  --workers 2 \
  --generation-database none \
  --no-color) || status=$?

if ! kill -0 "$server_pid" 2>/dev/null; then
  echo ".ci/schemathesis.sh: the server died during the run" >&2
  tail -n 50 "$work/server.log" >&2
  exit 1
fi
if grep -q '"level":"ERROR"\|panicked' "$work/server.log"; then
  echo ".ci/schemathesis.sh: the server logged errors:" >&2
  grep '"level":"ERROR"\|panicked\| ERROR ' "$work/server.log" | head -n 20 >&2
fi
exit "$status"
