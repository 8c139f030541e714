#!/usr/bin/env bash
# The whole suite under load: a clean clone of HEAD, the README's test command N times in a
# row (default 5) while two busy loops keep both cores at work. Prints one line per run.
#   bash bench/load_suite.sh [N]     (run inside the venv the README's install made)
set -uo pipefail
runs="${1:-5}"
src="$(cd "$(dirname "$0")/.." && pwd)"
dir="$(mktemp -d)/tkcli"
git clone -q "$src" "$dir" && cd "$dir" || exit 1
( while :; do :; done ) & b1=$!
( while :; do :; done ) & b2=$!
trap 'kill $b1 $b2 2>/dev/null' EXIT
for i in $(seq 1 "$runs"); do
  start=$(date +%s)
  python -m pytest -q -n 4 tests > "$dir/../run-$i.txt" 2>&1
  rc=$?
  echo "run $i rc=$rc $(( $(date +%s) - start )) s $(tail -1 "$dir/../run-$i.txt")"
done
