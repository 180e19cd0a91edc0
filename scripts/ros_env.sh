# Source me (bash/zsh): loopback-only DDS for every ROS 2 process started here.
#
#   source scripts/ros_env.sh
#   export ROS_DOMAIN_ID="$(ehra_pick_domain_id)"
#
# * ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless already set: no DDS traffic
#   leaves the loopback interface.
# * FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_profile.xml unless a Fast DDS
#   profiles file is already set (Fast DDS defaults of this repo; other RMWs ignore it).
# * ehra_pick_domain_id prints $ROS_DOMAIN_ID if the caller already set it,
#   else a random id in 1..100 none of whose DDS UDP ports
#   (7400 + 250*id ... +249, RTPS default port mapping) is bound right now.
#   "Free-ish": another process may still take the id after the check.
# * If .venv exists next to this repo's scripts/, it is activated unless a
#   venv is already active (set EHRA_NO_VENV=1 to skip).

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"

# Fast DDS defaults of this repo (heartbeat 100 ms: lost samples are repaired before a node
# exits; participant announcement 0.5 s: a late joiner sees the graph at once; see the file),
# unless a profiles file is already chosen.
if [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ] && [ -z "${FASTDDS_DEFAULT_PROFILES_FILE:-}" ]; then
    _ehra_profile="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)/config/fastdds_profile.xml"
    [ -f "$_ehra_profile" ] && export FASTRTPS_DEFAULT_PROFILES_FILE="$_ehra_profile"
    unset _ehra_profile
fi

_ehra_bound_udp_ports() {
    # Local ports of all bound UDP sockets, from /proc (no ss needed).
    local table _slot local_address _rest
    for table in /proc/net/udp /proc/net/udp6; do
        [ -r "$table" ] || continue
        while read -r _slot local_address _rest; do
            case "$local_address" in
                *:*) echo $(( 16#${local_address##*:} )) ;;
            esac
        done < "$table"
    done
}

ehra_pick_domain_id() {
    if [ -n "${ROS_DOMAIN_ID:-}" ]; then
        echo "$ROS_DOMAIN_ID"
        return 0
    fi
    local bound attempt id first last port busy
    bound=" $(_ehra_bound_udp_ports | sort -un | tr '\n' ' ') "
    for attempt in $(seq 1 200); do
        id=$(( (RANDOM % 100) + 1 ))
        first=$(( 7400 + 250 * id )); last=$(( first + 249 )); busy=0
        for port in $bound; do
            if [ "$port" -ge "$first" ] && [ "$port" -le "$last" ]; then busy=1; break; fi
        done
        if [ "$busy" -eq 0 ]; then
            echo "$id"
            return 0
        fi
    done
    echo "$id"  # everything looked busy: return the last candidate anyway
}

if [ -z "${EHRA_NO_VENV:-}" ] && [ -z "${VIRTUAL_ENV:-}" ]; then
    _ehra_repo_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
    if [ -f "$_ehra_repo_root/.venv/bin/activate" ]; then
        # shellcheck disable=SC1091
        . "$_ehra_repo_root/.venv/bin/activate"
    fi
    unset _ehra_repo_root
fi
