#!/usr/bin/env bash
# Generates TypeScript clients from api/openapi.json with openapi-typescript and
# @hey-api/openapi-ts and type-checks them with `tsc --strict --noEmit`. The pinned npm packages
# are installed (once) under target/tsenv/<key>, the key being a hash of the pins; the generated
# code goes to target/ts-clients. Exits non-zero (with the tool's output) when a generator warns
# or fails, or when tsc reports an error.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"

PINS=(
  "openapi-typescript@7.13.0"
  "@hey-api/openapi-ts@0.95.0"
  "typescript@5.9.3"
)
key="$(printf '%s\n' "$(node --version)" "${PINS[@]}" | sha256sum | cut -c1-16)"
env_dir="$root/target/tsenv/$key"
# One run at a time: the install and the output directory are shared.
mkdir -p "$root/target/tsenv"
exec 9>"$root/target/tsenv/.lock"
flock 9
if [[ ! -f "$env_dir/.complete" ]]; then
  rm -rf "$env_dir"
  mkdir -p "$env_dir"
  echo '{"name":"phenoplan-ts-clients","private":true}' >"$env_dir/package.json"
  if ! (cd "$env_dir" && npm install --no-audit --no-fund --silent --save-exact "${PINS[@]}"); then
    echo "scripts/ts-clients.sh: npm could not install ${PINS[*]}; it needs the npm registry to be reachable" >&2
    rm -rf "$env_dir"
    exit 1
  fi
  touch "$env_dir/.complete"
fi
bin="$env_dir/node_modules/.bin"

out="$root/target/ts-clients"
rm -rf "$out"
mkdir -p "$out/openapi-typescript" "$out/hey-api"

# Runs a generator; fails when it exits non-zero or prints a warning or error about the document.
generate() {
  local log="$out/$1.log"
  shift
  if ! "$@" >"$log" 2>&1; then
    cat "$log" >&2
    echo "scripts/ts-clients.sh: generator failed: $*" >&2
    exit 1
  fi
  if grep -Eiq 'warn|error|⚠|✘' "$log"; then
    cat "$log" >&2
    echo "scripts/ts-clients.sh: generator warned about the document: $*" >&2
    exit 1
  fi
}

generate openapi-typescript "$bin/openapi-typescript" "$root/api/openapi.json" \
  -o "$out/openapi-typescript/schema.ts"
generate hey-api "$bin/openapi-ts" -i "$root/api/openapi.json" -o "$out/hey-api/client" \
  -c @hey-api/client-fetch

cat >"$out/tsconfig.json" <<'JSON'
{
  "compilerOptions": {
    "strict": true,
    "noEmit": true,
    "target": "ES2022",
    "module": "ESNext",
    "moduleResolution": "Bundler",
    "lib": ["ES2022", "DOM", "DOM.Iterable"],
    "skipLibCheck": false,
    "types": []
  },
  "include": ["openapi-typescript/**/*.ts", "hey-api/**/*.ts"]
}
JSON
"$bin/tsc" -p "$out/tsconfig.json"
echo "scripts/ts-clients.sh: openapi-typescript and @hey-api/openapi-ts generated; tsc --strict --noEmit passed"
