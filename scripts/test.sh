#!/usr/bin/env bash
# Lint and test: bash scripts/test.sh [extra pytest args]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/setup.sh
# shellcheck disable=SC1091
source scripts/env.sh

lint_paths=()
for d in src test bench; do [ -d "$d" ] && lint_paths+=("$d"); done
echo "[test] ruff check ${lint_paths[*]}"
ruff check "${lint_paths[@]}"

# a ROS domain of our own so concurrent runs do not see each other's topics (1..200)
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $$ % 200 + 1 ))}"
echo "[test] pytest (ROS_DOMAIN_ID=$ROS_DOMAIN_ID)"
exec python -m pytest test/ -q "$@"
