"""DDS environment helpers that do not need rclpy.

Every process of ours that touches DDS must run with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (no traffic leaves loopback) and a
``ROS_DOMAIN_ID`` of its own run, so parallel runs/tests cannot cross-talk.
``scripts/ros_env.sh`` is the shell counterpart of this module.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Iterable, Optional

#: RTPS well-known port formula (DDSI-RTPS 2.x, Fast DDS defaults):
#: port = PB + DG * domain_id + offset, PB = 7400, DG = 250; every port a
#: domain can use lies in [PB + DG*id, PB + DG*(id+1)).
RTPS_PORT_BASE = 7400
RTPS_DOMAIN_GAIN = 250

#: Fast DDS profiles file in config/ (see the file for why).
FASTDDS_PROFILE_NAME = 'fastdds_profile.xml'

#: Domain ids we hand out: 1..100 (0 is everybody's default, avoid it).  Their ports end at
#: 7400 + 250 * 101 - 1 = 32649, below Linux's default ephemeral range (32768-60999), from which
#: the kernel hands out the source ports of other sockets: a domain there can find its port taken.
DOMAIN_ID_MIN = 1
DOMAIN_ID_MAX = 100

#: Where Linux says which local ports it hands out to sockets bound to port 0.
EPHEMERAL_PORT_RANGE_FILE = Path('/proc/sys/net/ipv4/ip_local_port_range')


def domain_port_range(domain_id: int) -> range:
    """UDP ports that participants of ``domain_id`` bind."""
    first = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id
    return range(first, first + RTPS_DOMAIN_GAIN)


def ephemeral_port_range(path: Path = EPHEMERAL_PORT_RANGE_FILE) -> Optional[range]:
    """The kernel's ephemeral port range (its first and last port, inclusive), or None where the
    file does not exist (not Linux)."""
    try:
        first, last = (int(value) for value in path.read_text().split())
    except (OSError, ValueError):
        return None
    return range(first, last + 1)


def domain_ids_clear_of_ephemeral_ports(ephemeral: Optional[range]) -> range:
    """The domain ids whose DDS ports all lie outside ``ephemeral`` (all ids without a range)."""
    ids = range(0, 233)   # Fast DDS's domain ids
    if ephemeral is None:
        return ids
    clear = [d for d in ids if not (domain_port_range(d).start < ephemeral.stop
                                    and ephemeral.start < domain_port_range(d).stop)]
    below = [d for d in clear if domain_port_range(d).stop <= ephemeral.start]
    return range(below[0], below[-1] + 1) if below else range(0)


def bound_udp_ports() -> set:
    """Local UDP ports currently bound on this machine (from /proc/net/udp{,6})."""
    ports = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            with open(table, encoding='ascii') as handle:
                next(handle)  # header
                for line in handle:
                    local_address = line.split()[1]  # "0100007F:1CE8"
                    ports.add(int(local_address.rsplit(':', 1)[1], 16))
        except (OSError, StopIteration, IndexError, ValueError):
            continue
    return ports


def processes_by_domain_id() -> dict[int, list[int]]:
    """PIDs of the other processes we may read (/proc), by the ROS_DOMAIN_ID of their environment."""
    found: dict[int, list[int]] = {}
    me = os.getpid()
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            environ = (entry / 'environ').read_bytes().split(b'\0')
        except OSError:
            continue
        for variable in environ:
            if variable.startswith(b'ROS_DOMAIN_ID='):
                value = variable[len(b'ROS_DOMAIN_ID='):]
                if value.isdigit():
                    found.setdefault(int(value), []).append(int(entry.name))
                break
    return found


def domain_ids_in_environments() -> set:
    """The ROS_DOMAIN_IDs in the environment of the other processes: a run that has chosen its
    domain but not bound its ports yet (a script between its choice and its first node, a test
    runner with a session domain), so a second run does not take it."""
    return set(processes_by_domain_id())


def domain_id_in_use(domain_id: int, bound_ports: Optional[Iterable[int]] = None,
                     environments: Optional[set] = None) -> bool:
    """True if some process already has a DDS participant on ``domain_id`` (a bound port), or
    another process's environment names it (``domain_ids_in_environments``)."""
    ports = bound_udp_ports() if bound_ports is None else set(bound_ports)
    if any(port in ports for port in domain_port_range(domain_id)):
        return True
    return domain_id in (domain_ids_in_environments() if environments is None else environments)


def pick_free_domain_id(rng: Optional[random.Random] = None,
                        exclude: Iterable[int] = ()) -> int:
    """A random domain id in 1..100 with no bound DDS port and in no other process's environment
    (best effort: another process may still take it after the check)."""
    rng = rng or random.Random()
    ports = bound_udp_ports()
    environments = domain_ids_in_environments()
    excluded = set(exclude)
    candidates = [d for d in range(DOMAIN_ID_MIN, DOMAIN_ID_MAX + 1) if d not in excluded]
    rng.shuffle(candidates)
    for domain_id in candidates:
        if not domain_id_in_use(domain_id, ports, environments):
            return domain_id
    return candidates[0]  # everything busy: collisions are still unlikely to matter


def localhost_ros_env(domain_id: Optional[int] = None, base: Optional[dict] = None) -> dict:
    """A copy of ``base`` (default ``os.environ``) set up for a loopback-only run.

    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is forced to LOCALHOST; ``ROS_DOMAIN_ID``
    is ``domain_id`` if given, else kept if already set, else picked free;
    ``FASTRTPS_DEFAULT_PROFILES_FILE`` is :func:`fastdds_profile_path` unless a Fast DDS
    profiles file is already set.
    """
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if not env.get('FASTRTPS_DEFAULT_PROFILES_FILE') and not env.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        profile = fastdds_profile_path()
        if profile is not None:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    elif not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(pick_free_domain_id())
    return env


def fastdds_profile_path() -> Optional[Path]:
    """config/fastdds_profile.xml (100 ms writer heartbeat, 0.5 s participant announcement), if found."""
    from ..model.config import config_dir

    try:
        path = config_dir() / FASTDDS_PROFILE_NAME
    except Exception:  # noqa: BLE001 - no config directory: Fast DDS defaults
        return None
    return path if path.is_file() else None


#: Where Fast DDS keeps its shared-memory segments, and how old a dead one must be to be removed.
SHM_DIRECTORY = Path('/dev/shm')
ZOMBIE_SEGMENT_MIN_AGE_S = 60.0


def remove_zombie_shm_segments(directory: Path = SHM_DIRECTORY,
                               min_age_s: float = ZOMBIE_SEGMENT_MIN_AGE_S) -> tuple[int, int]:
    """Remove the Fast DDS shared-memory segments whose process is gone; (segments, bytes) freed.

    A participant keeps an flock on its segment's ``fastrtps_<id>_el`` file while it lives; a
    process killed with SIGKILL (the reliability tests do it on purpose) leaves both files in
    RAM (~0.5 MB each) for good.  A segment counts as dead when that lock can be taken and the
    files are older than ``min_age_s`` (so a participant that is just creating them is never
    touched), as ``fastdds shm clean`` decides; port segments are left alone.
    """
    import fcntl
    import time

    removed = freed = 0
    now = time.time()
    for lock in sorted(directory.glob('fastrtps_*_el')):
        segment = lock.with_name(lock.name[:-len('_el')])
        if segment.name.startswith('fastrtps_port'):
            continue
        try:
            if now - lock.stat().st_mtime < min_age_s:
                continue
            fd = os.open(lock, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)   # held: its participant is alive
            continue
        try:
            size = segment.stat().st_size if segment.exists() else 0
            segment.unlink(missing_ok=True)
            lock.unlink(missing_ok=True)
            removed, freed = removed + 1, freed + size
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed, freed
