"""The Fast DDS profile of this package's nodes (no rclpy here: set before ``rclpy.init``).

ROS 2 Jazzy's rmw_fastrtps reads Fast DDS's XML profiles from the file that
``FASTRTPS_DEFAULT_PROFILES_FILE`` names when a process creates its first participant. Every node
of the package (and every child `apc_bringup` starts) names `PROFILE_FILE` there, unless the
environment already names a file of the user's: then the user's file is used as it is.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

#: The package's profile: reliable writers send a heartbeat every 100 ms (Fast DDS: 3 s), so a
#: reader that lost a sample gets it, and everything held back behind it, within 0.1 s; and
#: participants announce themselves every 0.5 s (3 s), so processes started together see each
#: other within about a second.
PROFILE_FILE = Path(__file__).with_name("fastdds_profile.xml")
PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x (Jazzy); 3.x: FASTDDS_...


def use_package_profile(env: MutableMapping[str, str] | None = None) -> str:
    """Name `PROFILE_FILE` in ``env`` (default: this process's environment) unless a profile
    file is named already (or the package's is missing: an install without its data); returns
    the file in effect ("" for none)."""
    target = os.environ if env is None else env
    if PROFILE_VARIABLE not in target and PROFILE_FILE.is_file():
        target[PROFILE_VARIABLE] = str(PROFILE_FILE)
    return target.get(PROFILE_VARIABLE, "")
