# Source this file (bash):  source scripts/env.sh
# Activates .venv, sources the colcon install space and puts the package's executables on PATH.
_fc_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ ! -f "$_fc_root/.venv/bin/activate" ] || [ ! -f "$_fc_root/install/setup.bash" ]; then
    echo "[env] run 'bash scripts/setup.sh' first" >&2
    unset _fc_root
    return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$_fc_root/.venv/bin/activate"
# colcon's setup scripts read unset variables; relax nounset while sourcing them
case $- in *u*) _fc_nounset=1; set +u ;; *) _fc_nounset=0 ;; esac
# shellcheck disable=SC1091
source "$_fc_root/install/setup.bash"
[ "$_fc_nounset" = 1 ] && set -u
# the venv holds the ROS message packages' ament index (ros-jazzy-* wheels)
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$VIRTUAL_ENV" ;;
esac
# ament_python installs executables into lib/<pkg> (for `ros2 run`); put them on PATH too
case ":$PATH:" in
    *":$_fc_root/install/formation_control/lib/formation_control:"*) ;;
    *) export PATH="$_fc_root/install/formation_control/lib/formation_control:$PATH" ;;
esac
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export FORMATION_CONTROL_ROOT="$_fc_root"
unset _fc_root _fc_nounset
