#!/usr/bin/env bash
# The README's curl walk-through: create a field, send readings (twice: the retry stores nothing),
# fit if needed, plan a batch, send the readings the plan asks for, predict, page the readings and
# save the map. Uses data/demo_field.json when present, else a small inline field.
#
#   scripts/walkthrough.sh [BASE_URL]        # default http://127.0.0.1:8080
#   PHENOPLAN_AUTH_TOKEN=... scripts/walkthrough.sh http://robot-server:8080
#
# Needs only bash and curl. Exits non-zero (and prints the problem+json) on any failed request.
set -euo pipefail
BASE="${1:-${PHENOPLAN_URL:-http://127.0.0.1:8080}}"
cd "$(dirname "$0")/.."

AUTH=()
if [ -n "${PHENOPLAN_AUTH_TOKEN:-}" ]; then
  AUTH=(-H "Authorization: Bearer ${PHENOPLAN_AUTH_TOKEN}")
fi

# api METHOD PATH [curl args...]: prints the body; fails (showing the problem) on 4xx/5xx.
api() {
  local method=$1 path=$2
  shift 2
  curl -sS --fail-with-body -X "$method" "${AUTH[@]}" -H 'Content-Type: application/json' "$BASE$path" "$@"
}

step() { printf '\n== %s\n' "$*"; }

step "1. the service is up"
curl -sS --fail-with-body "$BASE/healthz"
echo

step "2. create a field"
if [ -f data/demo_field.json ]; then
  echo "(using data/demo_field.json: 10 plot columns x 20 ranges)"
  FIELD=$(api POST /v1/fields --data @data/demo_field.json)
else
  echo "(data/demo_field.json not found: using an inline 3 x 4 field without hyperparameters)"
  FIELD=$(api POST /v1/fields --data '{
    "name": "walk-through",
    "layout": {"rows_ranges": {"plot_columns": 3, "ranges": 4, "alley_every": 2}},
    "features": ["row", "range"],
    "plots": [
      {"id": "2-1", "position": {"column": 0, "range": 1}, "features": [2, 1]},
      {"id": "2-2", "position": {"column": 0, "range": 2}, "features": [2, 2]},
      {"id": "2-3", "position": {"column": 0, "range": 3}, "features": [2, 3]},
      {"id": "2-4", "position": {"column": 0, "range": 4}, "features": [2, 4]},
      {"id": "4-1", "position": {"column": 1, "range": 1}, "features": [4, 1]},
      {"id": "4-2", "position": {"column": 1, "range": 2}, "features": [4, 2]},
      {"id": "4-3", "position": {"column": 1, "range": 3}, "features": [4, 3]},
      {"id": "4-4", "position": {"column": 1, "range": 4}, "features": [4, 4]},
      {"id": "6-1", "position": {"column": 2, "range": 1}, "features": [6, 1]},
      {"id": "6-2", "position": {"column": 2, "range": 2}, "features": [6, 2]},
      {"id": "6-3", "position": {"column": 2, "range": 3}, "features": [6, 3]},
      {"id": "6-4", "position": {"column": 2, "range": 4}, "features": [6, 4], "holdout": true}
    ],
    "noise": {"static_std": 0.5, "mobile_std": 2.5}
  }')
fi
ID=$(printf '%s' "$FIELD" | sed -n 's/^{"id":"\([^"]*\)".*/\1/p')
[ -n "$ID" ] || { echo "no field id in: $FIELD" >&2; exit 1; }
echo "field id: $ID"
printf '%s' "$FIELD" | grep -o '"version":[0-9]*,"created_at":"[^"]*","plot_count":[0-9]*'

step "3. pilot readings (static), sent twice: the retry is recognised by measurement_id"
PILOTS='{"measurements": [
  {"measurement_id": "walk-1", "plot_id": "2-1", "kind": "static", "value": 47.2, "robot_id": "r1"},
  {"measurement_id": "walk-2", "plot_id": "4-3", "kind": "static", "value": 51.8, "robot_id": "r1"},
  {"measurement_id": "walk-3", "plot_id": "6-2", "kind": "static", "value": 44.9, "robot_id": "r1"},
  {"measurement_id": "walk-4", "plot_id": "2-4", "kind": "static", "value": 49.5, "robot_id": "r1"},
  {"measurement_id": "walk-5", "plot_id": "6-3", "kind": "mobile", "value": 46.0, "robot_id": "r1"}
]}'
api POST "/v1/fields/$ID/measurements" --data "$PILOTS"
echo
api POST "/v1/fields/$ID/measurements" --data "$PILOTS"
echo

step "4. fit the GP hyperparameters (only when the field came without them)"
if printf '%s' "$FIELD" | grep -q '"fitted":false'; then
  api POST "/v1/fields/$ID/fit" --data '{"restarts": 2}'
  echo
else
  echo "the field came with hyperparameters: no fit needed"
fi

step "5. plan the next batch from the top-left alley, heading south"
PLAN=$(api POST "/v1/fields/$ID/plan" --data '{"pose": {"cell": [0, 0], "heading": "S"}, "p": 4, "slack": 2}')
echo "$PLAN"

step "6. send the readings the plan asks for (values made up here; a robot measures them)"
READINGS=""
i=0
for obs in $(printf '%s' "$PLAN" | grep -o '{"plot_id":"[^"]*","kind":"[a-z]*"}'); do
  plot=$(printf '%s' "$obs" | sed 's/.*"plot_id":"\([^"]*\)".*/\1/')
  kind=$(printf '%s' "$obs" | sed 's/.*"kind":"\([a-z]*\)".*/\1/')
  READINGS="$READINGS${READINGS:+,}{\"measurement_id\":\"walk-plan-$i\",\"plot_id\":\"$plot\",\"kind\":\"$kind\",\"value\":$((45 + i % 7)).5}"
  i=$((i + 1))
done
echo "$i readings"
api POST "/v1/fields/$ID/measurements" --data "{\"measurements\": [$READINGS]}"
echo

step "7. predict two plots, with the truth of one for the error"
api POST "/v1/fields/$ID/predict" --data '{"plot_ids": ["2-1", "4-2"], "truth": {"4-2": 50.0}}'
echo

step "8. page through the stored readings"
api GET "/v1/fields/$ID/measurements?limit=3"
echo

step "9. the map (posterior std, measured plots, the plan's path)"
MAP="${TMPDIR:-/tmp}/phenoplan-map-$ID.svg"
curl -sS --fail-with-body "${AUTH[@]}" -o "$MAP" "$BASE/v1/fields/$ID/map.svg?layer=std"
echo "saved $MAP ($(wc -c < "$MAP") bytes)"

step "done: field $ID"
