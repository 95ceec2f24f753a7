# Source this file to use the built workspace in the current shell:
#   source scripts/env.sh
_tdcr_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$_tdcr_root/.venv/bin/activate"
if [ "${ROS_DISTRO:-}" != "jazzy" ]; then
  export AMENT_PREFIX_PATH="$_tdcr_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
# shellcheck disable=SC1091
source "$_tdcr_root/install/setup.bash"
# Keep discovery on this machine unless the user chose otherwise (see README, Security).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _tdcr_root
