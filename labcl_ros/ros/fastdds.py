"""The Fast DDS profile for large images between processes on one host
(config/fastdds_large_shm.xml, a 64 MB shared-memory segment), for the processes this package's
harnesses start: their camera stand-ins and the nodes they launch, which inherit the environment,
as the launch file gives it to the node. Without it a 600 x 600 bgr8 frame (1 MB) does not fit
Fast DDS's default 0.5 MB segment and goes over UDP loopback in fragments instead.
"""

from __future__ import annotations

import os
from pathlib import Path

PROFILE_NAME = "fastdds_large_shm.xml"
NO_PROFILE = "none"  # the command-line value for Fast DDS's defaults


def large_shm_profile() -> Path | None:
    """The profile of this source tree, else of the installed package's share; None without one."""
    local = Path(__file__).resolve().parents[2] / "config" / PROFILE_NAME
    if local.is_file():
        return local
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        installed = Path(get_package_share_directory("labcl_ros")) / "config" / PROFILE_NAME
    except PackageNotFoundError:
        return None
    return installed if installed.is_file() else None


def profile_environment(profile: Path | None) -> dict[str, str]:
    """The environment variables that give a process `profile` (both Fast DDS 2.x's and 3.x's
    name, QoS still from code); empty for None or 'none' (Fast DDS's defaults). Raises
    FileNotFoundError for a missing file."""
    if profile is None or str(profile) == NO_PROFILE:
        return {}
    if not Path(profile).is_file():
        raise FileNotFoundError(f"{profile}: Fast DDS profile not found")
    return {"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile), "FASTDDS_DEFAULT_PROFILES_FILE": str(profile),
            "RMW_FASTRTPS_USE_QOS_FROM_XML": "0"}


def use_fastdds_profile(profile: Path | None) -> None:
    """Give this process's participants `profile` (call before rclpy.init: Fast DDS reads it once
    per process) and every process it starts."""
    os.environ.update(profile_environment(profile))
