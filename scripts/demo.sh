#!/usr/bin/env bash
# Paper scenario end to end: bash scripts/demo.sh [formation_demo args]
# (default output: runs/<timestamp>/)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/setup.sh
# shellcheck disable=SC1091
source scripts/env.sh
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $$ % 200 + 1 ))}"
exec formation_demo "$@"
