"""The stack's Fast DDS profile files: ``fastdds_profiles.xml`` (a 50 ms heartbeat period for
reliable writers, so that a reliable reader's lost sample is resent while the writer still
holds it, docs/recording.md, "QoS"; participants announce every 0.5 s) and
``fastdds_profiles_loopback.xml``, the same with the data locators on UDP loopback, for the
processes that ask for UDP only on a LOCALHOST discovery range (docs/safety.md)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from importlib.resources import files
from pathlib import Path

#: the variable Fast DDS 2.14 (the Jazzy wheels' libfastrtps) reads its profile file from
PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'

#: the file Fast DDS loads from the working directory when PROFILES_ENV is unset
CWD_PROFILES = 'DEFAULT_FASTRTPS_PROFILES.xml'

TRANSPORTS_ENV = 'FASTDDS_BUILTIN_TRANSPORTS'
RANGE_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
_FILES = {False: 'fastdds_profiles.xml', True: 'fastdds_profiles_loopback.xml'}


def profiles_file(udp_only: bool = False) -> Path:
    """A profile file furuta_ros ships (beside this module, as package data).

    ``udp_only``: the one that also pins the participant's data locators to UDPv4 on
    127.0.0.1 (fastdds_profiles_loopback.xml): with a LOCALHOST discovery range
    rmw_fastrtps adds a shared-memory transport whatever FASTDDS_BUILTIN_TRANSPORTS says.
    """
    return Path(str(files('furuta_ros').joinpath(_FILES[udp_only])))


def wants_udp_only(environ: Mapping[str, str]) -> bool:
    """Whether ``environ`` asks for UDP only on a LOCALHOST discovery range, which
    rmw_fastrtps alone would not give (it adds shared memory)."""
    return (environ.get(TRANSPORTS_ENV) == 'UDPv4'
            and environ.get(RANGE_ENV, '').upper() == 'LOCALHOST')


def use_stack_profiles(udp_only: bool | None = None) -> None:
    """Have this process's Fast DDS load :func:`profiles_file`, unless the user chose a file.

    ``udp_only`` None: as this process's environment asks (:func:`wants_udp_only`). A
    variable naming one of the stack's own files (inherited from a launcher) is chosen
    again. Call before the process's first DDS participant (rclpy.init): Fast DDS reads the
    variable once per process. Child processes inherit it.
    """
    chosen = os.environ.get(PROFILES_ENV)
    own = {str(profiles_file(False)), str(profiles_file(True))}
    if chosen is not None and chosen not in own:
        return
    if chosen is None and Path(CWD_PROFILES).is_file():
        return
    if udp_only is None:
        udp_only = wants_udp_only(os.environ)
    os.environ[PROFILES_ENV] = str(profiles_file(udp_only))
