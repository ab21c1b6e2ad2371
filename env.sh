# Source me (bash): `. ./env.sh` gives a shell with the venv, the ROS 2 prefix and the ros2_ws
# overlay active. Run `make bootstrap` first. Safe to source more than once.

_ds_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
_ds_prepend() {  # _ds_prepend VAR DIR: put DIR first in VAR unless already in it
    case ":${!1:-}:" in
        *":$2:"*) ;;
        *) export "$1=$2${!1:+:${!1}}" ;;
    esac
}

if [ ! -x "$_ds_root/.venv/bin/python" ]; then
    echo "env.sh: no .venv in $_ds_root; run 'make bootstrap' first" >&2
    unset _ds_root
    unset -f _ds_prepend
    return 1 2>/dev/null || exit 1
fi

# A .venv made against a full ROS 2 install (bootstrap's system mode) needs that install
# sourced first; source it here if the shell has not.
_ds_mode="$(cat "$_ds_root/.venv/.dualstage/venv" 2>/dev/null)"
case "$_ds_mode" in
    system:*)
        _ds_prefix="${_ds_mode#system:}"
        _ds_prefix="${_ds_prefix% python*}"
        if [ -z "${ROS_DISTRO:-}" ] && [ -f "$_ds_prefix/setup.bash" ]; then
            # shellcheck disable=SC1091
            . "$_ds_prefix/setup.bash"
        fi
        unset _ds_prefix
        ;;
esac
unset _ds_mode
# shellcheck disable=SC1091
. "$_ds_root/.venv/bin/activate"
if [ -e "$VIRTUAL_ENV/share/ament_index/resource_index/packages/rclpy" ]; then
    # ROS 2 from wheels: the venv is the ROS install prefix (no setup.bash of its own).
    _ds_prepend LD_LIBRARY_PATH "$VIRTUAL_ENV/lib"
    _ds_prepend AMENT_PREFIX_PATH "$VIRTUAL_ENV"
    _ds_prepend CMAKE_PREFIX_PATH "$VIRTUAL_ENV"
fi
if [ -f "$_ds_root/ros2_ws/install/setup.bash" ]; then
    # shellcheck disable=SC1091
    . "$_ds_root/ros2_ws/install/setup.bash"
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
_ds_prepend PATH "$_ds_root/tools/bin"

unset _ds_root
unset -f _ds_prepend
