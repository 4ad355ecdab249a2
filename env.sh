# source env.sh: this shell joins the FADM environment (the .venv and the built ros2_ws),
# so the executables under ros2_ws/install/<package>/lib/<package>/ run; `make build` first.
# bash and zsh say where this file is; a plain POSIX sh does not, so there it must be
# sourced from the repository's top folder.
_fadm_root="$(cd "$(dirname "${BASH_SOURCE:-$0}")" && pwd)"
[ -f "$_fadm_root/env.sh" ] || _fadm_root="$(pwd)"
if [ ! -f "$_fadm_root/.venv/bin/activate" ] || [ ! -f "$_fadm_root/ros2_ws/install/local_setup.sh" ]; then
    echo "env.sh: run 'make build' in $_fadm_root first" >&2
    return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
. "$_fadm_root/.venv/bin/activate"
COLCON_CURRENT_PREFIX="$_fadm_root/ros2_ws/install"
# shellcheck disable=SC1091
. "$_fadm_root/ros2_ws/install/local_setup.sh"
unset COLCON_CURRENT_PREFIX
# An ament_cmake package's hook (fadm_msgs') leaves LD_LIBRARY_PATH ending in ':' when it was
# unset: an empty entry, which the loader reads as the current folder.
LD_LIBRARY_PATH="${LD_LIBRARY_PATH%:}"
# The ROS wheels keep their ament index in the venv: after the workspace, so that the tools
# (`ros2 interface show`, `ros2 pkg list`) find the standard interfaces too.
export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$_fadm_root/.venv"
export FADM_ROOT="$_fadm_root"
# Simulation stays on this machine unless the user says otherwise: two users on one network
# must not drive each other's tables.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
# and each user of a machine gets a ROS domain of their own (1..100, from the user id) unless
# ROS_DOMAIN_ID is already set: the real testbed's machines agree on one explicitly.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $(id -u) % 100 + 1 ))}"
# One OpenBLAS thread per process unless the user says otherwise: the nodes' numpy works on one
# table's cells at a time, arrays too small for BLAS to share out, while each process that
# imports numpy would otherwise start a thread per core, which spin as they start (the CPU of a
# node's start, hundreds of times over in `make test`).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
unset _fadm_root
