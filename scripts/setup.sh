#!/usr/bin/env bash
# Idempotent project setup:
#   1. create .venv/ (python3 -m venv) if missing,
#   2. pip install the pinned requirements.txt unless a stamp says it is unchanged,
#      and the ros2 CLI wheels of ../shared/ros2-cli-wheels when that folder exists,
#   3. colcon build the workspace (src/) into build/ install/ log/ unless nothing changed.
# Environment: PYTHON (interpreter for the venv, default python3),
#              FORCE_BUILD=1 (always run colcon build), FORCE_PIP=1 (always run pip).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
log() { printf '[setup] %s\n' "$*"; }

# 1. virtual environment
if [ ! -x "$VENV/bin/python" ]; then
    log "creating .venv with ${PYTHON:-python3}"
    "${PYTHON:-python3}" -m venv "$VENV"
fi
# colcon must never crawl into the venv
[ -e "$VENV/COLCON_IGNORE" ] || touch "$VENV/COLCON_IGNORE"

# 2. pinned requirements
req_stamp="$VENV/.requirements.sha256"
req_hash="$( { sha256sum requirements.txt; "$VENV/bin/python" -VV; } | sha256sum | cut -d' ' -f1)"
if [ "${FORCE_PIP:-0}" = 1 ] || [ "$(cat "$req_stamp" 2>/dev/null || true)" != "$req_hash" ]; then
    log "installing requirements.txt into .venv (this can take a minute)"
    if ! "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r requirements.txt \
            > "$VENV/pip-install.log" 2>&1; then
        cat "$VENV/pip-install.log" >&2
        log "pip install FAILED (full output: .venv/pip-install.log)"
        exit 1
    fi
    printf '%s\n' "$req_hash" > "$req_stamp"
else
    log "requirements unchanged, skipping pip"
fi

# 2b. the real ros2 CLI and launch (wheels beside the project, not on PyPI; used by the tests
#     that drive the launch file and executables as a ROS user would). Absent on a user's clone.
CLI_WHEELS="${FC_ROS2_CLI_WHEELS:-$ROOT/../shared/ros2-cli-wheels}"
if [ -d "$CLI_WHEELS" ] && ls "$CLI_WHEELS"/*.whl > /dev/null 2>&1; then
    cli_stamp="$VENV/.ros2cli.sha256"
    cli_hash="$( { cat "$req_stamp"; sha256sum requirements-ros2cli.txt; \
        ls -l "$CLI_WHEELS"/*.whl; } | sha256sum | cut -d' ' -f1)"
    if [ "${FORCE_PIP:-0}" = 1 ] || [ "$(cat "$cli_stamp" 2>/dev/null || true)" != "$cli_hash" ]; then
        log "installing the ros2 CLI wheels from $CLI_WHEELS"
        if ! { "$VENV/bin/python" -m pip install -q --disable-pip-version-check \
                    -r requirements-ros2cli.txt \
                && "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps \
                    "$CLI_WHEELS"/*.whl; } > "$VENV/pip-ros2cli.log" 2>&1; then
            cat "$VENV/pip-ros2cli.log" >&2
            log "pip install of the ros2 CLI wheels FAILED (full output: .venv/pip-ros2cli.log)"
            exit 1
        fi
        printf '%s\n' "$cli_hash" > "$cli_stamp"
    fi
fi

# 3. colcon build (symlink install: Python sources are used in place, so only changes
#    to the package metadata, launch/ or config/ files need a rebuild)
# shellcheck disable=SC1091
source "$VENV/bin/activate"
build_stamp="$ROOT/install/.formation_control_build.sha256"
build_hash="$(
    {
        cat "$req_stamp"
        find src config \( -name __pycache__ -o -name '*.egg-info' \) -prune -o \
            \( -name setup.py -o -name setup.cfg -o -name package.xml -o -path '*/resource/*' \
               -o -path '*/launch/*' -o -path '*/bin/*' -o -path 'config/*' -o -type d \) -print | LC_ALL=C sort
        find src config -path '*/__pycache__' -prune -o \
            \( -name setup.py -o -name setup.cfg -o -name package.xml \
               -o -path '*/launch/*' -o -path '*/bin/*' -o -path 'config/*' \) -type f -print0 \
            | LC_ALL=C sort -z | xargs -0 -r sha256sum
    } | sha256sum | cut -d' ' -f1
)"
# (package.xml being a symlink shows the install space is still a symlink install)
if [ "${FORCE_BUILD:-0}" != 1 ] && [ -f install/setup.bash ] \
        && [ -L install/formation_control/share/formation_control/package.xml ] \
        && [ "$(cat "$build_stamp" 2>/dev/null || true)" = "$build_hash" ]; then
    log "workspace unchanged, skipping colcon build"
else
    log "colcon build (symlink install) -> build/ install/ log/"
    mkdir -p log
    # start from a clean package build: files an older checkout installed (a console
    # script where this one links a bin/ script) make a symlink install fail
    rm -rf build/formation_control install/formation_control
    if ! colcon --log-base log build --base-paths src --build-base build --install-base install \
            --symlink-install --event-handlers console_cohesion- summary- status- \
            > log/colcon_build.out 2>&1 < /dev/null; then
        cat log/colcon_build.out >&2
        log "colcon build FAILED (full output: log/colcon_build.out)"
        exit 1
    fi
    printf '%s\n' "$build_hash" > "$build_stamp"
fi
# byte-compile the package (only what changed): every node process imports it, and
# with PYTHONDONTWRITEBYTECODE set Python would compile it again in each one
python -m compileall -q -j 0 src/formation_control/formation_control > /dev/null
log "done"
